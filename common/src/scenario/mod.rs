//! The scenario: every parameter of a trial, read from TOML and validated.
//!
//! [`Scenario::default_paper`] is the embedded default, the paper's setup
//! (`common/scenarios/default.toml`).

use crate::models::{MotionModel, Pose, SensorModel};
use nalgebra::{Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

mod emitters;
mod geometry;
mod origin;
mod validate;

pub use emitters::{
    Emitter, EmitterMotion, EmitterPrior, MAX_EMITTER_ID_LEN, MAX_EMITTERS, MotionKind, PriorSpec, TargetSpec,
};
pub use origin::GeoOrigin;

/// The embedded default scenario, as TOML.
pub const DEFAULT_SCENARIO_TOML: &str = include_str!("../../scenarios/default.toml");

/// The most agents any scenario may have (the wire types have fixed-size arrays).
pub const MAX_AGENTS: usize = 64;
/// The most particles a filter may have (a 4-agent belief of this size is 3 GB).
pub const MAX_PARTICLES: usize = 10_000_000;
/// The most bank angles in the action set.
pub const MAX_ACTIONS: usize = 64;

/// The floor (σx, σy, σψ in m, m, rad) under Σ0 when a reported start is checked.
pub const START_FLOOR_SIGMA: [f64; 3] = [0.01, 0.01, 0.01];
/// A reported start is beyond its prior when its squared Mahalanobis distance exceeds
/// this: the 99.9 % quantile of χ² with 3 degrees of freedom.
pub const START_GATE_CHI2: f64 = 16.266;

/// Errors reading or validating a scenario.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Occurs when the TOML does not parse or has an unknown, missing or mistyped key.
    #[error("scenario{origin}: {message}")]
    Parse { origin: String, message: String },
    /// Occurs when a field holds a value outside its domain.
    #[error("scenario: `{field}` {requirement}, got {got}")]
    Invalid {
        field: &'static str,
        requirement: &'static str,
        got: String,
    },
    /// Occurs when a count is 0 or above its limit ([`MAX_AGENTS`], [`MAX_PARTICLES`],
    /// [`MAX_ACTIONS`]).
    #[error("scenario: `{field}` must be in 1..={max}, got {got}")]
    Count {
        field: &'static str,
        max: usize,
        got: usize,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Region {
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Agents {
    pub count: usize,
    /// The prior covariance Σ0 of every agent's starting pose (x, y, ψ), in m², m·rad
    /// and rad²; optional: without it the start is known (Σ0 = 0, the paper's case).
    /// Symmetric and positive definite. A simulated agent then starts at a pose drawn
    /// from N(start, Σ0) on its own stream ([`crate::rng::Role::Start`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_cov: Option<[[f64; 3]; 3]>,
    /// Each agent's starting pose, one per agent in index order; optional: without
    /// them the agents start evenly spaced along the boundary ([`Scenario::initial_poses`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub start: Vec<Start>,
}

/// One `[[agents.start]]`: where an agent starts, inside the region.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Start {
    pub x_m: f64,
    pub y_m: f64,
    /// Heading ψ, counter-clockwise from +x.
    pub heading_rad: f64,
}

/// `[target]`: a surveyed target at a fixed position (field tests); optional. Without
/// it the target is drawn uniformly over the region from its own stream; with it that
/// stream is not drawn, and no other stream moves (each role has its own).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FixedTarget {
    pub x_m: f64,
    pub y_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motion {
    pub speed_mps: f64,
    pub gravity_mps2: f64,
    pub dt_s: f64,
    pub r_min_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    pub alpha: f64,
    pub beta: f64,
    pub gamma: f64,
    pub noise_var: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Noise {
    /// (σx, σy, σψ) of P0, in m, m, rad.
    pub p0_sigma: [f64; 3],
    /// P = level · P0.
    pub level: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Filter {
    pub particles: usize,
    pub resample_ratio: f64,
    /// With several emitters, whether each emitter's filter also takes the others'
    /// samples as measurements of the aircraft's pose (`"cross"`, the default) or
    /// only its own (`"none"`); docs/emitters.md. Left out of the written TOML while
    /// the default.
    #[serde(default, skip_serializing_if = "Coupling::is_cross")]
    pub coupling: Coupling,
    /// Whether the filter and the planner model each emitter's motion as the scenario
    /// gives it (`"scenario"`, the default) or take every emitter for static
    /// (`"static"`: the baseline a moving emitter's tracking is compared with; the
    /// truth still moves). Left out of the written TOML while the default.
    #[serde(default, skip_serializing_if = "EmitterMotionModel::is_scenario")]
    pub emitter_motion: EmitterMotionModel,
}

/// `filter.emitter_motion`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EmitterMotionModel {
    #[default]
    Scenario,
    Static,
}

impl EmitterMotionModel {
    pub fn is_scenario(&self) -> bool {
        *self == Self::Scenario
    }
}

/// `filter.coupling`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Coupling {
    #[default]
    Cross,
    None,
}

impl Coupling {
    pub fn is_cross(&self) -> bool {
        *self == Self::Cross
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Planner {
    pub actions: usize,
    pub max_joint_actions: u64,
    /// How the joint action is searched; optional, and left out of the written TOML
    /// while it is `auto` (so a default run's `scenario.toml` is what it always was).
    #[serde(default, skip_serializing_if = "PlannerSearch::is_auto")]
    pub search: PlannerSearch,
    /// With several emitters, whether the objective is the mutual information about
    /// all of them jointly (`"joint"`, the default: the per-emitter terms and, per
    /// agent, the coupling of its measurements through its shared pose) or the plain
    /// sum of the per-emitter objectives (`"sum"`); docs/emitters.md. Left out of the
    /// written TOML while the default.
    #[serde(default, skip_serializing_if = "EmitterObjective::is_joint")]
    pub emitters: EmitterObjective,
}

/// `planner.emitters`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EmitterObjective {
    #[default]
    Joint,
    Sum,
}

impl EmitterObjective {
    pub fn is_joint(&self) -> bool {
        *self == Self::Joint
    }
}

/// `planner.search`: how the planner searches the joint action set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(try_from = "SearchValue", into = "String")]
pub enum PlannerSearch {
    /// Exhaustive while |A|^n_v ≤ `max_joint_actions`, coordinate ascent beyond.
    #[default]
    Auto,
    /// Every joint action, whatever `max_joint_actions` says (it must still fit).
    Exhaustive,
    /// Sweeps of single-agent best responses from each agent's own best action.
    CoordinateAscent,
    /// Commits one (agent, action) at a time, the one that adds the most to the score.
    Greedy,
    /// Greedy, then coordinate ascent from the greedy choice.
    GreedyAscent,
}

impl PlannerSearch {
    /// Every value, in the order the error message lists them.
    pub const ALL: [PlannerSearch; 5] = [
        Self::Auto,
        Self::Exhaustive,
        Self::CoordinateAscent,
        Self::Greedy,
        Self::GreedyAscent,
    ];

    /// The name a scenario file uses.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Exhaustive => "exhaustive",
            Self::CoordinateAscent => "coordinate-ascent",
            Self::Greedy => "greedy",
            Self::GreedyAscent => "greedy-ascent",
        }
    }

    pub fn is_auto(&self) -> bool {
        *self == Self::Auto
    }
}

impl std::fmt::Display for PlannerSearch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Occurs when `planner.search` names no known search; holds what it was, as written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "`planner.search` must be one of \"auto\", \"exhaustive\", \"coordinate-ascent\", \"greedy\", \"greedy-ascent\", got {0}"
)]
pub struct UnknownSearch(pub String);

