//! One emitter's update: what [`crate::Filter`] runs in place and the estimator
//! process out of place, for each emitter's particle set (see the crate's doc).

use crate::cross::{self, CrossTerm};
use crate::resample_move::{self, History, MoveState, normal_pair};
use crate::{FilterConfig, UpdateReport, ekf_correct, split};
use nalgebra::{Matrix3, Vector2};
use rand::{Rng, RngExt};
use std::mem::MaybeUninit;
use swarmloc_common::belief::{AGENT_BLOCKS, TARGET_BLOCKS, pack_agent, unpack_agent};
use swarmloc_common::models::{Ahead, Geometry, Predicted, Predictions};
use swarmloc_common::{BeliefLayout, Pose};

/// One emitter's per-tick work buffers and state beyond its belief.
#[derive(Debug, Clone)]
pub(crate) struct EmitterStep {
    pub(crate) cfg: FilterConfig,
    /// One emitter's layout.
    pub(crate) layout: BeliefLayout,
    /// Per-particle log-likelihood of the current tick.
    loglik: Vec<f64>,
    /// Per-particle ancestor index of the current resampling.
    ancestors: Vec<usize>,
    /// θ after this tick's random walk (a moving emitter's only), x then y blocks.
    theta_now: Vec<f64>,
    /// The inputs so far and each particle's log-likelihood, for the move step (`None`
    /// without it).
    pub(crate) history: Option<History>,
    /// EKF predictions taken from the planner's or made ahead, so far.
    pub(crate) shared_used: u64,
}

impl EmitterStep {
    /// For a belief `belief` (one emitter's) the filter starts from.
    pub(crate) fn new(cfg: FilterConfig, layout: BeliefLayout, belief: &[f64]) -> Self {
        let n_p = layout.n_particles;
        // The move step reruns each agent's EKF from the start particle 0 has now:
        // every particle's, for a prior.
        let history = cfg.move_step.as_ref().map(|_| {
            let view = swarmloc_common::BeliefView::new(layout, belief).expect("a belief of the layout");
            let initial = (0..layout.n_agents)
                .map(|i| pack_agent(&view.mu(i, 0), &view.sigma(i, 0)))
                .collect();
            History::new(n_p, initial, &cfg.process_noise)
        });
        Self {
            cfg,
            layout,
            loglik: vec![0.0; n_p],
            ancestors: vec![0; n_p],
            theta_now: Vec::new(),
            history,
            shared_used: 0,
        }
    }

    /// The update in place on this emitter's belief `data`: θ's random walk (a moving
    /// emitter's), every agent's EKF, the weights; when N_eff says so, the ancestors
    /// of a resampling are drawn (the caller gathers, [`Self::gather_in_place`]).
    pub(crate) fn update_in_place<R: Rng + ?Sized>(
        &mut self,
        data: &mut [f64],
        inputs: &TickInputs<'_>,
        shared: Option<&Predictions>,
        rng: &mut R,
    ) -> UpdateReport {
        let n_p = self.layout.n_particles;
        let shared = shared.filter(|p| self.shares(p));
        let (target, agents) = data.split_at_mut(TARGET_BLOCKS * n_p);
        let (theta, w) = target.split_at_mut(2 * n_p);
        self.walk(theta, rng);
        let (theta_x, theta_y) = theta.split_at(n_p);
        let cells = agents.chunks_exact_mut(AGENT_BLOCKS * n_p).map(InPlace);
        let source = |i: usize| {
            shared
                .and_then(|p| p.per_agent.get(i))
                .map_or(PoseSource::Computed, |p| PoseSource::Planner(p))
        };
        let non_finite_samples = self.ekf_all(inputs, (theta_x, theta_y), cells, source);
        self.record_inputs(inputs);
        let n_eff = match log_posterior(&mut self.loglik, w) {
            Some(max) => {
                let n_eff = normalize(&mut self.loglik, max);
                w.copy_from_slice(&self.loglik);
                n_eff
            }
            None => {
                // The prior weights are kept; the ancestors are drawn from them.
                self.loglik.copy_from_slice(w);
                inverse_sum_sq(w)
            }
        };
        self.finish(n_eff, non_finite_samples, rng)
    }

