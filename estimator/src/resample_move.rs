//! The resample-move step of the `lookahead` method (Gilks & Berzuini 2001, "Following
//! a moving target — Monte Carlo inference for dynamic Bayesian models", JRSS B 63):
//! after resampling, each particle's θ takes one Metropolis–Hastings step whose target
//! is the posterior p(θ | z_{1:t}) ∝ p(θ) · L(θ), L the likelihood of the whole
//! measurement history.
//!
//! Why it is exact here. In this filter a particle's agent EKFs are a deterministic
//! function of its θ and the inputs (the applied bank angles and the SNRs), from the
//! common start: no agent state is sampled. So L(θ) = ∏_t ∏_i N(z_ti; μ̃_ti(θ), Σ̃_ti(θ)),
//! the product of the predictive likelihoods the filter already computes, and the
//! particle's (θ, EKFs) is a function of θ alone. The filter keeps, per particle, the
//! running sum of its log-likelihoods (`cum_loglik`, carried through resampling like
//! every block), so L(θ) of the current particle is known; for a proposal θ′ the EKF
//! bank is run again from tick 0 over the stored inputs ([`History::rerun`]), which
//! gives L(θ′) and, if the move is accepted, the EKF states that replace the
//! particle's. Cost: O(t · n_v) EKF steps per proposal, so the move runs only when the
//! distinct hypotheses fall below `lookahead.move_below` of the particles.
//!
//! The kernel, per particle k (each a π-invariant MH kernel, so their composition is):
//! every fourth particle (k mod 4 = 3) proposes θ′ from the uniform prior over the
//! region (an independence sampler: acceptance L(θ′)/L(θ)), which lets a collapsed set
//! find a mode far from where it collapsed; the others propose a Gaussian random walk
//! θ′ = θ + Lε with LLᵀ = (2.38²/2)·Ĉ + ρ²I (Ĉ the particles' θ covariance before the
//! move, the classic scale for d = 2; ρ = [`RW_FLOOR_M`] keeps it moving once the set
//! has collapsed onto one point), accepted with min(1, L(θ′)/L(θ)), θ′ outside the
//! region rejected (the prior is 0 there). Each particle draws exactly three uniforms
//! from the estimator's stream, in particle order, whatever happens.

use crate::cross::{self, CrossTerm};
use crate::{FilterConfig, LN_2PI, MoveStateError, ekf_correct};
use nalgebra::{Matrix2, Matrix3, Vector2};
use rand::{Rng, RngExt};
use swarmloc_common::belief::{AGENT_BLOCKS, TARGET_BLOCKS, pack_agent, unpack_agent};
use swarmloc_common::scenario::EmitterPrior;
use swarmloc_common::{MotionModel, Pose, SensorModel};

/// The floor (m) under the random walk's step, per axis.
pub const RW_FLOOR_M: f64 = 0.25;

/// Every fourth particle proposes from the prior.
const PRIOR_PROPOSAL_EVERY: usize = 4;

/// The inputs the filter consumed, tick by tick, and what the rerun needs.
#[derive(Debug, Clone)]
pub(crate) struct History {
    n_v: usize,
    /// Heading change per (tick, agent), as the filter predicted with it.
    turns: Vec<f64>,
    /// SNR per (tick, agent); NaN where the agent only predicted.
    z: Vec<f64>,
    /// The cross terms of every tick (other emitters' samples, `cross.rs`), by tick
    /// then agent, and where each tick's start in it.
    cross: Vec<CrossTerm>,
    cross_from: Vec<usize>,
    /// How many likelihood factors the history holds: the samples of `z` that are
    /// not NaN and the cross terms.
    samples: usize,
    /// Every agent's EKF at tick 0 (μ, Σ upper triangle), common to all particles.
    initial: Vec<[f64; AGENT_BLOCKS]>,
    /// While every EKF is θ-independent ([`Static`]): the predicted poses the rerun
    /// measures from, and the states at the end.
    fixed: Option<Static>,
    /// Scratch: every agent's state during a rerun.
    pub(crate) state: Vec<[f64; AGENT_BLOCKS]>,
    /// Scratch: the factors of a θ-independent rerun, per (tick, agent).
    terms: Vec<f64>,
    /// Per particle: Σ_t log p(z_t | z_{1:t−1}, θ_k), the log of L(θ_k).
    pub(crate) cum_loglik: Vec<f64>,
    pub(crate) cum_scratch: Vec<f64>,
    /// Moves run and proposals accepted so far.
    pub(crate) moves: u64,
    pub(crate) accepted: u64,
}

