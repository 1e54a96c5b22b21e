//! The factored filter of the paper: a particle filter over the stationary target and,
//! for every particle and every agent, an EKF over the agent's pose (FastSLAM style).
//! The PF-only baseline of Hoffmann & Tomlin is the same filter with P = 0.
//!
//! The filter's state is a [`Belief`] (one flat `[f64]` in structure-of-arrays layout,
//! see `swarmloc_common::belief`) updated in place; resampling copies into a second
//! buffer of the same size and swaps. After construction no update allocates, except
//! that `lookahead`'s move step appends each tick's inputs (2 n_v values) to its history.
//!
//! The arithmetic lives in [`Stepper`], which owns no belief: [`Filter`] runs it in
//! place on its own buffers, and the estimator process runs the same functions out of
//! place ([`Stepper::step_into`]: belief t − 1 read where it lies, belief t written into
//! storage it is given, every value exactly once, so that storage may come in
//! uninitialized: shared memory there), so both give the same bits.

use nalgebra::{Matrix3, Vector2, Vector3};
use rand::{Rng, RngExt};
use std::mem::MaybeUninit;
use swarmloc_common::belief::{AGENT_BLOCKS, TARGET_BLOCKS, pack_agent, unpack_agent};
use swarmloc_common::models::{Ahead, Predicted, Predictions};
use swarmloc_common::rng::{Role, StreamRng, stream};
use swarmloc_common::{Belief, BeliefLayout, BeliefView, Method, MotionModel, Pose, Scenario, SensorModel};

pub mod pcrb;
mod resample_move;
mod split;

pub use resample_move::{FixedBank, MoveState, RW_FLOOR_M, distinct_hypotheses};

/// ln(2π).
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// What the filter assumes.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterConfig {
    pub motion: MotionModel,
    pub sensor: SensorModel,
    /// The motion noise covariance P inside the filter (zero for PF-only).
    pub process_noise: Matrix3<f64>,
    /// Resample when N_eff < resample_ratio · n_p.
    pub resample_ratio: f64,
    /// The resample-move step (`lookahead` only; `None`: the paper's filter).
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
    /// The support of the uniform target prior.
    pub region: swarmloc_common::scenario::Region,
}

