//! The emitters: what `[[targets]]` (or the one `[target]`, or neither) says about each
//! radio emitter the swarm localizes, checked once and resolved into [`Emitter`]s.
//!
//! Every emitter transmits on its own known channel, so each SNR names its emitter. An
//! emitter has a prior (uniform over the region unless a box or a Gaussian is given),
//! a true start (surveyed, or drawn from the prior), a motion (static, or a random walk
//! θ_{t+1} = θ_t + w, w ~ N(0, (σ dt)² I)) and a schedule: it is heard at the ticks t
//! with t mod `period_ticks` = `phase_ticks`, by the aircraft within `range_m` of it.

use super::*;

/// The most emitters a scenario may have (the wire's samples carry one SNR per emitter).
pub const MAX_EMITTERS: usize = 16;
/// The longest emitter id, in bytes.
pub const MAX_EMITTER_ID_LEN: usize = 32;

/// One `[[targets]]` entry as the file writes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    /// A unique name (a collar's or beacon's label): letters, digits, `-`, `_`, `.`.
    pub id: String,
    /// A surveyed true start (both or neither); without it the start is drawn from the
    /// prior on the emitter's own stream.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y_m: Option<f64>,
    /// The filter's prior, where the true start is drawn from too: `"region"` (the
    /// default), a box `{ x_min_m, x_max_m, y_min_m, y_max_m }`, or a Gaussian
    /// `{ mean_m = [x, y], sigma_m }` (σ per axis).
    #[serde(default, skip_serializing_if = "PriorSpec::is_region")]
    pub prior: PriorSpec,
    /// `"static"` (the default) or `"random-walk"`.
    #[serde(default, skip_serializing_if = "MotionKind::is_static")]
    pub motion: MotionKind,
    /// The random walk's σ per axis, m/s (with `motion = "random-walk"` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_mps: Option<f64>,
    /// Heard every this many ticks (default 1: every tick).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub period_ticks: u32,
    /// ... at the ticks t with t mod `period_ticks` = `phase_ticks` (default 0).
    #[serde(default, skip_serializing_if = "is_zero_u32")]
    pub phase_ticks: u32,
    /// Not heard by an aircraft farther than this (m); default: heard at any range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range_m: Option<f64>,
}

fn one() -> u32 {
    1
}
fn is_one(v: &u32) -> bool {
    *v == 1
}
fn is_zero_u32(v: &u32) -> bool {
    *v == 0
}

/// `prior` as the file writes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PriorSpec {
    /// `"region"`.
    Named(String),
    Box(Region),
    Gaussian {
        mean_m: [f64; 2],
        sigma_m: f64,
    },
}

impl Default for PriorSpec {
    fn default() -> Self {
        Self::Named("region".into())
    }
}

impl PriorSpec {
    fn is_region(&self) -> bool {
        matches!(self, Self::Named(n) if n == "region")
    }
}

/// `motion` as the file writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotionKind {
    #[default]
    Static,
    RandomWalk,
}

impl MotionKind {
    fn is_static(&self) -> bool {
        *self == Self::Static
    }
}

/// An emitter's prior over its start.
#[derive(Debug, Clone, PartialEq)]
pub enum EmitterPrior {
    /// Uniform over a box (the region, by default).
    Uniform(Region),
    /// N(mean, σ² I).
    Gaussian { mean: Vector2<f64>, sigma_m: f64 },
}

impl EmitterPrior {
    /// The prior's mean and per-axis variance (what the bound takes as its prior).
    pub fn mean_and_var(&self) -> (Vector2<f64>, [f64; 2]) {
        match self {
            Self::Uniform(r) => {
                let (w, h) = (r.x_max_m - r.x_min_m, r.y_max_m - r.y_min_m);
                (
                    Vector2::new((r.x_min_m + r.x_max_m) / 2.0, (r.y_min_m + r.y_max_m) / 2.0),
                    [w * w / 12.0, h * h / 12.0],
                )
            }
            Self::Gaussian { mean, sigma_m } => (*mean, [sigma_m * sigma_m; 2]),
        }
    }

    /// log p(θ) up to a constant: 0 inside a box, −∞ outside; −‖θ − m‖²/2σ² for a
    /// Gaussian.
    pub fn log_density(&self, theta: &Vector2<f64>) -> f64 {
        match self {
            Self::Uniform(r) => {
                let inside =
                    (r.x_min_m..=r.x_max_m).contains(&theta.x) && (r.y_min_m..=r.y_max_m).contains(&theta.y);
                if inside { 0.0 } else { f64::NEG_INFINITY }
            }
            Self::Gaussian { mean, sigma_m } => -(theta - mean).norm_squared() / (2.0 * sigma_m * sigma_m),
        }
    }
}