/// The EKF bank when it does not depend on θ: with Σ0 = 0 and P = 0 (the move at
/// motion noise 0) every Σ̄ is +0, so Σ̃ = HΣ̄Hᵀ + R is R exactly and the gain is ±0:
/// every EKF only dead-reckons, and a rerun for any θ is the sum of
/// log N(z; h(μ̄_t, θ), R) over these stored μ̄_t, bit for bit what the full EKF
/// arithmetic gives (`rerun_full`; tested). Kept only while that holds exactly: every
/// Σ̄ all +0 (checked bit by bit each tick) and no μ̄ component ±0, where adding the
/// ±0 correction could flip a sign.
#[derive(Debug, Clone)]
struct Static {
    /// μ̄ per (tick, agent), as the filter predicted it.
    mu_bar: Vec<[f64; 3]>,
    /// Every agent's state after the last tick.
    last: Vec<[f64; AGENT_BLOCKS]>,
}

/// The running sum of a rerun's log-likelihood factors, in the filter's order, and the
/// early rejection test ([`History::rerun`]).
struct Tally {
    c_max: f64,
    to_come: f64,
    magnitude: f64,
    total: f64,
    tick: f64,
    reject: Option<(f64, f64)>,
}

impl Tally {
    fn new(r: f64, samples: usize, reject: Option<(f64, f64)>) -> Self {
        Self {
            c_max: -0.5 * (LN_2PI + r.ln()),
            to_come: samples as f64,
            magnitude: 0.0,
            total: 0.0,
            tick: 0.0,
            reject,
        }
    }

    /// Adds one factor; `false` once the MH test is sure to reject.
    #[inline]
    fn add(&mut self, loglik: f64) -> bool {
        self.add_factors(loglik, 1)
    }

    /// Adds the sum `loglik` of `n` factors (each at most c); `false` once the MH test
    /// is sure to reject.
    #[inline]
    fn add_factors(&mut self, loglik: f64, n: usize) -> bool {
        self.tick += loglik;
        self.magnitude += loglik.abs();
        self.to_come -= n as f64;
        // After every sample: the bound on the final sum (the partial sum in the
        // filter's order is only needed at the end).
        if let Some((base, log_u)) = self.reject {
            let bound = self.total + self.tick + self.c_max * self.to_come;
            let margin =
                1e-9 * (1.0 + self.magnitude + (self.c_max * self.to_come).abs() + base.abs() + log_u.abs());
            // Not above ln u (a NaN included): the full test would reject.
            if (bound + margin - base).partial_cmp(&log_u) != Some(std::cmp::Ordering::Greater) {
                return false;
            }
        }
        true
    }

    /// Ends a tick.
    #[inline]
    fn end_tick(&mut self) {
        self.total += self.tick;
        self.tick = 0.0;
    }
}

/// Whether every value is +0.0 (the bits of zero, not −0).
fn all_plus_zero(v: &[f64]) -> bool {
    v.iter().all(|x| x.to_bits() == 0)
}

/// The move step's state after a tick: with the belief and the stream, all a filter
/// restarted from a checkpoint needs to go on bit for bit (the reruns' scratch aside).
#[derive(Debug, Clone, PartialEq)]
pub struct MoveState {
    /// Every agent's EKF at tick 0 (μ, Σ upper triangle), where every rerun starts.
    pub initial: Vec<[f64; AGENT_BLOCKS]>,
    /// Heading change per (tick, agent).
    pub turns: Vec<f64>,
    /// SNR per (tick, agent); NaN where the agent only predicted.
    pub z: Vec<f64>,
    /// The cross terms of every tick, by tick then agent, and where each tick's start
    /// (empty with one emitter).
    pub cross: Vec<CrossTerm>,
    pub cross_from: Vec<usize>,
    /// While the EKF bank is θ-independent: what the reruns take from it.
    pub fixed: Option<FixedBank>,
    /// Per particle: log L(θ_k) so far.
    pub cum_loglik: Vec<f64>,
    /// Moves run and proposals accepted so far.
    pub moves: u64,
    pub accepted: u64,
}