impl FilterConfig {
    pub fn new(scenario: &Scenario, method: Method) -> Self {
        let lookahead = method.lookahead(scenario);
        Self {
            motion: scenario.motion_model(),
            sensor: scenario.sensor_model(),
            process_noise: method.filter_process_noise(scenario),
            resample_ratio: scenario.filter().resample_ratio,
            move_step: lookahead.as_ref().filter(|l| l.move_step).map(|l| MoveStep {
                below: l.move_below,
                region: scenario.region().clone(),
            }),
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
    /// N_eff = 1 / Σ w² after the weight update, before any resampling.
    pub n_eff: f64,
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
}

/// The factored filter.
#[derive(Debug, Clone)]
pub struct Filter {
    core: Stepper,
    belief: Belief,
    /// Resampling target; swapped with `belief.data`.
    scratch: Vec<f64>,
}

/// The filter's update without a belief of its own: the per-tick work buffers and the
/// functions [`Filter::update`] runs in place, for a caller that keeps belief t − 1 and
/// belief t in storage of its own ([`Self::step_into`], [`Self::gather_from`]).
#[derive(Debug, Clone)]
pub struct Stepper {
    cfg: FilterConfig,
    layout: BeliefLayout,
    /// Per-particle log-likelihood of the current tick.
    loglik: Vec<f64>,
    /// Per-particle ancestor index of the current resampling.
    ancestors: Vec<usize>,
    /// The inputs so far and each particle's log-likelihood, for the move step (`None`
    /// without it).
    history: Option<resample_move::History>,
    /// EKF predictions taken from the planner's so far ([`Filter::update_with`]).
    shared_used: u64,
}

impl Filter {
    /// The prior: `n_particles` target hypotheses uniform over `region` (drawn from
    /// `rng`, x then y per particle), equal weights, every agent's EKF at its known
    /// initial pose with Σ = 0.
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
        let layout = BeliefLayout::new(n_particles, initial_poses.len());
        let mut belief = Belief::zeros(layout);
        let w0 = 1.0 / n_particles as f64;
        for k in 0..n_particles {
            belief.data[k] = region.x_min_m + (region.x_max_m - region.x_min_m) * rng.random::<f64>();
            belief.data[n_particles + k] =
                region.y_min_m + (region.y_max_m - region.y_min_m) * rng.random::<f64>();
            belief.data[2 * n_particles + k] = w0;
            for (i, pose) in initial_poses.iter().enumerate() {
                belief.set_agent(i, k, pose, start_cov);
            }
        }
        Self::from_belief(cfg, belief)
    }

    /// The prior of `scenario` under `method` and the estimator's random stream after
    /// drawing it: what every process that runs the estimator starts from (`run`, the
    /// estimator role, a replay), so all of them draw the same numbers. Each agent's
    /// EKF starts at its scenario start with the scenario's Σ0 (0 unless
    /// `agents.start_cov` is given), for both methods.
    pub fn prior(scenario: &Scenario, method: Method) -> (Self, StreamRng) {
        let mut rng = stream(scenario.seed(), Role::Estimator);
        let filter = Self::with_start_cov(
            FilterConfig::new(scenario, method),
            scenario.filter().particles,
            &scenario.initial_poses(),
            &scenario.start_cov(),
            scenario.region(),
            &mut rng,
        );
        (filter, rng)
    }

    /// A filter that starts from a given belief.
    pub fn from_belief(cfg: FilterConfig, belief: Belief) -> Self {
        let n_p = belief.layout.n_particles;
        // The move step reruns each agent's EKF from the start particle 0 has now:
        // every particle's, for a prior.
        let history = cfg.move_step.as_ref().map(|_| {
            let view = belief.view();
            let initial = (0..belief.layout.n_agents)
                .map(|i| pack_agent(&view.mu(i, 0), &view.sigma(i, 0)))
                .collect();
            resample_move::History::new(n_p, initial, &cfg.process_noise)
        });
        Self {
            core: Stepper {
                cfg,
                layout: belief.layout,
                loglik: vec![0.0; n_p],
                ancestors: vec![0; n_p],
                history,
                shared_used: 0,
            },
            scratch: vec![0.0; belief.data.len()],
            belief,
        }
    }

    /// The update without this filter's storage (freed), for a caller that keeps the
    /// belief elsewhere from now on, starting from [`Self::belief`] as it is.
    pub fn into_stepper(self) -> Stepper {
        self.core
    }

    pub fn config(&self) -> &FilterConfig {
        &self.core.cfg
    }

    pub fn belief(&self) -> BeliefView<'_> {
        self.belief.view()
    }

    pub fn layout(&self) -> BeliefLayout {
        self.belief.layout
    }

    /// One tick: every agent's EKF predicts with its applied bank angle `controls[i]`;
    /// where `samples[i]` holds an SNR, the particle's weight is multiplied by the
    /// predictive likelihood N(z; h(μ̄, θ), HΣ̄Hᵀ + R) [eq:pf_update] and the EKF is
    /// corrected [eq:EKFposterior]; an agent without a sample only predicts. Then the
    /// weights are normalized (log-sum-exp) and, if N_eff < ratio · n_p, resampled.
    ///
    /// A sample that is NaN or infinite is used as missing and counted in the report
    /// (the process loops reject such samples before they get here). Panics if the
    /// slices are not one entry per agent, a caller's bug.
    pub fn update<R: Rng + ?Sized>(
        &mut self,
        controls: &[f64],
        samples: &[Option<f64>],
        rng: &mut R,
    ) -> UpdateReport {
        self.update_with(controls, samples, rng, None)
    }

