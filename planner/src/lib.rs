//! The informative planner: the joint bank-angle command that maximizes the
//! Gaussian-approximated mutual information [eq:optimization_approx]
//!
//!   score(a) = log|Σ̂(a)| − Σ_k w_k Σ_i log Σ̃_ik(a_i)
//!
//! with m_ik = h(μ̄_ik(a_i), θ_k), Σ̃_ik = H Σ̄_ik Hᵀ + R, μ̂_i = Σ_k w_k m_ik,
//! Σ̂_ii = Σ_k w_k (Σ̃_ik + m_ik²) − μ̂_i², Σ̂_ij = Σ_k w_k (m_ik − μ̂_i)(m_jk − μ̂_j)
//! [eq:gaussian_approx]. Natural logarithms, no ½ and no constants, as in the paper.
//!
//! Two evaluators that agree to rounding: [`Evaluator::Reference`], the loops of
//! Algorithm 1 as written (one full prediction per joint action, agent and particle),
//! and [`Evaluator::Fast`], which uses that everything per agent depends only on that
//! agent's own action (see `fast.rs`). The choice among joint actions is
//! [`select_argmax`]: the smallest index within 1e-9·(1 + |max|) of the maximum.
//!
//! The search ([`PlannerSearch`], the scenario's `planner.search`): `auto` scores every
//! joint action while there are at most `max_joint_actions` of them and runs coordinate
//! ascent beyond; `exhaustive`, `coordinate-ascent`, `greedy` and `greedy-ascent` ask for
//! one search whatever the count (see `search.rs`; `exhaustive` beyond the limit, which a
//! validated scenario cannot ask for, runs coordinate ascent).

mod active;
mod fast;
mod joint;
mod objective;
mod reference;
mod search;

use nalgebra::Matrix3;
pub use swarmloc_common::PlannerSearch;
use swarmloc_common::scenario::EmitterObjective;
use swarmloc_common::{BeliefView, Emitter, Method, MotionModel, Scenario, SensorModel};

pub use active::{ActiveAgents, INACTIVE_AFTER_MISSES};
pub use fast::{FastEvaluator, Moments};
pub use joint::Joint;

/// What the planner assumes.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerConfig {
    pub motion: MotionModel,
    pub sensor: SensorModel,
    /// The motion noise covariance P in Σ̄ = F Σ Fᵀ + P (zero for PF-only).
    pub process_noise: Matrix3<f64>,
    /// Bank angles (rad) each agent may command, ascending.
    pub actions: Vec<f64>,
    /// Exhaustive search while |A|^n_v is at most this; coordinate ascent beyond.
    pub max_joint_actions: u64,
    /// Which search (`auto`: the rule above).
    pub search: PlannerSearch,
    /// The emitters, in index order (one for the paper's scenario).
    pub emitters: Vec<PlannedEmitter>,
    /// With several emitters heard, the joint objective or the per-emitter sum.
    pub objective: EmitterObjective,
}

/// What the planner assumes of one emitter: when it transmits and how it moves.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedEmitter {
    /// The scenario's emitter (its schedule).
    pub spec: Emitter,
    /// (σ dt)² of its random walk per axis over one tick (0: static).
    pub walk_var_m2: f64,
}

impl PlannerConfig {
    pub fn new(scenario: &Scenario, method: Method) -> Self {
        Self {
            motion: scenario.motion_model(),
            sensor: scenario.sensor_model(),
            process_noise: method.filter_process_noise(scenario),
            actions: scenario.action_set(),
            max_joint_actions: scenario.planner().max_joint_actions,
            search: scenario.planner().search,
            emitters: scenario
                .emitters()
                .iter()
                .enumerate()
                .map(|(k, e)| PlannedEmitter {
                    spec: e.clone(),
                    walk_var_m2: scenario.modelled_walk_sigma_m(k).powi(2),
                })
                .collect(),
            objective: scenario.planner().emitters,
        }
    }

    /// |A|^n_v, or `None` when it does not fit in a u64.
    pub fn n_joint(&self, n_agents: usize) -> Option<u64> {
        (self.actions.len() as u64).checked_pow(u32::try_from(n_agents).ok()?)
    }
}

/// Which implementation of the objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Evaluator {
    /// Per-agent, per-action sums and pairwise cross moments; one Cholesky per joint action.
    Fast,
    /// [`Self::Fast`] with each run of resampled copies summed once (what an exhaustive
    /// plan scores first; the scores move by rounding, see `fast.rs`).
    FastFolded,
    /// Algorithm 1 as written: a full prediction for every joint action.
    Reference,
}