impl std::str::FromStr for PlannerSearch {
    type Err = UnknownSearch;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| UnknownSearch(format!("{s:?}")))
    }
}

/// What a scenario file may hold at `planner.search`: a name, or anything else (an
/// error that names the field, rather than serde's "expected a string").
#[derive(Deserialize)]
#[serde(untagged)]
enum SearchValue {
    Name(String),
    Other(toml::Value),
}

impl TryFrom<SearchValue> for PlannerSearch {
    type Error = UnknownSearch;
    fn try_from(v: SearchValue) -> Result<Self, Self::Error> {
        match v {
            SearchValue::Name(s) => s.parse(),
            SearchValue::Other(v) => Err(UnknownSearch(v.to_string())),
        }
    }
}

impl From<PlannerSearch> for String {
    fn from(s: PlannerSearch) -> Self {
        s.name().to_string()
    }
}

/// Every parameter of one trial, as a scenario file writes it: what a
/// [`ScenarioDraft`] changes before it is validated into a [`Scenario`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFields {
    pub ticks: u32,
    pub seed: u64,
    pub region: Region,
    pub agents: Agents,
    pub motion: Motion,
    pub sensor: Sensor,
    pub noise: Noise,
    pub filter: Filter,
    pub planner: Planner,
    /// A fixed true target; optional (left out of the written TOML while absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<FixedTarget>,
    /// The emitters, one `[[targets]]` entry each (see `emitters.rs`); optional: without
    /// it the scenario has one static emitter, `[target]`'s or drawn over the region.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub targets: Vec<TargetSpec>,
    /// The parts of the `lookahead` method; optional (left out of the written TOML
    /// while absent, when that method runs with [`Lookahead::default`]). The paper's
    /// methods ignore it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lookahead: Option<Lookahead>,
    /// Where (0, 0) is on the Earth, for GPS fixes; optional (left out of the written
    /// TOML while absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<GeoOrigin>,
}