    /// [`Self::update`] taking the action-independent part of each EKF prediction
    /// (μ̄'s position, Σ̄, the geometry to θ) from `shared`, the planner's predictions of
    /// this same belief, where they were made from the particle's own inputs with this
    /// filter's models: the same values, so the same bits as [`Self::update`] (tested),
    /// without their `sin_cos` and `atan2`.
    pub fn update_with<R: Rng + ?Sized>(
        &mut self,
        controls: &[f64],
        samples: &[Option<f64>],
        rng: &mut R,
        shared: Option<&Predictions>,
    ) -> UpdateReport {
        let core = &mut self.core;
        let shared = shared.filter(|p| core.shares(p));
        let n_p = core.layout.n_particles;
        let data = &mut self.belief.data;
        let (target, agents) = data.split_at_mut(TARGET_BLOCKS * n_p);
        let (theta_x, theta_y) = (&target[..n_p], &target[n_p..2 * n_p]);
        let cells = agents.chunks_exact_mut(AGENT_BLOCKS * n_p).map(InPlace);
        let non_finite_samples = core.ekf_all(
            controls,
            samples,
            theta_x,
            theta_y,
            cells,
            Source::Planner(shared),
        );
        core.record_inputs(controls, samples);
        let w = &mut target[2 * n_p..3 * n_p];
        let n_eff = match log_posterior(&mut core.loglik, w) {
            Some(max) => {
                let n_eff = normalize(&mut core.loglik, max);
                w.copy_from_slice(&core.loglik);
                n_eff
            }
            None => inverse_sum_sq(w),
        };
        let resampled = core.resamples_at(n_eff);
        if resampled {
            self.resample(rng);
            self.core.after_resample(&mut self.belief.data, rng);
        }
        UpdateReport {
            n_eff,
            resampled,
            non_finite_samples,
        }
    }

    /// One Metropolis–Hastings move of every particle's θ with the whole-history
    /// likelihood (see `resample_move.rs`); the weights must be equal (after a
    /// resampling). Returns the proposals accepted; 0 without a move step configured.
    pub fn move_step<R: Rng + ?Sized>(&mut self, rng: &mut R) -> u64 {
        self.core.move_step_on(&mut self.belief.data, rng)
    }

    /// (moves run, proposals accepted) so far by the move step.
    pub fn move_counts(&self) -> (u64, u64) {
        self.core.move_counts()
    }

    /// How many EKF predictions [`Self::update_with`] has taken from the planner's.
    pub fn shared_predictions_used(&self) -> u64 {
        self.core.shared_used
    }

    /// The move step's state, to checkpoint beside the belief (`None` without a move
    /// step).
    pub fn move_state(&self) -> Option<MoveState> {
        self.core.move_state()
    }

    /// Puts a checkpointed move step's state in place of the one [`Self::from_belief`]
    /// started (which begins at tick 0): with the checkpoint's belief and stream, the
    /// filter then goes on bit for bit as the one checkpointed. An error if this filter
    /// has no move step or the state is of another shape.
    pub fn restore_move_state(&mut self, state: MoveState) -> Result<(), String> {
        self.core.restore_move_state(state)
    }

    /// Each particle's log-likelihood of the whole history, log L(θ_k) (with the move
    /// step only).
    pub fn history_loglik(&self) -> Option<&[f64]> {
        self.core.history.as_ref().map(|h| h.cum_loglik.as_slice())
    }

    /// Low-variance resampling ([`draw_ancestors`]) of the belief, gathered into the
    /// second buffer, which becomes the belief; the weights become 1/n_p.
    fn resample<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        let n_p = self.core.layout.n_particles;
        let step = 1.0 / n_p as f64;
        let data = &mut self.belief.data;
        draw_ancestors(&mut self.core.ancestors, &data[2 * n_p..3 * n_p], rng);
        for (dst, src) in self.scratch.chunks_exact_mut(n_p).zip(data.chunks_exact(n_p)) {
            for (d, &a) in dst.iter_mut().zip(&self.core.ancestors) {
                *d = src[a];
            }
        }
        std::mem::swap(&mut self.scratch, data);
        data[2 * n_p..3 * n_p].fill(step);
    }
}

impl Stepper {
    pub fn layout(&self) -> BeliefLayout {
        self.layout
    }