/// How a plan was searched.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Search {
    Exhaustive,
    /// Sweeps of single-agent improvements from each agent's own best action (`auto`
    /// when |A|^n_v exceeds the limit).
    CoordinateAscent,
    /// One (agent, action) at a time, the largest gain first.
    Greedy,
    /// Greedy, then coordinate ascent from there.
    GreedyAscent,
}

/// The most sweeps of coordinate ascent.
pub const MAX_SWEEPS: usize = 100;

/// Errors of the planner.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Occurs when every joint action is requested but there are too many to list.
    #[error("{n_actions}^{n_agents} joint actions exceed the limit of {limit}")]
    TooManyJointActions {
        n_actions: usize,
        n_agents: usize,
        limit: u64,
    },
    /// Occurs when a belief from outside the process holds a NaN or infinite value.
    #[error("a value is not finite")]
    NonFiniteBelief,
}

/// One planning decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Action index per agent.
    pub action_idx: Vec<usize>,
    /// Bank angle per agent (rad).
    pub controls: Vec<f64>,
    pub score: f64,
    pub search: Search,
}

/// The digits of joint action `index`, agent 0's varying slowest.
pub fn joint_action(mut index: u64, n_actions: usize, n_agents: usize) -> Vec<usize> {
    let mut digits = vec![0; n_agents];
    for d in digits.iter_mut().rev() {
        *d = (index % n_actions as u64) as usize;
        index /= n_actions as u64;
    }
    digits
}

/// Relative tolerance of the tie rule.
pub const TIE_TOLERANCE: f64 = 1e-9;

/// The smallest index whose score is within 1e-9·(1 + |max|) of the maximum (0 if no
/// score is finite). Non-finite scores never win.
pub fn select_argmax(scores: &[f64]) -> usize {
    let max = scores
        .iter()
        .copied()
        .filter(|s| s.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return 0;
    }
    let threshold = max - TIE_TOLERANCE * (1.0 + max.abs());
    scores.iter().position(|&s| s >= threshold).unwrap_or(0)
}

/// How far (relative to 1 + |max|) folding copies may move a score: over 10× the
/// largest move `swarmloc bench planner` measured between folded and
/// particle-by-particle scores (1.7e-11, on 10 800 beliefs of closed-loop runs), and
/// below half the tie tolerance, so a unique maximum is always a clear choice.
pub const FOLD_MARGIN: f64 = 2e-10;

/// Whether `best`, the tie rule's choice among `scores`, stays the choice when every
/// score may be off by `FOLD_MARGIN`·(1 + |max|): it clears the threshold by twice that,
/// and every earlier index falls short of it by twice that.
pub fn choice_is_clear(scores: &[f64], best: usize) -> bool {
    if scores.iter().any(|s| !s.is_finite()) {
        return false;
    }
    let max = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let threshold = max - TIE_TOLERANCE * (1.0 + max.abs());
    let margin = 2.0 * FOLD_MARGIN * (1.0 + max.abs());
    scores[best] >= threshold + margin && scores[..best].iter().all(|&s| s < threshold - margin)
}

/// log|A| of a symmetric n×n matrix (row-major, overwritten) by Cholesky; `None` when
/// it is not numerically positive definite.
pub(crate) fn cholesky_logdet(a: &mut [f64], n: usize) -> Option<f64> {
    let mut logdet = 0.0;
    for j in 0..n {
        let mut d = a[j * n + j];
        for p in 0..j {
            d -= a[j * n + p] * a[j * n + p];
        }
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        logdet += d.ln();
        let l = d.sqrt();
        a[j * n + j] = l;
        for i in j + 1..n {
            let mut v = a[i * n + j];
            for p in 0..j {
                v -= a[i * n + p] * a[j * n + p];
            }
            a[i * n + j] = v / l;
        }
    }
    Some(logdet)
}

/// The planner: owns its scratch memory, reused from tick to tick.
#[derive(Debug, Clone)]
pub struct Planner {
    cfg: PlannerConfig,
    joint: Joint,
    scratch: search::Scratch,
    mat: Vec<f64>,
    scores: Vec<f64>,
    all: Vec<bool>,
    exact_rescores: u64,
}

impl Planner {
    pub fn new(cfg: PlannerConfig) -> Self {
        Self {
            joint: Joint::default(),
            cfg,
            scratch: search::Scratch::default(),
            mat: Vec::new(),
            scores: Vec::new(),
            all: Vec::new(),
            exact_rescores: 0,
        }
    }

    /// How many exhaustive plans so far had to be scored again particle by particle
    /// because folding copies could have changed the choice.
    pub fn exact_rescores(&self) -> u64 {
        self.exact_rescores
    }