/// How an emitter moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EmitterMotion {
    Static,
    /// θ_{t+1} = θ_t + w, w ~ N(0, (σ dt)² I).
    RandomWalk {
        sigma_mps: f64,
    },
}

/// One emitter, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Emitter {
    id: String,
    prior: EmitterPrior,
    start: Option<Vector2<f64>>,
    motion: EmitterMotion,
    period_ticks: u32,
    phase_ticks: u32,
    range_m: Option<f64>,
}

impl Emitter {
    pub fn id(&self) -> &str {
        &self.id
    }
    pub fn prior(&self) -> &EmitterPrior {
        &self.prior
    }
    /// The surveyed true start, if the scenario gives one.
    pub fn surveyed_start(&self) -> Option<Vector2<f64>> {
        self.start
    }
    pub fn motion(&self) -> EmitterMotion {
        self.motion
    }
    pub fn is_static(&self) -> bool {
        self.motion == EmitterMotion::Static
    }
    /// The random walk's σ per axis over one tick of `dt_s` seconds (0 when static).
    pub fn step_sigma_m(&self, dt_s: f64) -> f64 {
        match self.motion {
            EmitterMotion::Static => 0.0,
            EmitterMotion::RandomWalk { sigma_mps } => sigma_mps * dt_s,
        }
    }
    pub fn period_ticks(&self) -> u32 {
        self.period_ticks
    }
    pub fn phase_ticks(&self) -> u32 {
        self.phase_ticks
    }
    pub fn range_m(&self) -> Option<f64> {
        self.range_m
    }
    /// Whether it transmits at tick `tick`.
    pub fn transmits_at(&self, tick: u32) -> bool {
        tick % self.period_ticks == self.phase_ticks
    }
    /// Whether an aircraft at squared distance `d2` (m²) hears it when it transmits.
    pub fn within_range(&self, d2: f64) -> bool {
        self.range_m.is_none_or(|r| d2 <= r * r)
    }
    /// Whether it is heard every tick at any range: the paper's one target.
    pub fn always_heard(&self) -> bool {
        self.period_ticks == 1 && self.range_m.is_none()
    }
}

fn invalid(field: &'static str, requirement: &'static str, got: impl ToString) -> ScenarioError {
    ScenarioError::Invalid {
        field,
        requirement,
        got: got.to_string(),
    }
}

impl ScenarioFields {
    /// The emitters: `[[targets]]`, or the one of `[target]` (surveyed) or of neither
    /// (drawn over the region), each checked; the error names the entry.
    pub(super) fn resolve_emitters(&self) -> Result<Vec<Emitter>, ScenarioError> {
        if self.targets.is_empty() {
            return Ok(vec![Emitter {
                id: "target".into(),
                prior: EmitterPrior::Uniform(self.region.clone()),
                start: self.target.map(|t| Vector2::new(t.x_m, t.y_m)),
                motion: EmitterMotion::Static,
                period_ticks: 1,
                phase_ticks: 0,
                range_m: None,
            }]);
        }
        if self.target.is_some() {
            return Err(invalid(
                "target",
                "cannot be given beside [[targets]] (give the position as x_m, y_m of a [[targets]] entry)",
                "both",
            ));
        }
        if self.targets.len() > MAX_EMITTERS {
            return Err(invalid(
                "targets",
                "must list at most 16 emitters",
                self.targets.len(),
            ));
        }
        let mut out: Vec<Emitter> = Vec::with_capacity(self.targets.len());
        for (e, t) in self.targets.iter().enumerate() {
            let emitter = self.resolve_one(t).map_err(|err| match err {
                ScenarioError::Invalid {
                    field,
                    requirement,
                    got,
                } => ScenarioError::Invalid {
                    field,
                    requirement,
                    got: format!("{got} (targets[{e}], id {:?})", t.id),
                },
                other => other,
            })?;
            if out.iter().any(|o| o.id == emitter.id) {
                return Err(invalid(
                    "targets.id",
                    "must be unique",
                    format!("{:?} twice", t.id),
                ));
            }
            out.push(emitter);
        }
        Ok(out)
    }