    /// How many EKF predictions [`Self::step_into`] has taken from `ahead` so far (and,
    /// inside a [`Filter`], [`Filter::update_with`] from the planner's).
    pub fn shared_predictions_used(&self) -> u64 {
        self.shared_used
    }

    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }

    /// [`Filter::update`] out of place: reads belief t − 1 from `prev` and writes belief
    /// t into `next`, the same arithmetic in the same order, so the same bits. Every
    /// value of `next` is written exactly once and none is read, whatever the input
    /// (missing, non-finite or no samples, a resampling tick), so `next` may come in
    /// uninitialized (`[MaybeUninit<f64>]`, see [`Slot`]): θx, θy copied from `prev`
    /// (the update keeps the target hypotheses), every agent's nine blocks for every
    /// particle, then the weights. When the report says `resampled`, belief t is the
    /// resampled one, which [`Self::gather_from`]`(next)` yields value by value: write
    /// it into a third buffer, then call [`Self::after_resample`] on that buffer (the
    /// move step of `lookahead`; nothing for the paper's methods). Panics if a slice
    /// does not fit the layout.
    ///
    /// `ahead`, when given, is [`Self::predict`]`(prev)`: the update takes those parts
    /// of its EKF predictions from it, the same bits as without it.
    #[allow(clippy::too_many_arguments)]
    pub fn step_into<S: Slot, R: Rng + ?Sized>(
        &mut self,
        prev: &[f64],
        next: &mut [S],
        controls: &[f64],
        samples: &[Option<f64>],
        rng: &mut R,
        ahead: Option<&[Ahead]>,
    ) -> UpdateReport {
        let n_p = self.layout.n_particles;
        assert_eq!(prev.len(), self.layout.len(), "belief t − 1 of the layout");
        assert_eq!(next.len(), self.layout.len(), "belief t of the layout");
        let (prev_target, prev_agents) = prev.split_at(TARGET_BLOCKS * n_p);
        let (next_target, next_agents) = next.split_at_mut(TARGET_BLOCKS * n_p);
        let (next_theta, w) = next_target.split_at_mut(2 * n_p);
        for (d, &v) in next_theta.iter_mut().zip(&prev_target[..2 * n_p]) {
            d.put(v);
        }
        let (theta_x, theta_y) = (&prev_target[..n_p], &prev_target[n_p..2 * n_p]);
        let block = AGENT_BLOCKS * n_p;
        let cells = prev_agents
            .chunks_exact(block)
            .zip(next_agents.chunks_exact_mut(block))
            .map(|(src, dst)| Split { src, dst });
        let ahead = ahead.filter(|a| a.len() == n_p * self.layout.n_agents);
        let non_finite_samples =
            self.ekf_all(controls, samples, theta_x, theta_y, cells, Source::Ahead(ahead));
        self.record_inputs(controls, samples);
        // The weights of belief t are made in `loglik` and written out once.
        let w_prev = &prev_target[2 * n_p..];
        let n_eff = match log_posterior(&mut self.loglik, w_prev) {
            Some(max) => normalize(&mut self.loglik, max),
            None => {
                self.loglik.copy_from_slice(w_prev);
                inverse_sum_sq(&self.loglik)
            }
        };
        for (d, &v) in w.iter_mut().zip(&self.loglik) {
            d.put(v);
        }
        let resampled = self.resamples_at(n_eff);
        if resampled {
            draw_ancestors(&mut self.ancestors, &self.loglik, rng);
        }
        UpdateReport {
            n_eff,
            resampled,
            non_finite_samples,
        }
    }

    /// The two transcendental parts of every agent's next EKF prediction from belief
    /// `prev` (the tick's displacement and the bearing from μ̄ to θ; [`Ahead::make`]),
    /// into `out` at `i · n_p + k`, for the next [`Self::step_into`] of `prev`: made for
    /// each particle whose inputs differ from its predecessor's (where the update
    /// computes; copies take their predecessor's result). They do not depend on the
    /// bank angles, so the estimator makes them before those are known, while the
    /// planner plans on `prev`. Reuses `out`; returns how many were made. Panics if
    /// `prev` does not fit the layout.
    pub fn predict(&self, prev: &[f64], out: &mut Vec<Ahead>) -> u64 {
        let (n_p, n_v) = (self.layout.n_particles, self.layout.n_agents);
        assert_eq!(prev.len(), self.layout.len(), "belief t − 1 of the layout");
        out.resize(n_p * n_v, Ahead::default());
        let (target, agents) = prev.split_at(TARGET_BLOCKS * n_p);
        let mut made = 0;
        for (ahead, cells) in out
            .chunks_exact_mut(n_p)
            .zip(agents.chunks_exact(AGENT_BLOCKS * n_p))
        {
            let mut prev_in = [f64::NAN; 2 + AGENT_BLOCKS];
            for (k, a) in ahead.iter_mut().enumerate() {
                let input = particle_input(&target[..n_p], &target[n_p..2 * n_p], |i| cells[i], n_p, k);
                // `ekf_step_agent`'s test of a copy.
                if input != prev_in {
                    let mu = Pose::new(input[2], input[3], input[4]);
                    *a = Ahead::make(&self.cfg.motion, &mu, &Vector2::new(input[0], input[1]));
                    made += 1;
                    prev_in = input;
                }
            }
        }
        made
    }

    /// Value by value in index order (call it for 0, 1, …), the belief resampled from
    /// `from` by the ancestors [`Self::step_into`] drew: every block follows its
    /// particle, the weights are 1/n_p. The same values [`Filter::update`] gathers.
    pub fn gather_from<'a>(&'a self, from: &'a [f64]) -> impl FnMut(usize) -> f64 + 'a {
        let n_p = self.layout.n_particles;
        let step = 1.0 / n_p as f64;
        let weights = self.layout.block(2);
        let (mut block_start, mut k) = (0, 0);
        move |i| {
            debug_assert_eq!(i, block_start + k, "gathered in index order");
            let v = if weights.contains(&i) {
                step
            } else {
                from[block_start + self.ancestors[k]]
            };
            k += 1;
            if k == n_p {
                (block_start, k) = (block_start + n_p, 0);
            }
            v
        }
    }

    /// After a resampling, on the resampled belief: the move step's history follows the
    /// ancestors and, when the distinct hypotheses number fewer than its fraction of
    /// the particles, every θ takes one move (see `resample_move.rs`); then, with a
    /// split configured, every agent's Gaussian is split (see `split.rs`). Draws
    /// nothing and changes nothing for the paper's methods.
    pub fn after_resample<R: Rng + ?Sized>(&mut self, belief: &mut [f64], rng: &mut R) {
        if let Some(h) = &mut self.history {
            h.resample(&self.ancestors);
            if let Some(mv) = &self.cfg.move_step {
                let n_p = self.layout.n_particles;
                let distinct = resample_move::distinct_hypotheses(&belief[..n_p], &belief[n_p..2 * n_p]);
                if (distinct as f64) < mv.below * n_p as f64 {
                    self.move_step_on(belief, rng);
                }
            }
        }
        if let Some(keep) = self.cfg.split_keep {
            split::split_gaussians(belief, self.layout, keep, rng);
        }
    }

    /// One Metropolis–Hastings move of every particle's θ in `belief` (equal weights);
    /// returns the proposals accepted, 0 without a move step configured.
    pub fn move_step_on<R: Rng + ?Sized>(&mut self, belief: &mut [f64], rng: &mut R) -> u64 {
        let (Some(mv), Some(hist)) = (&self.cfg.move_step, &mut self.history) else {
            return 0;
        };
        resample_move::move_particles(hist, belief, self.layout.n_particles, &self.cfg, &mv.region, rng)
    }

    /// (moves run, proposals accepted) so far by the move step.
    pub fn move_counts(&self) -> (u64, u64) {
        self.history.as_ref().map_or((0, 0), |h| (h.moves, h.accepted))
    }

    /// [`Filter::move_state`].
    pub fn move_state(&self) -> Option<MoveState> {
        self.history.as_ref().map(resample_move::History::state)
    }

    /// [`Filter::restore_move_state`].
    pub fn restore_move_state(&mut self, state: MoveState) -> Result<(), String> {
        if self.history.is_none() {
            return Err("a move state for a filter without a move step".into());
        }
        let h = resample_move::History::from_state(self.layout.n_particles, self.layout.n_agents, state)?;
        self.history = Some(h);
        Ok(())
    }

    /// Appends this tick's inputs and per-particle log-likelihoods to the move step's
    /// history (nothing without it); between the EKF steps and the reweighting, which
    /// turns the log-likelihoods into log posterior weights.
    fn record_inputs(&mut self, controls: &[f64], samples: &[Option<f64>]) {
        if let Some(h) = &mut self.history {
            let motion = &self.cfg.motion;
            let turns = controls
                .iter()
                .map(|&u| motion.turn_rad(if u.is_finite() { u } else { 0.0 }));
            let z = samples
                .iter()
                .map(|z| z.filter(|z| z.is_finite()).unwrap_or(f64::NAN));
            h.push(motion, &self.cfg.process_noise, turns, z, &self.loglik);
        }
    }

    /// Every agent's EKF predict and correct, agent i's blocks through the i-th of
    /// `cells`; returns the samples that were present but not finite.
    fn ekf_all<C: Cells>(
        &mut self,
        controls: &[f64],
        samples: &[Option<f64>],
        theta_x: &[f64],
        theta_y: &[f64],
        cells: impl Iterator<Item = C>,
        source: Source<'_>,
    ) -> u32 {
        let (n_p, n_v) = (self.layout.n_particles, self.layout.n_agents);
        assert_eq!(controls.len(), n_v, "one control per agent");
        assert_eq!(samples.len(), n_v, "one sample slot per agent");
        self.loglik.fill(0.0);
        let mut non_finite_samples = 0;
        for (i, mut agent) in cells.enumerate() {
            let z = samples[i].filter(|z| z.is_finite());
            non_finite_samples += u32::from(samples[i].is_some() && z.is_none());
            // A non-finite bank angle cannot have been applied: predict straight flight.
            let turn = self
                .cfg
                .motion
                .turn_rad(if controls[i].is_finite() { controls[i] } else { 0.0 });
            let (shared, ahead) = match source {
                Source::Planner(p) => (
                    p.and_then(|p| p.per_agent.get(i)).map_or(&[][..], Vec::as_slice),
                    &[][..],
                ),
                Source::Ahead(a) => (&[][..], a.map_or(&[][..], |a| &a[i * n_p..(i + 1) * n_p])),
            };
            self.shared_used += ekf_step_agent(
                &self.cfg,
                &mut agent,
                n_p,
                turn,
                z,
                theta_x,
                theta_y,
                &mut self.loglik,
                shared,
                ahead,
            );
        }
        non_finite_samples
    }

    /// Whether predictions made with these models are this filter's.
    fn shares(&self, p: &Predictions) -> bool {
        p.models.as_ref().is_some_and(|(m, s, q)| {
            *m == self.cfg.motion && *s == self.cfg.sensor && *q == self.cfg.process_noise
        })
    }

    /// Whether to resample at `n_eff`: N_eff < ratio · n_p.
    fn resamples_at(&self, n_eff: f64) -> bool {
        n_eff < self.cfg.resample_ratio * self.layout.n_particles as f64
    }
}

