//! The factored filter of the paper, for K emitters: per emitter, a particle filter
//! over its position θ_e and, for every particle and every agent, an EKF over the
//! agent's pose (FastSLAM style); the other emitters' samples reach each emitter's
//! EKFs as pseudo-measurements of the pose (`cross.rs`; docs/emitters.md). With one
//! emitter it is the paper's filter, bit for bit. The PF-only baseline of Hoffmann &
//! Tomlin is the same filter with P = 0.
//!
//! The filter's state is a [`Belief`] (one flat `[f64]` in structure-of-arrays layout,
//! one emitter's belief after another, see `swarmloc_common::belief`) updated in
//! place; resampling copies into a second buffer and swaps. After construction no
//! update allocates, except that `lookahead`'s move step appends each tick's inputs
//! (2 n_v values, and the cross terms) to its history.
//!
//! The arithmetic lives in [`Stepper`], which owns no belief: [`Filter`] runs it in
//! place on its own buffers, and the estimator process runs the same functions out of
//! place ([`Stepper::step_into`]: belief t − 1 read where it lies, belief t written into
//! storage it is given, every value exactly once, so that storage may come in
//! uninitialized: shared memory there), so both give the same bits. Within a tick the
//! emitters go in index order, and every draw from the estimator's stream with them:
//! each emitter's random walk and resampling, then each resampled emitter's move and
//! split.

use nalgebra::{Matrix3, Vector2, Vector3};
use rand::{Rng, RngExt};
use swarmloc_common::models::{Ahead, Predictions};
use swarmloc_common::rng::{Role, StreamRng, stream};
use swarmloc_common::scenario::EmitterPrior;
use swarmloc_common::{Belief, BeliefLayout, BeliefView, Method, MotionModel, Pose, Scenario, SensorModel};

mod cross;
pub mod pcrb;
mod resample_move;
mod split;
mod stepper;

pub use cross::{CrossTerm, cross_terms};
pub use resample_move::{FixedBank, MoveState, RW_FLOOR_M, distinct_hypotheses};
pub use stepper::Slot;
use stepper::{EmitterStep, TickInputs};

/// ln(2π).
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// What one emitter's filter assumes.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterConfig {
    pub motion: MotionModel,
    pub sensor: SensorModel,
    /// The motion noise covariance P inside the filter (zero for PF-only).
    pub process_noise: Matrix3<f64>,
    /// Resample when N_eff < resample_ratio · n_p.
    pub resample_ratio: f64,
    /// The emitter's prior, where its particles start.
    pub prior: EmitterPrior,
    /// σ dt of the emitter's random walk, per axis (0: static).
    pub walk_sigma_m: f64,
    /// The resample-move step (`lookahead` only, for a static emitter; `None`: the
    /// paper's filter).
    pub move_step: Option<MoveStep>,
    /// The unscented measurement update (`lookahead` only, where configured; `None`:
    /// the EKF's linearized one, the paper's).
    pub unscented: Option<Unscented>,
    /// After each resampling, split every agent's Gaussian keeping this fraction λ of
    /// its covariance (`lookahead` only, where λ < 1; `None`: the paper's filter; see
    /// `split.rs`).
    pub split_keep: Option<f64>,
}

/// When and where the resample-move step runs (see `resample_move.rs`).
#[derive(Debug, Clone, PartialEq)]
pub struct MoveStep {
    /// Move after a resampling that left fewer distinct hypotheses than this fraction
    /// of the particles.
    pub below: f64,
    /// The emitter's prior (the move's independence proposals, and the prior ratio).
    pub prior: EmitterPrior,
}

impl FilterConfig {
    /// Emitter 0's (the only one of the paper's scenario).
    pub fn new(scenario: &Scenario, method: Method) -> Self {
        Self::for_emitter(scenario, method, 0)
    }

