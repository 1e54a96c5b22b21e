//! Algorithm 1 of the paper as written: for every joint action, for every emitter in
//! the objective, agent and particle, a full EKF prediction and measurement
//! prediction; then per emitter μ̂ and Σ̂ by [eq:gaussian_approx] in their centred form
//! and log|Σ̂| by LU; and with several emitters, per agent the coupling of its
//! measurements through its pose (`joint.rs`) from the same predictions. Slow on
//! purpose: it is the definition the fast evaluator is tested against.

use crate::{PlannerConfig, joint_action};
use nalgebra::{DMatrix, Matrix3, RowVector3};
use swarmloc_common::BeliefView;
use swarmloc_common::scenario::EmitterObjective;

/// One emitter's predictions for one joint action: per agent i and particle k (at
/// [i·n_p + k]) the mean m and variance s of the measurement, the Jacobian H wrt the
/// pose and the predicted pose covariance Σ̄.
struct EmitterPrediction {
    m: Vec<f64>,
    s: Vec<f64>,
    h: Vec<RowVector3<f64>>,
    sigma_bar: Vec<Matrix3<f64>>,
}

/// Emitter `e`'s predictions (`belief` its own) for the joint action `a`.
fn predict(cfg: &PlannerConfig, belief: &BeliefView<'_>, e: usize, a: &[usize]) -> EmitterPrediction {
    let (n_p, n_v) = (belief.layout.n_particles, belief.layout.n_agents);
    let r = cfg.sensor.noise_var();
    let walk_var = cfg.emitters.get(e).map_or(0.0, |em| em.walk_var_m2);
    let mut out = EmitterPrediction {
        m: vec![0.0; n_v * n_p],
        s: vec![0.0; n_v * n_p],
        h: vec![RowVector3::zeros(); n_v * n_p],
        sigma_bar: vec![Matrix3::zeros(); n_v * n_p],
    };
    for (i, &ai) in a.iter().enumerate().take(n_v) {
        let u = cfg.actions[ai];
        for k in 0..n_p {
            let mu = belief.mu(i, k);
            let sigma = belief.sigma(i, k);
            // [eq:EKFprior]
            let mu_bar = cfg.motion.f(&mu, u);
            let f_x = cfg.motion.jacobian(&mu);
            let sigma_bar = f_x * sigma * f_x.transpose() + cfg.process_noise;
            // μ̃ = h(μ̄, θ), Σ̃ = H Σ̄ Hᵀ + R, and a moving emitter's walk:
            // + |∂h/∂θ|² (σ dt)², ∂h/∂θ = −∂h/∂(x, y)
            let (mu_tilde, h_x) = cfg.sensor.h_and_jacobian(&mu_bar, &belief.theta(k));
            let walk = walk_var * (h_x[0] * h_x[0] + h_x[1] * h_x[1]);
            out.m[i * n_p + k] = mu_tilde;
            out.s[i * n_p + k] = (h_x * sigma_bar * h_x.transpose()).x + r + walk;
            out.h[i * n_p + k] = h_x;
            out.sigma_bar[i * n_p + k] = sigma_bar;
        }
    }
    out
}

/// The score of every joint action, with the emitters `entering` in the objective.
pub(crate) fn score_all(
    cfg: &PlannerConfig,
    belief: &BeliefView<'_>,
    n_joint: u64,
    entering: &[usize],
) -> Vec<f64> {
    let n_v = belief.layout.n_agents;
    let joint = cfg.objective == EmitterObjective::Joint && entering.len() > 1;
    let views: Vec<BeliefView<'_>> = entering.iter().map(|&e| belief.emitter(e)).collect();
    (0..n_joint)
        .map(|j| {
            let a = joint_action(j, cfg.actions.len(), n_v);
            let preds: Vec<EmitterPrediction> = entering
                .iter()
                .zip(&views)
                .map(|(&e, v)| predict(cfg, v, e, &a))
                .collect();
            let per_emitter: f64 = views
                .iter()
                .zip(&preds)
                .map(|(v, p)| gaussian_objective(v.weights(), &p.m, &p.s, n_v))
                .sum();
            let corr: f64 = if joint {
                (0..n_v).map(|i| correction(&views, &preds, i)).sum()
            } else {
                0.0
            };
            per_emitter + corr
        })
        .collect()
}

/// Agent i's corr_i: log|R̂_i| − log|R̄_i| over the emitters of `views`, each from its
/// definition (`joint.rs`); 0 when either is not positive definite.
fn correction(views: &[BeliefView<'_>], preds: &[EmitterPrediction], i: usize) -> f64 {
    let k = views.len();
    let n_p = views[0].layout.n_particles;
    let mean = |e: usize, f: &dyn Fn(usize) -> f64| -> f64 {
        let w = views[e].weights();
        (0..n_p).map(|kk| w[kk] * f(i * n_p + kk)).sum()
    };
    let mu_hat: Vec<f64> = (0..k).map(|e| mean(e, &|x| preds[e].m[x])).collect();
    // Σ̂_ii = Σ w (s + (m − μ̂)²), the conditional variance Σ w s
    let var: Vec<f64> = (0..k)
        .map(|e| mean(e, &|x| preds[e].s[x] + (preds[e].m[x] - mu_hat[e]).powi(2)))
        .collect();
    let cond: Vec<f64> = (0..k).map(|e| mean(e, &|x| preds[e].s[x])).collect();
    let h_bar: Vec<RowVector3<f64>> = (0..k)
        .map(|e| {
            let w = views[e].weights();
            (0..n_p).fold(RowVector3::zeros(), |acc, kk| {
                acc + preds[e].h[i * n_p + kk] * w[kk]
            })
        })
        .collect();
    let p_bar: Vec<Matrix3<f64>> = (0..k)
        .map(|e| {
            let w = views[e].weights();
            (0..n_p).fold(Matrix3::zeros(), |acc, kk| {
                acc + preds[e].sigma_bar[i * n_p + kk] * w[kk]
            })
        })
        .collect();
    let coupling = |e: usize, f: usize| (h_bar[e] * ((p_bar[e] + p_bar[f]) / 2.0) * h_bar[f].transpose()).x;
    let corr_matrix = |d: &[f64]| {
        DMatrix::from_fn(k, k, |e, f| {
            if e == f {
                1.0
            } else {
                coupling(e, f) / (d[e] * d[f]).sqrt()
            }
        })
    };
    let (r_hat, r_bar) = (corr_matrix(&var), corr_matrix(&cond));
    let pd = |m: &DMatrix<f64>| m.iter().all(|v| v.is_finite()) && m.clone().cholesky().is_some();
    if pd(&r_hat) && pd(&r_bar) {
        r_hat.determinant().ln() - r_bar.determinant().ln()
    } else {
        0.0
    }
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