/// w ← w · exp(loglik), normalized in the log domain, in two halves: this one turns
/// `loglik` into the unnormalized log posterior weights from the weights `w` of belief
/// t − 1 and returns their maximum, or `None` when no particle has a finite one (only
/// reachable with non-finite input: the prior weights are then kept rather than NaN).
fn log_posterior(loglik: &mut [f64], w: &[f64]) -> Option<f64> {
    let mut max = f64::NEG_INFINITY;
    for (lw, wk) in loglik.iter_mut().zip(w.iter()) {
        // log w_k + log p(z | θ_k): the unnormalized log posterior weight.
        *lw += wk.ln();
        max = max.max(*lw);
    }
    max.is_finite().then_some(max)
}

/// The second half: `loglik` becomes the normalized weights of belief t; returns N_eff.
fn normalize(loglik: &mut [f64], max: f64) -> f64 {
    let mut sum = 0.0;
    for wk in loglik.iter_mut() {
        *wk = (*wk - max).exp();
        sum += *wk;
    }
    let mut sq = 0.0;
    for wk in loglik.iter_mut() {
        *wk /= sum;
        sq += *wk * *wk;
    }
    1.0 / sq
}

/// 1 / Σ w².
fn inverse_sum_sq(w: &[f64]) -> f64 {
    1.0 / w.iter().map(|v| v * v).sum::<f64>()
}