    /// Emitter `e`'s. Panics if the scenario has no emitter `e`, a caller's bug.
    pub fn for_emitter(scenario: &Scenario, method: Method, e: usize) -> Self {
        let lookahead = method.lookahead(scenario);
        let emitter = &scenario.emitters()[e];
        let prior = emitter.prior().clone();
        Self {
            motion: scenario.motion_model(),
            sensor: scenario.sensor_model(),
            process_noise: method.filter_process_noise(scenario),
            resample_ratio: scenario.filter().resample_ratio,
            walk_sigma_m: scenario.modelled_walk_sigma_m(e),
            move_step: lookahead
                .as_ref()
                .filter(|l| l.move_step && scenario.modelled_static(e))
                .map(|l| MoveStep {
                    below: l.move_below,
                    prior: prior.clone(),
                }),
            prior,
            unscented: lookahead
                .as_ref()
                .filter(|l| l.unscented_spread > 0.0)
                .map(|l| Unscented {
                    spread: l.unscented_spread,
                    min_heading_var: l.unscented_above_deg.to_radians().powi(2),
                }),
            split_keep: lookahead
                .as_ref()
                .map(|l| l.split_keep)
                .filter(|&keep| keep < 1.0),
        }
    }
}

/// An unscented measurement update of one agent's EKF: the measurement's mean,
/// variance and cross-covariance with the pose taken from sigma points instead of the
/// linearization at μ̄. With c = `spread` and LLᵀ = Σ̄ (Cholesky), the points are μ̄ and
/// μ̄ ± c·Lⱼ (j = 1..3) with weights 1 − 3/c² and 1/(2c²), which match Σ̄ for any c:
/// ẑ = Σ wᵢ h(χᵢ), C = Σⱼ Lⱼ dⱼ with dⱼ = (h⁺ⱼ − h⁻ⱼ)/(2c), Σ̃ = R + Σⱼ dⱼ² +
/// (c² − 1)/(4c⁴) Σⱼ (h⁺ⱼ + h⁻ⱼ − 2h(μ̄))², K = C/Σ̃, μ = μ̄ + K(z − ẑ),
/// Σ = Σ̄ − C Cᵀ/Σ̃, and the log-likelihood log N(z; ẑ, Σ̃).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unscented {
    pub spread: f64,
    /// The update is unscented only where Σ̄'s heading variance exceeds this [rad²].
    pub min_heading_var: f64,
}

impl Unscented {
    /// The update, or `None` where the linearized one applies: Σ̄'s heading variance
    /// at or below the threshold, or Σ̄ without a Cholesky factor (Σ̄ = 0 at noise 0).
    #[inline]
    pub fn correct(
        &self,
        sensor: &SensorModel,
        mu_bar: &Pose,
        sigma_bar: &Matrix3<f64>,
        theta: &Vector2<f64>,
        z: f64,
    ) -> Option<Correction> {
        let heading_var = sigma_bar[(2, 2)];
        // A NaN variance is no reason to leave the EKF.
        if heading_var.is_nan() || heading_var <= self.min_heading_var {
            return None;
        }
        let l = sigma_bar.cholesky()?.unpack();
        let c = self.spread;
        let (w0, w) = (1.0 - 3.0 / (c * c), 0.5 / (c * c));
        let h0 = sensor.h(mu_bar, theta);
        let mut hp = [0.0; 3];
        let mut hm = [0.0; 3];
        for j in 0..3 {
            let d = l.column(j) * c;
            hp[j] = sensor.h(&(mu_bar + d), theta);
            hm[j] = sensor.h(&(mu_bar - d), theta);
        }
        let z_hat = w0 * h0 + w * (hp[0] + hm[0] + hp[1] + hm[1] + hp[2] + hm[2]);
        // Σ̃ and C in the central-difference form (Nørgaard, Poulsen & Ravn 2000): the
        // first-order differences (h⁺ⱼ − h⁻ⱼ)/2c, whose squares make up Cᵀ Σ̄⁻¹ C, plus
        // the second-order ones, weighted (c² − 1)/4c⁴; so Σ̃ − R ≥ Cᵀ Σ̄⁻¹ C and
        // Σ = Σ̄ − C Cᵀ/Σ̃ stays positive semi-definite for every c (the sigma-point
        // sum with a negative centre weight does not, below c = √3).
        let first = [0, 1, 2].map(|j| (hp[j] - hm[j]) / (2.0 * c));
        let second = [0, 1, 2].map(|j| hp[j] + hm[j] - 2.0 * h0);
        let w2 = (c * c - 1.0) / (4.0 * c * c * c * c);
        let r = sensor.noise_var();
        let s = r
            + (first[0] * first[0] + first[1] * first[1] + first[2] * first[2])
            + w2 * (second[0] * second[0] + second[1] * second[1] + second[2] * second[2]);
        let cross: Vector3<f64> = l.column(0) * first[0] + l.column(1) * first[1] + l.column(2) * first[2];
        let inv_s = 1.0 / s;
        let innov = z - z_hat;
        let k_gain = cross * inv_s;
        let sigma = sigma_bar - k_gain * cross.transpose();
        Some(Correction {
            mu: mu_bar + k_gain * innov,
            sigma: (sigma + sigma.transpose()) * 0.5,
            loglik: -0.5 * (LN_2PI + s.ln() + innov * innov * inv_s),
        })
    }
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateReport {
    /// N_eff = 1 / Σ w² after the weight update, before any resampling (with several
    /// emitters, the smallest of theirs).
    pub n_eff: f64,
    /// Whether it resampled (with several emitters, whether any did).
    pub resampled: bool,
    /// Samples that were present but not finite, and were used as missing.
    pub non_finite_samples: u32,
}

impl UpdateReport {
    /// What the prior of `n_particles` equal weights reports as tick 0.
    pub fn prior(n_particles: usize) -> Self {
        Self {
            n_eff: n_particles as f64,
            resampled: false,
            non_finite_samples: 0,
        }
    }