/// `[lookahead]`: what the `lookahead` method adds to `proposed`. Every key is optional;
/// an absent one takes its default. (A `horizon` key, planning over more than one tick,
/// was removed: it planned worse than one tick; docs/lookahead.md.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Lookahead {
    /// Run the resample-move step (a Metropolis–Hastings move of each particle's θ,
    /// accepted with the likelihood of the whole measurement history) after resampling.
    pub move_step: bool,
    /// Move only when, after resampling, the distinct target hypotheses number fewer
    /// than this fraction of the particles (0: never, 1: after every resampling).
    pub move_below: f64,
    /// The spread c ≥ 1 of a sigma-point (central-difference) measurement update of
    /// every EKF: points at μ̄ ± c·Lⱼ, LLᵀ = Σ̄ (c = √3 suits a Gaussian Σ̄); 0, the
    /// default, keeps the EKF's linearized update.
    #[serde(skip_serializing_if = "is_zero")]
    pub unscented_spread: f64,
    /// The unscented update only where the predicted heading's standard deviation
    /// exceeds this many degrees; the linearized one below it.
    #[serde(skip_serializing_if = "is_zero")]
    pub unscented_above_deg: f64,
    /// After each resampling, every agent's Gaussian N(μ, Σ) in every particle becomes
    /// N(μ + Lε, λΣ), LLᵀ = (1 − λ)Σ, ε ~ N(0, I) from the estimator's stream: the
    /// copies of one particle spread over its Gaussian and keep the fraction λ of it,
    /// so their mixture keeps its mean and covariance (docs/lookahead.md, "Splitting
    /// the agents' Gaussians"). λ in [0, 1]; 1 keeps every Gaussian whole (no split).
    pub split_keep: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Default for Lookahead {
    fn default() -> Self {
        Self {
            move_step: true,
            move_below: 0.25,
            unscented_spread: 0.0,
            unscented_above_deg: 0.0,
            split_keep: 0.75,
        }
    }
}

/// A validated scenario: its fields are read through accessors, and change only through
/// a [`ScenarioDraft`] validated again ([`Scenario::modified`]). Its emitters are the
/// resolved `[[targets]]` (or `[target]`): no layer reads "the" target.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    fields: ScenarioFields,
    emitters: Vec<Emitter>,
}

/// A parsed scenario not yet validated: its fields may change, and
/// [`ScenarioDraft::validate`] is the one way to a [`Scenario`] from it.
#[derive(Debug, Clone)]
pub struct ScenarioDraft(ScenarioFields);

impl ScenarioDraft {
    /// The embedded default, to be changed before it is validated.
    pub fn default_paper() -> Self {
        Scenario::parse_toml(DEFAULT_SCENARIO_TOML, "<embedded default>")
            .expect("the embedded default scenario parses")
    }

    /// The fields, to change.
    pub fn fields(&mut self) -> &mut ScenarioFields {
        &mut self.0
    }