/// Low-variance (systematic) resampling [Thrun et al., Table 4.4]: one uniform draw,
/// n_p evenly spaced pointers into the weight CDF (its last entry clamped to 1); the
/// ancestor of every new particle. Every block of the belief, the agents' EKFs
/// included, then follows its particle.
fn draw_ancestors<R: Rng + ?Sized>(ancestors: &mut [usize], w: &[f64], rng: &mut R) {
    let n_p = w.len();
    let step = 1.0 / n_p as f64;
    let r0 = rng.random::<f64>() * step;
    let mut j = 0;
    let mut cdf = w[0];
    for (m, anc) in ancestors.iter_mut().enumerate() {
        let u = r0 + m as f64 * step;
        while u > cdf && j < n_p - 1 {
            j += 1;
            cdf += w[j];
        }
        *anc = j;
    }
}

/// A value of the storage [`Stepper::step_into`] writes belief t into: an `f64`, or
/// a `MaybeUninit<f64>` of storage that comes in uninitialized (the estimator's
/// shared-memory loan); `put` only writes, so neither is ever read.
pub trait Slot {
    fn put(&mut self, v: f64);
}

impl Slot for f64 {
    #[inline(always)]
    fn put(&mut self, v: f64) {
        *self = v;
    }
}

impl Slot for MaybeUninit<f64> {
    #[inline(always)]
    fn put(&mut self, v: f64) {
        self.write(v);
    }
}