    /// The report of a tick from its emitters' (one: that one).
    fn combined(reports: &[UpdateReport]) -> Self {
        match reports {
            [one] => *one,
            _ => Self {
                n_eff: reports.iter().map(|r| r.n_eff).fold(f64::INFINITY, f64::min),
                resampled: reports.iter().any(|r| r.resampled),
                non_finite_samples: reports.iter().map(|r| r.non_finite_samples).sum(),
            },
        }
    }
}

/// Errors restoring a checkpointed move step.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MoveStateError {
    /// Occurs when a move state is given to a filter without a move step.
    #[error("a move state for a filter without a move step")]
    NoMoveStep,
    /// Occurs when the state's parts do not fit the filter (agents, particles, ticks).
    #[error(
        "a move state of {agents} agents, {inputs} inputs and {particles} particles, not of {want_agents} agents and {want_particles} particles"
    )]
    Shape {
        agents: usize,
        inputs: usize,
        particles: usize,
        want_agents: usize,
        want_particles: usize,
    },
    /// Occurs when the states are not one per emitter.
    #[error("{got} move states for {want} emitters")]
    Emitters { got: usize, want: usize },
}

/// The factored filter.
#[derive(Debug, Clone)]
pub struct Filter {
    core: Stepper,
    belief: Belief,
    /// Resampling target, one emitter's belief long; swapped with it (one emitter) or
    /// copied back.
    scratch: Vec<f64>,
}

/// The filter's update without a belief of its own: every emitter's work buffers and
/// the functions [`Filter::update`] runs in place, for a caller that keeps belief t − 1
/// and belief t in storage of its own ([`Self::step_into`], [`Self::gather_from`]).
#[derive(Debug, Clone)]
pub struct Stepper {
    layout: BeliefLayout,
    emitters: Vec<EmitterStep>,
    /// Whether each emitter's filter takes the others' samples ([`cross_terms`]).
    coupled: bool,
    /// This tick's cross terms and samples per emitter (scratch).
    cross: Vec<Vec<CrossTerm>>,
    samples: Vec<Vec<Option<f64>>>,
    /// This tick's report per emitter.
    reports: Vec<UpdateReport>,
}

impl Filter {
    /// The prior of one emitter: `n_particles` target hypotheses uniform over `region`
    /// (drawn from `rng`, x then y per particle), equal weights, every agent's EKF at
    /// its known initial pose with Σ = 0.
    pub fn new<R: Rng + ?Sized>(
        cfg: FilterConfig,
        n_particles: usize,
        initial_poses: &[Pose],
        region: &swarmloc_common::scenario::Region,
        rng: &mut R,
    ) -> Self {
        Self::with_start_cov(cfg, n_particles, initial_poses, &Matrix3::zeros(), region, rng)
    }