    /// Emitter 0's evaluator of the last belief planned for (its moments and
    /// counters); [`Self::evaluators`] has every emitter's.
    pub fn evaluator(&self) -> &FastEvaluator {
        &self.joint.evaluators()[0]
    }

    /// Every emitter's evaluator, and which emitters the last plan's objective had.
    pub fn evaluators(&self) -> &Joint {
        &self.joint
    }

    /// Per emitter, in index order, the action-independent predictions of the last
    /// plan, for the filter's update of the belief planned for
    /// ([`swarmloc_common::models::Predictions`]; empty for an emitter the plan left
    /// out, and for a moving one, whose θ walks before the filter predicts).
    pub fn predictions(&self) -> &[swarmloc_common::models::Predictions] {
        self.joint.predictions()
    }

    /// The search `plan_for` runs for `n_active` agents.
    pub fn search_for(&self, n_active: usize) -> Search {
        let fits = self
            .cfg
            .n_joint(n_active)
            .is_some_and(|n| n <= self.cfg.max_joint_actions);
        match self.cfg.search {
            PlannerSearch::Auto | PlannerSearch::Exhaustive if fits => Search::Exhaustive,
            PlannerSearch::Auto | PlannerSearch::Exhaustive | PlannerSearch::CoordinateAscent => {
                Search::CoordinateAscent
            }
            PlannerSearch::Greedy => Search::Greedy,
            PlannerSearch::GreedyAscent => Search::GreedyAscent,
        }
    }

    pub fn config(&self) -> &PlannerConfig {
        &self.cfg
    }

    /// The score of every joint action, in index order (agent 0's action slowest),
    /// with every emitter in the objective.
    pub fn score_all(&mut self, belief: &BeliefView<'_>, evaluator: Evaluator) -> Result<&[f64], PlanError> {
        self.score_all_at(belief, evaluator, None)
    }

    /// [`Self::score_all`] for a plan of tick `next_tick` (`None`: every emitter in
    /// the objective; see [`Self::plan_at`]).
    pub fn score_all_at(
        &mut self,
        belief: &BeliefView<'_>,
        evaluator: Evaluator,
        next_tick: Option<u32>,
    ) -> Result<&[f64], PlanError> {
        let n_v = belief.layout.n_agents;
        let n_joint = self
            .cfg
            .n_joint(n_v)
            .filter(|&n| n <= self.cfg.max_joint_actions)
            .ok_or(PlanError::TooManyJointActions {
                n_actions: self.cfg.actions.len(),
                n_agents: n_v,
                limit: self.cfg.max_joint_actions,
            })?;
        self.joint.select(&self.cfg, belief.layout.n_emitters, next_tick);
        match evaluator {
            Evaluator::Fast | Evaluator::FastFolded => {
                let all = vec![true; n_v];
                let moments = if evaluator == Evaluator::Fast {
                    Moments::PerParticle
                } else {
                    Moments::FoldCopies
                };
                self.joint.prepare(&self.cfg, belief, &all, moments);
                self.scores.clear();
                self.scores.extend((0..n_joint).map(|_| 0.0));
                objective::score_exhaustive(&mut self.joint, &mut self.scores, &mut self.mat);
            }
            Evaluator::Reference => {
                self.scores = reference::score_all(&self.cfg, belief, n_joint, self.joint.entering());
            }
        }
        Ok(&self.scores)
    }

    /// The plan for the next tick from `belief`, with the fast evaluator and the
    /// configured search ([`Self::search_for`]), every emitter in the objective.
    pub fn plan(&mut self, belief: &BeliefView<'_>) -> Plan {
        let mut all = std::mem::take(&mut self.all);
        all.clear();
        all.resize(belief.layout.n_agents, true);
        let plan = self.plan_for(belief, &all);
        self.all = all;
        plan
    }

    /// [`Self::plan`] for tick `next_tick`: only the emitters that transmit then are in
    /// the objective (all of them if none does). With one emitter, [`Self::plan`].
    pub fn plan_at(&mut self, belief: &BeliefView<'_>, next_tick: u32) -> Plan {
        let all = vec![true; belief.layout.n_agents];
        self.plan_for_at(belief, &all, next_tick)
    }

    /// The index of the straight-flight action (the bank angle closest to 0, the
    /// smallest index on a tie).
    pub fn straight_action(&self) -> usize {
        let a = &self.cfg.actions;
        (0..a.len()).fold(0, |best, j| if a[j].abs() < a[best].abs() { j } else { best })
    }

    /// The plan for the agents with `active[i]` only, as if the others were not in
    /// the swarm (their measurements are left out of the objective); each of the others
    /// is commanded straight flight ([`Self::straight_action`]). With every agent
    /// active this is [`Self::plan`]; with agent j inactive it is the plan of the
    /// belief without agent j (tested).
    pub fn plan_for(&mut self, belief: &BeliefView<'_>, active: &[bool]) -> Plan {
        self.plan_checked_or_not(belief, active, None)
    }