/// Where [`ekf_step_agent`] reads an agent's blocks of belief t − 1 and writes those
/// of belief t: the same slice ([`InPlace`]) or two ([`Split`]).
trait Cells {
    fn get(&self, i: usize) -> f64;
    fn set(&mut self, i: usize, v: f64);
}

struct InPlace<'a>(&'a mut [f64]);

impl Cells for InPlace<'_> {
    #[inline(always)]
    fn get(&self, i: usize) -> f64 {
        self.0[i]
    }
    #[inline(always)]
    fn set(&mut self, i: usize, v: f64) {
        self.0[i] = v;
    }
}

struct Split<'a, S> {
    src: &'a [f64],
    dst: &'a mut [S],
}

impl<S: Slot> Cells for Split<'_, S> {
    #[inline(always)]
    fn get(&self, i: usize) -> f64 {
        self.src[i]
    }
    #[inline(always)]
    fn set(&mut self, i: usize, v: f64) {
        self.dst[i].put(v);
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

/// What one agent's EKF step of particle `k` reads: θx, θy, then the agent's μ and Σ's
/// upper triangle (`agent(c · n_p + k)` for its block c). Equal inputs give equal
/// results, which is how the update and the prediction ahead spot a copy.
#[inline]
fn particle_input(
    theta_x: &[f64],
    theta_y: &[f64],
    agent: impl Fn(usize) -> f64,
    n_p: usize,
    k: usize,
) -> [f64; 2 + AGENT_BLOCKS] {
    let mut input = [0.0; 2 + AGENT_BLOCKS];
    input[0] = theta_x[k];
    input[1] = theta_y[k];
    for c in 0..AGENT_BLOCKS {
        input[2 + c] = agent(c * n_p + k);
    }
    input
}

/// Where the update takes the bank-independent part of its EKF predictions from, if
/// not computed: the planner's predictions of the same belief (in one process), or the
/// estimator's own made ahead ([`Stepper::predict`]).
#[derive(Clone, Copy)]
enum Source<'a> {
    Planner(Option<&'a Predictions>),
    Ahead(Option<&'a [Ahead]>),
}

/// EKF predict and correct of one agent under every particle; adds each particle's
/// log predictive likelihood to `loglik`.
///
/// Systematic resampling leaves the copies of a particle next to each other, and
/// the update is a pure function of (θ, μ, Σ) and the tick's input, so copies stay
/// bit-identical forever. A particle whose inputs equal its predecessor's takes the
/// predecessor's result instead of recomputing it: exact, and most particles are
/// copies once the filter has resampled a few times.
#[allow(clippy::too_many_arguments)]
fn ekf_step_agent<C: Cells>(
    cfg: &FilterConfig,
    agent: &mut C,
    n_p: usize,
    turn_rad: f64,
    z: Option<f64>,
    theta_x: &[f64],
    theta_y: &[f64],
    loglik: &mut [f64],
    shared: &[Predicted],
    ahead: &[Ahead],
) -> u64 {
    let r = cfg.sensor.noise_var();
    let mut used = 0;
    // (θx, θy, μ, Σ upper triangle) of the previous particle, and its result.
    let mut prev_in = [f64::NAN; 2 + AGENT_BLOCKS];
    let mut prev_out = [0.0; AGENT_BLOCKS];
    let mut prev_ll = 0.0;
    // The next of the planner's predictions not yet passed (ascending particles).
    let mut next = 0;
    // `k` indexes the blocks, the predictions and `loglik` alike.
    #[allow(clippy::needless_range_loop)]
    for k in 0..n_p {
        let input = particle_input(theta_x, theta_y, |i| agent.get(i), n_p, k);
        if input != prev_in {
            let (mu, sigma) = unpack_agent(input[2..].try_into().expect("nine agent values"));
            while next < shared.len() && shared[next].k < k {
                next += 1;
            }
            // The planner's prediction of this particle, if made from exactly these
            // values (bits: `==` would take −0 for +0).
            let planned = shared.get(next).filter(|p| {
                p.k == k
                    && p.input
                        .iter()
                        .zip(&input)
                        .all(|(a, b)| a.to_bits() == b.to_bits())
            });
            // [eq:EKFprior] μ̄ = f(μ, u), Σ̄ = F Σ Fᵀ + P: the position, F and Σ̄ do not
            // depend on the bank angle, only μ̄'s heading does.
            let made_ahead = ahead.get(k);
            used += u64::from(planned.is_some() || made_ahead.is_some());
            let theta = Vector2::new(input[0], input[1]);
            let (mu_bar, sigma_bar, geometry) = match (planned, made_ahead) {
                (Some(p), _) => (
                    Pose::new(p.mu_bar_xy[0], p.mu_bar_xy[1], mu.z + turn_rad),
                    p.sigma_bar,
                    Some(p.geometry),
                ),
                (None, made_ahead) => {
                    // `f_and_jacobian`, its `sin_cos` made ahead where it was.
                    let step = made_ahead.map_or_else(|| cfg.motion.step(mu.z), |a| a.step);
                    let (mu_bar, f_x) = cfg.motion.f_and_jacobian_from(&mu, turn_rad, step);
                    let geometry = made_ahead.map(|a| {
                        cfg.sensor
                            .geometry_with(mu_bar.x, mu_bar.y, &theta, |_, _| a.bearing_rad)
                    });
                    (
                        mu_bar,
                        cfg.motion.predict_cov(&f_x, &sigma, &cfg.process_noise),
                        geometry,
                    )
                }
            };
            let (mu_new, sigma_new, ll) = match z {
                None => (mu_bar, sigma_bar, 0.0),
                Some(z) => {
                    let unscented = cfg
                        .unscented
                        .as_ref()
                        .and_then(|u| u.correct(&cfg.sensor, &mu_bar, &sigma_bar, &theta, z));
                    let c = unscented.unwrap_or_else(|| {
                        let (mu_tilde, h_x) = match geometry {
                            // What `h_and_jacobian` computes after its geometry.
                            Some(g) => {
                                let phi = cfg.sensor.off_boresight(&g, mu_bar.z);
                                let h = cfg.sensor.h_from(&g, phi);
                                (h, cfg.sensor.jacobian_from(&g, phi, h))
                            }
                            None => cfg.sensor.h_and_jacobian(&mu_bar, &theta),
                        };
                        ekf_correct(&mu_bar, &sigma_bar, mu_tilde, &h_x, r, z)
                    });
                    (c.mu, c.sigma, c.loglik)
                }
            };
            prev_out = pack_agent(&mu_new, &sigma_new);
            prev_ll = ll;
            prev_in = input;
        }
        if z.is_some() {
            loglik[k] += prev_ll;
        }
        for (c, v) in prev_out.into_iter().enumerate() {
            agent.set(c * n_p + k, v);
        }
    }
    used
}

#[cfg(test)]
mod tests;