    /// [`Filter::new`] with every agent's EKF starting at covariance `start_cov` (Σ0)
    /// instead of 0; the same draws.
    pub fn with_start_cov<R: Rng + ?Sized>(
        cfg: FilterConfig,
        n_particles: usize,
        initial_poses: &[Pose],
        start_cov: &Matrix3<f64>,
        region: &swarmloc_common::scenario::Region,
        rng: &mut R,
    ) -> Self {
        let cfg = FilterConfig {
            prior: EmitterPrior::Uniform(region.clone()),
            ..cfg
        };
        let layout = BeliefLayout::new(n_particles, initial_poses.len());
        let mut belief = Belief::zeros(layout);
        draw_prior(&mut belief, 0, &cfg.prior, initial_poses, start_cov, rng);
        Self::from_belief_of(vec![cfg], belief)
    }

    /// The prior of `scenario` under `method` and the estimator's random stream after
    /// drawing it: what every process that runs the estimator starts from (`run`, the
    /// estimator role, a replay), so all of them draw the same numbers. Emitter by
    /// emitter, its particles from its prior (uniform: x then y per particle, the
    /// paper's draws; Gaussian: a normal pair per particle); each agent's EKF at its
    /// scenario start with the scenario's Σ0 (0 unless `agents.start_cov` is given).
    pub fn prior(scenario: &Scenario, method: Method) -> (Self, StreamRng) {
        let mut rng = stream(scenario.seed(), Role::Estimator);
        let cfgs: Vec<FilterConfig> = (0..scenario.n_emitters())
            .map(|e| FilterConfig::for_emitter(scenario, method, e))
            .collect();
        let poses = scenario.initial_poses();
        let layout = BeliefLayout::with_emitters(scenario.filter().particles, poses.len(), cfgs.len());
        let mut belief = Belief::zeros(layout);
        for (e, cfg) in cfgs.iter().enumerate() {
            draw_prior(
                &mut belief,
                e,
                &cfg.prior,
                &poses,
                &scenario.start_cov(),
                &mut rng,
            );
        }
        let mut filter = Self::from_belief_of(cfgs, belief);
        filter.core.coupled = scenario.filter().coupling.is_cross();
        (filter, rng)
    }

    /// A one-emitter filter that starts from a given belief.
    pub fn from_belief(cfg: FilterConfig, belief: Belief) -> Self {
        Self::from_belief_of(vec![cfg], belief)
    }

    /// A filter of one emitter per config that starts from `belief` (of as many).
    /// Panics if the belief is not of as many emitters, a caller's bug.
    pub fn from_belief_of(cfgs: Vec<FilterConfig>, belief: Belief) -> Self {
        let layout = belief.layout;
        assert_eq!(layout.n_emitters, cfgs.len(), "one config per emitter");
        let one = layout.one_emitter();
        let emitters = cfgs
            .into_iter()
            .enumerate()
            .map(|(e, cfg)| EmitterStep::new(cfg, one, &belief.data[layout.emitter(e)]))
            .collect();
        let n_e = layout.n_emitters;
        Self {
            core: Stepper {
                layout,
                emitters,
                coupled: true,
                cross: vec![Vec::new(); n_e],
                samples: vec![Vec::new(); n_e],
                reports: vec![UpdateReport::prior(layout.n_particles); n_e],
            },
            scratch: vec![0.0; one.len()],
            belief,
        }
    }

    /// The update without this filter's storage (freed), for a caller that keeps the
    /// belief elsewhere from now on, starting from [`Self::belief`] as it is.
    pub fn into_stepper(self) -> Stepper {
        self.core
    }

    /// Emitter 0's config.
    pub fn config(&self) -> &FilterConfig {
        self.core.config()
    }