/// A θ-independent EKF bank's part of [`MoveState`].
#[derive(Debug, Clone, PartialEq)]
pub struct FixedBank {
    /// μ̄ per (tick, agent).
    pub mu_bar: Vec<[f64; 3]>,
    /// Every agent's state after the last tick.
    pub last: Vec<[f64; AGENT_BLOCKS]>,
}

impl History {
    /// The state to checkpoint.
    pub(crate) fn state(&self) -> MoveState {
        MoveState {
            initial: self.initial.clone(),
            turns: self.turns.clone(),
            z: self.z.clone(),
            cross: self.cross.clone(),
            cross_from: self.cross_from.clone(),
            fixed: self.fixed.as_ref().map(|f| FixedBank {
                mu_bar: f.mu_bar.clone(),
                last: f.last.clone(),
            }),
            cum_loglik: self.cum_loglik.clone(),
            moves: self.moves,
            accepted: self.accepted,
        }
    }

    /// The history of a checkpointed `state` for `n_p` particles and `n_v` agents; why
    /// not if its parts do not fit together.
    pub(crate) fn from_state(n_p: usize, n_v: usize, s: MoveState) -> Result<Self, MoveStateError> {
        let ticks_ok = n_v > 0 && s.turns.len() == s.z.len() && s.turns.len().is_multiple_of(n_v);
        let fixed_ok = s
            .fixed
            .as_ref()
            .is_none_or(|f| f.mu_bar.len() == s.turns.len() && f.last.len() == n_v);
        if s.initial.len() != n_v || !ticks_ok || !fixed_ok || s.cum_loglik.len() != n_p {
            return Err(MoveStateError::Shape {
                agents: s.initial.len(),
                inputs: s.turns.len(),
                particles: s.cum_loglik.len(),
                want_agents: n_v,
                want_particles: n_p,
            });
        }
        let cross_ok = s.cross_from.len() == s.turns.len() / n_v
            && s.cross_from.windows(2).all(|w| w[0] <= w[1])
            && s.cross_from.last().is_none_or(|&f| f <= s.cross.len())
            && s.cross.iter().all(|t| t.agent < n_v);
        if !(cross_ok || s.cross.is_empty() && s.cross_from.is_empty()) {
            return Err(MoveStateError::Shape {
                agents: s.initial.len(),
                inputs: s.turns.len(),
                particles: s.cum_loglik.len(),
                want_agents: n_v,
                want_particles: n_p,
            });
        }
        let cross_from = if s.cross.is_empty() && s.cross_from.is_empty() {
            vec![0; s.turns.len() / n_v]
        } else {
            s.cross_from
        };
        Ok(Self {
            n_v,
            samples: s.z.iter().filter(|z| !z.is_nan()).count() + s.cross.len(),
            cross: s.cross,
            cross_from,
            fixed: s.fixed.map(|f| Static {
                mu_bar: f.mu_bar,
                last: f.last,
            }),
            state: s.initial.clone(),
            terms: Vec::new(),
            initial: s.initial,
            turns: s.turns,
            z: s.z,
            cum_loglik: s.cum_loglik,
            cum_scratch: vec![0.0; n_p],
            moves: s.moves,
            accepted: s.accepted,
        })
    }

    pub(crate) fn new(n_p: usize, initial: Vec<[f64; AGENT_BLOCKS]>, process_noise: &Matrix3<f64>) -> Self {
        let n_v = initial.len();
        let fixed = (all_plus_zero(process_noise.as_slice())
            && initial.iter().all(|st| all_plus_zero(&st[3..])))
        .then(|| Static {
            mu_bar: Vec::new(),
            last: initial.clone(),
        });
        Self {
            n_v,
            turns: Vec::new(),
            z: Vec::new(),
            cross: Vec::new(),
            cross_from: Vec::new(),
            samples: 0,
            fixed,
            state: initial.clone(),
            terms: Vec::new(),
            initial,
            cum_loglik: vec![0.0; n_p],
            cum_scratch: vec![0.0; n_p],
            moves: 0,
            accepted: 0,
        }
    }