    /// The scenario, if every field is in its domain; the error names the first bad field.
    pub fn validate(self) -> Result<Scenario, ScenarioError> {
        self.0.validate()?;
        let emitters = self.0.resolve_emitters()?;
        Ok(Scenario {
            fields: self.0,
            emitters,
        })
    }
}

impl Scenario {
    /// The paper's setup (the embedded default).
    pub fn default_paper() -> Self {
        Self::from_toml(DEFAULT_SCENARIO_TOML, "<embedded default>")
            .expect("the embedded default scenario is valid")
    }

    /// Parses and validates a scenario; `origin` names the source in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        Self::parse_toml(text, origin)?.validate()
    }

    /// Parses a scenario without validating it, for a caller that changes fields
    /// (command-line overrides) before it validates once ([`ScenarioDraft::validate`]).
    pub fn parse_toml(text: &str, origin: &str) -> Result<ScenarioDraft, ScenarioError> {
        let s: ScenarioFields = toml::from_str(text).map_err(|e| {
            let at = e
                .span()
                .map(|sp| {
                    let line = text[..sp.start.min(text.len())].matches('\n').count() + 1;
                    format!(" (line {line})")
                })
                .unwrap_or_default();
            ScenarioError::Parse {
                origin: format!(" {origin}{at}"),
                message: e.message().trim().replace('\n', " "),
            }
        })?;
        Ok(ScenarioDraft(s))
    }

    /// This scenario at motion-noise level `level` (one level of a study), validated
    /// again: the error names `noise.level` when the level is out of its domain.
    pub fn at_noise_level(&self, level: f64) -> Result<Scenario, ScenarioError> {
        self.modified(|f| f.noise.level = level)
    }

    /// This scenario with seed `seed` (one trial of a study; every seed is valid).
    pub fn with_seed(&self, seed: u64) -> Scenario {
        let mut s = self.clone();
        s.fields.seed = seed;
        s
    }

    /// This scenario as a draft, to change and validate again.
    pub fn to_draft(&self) -> ScenarioDraft {
        ScenarioDraft(self.fields.clone())
    }

    /// This scenario with `edit` applied to its fields, validated again.
    pub fn modified(&self, edit: impl FnOnce(&mut ScenarioFields)) -> Result<Scenario, ScenarioError> {
        let mut draft = self.to_draft();
        edit(draft.fields());
        draft.validate()
    }

    /// Checks every field's domain again (a validated scenario always passes).
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.fields.validate()?;
        self.fields.resolve_emitters().map(|_| ())
    }

    /// The scenario as TOML (what a run records next to its results).
    pub fn to_toml(&self) -> String {
        toml::to_string(&self.fields).expect("a scenario always serializes")
    }

    /// Number of lockstep ticks.
    pub fn ticks(&self) -> u32 {
        self.fields.ticks
    }
    /// The master seed.
    pub fn seed(&self) -> u64 {
        self.fields.seed
    }
    pub fn region(&self) -> &Region {
        &self.fields.region
    }
    pub fn agents(&self) -> &Agents {
        &self.fields.agents
    }
    pub fn motion(&self) -> &Motion {
        &self.fields.motion
    }
    pub fn sensor(&self) -> &Sensor {
        &self.fields.sensor
    }
    pub fn noise(&self) -> &Noise {
        &self.fields.noise
    }
    pub fn filter(&self) -> &Filter {
        &self.fields.filter
    }
    pub fn planner(&self) -> &Planner {
        &self.fields.planner
    }
    /// The `[lookahead]` table, if the scenario has one.
    pub fn lookahead(&self) -> Option<&Lookahead> {
        self.fields.lookahead.as_ref()
    }
    /// The `[origin]` table (where (0, 0) is on the Earth), if the scenario has one.
    pub fn origin(&self) -> Option<&GeoOrigin> {
        self.fields.origin.as_ref()
    }
    /// The emitters, in index order (one for a scenario without `[[targets]]`).
    pub fn emitters(&self) -> &[Emitter] {
        &self.emitters
    }
    pub fn n_emitters(&self) -> usize {
        self.emitters.len()
    }

    /// Whether the filter and planner take emitter `e` for static: it is, or
    /// `filter.emitter_motion = "static"` says to.
    pub fn modelled_static(&self, e: usize) -> bool {
        self.fields.filter.emitter_motion == EmitterMotionModel::Static || self.emitters[e].is_static()
    }

    /// The σ per axis of one step of emitter `e`'s walk as the filter and planner model
    /// it (m; 0 for an emitter they take for static).
    pub fn modelled_walk_sigma_m(&self, e: usize) -> f64 {
        if self.modelled_static(e) {
            0.0
        } else {
            self.emitters[e].step_sigma_m(self.fields.motion.dt_s)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::strategy::Strategy;

    #[test]
    fn embedded_default_is_the_papers_setup() {
        let s = Scenario::default_paper();
        assert_eq!(
            (s.ticks(), s.n_agents(), s.filter().particles, s.planner().actions),
            (100, 4, 2000, 5)
        );
        assert_relative_eq!(s.max_bank_rad(), (1.0f64 / (9.81 * 3.0)).atan());
        let a = s.action_set();
        assert_eq!(a.len(), 5);
        assert_relative_eq!(a[0], -s.max_bank_rad());
        assert_eq!(a[2], 0.0);
        assert!(a.windows(2).all(|w| w[0] < w[1]));
        assert_relative_eq!(s.motion_noise_cov()[(2, 2)], 2.0 * 0.0436 * 0.0436);
    }

    #[test]
    fn a_reported_start_moves_that_agent_alone_and_keeps_the_others_bits() {
        let s = Scenario::default_paper();
        let reported = Pose::new(3.5, -7.25, 0.5);
        let moved = s.with_start(2, &reported);
        let (before, after) = (s.initial_poses(), moved.initial_poses());
        assert_eq!(after[2], reported);
        for i in [0, 1, 3] {
            assert_eq!(
                after[i].map(f64::to_bits),
                before[i].map(f64::to_bits),
                "agent {i}"
            );
        }
        assert!(moved.validate().is_ok());
    }

    #[test]
    fn four_agents_start_at_the_corners_heading_to_the_centre() {
        let s = Scenario::default_paper();
        let p = s.initial_poses();
        let expect = [(-20.0, -20.0), (20.0, -20.0), (20.0, 20.0), (-20.0, 20.0)];
        for (pose, (x, y)) in p.iter().zip(expect) {
            assert_relative_eq!(pose.x, x);
            assert_relative_eq!(pose.y, y);
            // Heading points at the origin.
            assert_relative_eq!(pose.z, (-y).atan2(-x), epsilon = 1e-12);
        }
    }

    /// Which error `text` is (`parse`, `invalid` or `count`), the field it names, and
    /// its one line.
    fn error_of(text: &str) -> (&'static str, Option<&'static str>, String) {
        let e = Scenario::from_toml(text, "x.toml").unwrap_err();
        let line = e.to_string();
        assert!(!line.contains('\n'), "{line}");
        match e {
            ScenarioError::Parse { .. } => ("parse", None, line),
            ScenarioError::Invalid { field, .. } => ("invalid", Some(field), line),
            ScenarioError::Count { field, .. } => ("count", Some(field), line),
        }
    }

    #[test]
    fn unknown_key_is_named_in_a_one_line_error() {
        let text = DEFAULT_SCENARIO_TOML.replace("[filter]", "[filter]\nparticels = 3");
        let (kind, _, e) = error_of(&text);
        assert!(kind == "parse" && e.contains("particels"), "{e}");
    }

    #[test]
    fn out_of_domain_values_name_their_field() {
        for (from, to, kind, field, line) in [
            (
                "particles = 2000",
                "particles = 0",
                "count",
                "filter.particles",
                "scenario: `filter.particles` must be in 1..=10000000, got 0",
            ),
            (
                "dt_s = 1.0",
                "dt_s = -1.0",
                "invalid",
                "motion.dt_s",
                "scenario: `motion.dt_s` must be finite and > 0, got -1",
            ),
            (
                "r_min_m = 3.0",
                "r_min_m = 0.0",
                "invalid",
                "motion.r_min_m",
                "scenario: `motion.r_min_m` must be finite and > 0, got 0",
            ),
            (
                "count = 4",
                "count = 65",
                "count",
                "agents.count",
                "scenario: `agents.count` must be in 1..=64, got 65",
            ),
        ] {
            let text = DEFAULT_SCENARIO_TOML.replace(from, to);
            assert_eq!(error_of(&text), (kind, Some(field), line.to_string()));
        }
    }

    proptest::proptest! {
        /// Arbitrary text is an error or a valid scenario, never a panic.
        #[test]
        fn arbitrary_text_never_panics(text in ".{0,400}") {
            let _ = Scenario::from_toml(&text, "fuzz");
        }

        /// The default with one number replaced by anything (negative, huge, NaN, a
        /// string) parses to a valid scenario or fails with a one-line message.
        #[test]
        fn any_single_value_replacement_is_handled(
            idx in 0usize..40,
            value in proptest::prop_oneof![
                proptest::num::f64::ANY.prop_map(|v| v.to_string()),
                proptest::num::i64::ANY.prop_map(|v| v.to_string()),
                proptest::strategy::Just("nan".to_string()),
                proptest::strategy::Just("-inf".to_string()),
                proptest::strategy::Just("\"x\"".to_string()),
            ],
        ) {
            let lines: Vec<&str> = DEFAULT_SCENARIO_TOML.lines().collect();
            let value_lines: Vec<usize> = (0..lines.len()).filter(|&i| lines[i].contains(" = ")).collect();
            let target = value_lines[idx % value_lines.len()];
            let key = lines[target].split(" = ").next().unwrap();
            let text: String = lines
                .iter()
                .enumerate()
                .map(|(i, l)| if i == target { format!("{key} = {value}\n") } else { format!("{l}\n") })
                .collect();
            match Scenario::from_toml(&text, "fuzz") {
                Ok(s) => proptest::prop_assert!(s.validate().is_ok()),
                Err(e) => proptest::prop_assert!(!e.to_string().contains('\n'), "{e}"),
            }
        }
    }

    const FIELD: &str = include_str!("../../scenarios/field.toml");

    #[test]
    fn the_example_field_scenario_parses_and_round_trips() {
        let s = Scenario::from_toml(FIELD, "field.toml").unwrap();
        assert_eq!(s.agents().start.len(), 4);
        assert_eq!(s.initial_poses()[1], Pose::new(-8.0, -20.0, 1.3));
        assert_eq!(s.start_cov()[(0, 0)], 0.25);
        assert_eq!(s.n_emitters(), 1);
        assert_eq!(s.emitters()[0].surveyed_start(), Some(Vector2::new(6.5, 11.0)));
        assert_eq!(Scenario::from_toml(&s.to_toml(), "rt").unwrap(), s);
        // Beside the three options, it is the default scenario.
        let plain = s
            .modified(|f| {
                f.agents.start.clear();
                f.agents.start_cov = None;
                f.target = None;
            })
            .unwrap();
        assert_eq!(plain, Scenario::default_paper());
    }

    /// The emitters' shipped scenarios (issue 37): each the default's fields but for
    /// what its header says, and its targets as written.
    #[test]
    fn the_shipped_emitter_scenarios_parse_and_round_trip() {
        use crate::scenario::EmitterPrior;
        let three = Scenario::from_toml(include_str!("../../scenarios/three-emitters.toml"), "3").unwrap();
        let moving = Scenario::from_toml(include_str!("../../scenarios/moving-emitter.toml"), "m").unwrap();
        let collars = Scenario::from_toml(include_str!("../../scenarios/collars.toml"), "c").unwrap();
        for s in [&three, &moving, &collars] {
            assert_eq!(&Scenario::from_toml(&s.to_toml(), "rt").unwrap(), s);
        }
        assert_eq!(three.n_emitters(), 3);
        assert!(three.emitters().iter().all(|e| e.is_static() && e.always_heard()));
        assert!(
            three
                .emitters()
                .iter()
                .all(|e| matches!(e.prior(), EmitterPrior::Uniform(r) if r == three.region()))
        );
        assert_eq!(moving.n_emitters(), 1);
        assert!(!moving.emitters()[0].is_static());
        assert_eq!(moving.emitters()[0].step_sigma_m(1.0), 0.05);
        assert_eq!(moving.region(), Scenario::default_paper().region());
        assert_eq!(collars.n_emitters(), 4);
        assert_eq!(collars.motion().speed_mps, 45.0);
        assert_eq!(collars.region().x_max_m - collars.region().x_min_m, 2000.0);
        assert!(collars.emitters().iter().all(|e| !e.always_heard()));
        assert_eq!(collars.emitters().iter().filter(|e| e.is_static()).count(), 2);
    }

    #[test]
    fn without_field_options_the_written_toml_has_none_of_them() {
        let t = Scenario::default_paper().to_toml();
        for key in ["start", "target"] {
            assert!(!t.contains(key), "{t}");
        }
    }

    #[test]
    fn a_start_is_checked_against_its_prior() {
        let s = Scenario::from_toml(FIELD, "field.toml").unwrap();
        let start = s.initial_poses()[2];
        assert_eq!(s.start_distance2(2, &start), 0.0);
        // 1 σ (0.5 m) off in x is a squared distance just under 1; 5 m is far beyond.
        let near = s.start_distance2(2, &(start + Pose::new(0.5, 0.0, 0.0)));
        assert!(near > 0.99 && near < 1.0, "{near}");
        assert!(s.start_distance2(2, &(start + Pose::new(5.0, 0.0, 0.0))) > START_GATE_CHI2);
        // A heading a full turn away is the same heading.
        let turned = start + Pose::new(0.0, 0.0, std::f64::consts::TAU);
        assert!(s.start_distance2(2, &turned) < 1e-12);
        // A known start (no Σ0) admits rounding only.
        let known = s.modified(|f| f.agents.start_cov = None).unwrap();
        assert!(known.start_distance2(2, &(start + Pose::new(0.001, 0.0, 0.0))) < START_GATE_CHI2);
        assert!(known.start_distance2(2, &(start + Pose::new(0.1, 0.0, 0.0))) > START_GATE_CHI2);
    }

    #[test]
    fn a_lookahead_table_round_trips_is_optional_and_validated() {
        let s = Scenario::default_paper();
        assert!(s.lookahead().is_none() && !s.to_toml().contains("lookahead"));
        let text = format!("{DEFAULT_SCENARIO_TOML}\n[lookahead]\nmove_below = 0.5\n");
        let t = Scenario::from_toml(&text, "x.toml").unwrap();
        let l = t.lookahead().unwrap().clone();
        assert_eq!((l.move_step, l.move_below, l.split_keep), (true, 0.5, 0.75));
        assert_eq!(Scenario::from_toml(&t.to_toml(), "rt").unwrap(), t);
        // The removed horizon is refused by name, in one line.
        let text = format!("{DEFAULT_SCENARIO_TOML}\n[lookahead]\nhorizon = 2\n");
        let (kind, _, e) = error_of(&text);
        assert!(kind == "parse" && e.contains("horizon"), "{e}");
        // The written table keeps only the unscented keys that are set.
        assert!(!t.to_toml().contains("unscented"));
        let text = format!(
            "{DEFAULT_SCENARIO_TOML}\n[lookahead]\nunscented_spread = 1.5\nunscented_above_deg = 10\n"
        );
        let t = Scenario::from_toml(&text, "x.toml").unwrap();
        assert_eq!(Scenario::from_toml(&t.to_toml(), "rt").unwrap(), t);
        for (bad, key) in [
            ("move_below = 1.5", "move_below"),
            ("move_below = -0.1", "move_below"),
            ("move_below = nan", "move_below"),
            ("unscented_spread = -1", "unscented_spread"),
            ("unscented_spread = inf", "unscented_spread"),
            ("unscented_spread = 0.5", "unscented_spread"),
            ("unscented_above_deg = nan", "unscented_above_deg"),
            ("split_keep = 1.01", "split_keep"),
            ("split_keep = -0.5", "split_keep"),
            ("split_keep = nan", "split_keep"),
        ] {
            let text = format!("{DEFAULT_SCENARIO_TOML}\n[lookahead]\n{bad}\n");
            let (kind, field, e) = error_of(&text);
            assert_eq!(
                (kind, field),
                ("invalid", Some(&*format!("lookahead.{key}"))),
                "{e}"
            );
        }
        let text = format!("{DEFAULT_SCENARIO_TOML}\n[lookahead]\nhorizn = 2\n");
        assert_eq!(error_of(&text).0, "parse");
    }

    #[test]
    fn scenario_round_trips_through_toml() {
        let s = Scenario::default_paper();
        assert_eq!(Scenario::from_toml(&s.to_toml(), "rt").unwrap(), s);
    }

    #[test]
    fn planner_search_defaults_to_auto_and_is_not_written_while_auto() {
        let s = Scenario::default_paper();
        assert_eq!(s.planner().search, PlannerSearch::Auto);
        assert!(!s.to_toml().contains("search"), "{}", s.to_toml());
        let text = DEFAULT_SCENARIO_TOML.replace("[planner]", "[planner]\nsearch = \"auto\"");
        assert_eq!(Scenario::from_toml(&text, "x.toml").unwrap(), s);
    }

    #[test]
    fn planner_emitters_defaults_to_joint_is_not_written_while_joint_and_refuses_others_in_one_line() {
        let s = Scenario::default_paper();
        assert_eq!(s.planner().emitters, EmitterObjective::Joint);
        assert!(!s.to_toml().contains("emitters"), "{}", s.to_toml());
        let sum = s
            .modified(|f| f.planner.emitters = EmitterObjective::Sum)
            .unwrap();
        assert!(sum.to_toml().contains("emitters = \"sum\""));
        assert_eq!(Scenario::from_toml(&sum.to_toml(), "rt").unwrap(), sum);
        let text = DEFAULT_SCENARIO_TOML.replace("[planner]", "[planner]\nemitters = \"joint\"");
        assert_eq!(Scenario::from_toml(&text, "x.toml").unwrap(), s);
        let text = DEFAULT_SCENARIO_TOML.replace("[planner]", "[planner]\nemitters = \"nearest\"");
        let e = Scenario::from_toml(&text, "x.toml").unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, ScenarioError::Parse { .. }), "{msg}");
        assert!(
            msg.contains("nearest")
                && msg.contains("`joint`")
                && msg.contains("`sum`")
                && !msg.contains('\n'),
            "{msg}"
        );
    }

    #[test]
    fn every_planner_search_round_trips_through_toml() {
        for v in PlannerSearch::ALL {
            let s = Scenario::default_paper()
                .modified(|f| f.planner.search = v)
                .unwrap();
            let text = s.to_toml();
            assert_eq!(
                text.contains(&format!("search = \"{v}\"")),
                v != PlannerSearch::Auto
            );
            assert_eq!(Scenario::from_toml(&text, "rt").unwrap(), s);
        }
    }

    #[test]
    fn an_unknown_planner_search_is_a_one_line_error_naming_the_field() {
        let text = DEFAULT_SCENARIO_TOML.replace("[planner]", "[planner]\nsearch = \"annealing\"");
        let (kind, _, e) = error_of(&text);
        assert!(
            kind == "parse"
                && e.contains("`planner.search`")
                && e.contains("annealing")
                && e.contains("greedy"),
            "{e}"
        );
        let text = DEFAULT_SCENARIO_TOML.replace("[planner]", "[planner]\nsearch = 3");
        let (kind, _, e) = error_of(&text);
        assert!(
            kind == "parse" && e.contains("`planner.search`") && e.contains("got 3"),
            "{e}"
        );
    }

    #[test]
    fn exhaustive_search_must_fit_the_joint_action_limit() {
        let text = DEFAULT_SCENARIO_TOML
            .replace("[planner]", "[planner]\nsearch = \"exhaustive\"")
            .replace("count = 4", "count = 16");
        assert_eq!(
            error_of(&text),
            (
                "invalid",
                Some("planner.search"),
                "scenario: `planner.search` can be \"exhaustive\" only while actions^agents.count <= \
                 planner.max_joint_actions, got \"exhaustive\" with 5^16 joint actions"
                    .to_string()
            )
        );
        let ok = DEFAULT_SCENARIO_TOML.replace("[planner]", "[planner]\nsearch = \"exhaustive\"");
        assert_eq!(
            Scenario::from_toml(&ok, "x.toml").unwrap().planner().search,
            PlannerSearch::Exhaustive
        );
    }
}