    pub fn belief(&self) -> BeliefView<'_> {
        self.belief.view()
    }

    pub fn layout(&self) -> BeliefLayout {
        self.belief.layout
    }

    /// The last update's report of every emitter.
    pub fn reports(&self) -> &[UpdateReport] {
        &self.core.reports
    }

    /// One tick: every agent's EKF predicts with its applied bank angle `controls[i]`;
    /// where `samples[i · K + e]` holds an SNR of emitter e, emitter e's particle's
    /// weight is multiplied by the predictive likelihood N(z; h(μ̄, θ), HΣ̄Hᵀ + R)
    /// [eq:pf_update] and the EKF is corrected [eq:EKFposterior] (and the other
    /// emitters' filters take it as a cross term); an agent without a sample only
    /// predicts. Then each emitter's weights are normalized (log-sum-exp) and, if
    /// N_eff < ratio · n_p, resampled.
    ///
    /// A sample that is NaN or infinite is used as missing and counted in the report
    /// (the process loops reject such samples before they get here). Panics if the
    /// slices are not one entry per agent (and emitter), a caller's bug.
    pub fn update<R: Rng + ?Sized>(
        &mut self,
        controls: &[f64],
        samples: &[Option<f64>],
        rng: &mut R,
    ) -> UpdateReport {
        self.update_with(controls, samples, rng, &[])
    }

    /// [`Self::update`] taking the action-independent part of each EKF prediction
    /// (μ̄'s position, Σ̄, the geometry to θ) from `shared[e]`, the planner's predictions
    /// of this same belief, where they were made from the particle's own inputs with
    /// this filter's models: the same values, so the same bits as [`Self::update`]
    /// (tested), without their `sin_cos` and `atan2`.
    pub fn update_with<R: Rng + ?Sized>(
        &mut self,
        controls: &[f64],
        samples: &[Option<f64>],
        rng: &mut R,
        shared: &[Predictions],
    ) -> UpdateReport {
        let core = &mut self.core;
        core.prepare(&self.belief.view(), controls, samples);
        let layout = self.belief.layout;
        for (e, em) in core.emitters.iter_mut().enumerate() {
            let inputs = TickInputs {
                controls,
                samples: &core.samples[e],
                cross: &core.cross[e],
            };
            let data = &mut self.belief.data[layout.emitter(e)];
            core.reports[e] = em.update_in_place(data, &inputs, shared.get(e), rng);
        }
        let n_e = layout.n_emitters;
        for (e, em) in core.emitters.iter_mut().enumerate() {
            if !core.reports[e].resampled {
                continue;
            }
            if n_e == 1 {
                em.gather_swap(&mut self.belief.data, &mut self.scratch);
            } else {
                em.gather_copy(&mut self.belief.data[layout.emitter(e)], &mut self.scratch);
            }
        }
        for (e, em) in core.emitters.iter_mut().enumerate() {
            if core.reports[e].resampled {
                em.after_resample(&mut self.belief.data[layout.emitter(e)], rng);
            }
        }
        UpdateReport::combined(&core.reports)
    }

    /// One Metropolis–Hastings move of every particle's θ with the whole-history
    /// likelihood (see `resample_move.rs`), emitter by emitter; the weights must be
    /// equal (after a resampling). Returns the proposals accepted; 0 without a move step.
    pub fn move_step<R: Rng + ?Sized>(&mut self, rng: &mut R) -> u64 {
        let layout = self.belief.layout;
        let mut accepted = 0;
        for (e, em) in self.core.emitters.iter_mut().enumerate() {
            accepted += em.move_step_on(&mut self.belief.data[layout.emitter(e)], rng);
        }
        accepted
    }

    /// (moves run, proposals accepted) so far by the move step, over every emitter.
    pub fn move_counts(&self) -> (u64, u64) {
        self.core.move_counts()
    }

    /// How many EKF predictions [`Self::update_with`] has taken from the planner's.
    pub fn shared_predictions_used(&self) -> u64 {
        self.core.shared_predictions_used()
    }

    /// Emitter 0's move step state, to checkpoint beside the belief (`None` without a
    /// move step).
    pub fn move_state(&self) -> Option<MoveState> {
        self.core.move_state()
    }

    /// Every emitter's move step state.
    pub fn move_states(&self) -> Vec<Option<MoveState>> {
        self.core.move_states()
    }

    /// Puts a checkpointed move step's state in place of the one [`Self::from_belief`]
    /// started (which begins at tick 0), for emitter 0: with the checkpoint's belief and
    /// stream, the filter then goes on bit for bit as the one checkpointed. An error if
    /// this filter has no move step or the state is of another shape.
    pub fn restore_move_state(&mut self, state: MoveState) -> Result<(), MoveStateError> {
        self.core.restore_move_state(state)
    }

    /// Emitter 0's particles' log-likelihood of the whole history, log L(θ_k) (with the
    /// move step only).
    pub fn history_loglik(&self) -> Option<&[f64]> {
        self.core.emitters[0]
            .history
            .as_ref()
            .map(|h| h.cum_loglik.as_slice())
    }
}