    /// Appends one tick's inputs (`z[i]` NaN where agent i only predicted, and the
    /// cross terms) and adds each particle's log-likelihood of the tick. Cross terms
    /// end the θ-independent shortcut ([`Static`]): the full rerun applies them.
    pub(crate) fn push(
        &mut self,
        motion: &MotionModel,
        process_noise: &Matrix3<f64>,
        turns: impl Iterator<Item = f64>,
        z: impl Iterator<Item = f64>,
        cross: &[CrossTerm],
        loglik: &[f64],
    ) {
        let from = self.turns.len();
        self.turns.extend(turns);
        self.z.extend(z);
        self.samples += self.z[from..].iter().filter(|z| !z.is_nan()).count() + cross.len();
        self.cross_from.push(self.cross.len());
        self.cross.extend_from_slice(cross);
        if !cross.is_empty() {
            self.fixed = None;
        }
        for (c, l) in self.cum_loglik.iter_mut().zip(loglik) {
            *c += l;
        }
        if let Some(f) = &mut self.fixed {
            let mut still = true;
            for (st, &turn) in f.last.iter_mut().zip(&self.turns[from..]) {
                let (mu, sigma) = unpack_agent(st);
                let (mu_bar, f_x) = motion.f_and_jacobian(&mu, turn);
                let sigma_bar = motion.predict_cov(&f_x, &sigma, process_noise);
                still &= all_plus_zero(sigma_bar.as_slice()) && mu_bar.iter().all(|&v| v != 0.0);
                f.mu_bar.push([mu_bar.x, mu_bar.y, mu_bar.z]);
                *st = pack_agent(&mu_bar, &sigma_bar);
            }
            if !still {
                self.fixed = None;
            }
        }
    }

    /// Carries `cum_loglik` through a resampling with these ancestors.
    pub(crate) fn resample(&mut self, ancestors: &[usize]) {
        for (d, &a) in self.cum_scratch.iter_mut().zip(ancestors) {
            *d = self.cum_loglik[a];
        }
        std::mem::swap(&mut self.cum_loglik, &mut self.cum_scratch);
    }

    /// Runs every agent's EKF for target `theta` from tick 0 over the stored inputs,
    /// with the filter's arithmetic in the filter's order (so a particle's own θ gives
    /// its stored states and log-likelihood bit for bit); returns log L(θ), the states
    /// left in `self.state`. While the EKFs do not depend on θ ([`Static`]) only the
    /// measurement terms are computed, with the same bits.
    ///
    /// With `reject = Some((base, log_u))` it stops early, returning `None`, once
    /// log L(θ) − base ≤ log_u is certain, i.e. once the MH test would reject: each
    /// factor's log is at most c = −½ ln(2πR) (as Σ̃ ≥ R), so after any tick the final
    /// sum is at most the partial sum plus c per sample still to come (checked after
    /// every sample). With the default
    /// R = 2, c = −1.27: every sample still to come lowers the bound, so a proposal that
    /// falls behind is stopped long before its partial sum alone drops below `base`.
    /// Rounding: the computed final sum exceeds that real bound by at most a few units
    /// in the last place of the magnitudes involved (n sums of ≤ 4 · ticks terms, each
    /// rounded once), and the test keeps a margin of 1e-9 of those magnitudes, five
    /// orders above it, so a rerun stopped early is exactly one whose full result the
    /// test would have rejected: the decisions are those of full reruns.
    pub(crate) fn rerun(
        &mut self,
        cfg: &FilterConfig,
        theta: &Vector2<f64>,
        reject: Option<(f64, f64)>,
    ) -> Option<f64> {
        if self.fixed.is_some() {
            self.rerun_static(&cfg.sensor, theta, reject)
        } else {
            self.rerun_full(cfg, theta, reject)
        }
    }

    /// Whether the EKFs are θ-independent so far ([`Static`]).
    #[cfg(test)]
    pub(crate) fn is_static(&self) -> bool {
        self.fixed.is_some()
    }