    fn resolve_one(&self, t: &TargetSpec) -> Result<Emitter, ScenarioError> {
        let id_ok = !t.id.is_empty()
            && t.id.len() <= MAX_EMITTER_ID_LEN
            && t.id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
        if !id_ok {
            return Err(invalid(
                "targets.id",
                "must be 1 to 32 letters, digits, '-', '_' or '.'",
                format!("{:?}", t.id),
            ));
        }
        let prior = match &t.prior {
            PriorSpec::Named(n) if n == "region" => EmitterPrior::Uniform(self.region.clone()),
            PriorSpec::Named(n) => {
                return Err(invalid(
                    "targets.prior",
                    "must be \"region\", a box {x_min_m, x_max_m, y_min_m, y_max_m} or {mean_m = [x, y], sigma_m}",
                    format!("{n:?}"),
                ));
            }
            PriorSpec::Box(b) => {
                let finite = [b.x_min_m, b.x_max_m, b.y_min_m, b.y_max_m]
                    .iter()
                    .all(|v| v.is_finite());
                if !(finite && b.x_max_m > b.x_min_m && b.y_max_m > b.y_min_m) {
                    return Err(invalid(
                        "targets.prior",
                        "must be a finite box with x_max_m > x_min_m and y_max_m > y_min_m",
                        format!("{b:?}"),
                    ));
                }
                EmitterPrior::Uniform(b.clone())
            }
            PriorSpec::Gaussian { mean_m, sigma_m } => {
                if !(mean_m.iter().all(|v| v.is_finite()) && sigma_m.is_finite() && *sigma_m > 0.0) {
                    return Err(invalid(
                        "targets.prior",
                        "must have a finite mean_m and a finite sigma_m > 0",
                        format!("mean_m {mean_m:?}, sigma_m {sigma_m}"),
                    ));
                }
                EmitterPrior::Gaussian {
                    mean: Vector2::new(mean_m[0], mean_m[1]),
                    sigma_m: *sigma_m,
                }
            }
        };
        let start = match (t.x_m, t.y_m) {
            (None, None) => None,
            (Some(x), Some(y)) => {
                let r = &self.region;
                let inside = x.is_finite()
                    && y.is_finite()
                    && (r.x_min_m..=r.x_max_m).contains(&x)
                    && (r.y_min_m..=r.y_max_m).contains(&y);
                if !inside {
                    return Err(invalid(
                        "targets.x_m",
                        "must lie inside the region",
                        format!("({x}, {y})"),
                    ));
                }
                Some(Vector2::new(x, y))
            }
            _ => {
                return Err(invalid(
                    "targets.x_m",
                    "must be given with targets.y_m",
                    "one of them",
                ));
            }
        };
        let motion = match (t.motion, t.sigma_mps) {
            (MotionKind::Static, None) => EmitterMotion::Static,
            (MotionKind::Static, Some(s)) => {
                return Err(invalid(
                    "targets.sigma_mps",
                    "is for motion = \"random-walk\" only",
                    s,
                ));
            }
            (MotionKind::RandomWalk, Some(s)) if s.is_finite() && s > 0.0 => {
                EmitterMotion::RandomWalk { sigma_mps: s }
            }
            (MotionKind::RandomWalk, s) => {
                return Err(invalid(
                    "targets.sigma_mps",
                    "must be finite and > 0 for motion = \"random-walk\"",
                    s.map_or_else(|| "nothing".to_string(), |s| s.to_string()),
                ));
            }
        };
        if t.period_ticks == 0 {
            return Err(invalid("targets.period_ticks", "must be >= 1", 0));
        }
        if t.phase_ticks >= t.period_ticks {
            return Err(invalid(
                "targets.phase_ticks",
                "must be < targets.period_ticks",
                t.phase_ticks,
            ));
        }
        if let Some(r) = t.range_m
            && !(r.is_finite() && r > 0.0)
        {
            return Err(invalid("targets.range_m", "must be finite and > 0", r));
        }
        Ok(Emitter {
            id: t.id.clone(),
            prior,
            start,
            motion,
            period_ticks: t.period_ticks,
            phase_ticks: t.phase_ticks,
            range_m: t.range_m,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_targets(entries: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml(&format!("{DEFAULT_SCENARIO_TOML}\n{entries}"), "x.toml")
    }

    fn field_of(e: ScenarioError) -> (&'static str, String) {
        let line = e.to_string();
        assert!(!line.contains('\n'), "{line}");
        match e {
            ScenarioError::Invalid { field, .. } => (field, line),
            other => panic!("not an invalid field: {other}"),
        }
    }

    #[test]
    fn without_targets_the_one_emitter_is_the_papers_target() {
        let s = Scenario::default_paper();
        assert_eq!(s.n_emitters(), 1);
        let e = &s.emitters()[0];
        assert_eq!(e.prior(), &EmitterPrior::Uniform(s.region().clone()));
        assert!(e.is_static() && e.always_heard() && e.surveyed_start().is_none());
        assert!(!s.to_toml().contains("targets"));
    }

    #[test]
    fn three_targets_parse_with_their_defaults_and_round_trip() {
        let s = with_targets(
            "[[targets]]\nid = \"a\"\n\
             [[targets]]\nid = \"b\"\nx_m = 3.0\ny_m = -4.0\nprior = { x_min_m = 0.0, x_max_m = 10.0, y_min_m = -10.0, y_max_m = 0.0 }\n\
             [[targets]]\nid = \"c.2\"\nprior = { mean_m = [1.0, 2.0], sigma_m = 5.0 }\nmotion = \"random-walk\"\nsigma_mps = 0.05\nperiod_ticks = 2\nphase_ticks = 1\nrange_m = 30.0\n",
        )
        .unwrap();
        assert_eq!(s.n_emitters(), 3);
        let [a, b, c] = [&s.emitters()[0], &s.emitters()[1], &s.emitters()[2]];
        assert_eq!((a.id(), b.id(), c.id()), ("a", "b", "c.2"));
        assert!(a.always_heard() && a.is_static());
        assert_eq!(b.surveyed_start(), Some(Vector2::new(3.0, -4.0)));
        assert_eq!(b.prior().mean_and_var().0, Vector2::new(5.0, -5.0));
        assert_eq!(c.motion(), EmitterMotion::RandomWalk { sigma_mps: 0.05 });
        assert_eq!(c.step_sigma_m(1.0), 0.05);
        assert!(!c.transmits_at(2) && c.transmits_at(3) && c.within_range(900.0) && !c.within_range(900.1));
        assert_eq!(c.prior().mean_and_var(), (Vector2::new(1.0, 2.0), [25.0, 25.0]));
        assert_eq!(Scenario::from_toml(&s.to_toml(), "rt").unwrap(), s);
    }

    #[test]
    fn bad_targets_are_refused_in_one_line_naming_the_field() {
        let t = |id: &str| format!("[[targets]]\nid = \"{id}\"\n");
        for (entries, field, needle) in [
            (format!("{}{}", t("a"), t("a")), "targets.id", "\"a\" twice"),
            ((0..17).map(|e| t(&format!("e{e}"))).collect(), "targets", "17"),
            (
                format!("{}period_ticks = 0\n", t("a")),
                "targets.period_ticks",
                "targets[0]",
            ),
            (
                format!("{}period_ticks = 2\nphase_ticks = 2\n", t("a")),
                "targets.phase_ticks",
                "2",
            ),
            (
                format!("{}sigma_mps = 0.1\n", t("a")),
                "targets.sigma_mps",
                "random-walk",
            ),
            (
                format!("{}motion = \"random-walk\"\n", t("a")),
                "targets.sigma_mps",
                "nothing",
            ),
            (format!("{}x_m = 1.0\n", t("a")), "targets.x_m", "targets.y_m"),
            (
                format!("{}x_m = 100.0\ny_m = 0.0\n", t("a")),
                "targets.x_m",
                "region",
            ),
            (format!("{}range_m = -1.0\n", t("a")), "targets.range_m", "-1"),
            (
                format!("{}prior = \"everywhere\"\n", t("a")),
                "targets.prior",
                "everywhere",
            ),
            (
                format!("{}prior = {{ mean_m = [0.0, 0.0], sigma_m = 0.0 }}\n", t("a")),
                "targets.prior",
                "sigma_m",
            ),
            (t("has space"), "targets.id", "has space"),
            (
                format!("[target]\nx_m = 1.0\ny_m = 1.0\n{}", t("a")),
                "target",
                "[[targets]]",
            ),
        ] {
            let (got, line) = field_of(with_targets(&entries).unwrap_err());
            assert_eq!(got, field, "{line}");
            assert!(line.contains(needle), "{line}");
        }
    }

    #[test]
    fn a_fixed_target_is_the_one_surveyed_emitter() {
        let s = with_targets("[target]\nx_m = 1.5\ny_m = -2.0\n").unwrap();
        assert_eq!(s.n_emitters(), 1);
        assert_eq!(s.emitters()[0].surveyed_start(), Some(Vector2::new(1.5, -2.0)));
    }
}