#[cfg(test)]
impl Filter {
    /// A resampling of a one-emitter filter by its weights now.
    fn resample<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        self.core.emitters[0].resample_now(&mut self.belief.data, &mut self.scratch, rng);
    }
}

/// Draws emitter `e`'s prior into `belief`: its particles from `prior`, equal weights,
/// every agent's EKF at `poses[i]` with `start_cov`.
fn draw_prior<R: Rng + ?Sized>(
    belief: &mut Belief,
    e: usize,
    prior: &EmitterPrior,
    poses: &[Pose],
    start_cov: &Matrix3<f64>,
    rng: &mut R,
) {
    let n_p = belief.layout.n_particles;
    let base = belief.layout.emitter(e).start;
    let w0 = 1.0 / n_p as f64;
    for k in 0..n_p {
        let theta = match prior {
            EmitterPrior::Uniform(region) => {
                let x = region.x_min_m + (region.x_max_m - region.x_min_m) * rng.random::<f64>();
                let y = region.y_min_m + (region.y_max_m - region.y_min_m) * rng.random::<f64>();
                Vector2::new(x, y)
            }
            EmitterPrior::Gaussian { mean, sigma_m } => {
                let (ex, ey) = resample_move::normal_pair(rng.random::<f64>(), rng.random::<f64>());
                mean + Vector2::new(ex, ey) * *sigma_m
            }
        };
        belief.data[base + k] = theta.x;
        belief.data[base + n_p + k] = theta.y;
        belief.data[base + 2 * n_p + k] = w0;
        for (i, pose) in poses.iter().enumerate() {
            belief.set_agent_of(e, i, k, pose, start_cov);
        }
    }
}

impl Stepper {
    pub fn layout(&self) -> BeliefLayout {
        self.layout
    }

    /// How many EKF predictions [`Self::step_into`] has taken from `ahead` so far (and,
    /// inside a [`Filter`], [`Filter::update_with`] from the planner's).
    pub fn shared_predictions_used(&self) -> u64 {
        self.emitters.iter().map(|e| e.shared_used).sum()
    }

    /// Emitter 0's config.
    pub fn config(&self) -> &FilterConfig {
        &self.emitters[0].cfg
    }

    /// The last update's report of every emitter.
    pub fn reports(&self) -> &[UpdateReport] {
        &self.reports
    }

    /// This tick's samples per emitter and cross terms, from belief t − 1.
    fn prepare(&mut self, prev: &BeliefView<'_>, controls: &[f64], samples: &[Option<f64>]) {
        let (n_v, n_e) = (self.layout.n_agents, self.layout.n_emitters);
        assert_eq!(samples.len(), n_v * n_e, "one sample slot per agent and emitter");
        for (e, s) in self.samples.iter_mut().enumerate() {
            s.clear();
            s.extend((0..n_v).map(|i| samples[i * n_e + e]));
        }
        if self.coupled && n_e > 1 {
            let cfgs: Vec<FilterConfig> = self.emitters.iter().map(|e| e.cfg.clone()).collect();
            cross_terms(&cfgs, prev, controls, samples, &mut self.cross);
        }
    }