    /// [`Self::update_in_place`] out of place: reads belief t − 1 from `prev` and writes
    /// belief t into `next`, every value exactly once and none read (see
    /// [`crate::Stepper::step_into`]); `ahead` is [`Self::predict`]`(prev)` or `None`.
    pub(crate) fn step_into<S: Slot, R: Rng + ?Sized>(
        &mut self,
        prev: &[f64],
        next: &mut [S],
        inputs: &TickInputs<'_>,
        ahead: Option<&[Ahead]>,
        rng: &mut R,
    ) -> UpdateReport {
        let n_p = self.layout.n_particles;
        assert_eq!(prev.len(), self.layout.len(), "belief t − 1 of the layout");
        assert_eq!(next.len(), self.layout.len(), "belief t of the layout");
        let (prev_target, prev_agents) = prev.split_at(TARGET_BLOCKS * n_p);
        let (next_target, next_agents) = next.split_at_mut(TARGET_BLOCKS * n_p);
        let (next_theta, w) = next_target.split_at_mut(2 * n_p);
        let mut theta_now = std::mem::take(&mut self.theta_now);
        let theta: &[f64] = if self.cfg.walk_sigma_m > 0.0 {
            theta_now.clear();
            theta_now.extend_from_slice(&prev_target[..2 * n_p]);
            self.walk(&mut theta_now, rng);
            &theta_now
        } else {
            &prev_target[..2 * n_p]
        };
        for (d, &v) in next_theta.iter_mut().zip(theta) {
            d.put(v);
        }
        let block = AGENT_BLOCKS * n_p;
        let cells = prev_agents
            .chunks_exact(block)
            .zip(next_agents.chunks_exact_mut(block))
            .map(|(src, dst)| Split { src, dst });
        let ahead = ahead.filter(|a| a.len() == n_p * self.layout.n_agents);
        let source = |i: usize| {
            ahead.map_or(PoseSource::Computed, |a| {
                PoseSource::Ahead(&a[i * n_p..(i + 1) * n_p])
            })
        };
        let non_finite_samples = self.ekf_all(inputs, theta.split_at(n_p), cells, source);
        self.theta_now = theta_now;
        self.record_inputs(inputs);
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
        self.finish(n_eff, non_finite_samples, rng)
    }

    /// The report, and the ancestors drawn when N_eff < ratio · n_p.
    fn finish<R: Rng + ?Sized>(&mut self, n_eff: f64, non_finite_samples: u32, rng: &mut R) -> UpdateReport {
        let resampled = n_eff < self.cfg.resample_ratio * self.layout.n_particles as f64;
        if resampled {
            // The weights of belief t are in `loglik` on both paths.
            draw_ancestors(&mut self.ancestors, &self.loglik, rng);
        }
        UpdateReport {
            n_eff,
            resampled,
            non_finite_samples,
        }
    }

    /// θ ← θ + σ dt ε for a moving emitter: two uniforms per particle, in particle
    /// order, a standard normal pair by Box–Muller; nothing for a static one.
    fn walk<R: Rng + ?Sized>(&self, theta: &mut [f64], rng: &mut R) {
        let sigma = self.cfg.walk_sigma_m;
        if sigma <= 0.0 {
            return;
        }
        let (tx, ty) = theta.split_at_mut(self.layout.n_particles);
        for (x, y) in tx.iter_mut().zip(ty.iter_mut()) {
            let (ex, ey) = normal_pair(rng.random::<f64>(), rng.random::<f64>());
            *x += sigma * ex;
            *y += sigma * ey;
        }
    }

    /// The resampling drawn by the last update, in place: `data` (this emitter's
    /// belief) gathered by the ancestors into `scratch` (as long), which becomes the
    /// belief (swapped); the weights 1/n_p.
    pub(crate) fn gather_swap(&self, data: &mut Vec<f64>, scratch: &mut Vec<f64>) {
        self.gather(data, scratch);
        std::mem::swap(scratch, data);
    }

    /// [`Self::gather_swap`] for a belief inside a longer slice: gathered into
    /// `scratch`, then copied back.
    pub(crate) fn gather_copy(&self, data: &mut [f64], scratch: &mut [f64]) {
        self.gather(data, scratch);
        data.copy_from_slice(scratch);
    }

    /// A resampling of `data` by its own weights now, in place (tests).
    #[cfg(test)]
    pub(crate) fn resample_now<R: Rng + ?Sized>(
        &mut self,
        data: &mut Vec<f64>,
        scratch: &mut Vec<f64>,
        rng: &mut R,
    ) {
        let n_p = self.layout.n_particles;
        draw_ancestors(&mut self.ancestors, &data[2 * n_p..3 * n_p], rng);
        self.gather_swap(data, scratch);
    }

