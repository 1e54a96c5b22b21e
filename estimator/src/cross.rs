//! The coupling between emitters: each emitter's SNRs also localize the aircraft, so
//! every emitter's particle set takes the other emitters' samples too, as measurements
//! of the aircraft's pose with the other emitter's position marginalized
//! (docs/emitters.md, "The factorization").
//!
//! Emitter e's filter holds, per particle, θ_e and every agent's EKF. A sample z of
//! agent i from emitter f ≠ e enters it as a linearized pseudo-measurement of the pose,
//! made once per tick from belief t − 1 and the same for every particle:
//!
//!   z ≈ h(x̄, θ̂_f) + H_x (x − x̄) + v,  v ~ N(0, R + H_θ C_f H_θᵀ),
//!
//! with x̄ = f(x̂_i, u_i) the agent's predicted mixture mean in emitter e's belief,
//! θ̂_f and C_f the mean and covariance of emitter f's particles (plus one tick of its
//! random walk), and H_x, H_θ the Jacobians of h there. Each particle's EKF then takes
//! it as a linear Kalman update after its own emitter's, and its weight the
//! pseudo-measurement's likelihood. Each filter counts every agent's odometry once and
//! every sample once; what it does not represent is the correlation between the
//! agent's pose and emitter f's position, for which the marginal C_f stands in (so a
//! badly localized emitter f tells emitter e's filter little: its C_f is wide).

use crate::{Correction, FilterConfig, ekf_correct};
use nalgebra::{Matrix2, RowVector3, Vector2};
use swarmloc_common::{BeliefView, Pose};

/// One pseudo-measurement of one agent's pose from another emitter's sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossTerm {
    pub agent: usize,
    /// The linearization point x̄ and h(x̄, θ̂_f), H_x there.
    pub x_bar: Pose,
    pub h0: f64,
    pub h_x: RowVector3<f64>,
    /// R + H_θ C_f H_θᵀ.
    pub r: f64,
    pub z: f64,
}

impl CrossTerm {
    /// The linear update of one particle's EKF N(μ, Σ) (Joseph form, as
    /// [`ekf_correct`]), with the log-likelihood of `z`.
    #[inline]
    pub fn correct(&self, mu: &Pose, sigma: &nalgebra::Matrix3<f64>) -> Correction {
        let mu_tilde = self.h0 + (self.h_x * (mu - self.x_bar)).x;
        ekf_correct(mu, sigma, mu_tilde, &self.h_x, self.r, self.z)
    }
}

/// Applies `terms` (one agent's, in order) to N(μ, Σ) and returns the sum of their
/// log-likelihoods; what the filter's update and the move step's rerun both call.
#[inline]
pub(crate) fn apply(mu: &mut Pose, sigma: &mut nalgebra::Matrix3<f64>, terms: &[CrossTerm]) -> f64 {
    let mut ll = 0.0;
    for t in terms {
        let c = t.correct(mu, sigma);
        (*mu, *sigma) = (c.mu, c.sigma);
        ll += c.loglik;
    }
    ll
}

/// The moments of one emitter's particles the other emitters' filters use.
#[derive(Debug, Clone, Copy)]
struct Marginal {
    mean: Vector2<f64>,
    cov: Matrix2<f64>,
}

/// Every emitter filter's cross terms for this tick, from belief t − 1 (`prev`, every
/// emitter), the applied `controls` and the `samples` (agent-major, `i · K + f`):
/// `out[e]` holds emitter e's, by agent then by emitter f. Nothing with one emitter.
pub fn cross_terms(
    cfgs: &[FilterConfig],
    prev: &BeliefView<'_>,
    controls: &[f64],
    samples: &[Option<f64>],
    out: &mut [Vec<CrossTerm>],
) {
    let (n_e, n_v) = (prev.layout.n_emitters, prev.layout.n_agents);
    for terms in out.iter_mut() {
        terms.clear();
    }
    if n_e < 2 {
        return;
    }
    let marginals: Vec<Marginal> = prev
        .emitters()
        .zip(cfgs)
        .map(|(b, cfg)| {
            let walk = cfg.walk_sigma_m * cfg.walk_sigma_m;
            Marginal {
                mean: b.target_mean(),
                cov: b.target_cov() + Matrix2::identity() * walk,
            }
        })
        .collect();
    for (e, (terms, cfg)) in out.iter_mut().zip(cfgs).enumerate() {
        let belief = prev.emitter(e);
        let (motion, sensor) = (&cfg.motion, &cfg.sensor);
        for i in 0..n_v {
            let heard = (0..n_e).filter(|&f| f != e).filter_map(|f| {
                let z = samples[i * n_e + f].filter(|z| z.is_finite())?;
                Some((f, z))
            });
            let mut heard = heard.peekable();
            if heard.peek().is_none() {
                continue;
            }
            let u = if controls[i].is_finite() { controls[i] } else { 0.0 };
            let x_bar = motion.f_and_jacobian(&belief.agent_mean(i), motion.turn_rad(u)).0;
            for (f, z) in heard {
                let m = &marginals[f];
                let (h0, h_x) = sensor.h_and_jacobian(&x_bar, &m.mean);
                // h depends on θ and the position through θ − (x, y) only: H_θ = −H_xy.
                let h_theta = Vector2::new(-h_x[0], -h_x[1]);
                let r = sensor.noise_var() + h_theta.dot(&(m.cov * h_theta));
                if !(r.is_finite() && h0.is_finite() && h_x.iter().all(|v| v.is_finite())) {
                    continue;
                }
                terms.push(CrossTerm {
                    agent: i,
                    x_bar,
                    h0,
                    h_x,
                    r,
                    z,
                });
            }
        }
    }
}

/// The terms of agent `i` in one emitter's `terms` (sorted by agent).
#[inline]
pub(crate) fn of_agent(terms: &[CrossTerm], i: usize) -> &[CrossTerm] {
    let from = terms.partition_point(|t| t.agent < i);
    let to = terms.partition_point(|t| t.agent <= i);
    &terms[from..to]
}