    /// [`Filter::update`] out of place: reads belief t − 1 from `prev` and writes belief
    /// t into `next`, the same arithmetic in the same order, so the same bits. Every
    /// value of `next` is written exactly once and none is read, whatever the input
    /// (missing, non-finite or no samples, a resampling tick), so `next` may come in
    /// uninitialized (`[MaybeUninit<f64>]`, see [`Slot`]): per emitter, θx, θy (copied
    /// from `prev`, or after a moving emitter's random walk), every agent's nine blocks
    /// for every particle, then the weights. When the report says `resampled`, belief t
    /// is the resampled one, which [`Self::gather_from`]`(next)` yields value by value:
    /// write it into a third buffer, then call [`Self::after_resample`] on that buffer
    /// (the move step and split of `lookahead`; nothing for the paper's methods).
    /// Panics if a slice does not fit the layout.
    ///
    /// `ahead`, when given, is [`Self::predict`]`(prev)`: the update takes those parts
    /// of its EKF predictions from it, the same bits as without it.
    pub fn step_into<S: Slot, R: Rng + ?Sized>(
        &mut self,
        prev: &[f64],
        next: &mut [S],
        controls: &[f64],
        samples: &[Option<f64>],
        rng: &mut R,
        ahead: Option<&[Ahead]>,
    ) -> UpdateReport {
        let layout = self.layout;
        assert_eq!(prev.len(), layout.len(), "belief t − 1 of the layout");
        assert_eq!(next.len(), layout.len(), "belief t of the layout");
        let view = BeliefView::new(layout, prev).expect("a belief of the layout");
        self.prepare(&view, controls, samples);
        let per_emitter = layout.n_particles * layout.n_agents;
        let ahead = ahead.filter(|a| a.len() == per_emitter * layout.n_emitters);
        for ((e, em), next_e) in self
            .emitters
            .iter_mut()
            .enumerate()
            .zip(next.chunks_exact_mut(layout.emitter_len()))
        {
            let inputs = TickInputs {
                controls,
                samples: &self.samples[e],
                cross: &self.cross[e],
            };
            let ahead_e = ahead.map(|a| &a[e * per_emitter..(e + 1) * per_emitter]);
            self.reports[e] = em.step_into(&prev[layout.emitter(e)], next_e, &inputs, ahead_e, rng);
        }
        UpdateReport::combined(&self.reports)
    }

    /// The two transcendental parts of every agent's next EKF prediction from belief
    /// `prev` (the tick's displacement and the bearing from μ̄ to θ; [`Ahead::make`]),
    /// into `out` at `(e · n_v + i) · n_p + k`, for the next [`Self::step_into`] of
    /// `prev`: made for each particle whose inputs differ from its predecessor's (where
    /// the update computes; copies take their predecessor's result). They do not depend
    /// on the bank angles, so the estimator makes them before those are known, while
    /// the planner plans on `prev`. Reuses `out`; returns how many were made. Panics if
    /// `prev` does not fit the layout.
    pub fn predict(&self, prev: &[f64], out: &mut Vec<Ahead>) -> u64 {
        let layout = self.layout;
        assert_eq!(prev.len(), layout.len(), "belief t − 1 of the layout");
        let per_emitter = layout.n_particles * layout.n_agents;
        out.resize(per_emitter * layout.n_emitters, Ahead::default());
        self.emitters
            .iter()
            .zip(out.chunks_exact_mut(per_emitter.max(1)))
            .enumerate()
            .map(|(e, (em, out_e))| em.predict(&prev[layout.emitter(e)], out_e))
            .sum()
    }

    /// Value by value in index order (call it for 0, 1, …), belief t with every emitter
    /// that [`Self::step_into`] resampled resampled from `from` by the ancestors it drew
    /// (every block follows its particle, the weights are 1/n_p) and the others as they
    /// are. The same values [`Filter::update`] gathers.
    pub fn gather_from<'a>(&'a self, from: &'a [f64]) -> impl FnMut(usize) -> f64 + 'a {
        let len = self.layout.emitter_len();
        move |i| {
            let (e, j) = (i / len, i % len);
            let from_e = &from[e * len..(e + 1) * len];
            if self.reports[e].resampled {
                self.emitters[e].gathered(from_e, j)
            } else {
                from_e[j]
            }
        }
    }