    fn gather(&self, data: &[f64], scratch: &mut [f64]) {
        let n_p = self.layout.n_particles;
        for (dst, src) in scratch.chunks_exact_mut(n_p).zip(data.chunks_exact(n_p)) {
            for (d, &a) in dst.iter_mut().zip(&self.ancestors) {
                *d = src[a];
            }
        }
        scratch[2 * n_p..3 * n_p].fill(1.0 / n_p as f64);
    }

    /// Value by value in index order, this emitter's belief resampled from `from` by
    /// the ancestors the last update drew (see [`crate::Stepper::gather_from`]).
    pub(crate) fn gathered(&self, from: &[f64], i: usize) -> f64 {
        let n_p = self.layout.n_particles;
        let (block, k) = (i / n_p, i % n_p);
        if block == 2 {
            1.0 / n_p as f64
        } else {
            from[block * n_p + self.ancestors[k]]
        }
    }

    /// After a resampling, on the resampled belief: the move step's history follows the
    /// ancestors and, when the distinct hypotheses number fewer than its fraction of
    /// the particles, every θ takes one move (see `resample_move.rs`); then, with a
    /// split configured, every agent's Gaussian is split (see `split.rs`). Draws
    /// nothing and changes nothing for the paper's methods.
    pub(crate) fn after_resample<R: Rng + ?Sized>(&mut self, belief: &mut [f64], rng: &mut R) {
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
    pub(crate) fn move_step_on<R: Rng + ?Sized>(&mut self, belief: &mut [f64], rng: &mut R) -> u64 {
        let (Some(mv), Some(hist)) = (&self.cfg.move_step, &mut self.history) else {
            return 0;
        };
        resample_move::move_particles(hist, belief, self.layout.n_particles, &self.cfg, &mv.prior, rng)
    }

    pub(crate) fn move_counts(&self) -> (u64, u64) {
        self.history.as_ref().map_or((0, 0), |h| (h.moves, h.accepted))
    }

    pub(crate) fn move_state(&self) -> Option<MoveState> {
        self.history.as_ref().map(History::state)
    }

    pub(crate) fn restore_move_state(&mut self, state: MoveState) -> Result<(), crate::MoveStateError> {
        if self.history.is_none() {
            return Err(crate::MoveStateError::NoMoveStep);
        }
        let h = History::from_state(self.layout.n_particles, self.layout.n_agents, state)?;
        self.history = Some(h);
        Ok(())
    }

    /// The two transcendental parts of every agent's next EKF prediction from this
    /// emitter's belief `prev` (see [`crate::Stepper::predict`]), into `out` at
    /// `i · n_p + k`; returns how many were made.
    pub(crate) fn predict(&self, prev: &[f64], out: &mut [Ahead]) -> u64 {
        let n_p = self.layout.n_particles;
        assert_eq!(prev.len(), self.layout.len(), "belief t − 1 of the layout");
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

    /// Appends this tick's inputs and per-particle log-likelihoods to the move step's
    /// history (nothing without it); between the EKF steps and the reweighting, which
    /// turns the log-likelihoods into log posterior weights.
    fn record_inputs(&mut self, inputs: &TickInputs<'_>) {
        if let Some(h) = &mut self.history {
            let motion = &self.cfg.motion;
            let turns = inputs
                .controls
                .iter()
                .map(|&u| motion.turn_rad(if u.is_finite() { u } else { 0.0 }));
            let z = inputs
                .samples
                .iter()
                .map(|z| z.filter(|z| z.is_finite()).unwrap_or(f64::NAN));
            h.push(
                motion,
                &self.cfg.process_noise,
                turns,
                z,
                inputs.cross,
                &self.loglik,
            );
        }
    }

    /// Every agent's EKF predict and correct, agent i's blocks through the i-th of
    /// `cells` and its predicted pose from `source(i)`; returns the samples that were
    /// present but not finite.
    fn ekf_all<'s, C: Cells>(
        &mut self,
        inputs: &TickInputs<'_>,
        (theta_x, theta_y): (&[f64], &[f64]),
        cells: impl Iterator<Item = C>,
        source: impl Fn(usize) -> PoseSource<'s>,
    ) -> u32 {
        let n_v = self.layout.n_agents;
        assert_eq!(inputs.controls.len(), n_v, "one control per agent");
        assert_eq!(inputs.samples.len(), n_v, "one sample slot per agent");
        self.loglik.fill(0.0);
        let mut non_finite_samples = 0;
        for (i, mut agent) in cells.enumerate() {
            let sample = inputs.samples[i];
            let z = sample.filter(|z| z.is_finite());
            non_finite_samples += u32::from(sample.is_some() && z.is_none());
            // A non-finite bank angle cannot have been applied: predict straight flight.
            let u = inputs.controls[i];
            let tick = AgentTick {
                cfg: &self.cfg,
                turn_rad: self.cfg.motion.turn_rad(if u.is_finite() { u } else { 0.0 }),
                z,
                theta_x,
                theta_y,
                source: source(i),
                cross: cross::of_agent(inputs.cross, i),
            };
            self.shared_used += tick.step(&mut agent, &mut self.loglik);
        }
        non_finite_samples
    }

    /// Whether predictions made with these models are this filter's.
    fn shares(&self, p: &Predictions) -> bool {
        p.models.as_ref().is_some_and(|(m, s, q)| {
            *m == self.cfg.motion && *s == self.cfg.sensor && *q == self.cfg.process_noise
        })
    }
}

/// One tick's inputs to one emitter's filter: the applied bank angles, this emitter's
/// samples (one slot per agent) and the cross terms of the others' (by agent).
pub(crate) struct TickInputs<'a> {
    pub controls: &'a [f64],
    pub samples: &'a [Option<f64>],
    pub cross: &'a [CrossTerm],
}

