//! Algorithm 1 of the paper as written: for every joint action, for every agent, for
//! every particle, a full EKF prediction and measurement prediction; then μ̂ and Σ̂
//! by [eq:gaussian_approx] in their centred form and log|Σ̂| by LU. Slow on purpose:
//! it is the definition the fast evaluator is tested against.

use crate::{PlannerConfig, joint_action};
use nalgebra::DMatrix;
use swarmloc_common::BeliefView;

pub(crate) fn score_all(cfg: &PlannerConfig, belief: &BeliefView<'_>, n_joint: u64) -> Vec<f64> {
    let (n_p, n_v) = (belief.layout.n_particles, belief.layout.n_agents);
    let w = belief.weights();
    let r = cfg.sensor.noise_var();
    let mut m = vec![0.0; n_v * n_p];
    let mut s = vec![0.0; n_v * n_p];
    (0..n_joint)
        .map(|j| {
            let a = joint_action(j, cfg.actions.len(), n_v);
            for i in 0..n_v {
                let u = cfg.actions[a[i]];
                for k in 0..n_p {
                    let mu = belief.mu(i, k);
                    let sigma = belief.sigma(i, k);
                    // [eq:EKFprior]
                    let mu_bar = cfg.motion.f(&mu, u);
                    let f_x = cfg.motion.jacobian(&mu);
                    let sigma_bar = f_x * sigma * f_x.transpose() + cfg.process_noise;
                    // μ̃ = h(μ̄, θ), Σ̃ = H Σ̄ Hᵀ + R
                    let (mu_tilde, h_x) = cfg.sensor.h_and_jacobian(&mu_bar, &belief.theta(k));
                    m[i * n_p + k] = mu_tilde;
                    s[i * n_p + k] = (h_x * sigma_bar * h_x.transpose()).x + r;
                }
            }
            gaussian_objective(w, &m, &s, n_v)
        })
        .collect()
}

/// The objective of `d` predicted measurements, `m[i·n_p + k]` and `s[i·n_p + k]` the
/// mean and variance of measurement i under particle k: μ̂ and Σ̂ by
/// [eq:gaussian_approx] in their centred form, then log|Σ̂| by LU minus the weighted
/// sum of log s [eq:optimization_approx]; −∞ where Σ̂ is not positive.
pub(crate) fn gaussian_objective(w: &[f64], m: &[f64], s: &[f64], d: usize) -> f64 {
    let n_p = w.len();
    let mu_hat: Vec<f64> = (0..d)
        .map(|i| (0..n_p).map(|k| w[k] * m[i * n_p + k]).sum())
        .collect();
    let sigma_hat = DMatrix::from_fn(d, d, |i, jj| {
        if i == jj {
            (0..n_p)
                .map(|k| w[k] * (s[i * n_p + k] + m[i * n_p + k].powi(2)))
                .sum::<f64>()
                - mu_hat[i].powi(2)
        } else {
            (0..n_p)
                .map(|k| w[k] * (m[i * n_p + k] - mu_hat[i]) * (m[jj * n_p + k] - mu_hat[jj]))
                .sum()
        }
    });
    let cond: f64 = (0..n_p)
        .map(|k| w[k] * (0..d).map(|i| s[i * n_p + k].ln()).sum::<f64>())
        .sum();
    let det = sigma_hat.determinant();
    if det > 0.0 {
        det.ln() - cond
    } else {
        f64::NEG_INFINITY
    }
}