    /// [`Self::rerun`] through the full EKF arithmetic.
    pub(crate) fn rerun_full(
        &mut self,
        cfg: &FilterConfig,
        theta: &Vector2<f64>,
        reject: Option<(f64, f64)>,
    ) -> Option<f64> {
        let (motion, sensor, process_noise) = (&cfg.motion, &cfg.sensor, &cfg.process_noise);
        let unscented = cfg.unscented.as_ref();
        let r = sensor.noise_var();
        let mut tally = Tally::new(r, self.samples, reject);
        self.state.copy_from_slice(&self.initial);
        let ticks = self
            .turns
            .chunks_exact(self.n_v)
            .zip(self.z.chunks_exact(self.n_v));
        for (t, (turns, zs)) in ticks.enumerate() {
            let to = self.cross_from.get(t + 1).copied().unwrap_or(self.cross.len());
            let tick_cross = &self.cross[self.cross_from.get(t).copied().unwrap_or(to)..to];
            for (i, ((st, &turn), &z)) in self.state.iter_mut().zip(turns).zip(zs).enumerate() {
                let (mu, sigma) = unpack_agent(st);
                let (mu_bar, f_x) = motion.f_and_jacobian(&mu, turn);
                let sigma_bar = motion.predict_cov(&f_x, &sigma, process_noise);
                let terms = cross::of_agent(tick_cross, i);
                if z.is_nan() && terms.is_empty() {
                    *st = pack_agent(&mu_bar, &sigma_bar);
                    continue;
                }
                let (mut mu, mut sigma, ll) = if z.is_nan() {
                    (mu_bar, sigma_bar, 0.0)
                } else {
                    let c = unscented
                        .and_then(|u| u.correct(sensor, &mu_bar, &sigma_bar, theta, z))
                        .unwrap_or_else(|| {
                            let (mu_tilde, h_x) = sensor.h_and_jacobian(&mu_bar, theta);
                            ekf_correct(&mu_bar, &sigma_bar, mu_tilde, &h_x, r, z)
                        });
                    (c.mu, c.sigma, c.loglik)
                };
                // The filter's order: its own sample, then the cross terms.
                let ll = if terms.is_empty() {
                    ll
                } else {
                    let cross_ll = cross::apply(&mut mu, &mut sigma, terms);
                    if z.is_nan() { cross_ll } else { ll + cross_ll }
                };
                *st = pack_agent(&mu, &sigma);
                let factors = terms.len() + usize::from(!z.is_nan());
                if !tally.add_factors(ll, factors) {
                    return None;
                }
            }
            tally.end_tick();
        }
        Some(tally.total)
    }

    /// [`Self::rerun`] while the EKFs are θ-independent: per sample h(μ̄, θ) and
    /// [`ekf_correct`]'s log-likelihood with Σ̃ = R, the same expression. The factors
    /// no longer depend on each other, so the early rejection takes them latest tick
    /// first (the agents closest to the target, the most informative: a hopeless
    /// proposal is stopped within a few samples instead of after most of the
    /// history, where the early, flat factors leave the bound loose), and a rerun
    /// that runs to the end adds them up in the filter's order, the result bit for bit.
    /// The bound is that of [`Tally`] with the partial sum over the factors taken so
    /// far, in any order: the same argument, the same margin.
    fn rerun_static(
        &mut self,
        sensor: &SensorModel,
        theta: &Vector2<f64>,
        reject: Option<(f64, f64)>,
    ) -> Option<f64> {
        let f = self.fixed.as_ref().expect("a θ-independent bank");
        let r = sensor.noise_var();
        let (ln_s, inv_s) = (r.ln(), 1.0 / r);
        let mut tally = Tally::new(r, self.samples, reject);
        self.terms.resize(self.z.len(), 0.0);
        for ((mu, &z), term) in f.mu_bar.iter().zip(&self.z).zip(self.terms.iter_mut()).rev() {
            if z.is_nan() {
                continue;
            }
            let innov = z - sensor.h(&Pose::new(mu[0], mu[1], mu[2]), theta);
            *term = -0.5 * (LN_2PI + ln_s + innov * innov * inv_s);
            if !tally.add(*term) {
                return None;
            }
        }
        self.state.copy_from_slice(&f.last);
        let mut total = 0.0;
        for (terms, zs) in self
            .terms
            .chunks_exact(self.n_v)
            .zip(self.z.chunks_exact(self.n_v))
        {
            let mut tick = 0.0;
            for (&term, z) in terms.iter().zip(zs) {
                if !z.is_nan() {
                    tick += term;
                }
            }
            total += tick;
        }
        Some(total)
    }
}

/// The number of particles whose θ differs from their predecessor's (resampled copies
/// sit next to each other).
pub fn distinct_hypotheses(theta_x: &[f64], theta_y: &[f64]) -> usize {
    (0..theta_x.len())
        .filter(|&k| k == 0 || theta_x[k] != theta_x[k - 1] || theta_y[k] != theta_y[k - 1])
        .count()
}