/// Where an agent's predicted pose comes from: computed here, the planner's
/// predictions of the same belief (in one process), or the estimator's own made ahead
/// ([`crate::Stepper::predict`]), each indexed by particle.
#[derive(Clone, Copy)]
pub(crate) enum PoseSource<'a> {
    Computed,
    Planner(&'a [Predicted]),
    Ahead(&'a [Ahead]),
}

/// One agent's EKF step under every particle: what is the same for all of them.
struct AgentTick<'a> {
    cfg: &'a FilterConfig,
    turn_rad: f64,
    z: Option<f64>,
    theta_x: &'a [f64],
    theta_y: &'a [f64],
    source: PoseSource<'a>,
    cross: &'a [CrossTerm],
}

/// [eq:EKFprior] for one particle: μ̄, Σ̄ and, where it came from elsewhere, the
/// geometry from μ̄ to θ.
struct Prior {
    mu_bar: Pose,
    sigma_bar: Matrix3<f64>,
    geometry: Option<Geometry>,
    /// Taken from the planner's predictions or made ahead.
    shared: bool,
}

impl AgentTick<'_> {
    /// EKF predict and correct under every particle; adds each particle's log
    /// predictive likelihood to `loglik`; returns how many predictions were shared.
    ///
    /// Systematic resampling leaves the copies of a particle next to each other, and
    /// the update is a pure function of (θ, μ, Σ) and the tick's input, so copies stay
    /// bit-identical forever. A particle whose inputs equal its predecessor's takes the
    /// predecessor's result instead of recomputing it: exact, and most particles are
    /// copies once the filter has resampled a few times.
    fn step<C: Cells>(&self, agent: &mut C, loglik: &mut [f64]) -> u64 {
        let n_p = loglik.len();
        let mut used = 0;
        // (θx, θy, μ, Σ upper triangle) of the previous particle, and its result.
        let mut prev_in = [f64::NAN; 2 + AGENT_BLOCKS];
        let mut prev_out = [0.0; AGENT_BLOCKS];
        let mut prev_ll = 0.0;
        // The next of the planner's predictions not yet passed (ascending particles).
        let mut next = 0;
        let weighs = self.z.is_some() || !self.cross.is_empty();
        for (k, ll) in loglik.iter_mut().enumerate() {
            let input = particle_input(self.theta_x, self.theta_y, |i| agent.get(i), n_p, k);
            if input != prev_in {
                let (mu, sigma) = unpack_agent(input[2..].try_into().expect("nine agent values"));
                let prior = self.predict(k, &input, &mu, &sigma, &mut next);
                used += u64::from(prior.shared);
                let (mu_new, sigma_new, l) = self.correct(&prior, &Vector2::new(input[0], input[1]));
                prev_out = pack_agent(&mu_new, &sigma_new);
                prev_ll = l;
                prev_in = input;
            }
            if weighs {
                *ll += prev_ll;
            }
            for (c, v) in prev_out.into_iter().enumerate() {
                agent.set(c * n_p + k, v);
            }
        }
        used
    }

    /// [eq:EKFprior] μ̄ = f(μ, u), Σ̄ = F Σ Fᵀ + P for particle `k`: the position, F and
    /// Σ̄ do not depend on the bank angle, only μ̄'s heading does, so they come from the
    /// planner's prediction of this particle where it was made from exactly `input`
    /// (bits: `==` would take −0 for +0), or their `sin_cos` and `atan2` from the
    /// estimator's made ahead.
    fn predict(
        &self,
        k: usize,
        input: &[f64; 2 + AGENT_BLOCKS],
        mu: &Pose,
        sigma: &Matrix3<f64>,
        next: &mut usize,
    ) -> Prior {
        match self.source {
            PoseSource::Planner(shared) => {
                while *next < shared.len() && shared[*next].k < k {
                    *next += 1;
                }
                let planned = shared.get(*next).filter(|p| {
                    p.k == k && p.input.iter().zip(input).all(|(a, b)| a.to_bits() == b.to_bits())
                });
                if let Some(p) = planned {
                    return Prior {
                        mu_bar: Pose::new(p.mu_bar_xy[0], p.mu_bar_xy[1], mu.z + self.turn_rad),
                        sigma_bar: p.sigma_bar,
                        geometry: Some(p.geometry),
                        shared: true,
                    };
                }
                self.compute(mu, sigma, None, &Vector2::new(input[0], input[1]))
            }
            PoseSource::Ahead(ahead) => {
                self.compute(mu, sigma, ahead.get(k), &Vector2::new(input[0], input[1]))
            }
            PoseSource::Computed => self.compute(mu, sigma, None, &Vector2::new(input[0], input[1])),
        }
    }

    /// `f_and_jacobian` and Σ̄, the `sin_cos` and the bearing made ahead where they were.
    fn compute(&self, mu: &Pose, sigma: &Matrix3<f64>, ahead: Option<&Ahead>, theta: &Vector2<f64>) -> Prior {
        let cfg = self.cfg;
        let step = ahead.map_or_else(|| cfg.motion.step(mu.z), |a| a.step);
        let (mu_bar, f_x) = cfg.motion.f_and_jacobian_from(mu, self.turn_rad, step);
        let geometry = ahead.map(|a| {
            cfg.sensor
                .geometry_with(mu_bar.x, mu_bar.y, theta, |_, _| a.bearing_rad)
        });
        Prior {
            sigma_bar: cfg.motion.predict_cov(&f_x, sigma, &cfg.process_noise),
            mu_bar,
            geometry,
            shared: ahead.is_some(),
        }
    }

    /// [eq:EKFposterior] with this emitter's sample (the linearized update, or the
    /// sigma-point one where configured), then the cross terms; (μ, Σ) and the
    /// log-likelihood of what was measured.
    fn correct(&self, prior: &Prior, theta: &Vector2<f64>) -> (Pose, Matrix3<f64>, f64) {
        let cfg = self.cfg;
        let (mut mu, mut sigma, ll) = match self.z {
            None => (prior.mu_bar, prior.sigma_bar, 0.0),
            Some(z) => {
                let unscented = cfg
                    .unscented
                    .as_ref()
                    .and_then(|u| u.correct(&cfg.sensor, &prior.mu_bar, &prior.sigma_bar, theta, z));
                let c = unscented.unwrap_or_else(|| {
                    let (mu_tilde, h_x) = match prior.geometry {
                        // What `h_and_jacobian` computes after its geometry.
                        Some(g) => {
                            let phi = cfg.sensor.off_boresight(&g, prior.mu_bar.z);
                            let h = cfg.sensor.h_from(&g, phi);
                            (h, cfg.sensor.jacobian_from(&g, phi, h))
                        }
                        None => cfg.sensor.h_and_jacobian(&prior.mu_bar, theta),
                    };
                    ekf_correct(
                        &prior.mu_bar,
                        &prior.sigma_bar,
                        mu_tilde,
                        &h_x,
                        cfg.sensor.noise_var(),
                        z,
                    )
                });
                (c.mu, c.sigma, c.loglik)
            }
        };
        if self.cross.is_empty() {
            return (mu, sigma, ll);
        }
        let cross_ll = cross::apply(&mut mu, &mut sigma, self.cross);
        (mu, sigma, if self.z.is_some() { ll + cross_ll } else { cross_ll })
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