    /// After a resampling, on the resampled belief: each emitter that resampled, in
    /// order, its move step (see `resample_move.rs`) and split (see `split.rs`). Draws
    /// nothing and changes nothing for the paper's methods.
    pub fn after_resample<R: Rng + ?Sized>(&mut self, belief: &mut [f64], rng: &mut R) {
        let layout = self.layout;
        for (e, em) in self.emitters.iter_mut().enumerate() {
            if self.reports[e].resampled {
                em.after_resample(&mut belief[layout.emitter(e)], rng);
            }
        }
    }

    /// (moves run, proposals accepted) so far by the move step, over every emitter.
    pub fn move_counts(&self) -> (u64, u64) {
        self.emitters
            .iter()
            .map(EmitterStep::move_counts)
            .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
    }

    /// Emitter 0's move step state ([`Filter::move_state`]).
    pub fn move_state(&self) -> Option<MoveState> {
        self.emitters[0].move_state()
    }

    /// Every emitter's move step state.
    pub fn move_states(&self) -> Vec<Option<MoveState>> {
        self.emitters.iter().map(EmitterStep::move_state).collect()
    }

    /// [`Filter::restore_move_state`].
    pub fn restore_move_state(&mut self, state: MoveState) -> Result<(), MoveStateError> {
        self.emitters[0].restore_move_state(state)
    }

    /// Every emitter's checkpointed move step state, in order (`None` for one without).
    pub fn restore_move_states(&mut self, states: Vec<Option<MoveState>>) -> Result<(), MoveStateError> {
        if states.len() != self.emitters.len() {
            return Err(MoveStateError::Emitters {
                got: states.len(),
                want: self.emitters.len(),
            });
        }
        for (em, s) in self.emitters.iter_mut().zip(states) {
            if let Some(s) = s {
                em.restore_move_state(s)?;
            }
        }
        Ok(())
    }
}

/// The result of one EKF measurement update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correction {
    pub mu: Pose,
    pub sigma: Matrix3<f64>,
    /// log N(z; μ̃, Σ̃): the log predictive likelihood of the measurement.
    pub loglik: f64,
}

/// [eq:EKFposterior] for a scalar measurement with prediction `mu_tilde` = h(μ̄) and
/// Jacobian `h_x`: Σ̃ = HΣ̄Hᵀ + R, K = Σ̄Hᵀ/Σ̃, μ = μ̄ + K(z − μ̃), and the Joseph form
/// Σ = (I − KH)Σ̄(I − KH)ᵀ + K R Kᵀ, which stays symmetric positive semi-definite.
#[inline]
pub fn ekf_correct(
    mu_bar: &Pose,
    sigma_bar: &Matrix3<f64>,
    mu_tilde: f64,
    h_x: &nalgebra::RowVector3<f64>,
    r: f64,
    z: f64,
) -> Correction {
    let sigma_h = sigma_bar * h_x.transpose();
    let s = (h_x * sigma_h).x + r;
    let innov = z - mu_tilde;
    let inv_s = 1.0 / s;
    let k_gain: Vector3<f64> = sigma_h * inv_s;
    // Joseph form, associated to use the structure of I − KH:
    // A = (I − KH)Σ̄ = Σ̄ − K(Σ̄Hᵀ)ᵀ, then A(I − KH)ᵀ + R K Kᵀ = A + (R K − A Hᵀ) Kᵀ.
    let a = sigma_bar - k_gain * sigma_h.transpose();
    let joseph = a + (k_gain * r - a * h_x.transpose()) * k_gain.transpose();
    Correction {
        mu: mu_bar + k_gain * innov,
        // Symmetrize what rounding left: the belief stores the upper triangle only.
        sigma: (joseph + joseph.transpose()) * 0.5,
        // [eq:pf_update] one factor of the particle's likelihood
        loglik: -0.5 * (LN_2PI + s.ln() + innov * innov * inv_s),
    }
}

#[cfg(test)]
mod tests;