/// A standard normal pair from two uniforms (Box–Muller).
pub(crate) fn normal_pair(u1: f64, u2: f64) -> (f64, f64) {
    let r = (-2.0 * (1.0 - u1).ln()).sqrt();
    let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
    (r * c, r * s)
}

/// One MH move of every particle of `data` (the belief, equal weights after
/// resampling) under the emitter's `prior`: the independence proposals are drawn from
/// it, and a random-walk proposal is accepted with the prior's ratio too (1 inside a
/// uniform prior's box, 0 outside). Returns how many proposals were accepted.
pub(crate) fn move_particles<R: Rng + ?Sized>(
    hist: &mut History,
    data: &mut [f64],
    n_p: usize,
    cfg: &FilterConfig,
    prior: &EmitterPrior,
    rng: &mut R,
) -> u64 {
    let (target, agents) = data.split_at_mut(TARGET_BLOCKS * n_p);
    let (theta_x, rest) = target.split_at_mut(n_p);
    let theta_y = &mut rest[..n_p];
    // The θ covariance of the set (equal weights).
    let nf = n_p as f64;
    let mean = Vector2::new(theta_x.iter().sum::<f64>() / nf, theta_y.iter().sum::<f64>() / nf);
    let mut cov = Matrix2::zeros();
    for k in 0..n_p {
        let d = Vector2::new(theta_x[k], theta_y[k]) - mean;
        cov += d * d.transpose();
    }
    cov /= nf;
    let scale = 2.38 * 2.38 / 2.0;
    let step_cov = cov * scale + Matrix2::identity() * (RW_FLOOR_M * RW_FLOOR_M);
    let l = step_cov
        .cholesky()
        .map_or_else(|| Matrix2::identity() * RW_FLOOR_M, |c| c.l());
    let mut accepted = 0;
    for k in 0..n_p {
        let (u1, u2, u3) = (rng.random::<f64>(), rng.random::<f64>(), rng.random::<f64>());
        let theta = Vector2::new(theta_x[k], theta_y[k]);
        let from_prior = k % PRIOR_PROPOSAL_EVERY == PRIOR_PROPOSAL_EVERY - 1;
        let (proposal, log_prior_ratio) = match prior {
            EmitterPrior::Uniform(region) => {
                let proposal = if from_prior {
                    let (w, h) = (region.x_max_m - region.x_min_m, region.y_max_m - region.y_min_m);
                    Vector2::new(region.x_min_m + w * u1, region.y_min_m + h * u2)
                } else {
                    let (e1, e2) = normal_pair(u1, u2);
                    theta + l * Vector2::new(e1, e2)
                };
                let inside = (region.x_min_m..=region.x_max_m).contains(&proposal.x)
                    && (region.y_min_m..=region.y_max_m).contains(&proposal.y);
                if !inside {
                    continue;
                }
                (proposal, 0.0)
            }
            EmitterPrior::Gaussian { mean, sigma_m } => {
                let (e1, e2) = normal_pair(u1, u2);
                if from_prior {
                    // An independence proposal from the prior: the prior's ratio cancels.
                    (mean + Vector2::new(e1, e2) * *sigma_m, 0.0)
                } else {
                    let proposal = theta + l * Vector2::new(e1, e2);
                    (proposal, prior.log_density(&proposal) - prior.log_density(&theta))
                }
            }
        };
        // Accept with probability min(1, p(θ′)L(θ′)/p(θ)L(θ)): when ln u < log L(θ′) −
        // log L(θ) + log p(θ′)/p(θ) (a NaN is a rejection), decided early where the
        // rerun can tell.
        let (base, log_u) = (hist.cum_loglik[k], (1.0 - u3).ln() - log_prior_ratio);
        let Some(ll_new) = hist.rerun(cfg, &proposal, Some((base, log_u))) else {
            continue;
        };
        if log_u < ll_new - base {
            accepted += 1;
            theta_x[k] = proposal.x;
            theta_y[k] = proposal.y;
            hist.cum_loglik[k] = ll_new;
            for (a, st) in agents.chunks_exact_mut(AGENT_BLOCKS * n_p).zip(&hist.state) {
                for (c, &v) in st.iter().enumerate() {
                    a[c * n_p + k] = v;
                }
            }
        }
    }
    hist.moves += 1;
    hist.accepted += accepted;
    accepted
}