    /// [`Self::plan_for`] for tick `next_tick` (see [`Self::plan_at`]).
    pub fn plan_for_at(&mut self, belief: &BeliefView<'_>, active: &[bool], next_tick: u32) -> Plan {
        self.plan_checked_or_not(belief, active, Some(next_tick))
    }

    fn plan_checked_or_not(
        &mut self,
        belief: &BeliefView<'_>,
        active: &[bool],
        next_tick: Option<u32>,
    ) -> Plan {
        match self.plan_impl(belief, active, false, next_tick) {
            Ok(plan) => plan,
            Err(e) => unreachable!("planning without the check cannot fail: {e}"),
        }
    }

    /// [`Self::plan_for`] for a belief from outside the process (the planner role's,
    /// from shared memory): [`PlanError::NonFiniteBelief`] when a value of it (of any
    /// emitter's belief) is NaN or infinite, found in the first pass over the belief
    /// rather than a scan of its own. A finite belief gets the plan of
    /// [`Self::plan_for`].
    pub fn try_plan_for(&mut self, belief: &BeliefView<'_>, active: &[bool]) -> Result<Plan, PlanError> {
        self.plan_impl(belief, active, true, None)
    }

    /// [`Self::try_plan_for`] for tick `next_tick` (see [`Self::plan_at`]).
    pub fn try_plan_for_at(
        &mut self,
        belief: &BeliefView<'_>,
        active: &[bool],
        next_tick: u32,
    ) -> Result<Plan, PlanError> {
        self.plan_impl(belief, active, true, Some(next_tick))
    }

    fn plan_impl(
        &mut self,
        belief: &BeliefView<'_>,
        active: &[bool],
        check: bool,
        next_tick: Option<u32>,
    ) -> Result<Plan, PlanError> {
        let n_v = belief.layout.n_agents;
        let m = (0..n_v)
            .filter(|&i| active.get(i).copied().unwrap_or(true))
            .count();
        let search = self.search_for(m);
        self.joint.select(&self.cfg, belief.layout.n_emitters, next_tick);
        if check {
            if !self.joint.prepare_checked(&self.cfg, belief, active) {
                return Err(PlanError::NonFiniteBelief);
            }
        } else {
            self.joint.prepare(&self.cfg, belief, active, Moments::FoldCopies);
        }
        let (sub, score) = match search {
            Search::Exhaustive => self.exhaustive(belief, active, m),
            Search::CoordinateAscent | Search::Greedy | Search::GreedyAscent => {
                let mut a = if search == Search::CoordinateAscent {
                    objective::marginal_best(&self.joint)
                } else {
                    search::greedy(&mut self.joint, &mut self.scratch)
                };
                if search != Search::Greedy {
                    search::coordinate_ascent(&mut self.joint, &mut a, &mut self.scratch, MAX_SWEEPS);
                }
                let score = objective::score(&mut self.joint, &a, &mut self.mat);
                (a, score)
            }
        };
        let mut action_idx = vec![self.straight_action(); n_v];
        for (p, &i) in self.joint.active().iter().enumerate() {
            action_idx[i] = sub[p];
        }
        let controls = action_idx.iter().map(|&a| self.cfg.actions[a]).collect();
        Ok(Plan {
            action_idx,
            controls,
            score,
            search,
        })
    }

    /// Every joint action of the `m` agents planned for, scored (folded); the tie
    /// rule's choice and its score.
    fn exhaustive(&mut self, belief: &BeliefView<'_>, active: &[bool], m: usize) -> (Vec<usize>, f64) {
        let n_a = self.cfg.actions.len();
        let n_joint = self.cfg.n_joint(m).expect("exhaustive only when it fits") as usize;
        self.scores.clear();
        self.scores.resize(n_joint, 0.0);
        objective::score_exhaustive(&mut self.joint, &mut self.scores, &mut self.mat);
        let mut best = select_argmax(&self.scores);
        // Folding copies moves the scores by rounding; where that could change the
        // tie rule's choice, score again particle by particle, in particle order, so
        // the choice is the per-particle sums' choice.
        if self.joint.folded(belief.layout.n_particles) && !choice_is_clear(&self.scores, best) {
            self.exact_rescores += 1;
            self.joint.prepare_per_particle(&self.cfg, belief, active);
            objective::score_exhaustive(&mut self.joint, &mut self.scores, &mut self.mat);
            best = select_argmax(&self.scores);
        }
        (joint_action(best as u64, n_a, m), self.scores[best])
    }
}

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_emitters;
