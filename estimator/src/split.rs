//! Splitting the agents' Gaussians after a resampling (`lookahead`, `[lookahead]
//! split_keep = λ`; docs/lookahead.md, "Splitting the agents' Gaussians").
//!
//! Without it every particle's agent EKFs are a deterministic function of its θ, so
//! the filter represents each agent's pose, given θ, by one Gaussian. At 2–6 × P0 that
//! Gaussian is the limit on the agents' error even with θ known (BENCHMARKS.md, issue
//! 28): the pose posterior given θ is not Gaussian. After a resampling, the copies of
//! one particle all hold the same N(μ, Σ) per agent; the split replaces each by
//! N(μ + Lε, λΣ) with LLᵀ = (1 − λ)Σ and ε ~ N(0, I₃) drawn per particle, so the copies
//! become a random Gaussian mixture whose mean and covariance are, in expectation, μ
//! and (1 − λ)Σ + λΣ = Σ. The next measurements then weigh the components, which is
//! how the mixture takes the shape the EKF cannot. Smaller components also linearize
//! better.

use crate::resample_move::normal_pair;
use nalgebra::Vector3;
use rand::{Rng, RngExt};
use swarmloc_common::BeliefLayout;
use swarmloc_common::belief::{AGENT_BLOCKS, pack_agent, unpack_agent};

/// Splits every agent's Gaussian of every particle of `belief`, keeping the fraction
/// `keep` (λ) of its covariance. Agents in order, then particles in order; four
/// uniforms from `rng` per split (three normals by Box–Muller). A Gaussian whose
/// (1 − λ)Σ has no Cholesky factor (Σ = 0 at noise 0, λ = 1) is kept as it is and
/// draws nothing.
pub(crate) fn split_gaussians<R: Rng + ?Sized>(
    belief: &mut [f64],
    layout: BeliefLayout,
    keep: f64,
    rng: &mut R,
) {
    let n_p = layout.n_particles;
    assert_eq!(belief.len(), layout.len(), "a belief of the layout");
    for i in 0..layout.n_agents {
        let agent = &mut belief[layout.block(layout.agent_base(i)).start..][..AGENT_BLOCKS * n_p];
        for k in 0..n_p {
            let v: [f64; AGENT_BLOCKS] = std::array::from_fn(|b| agent[b * n_p + k]);
            let (mu, sigma) = unpack_agent(&v);
            let Some(chol) = (sigma * (1.0 - keep)).cholesky() else {
                continue;
            };
            let (e1, e2) = normal_pair(rng.random::<f64>(), rng.random::<f64>());
            let (e3, _) = normal_pair(rng.random::<f64>(), rng.random::<f64>());
            let split = pack_agent(&(mu + chol.l() * Vector3::new(e1, e2, e3)), &(sigma * keep));
            for (b, x) in split.into_iter().enumerate() {
                agent[b * n_p + k] = x;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;
    use swarmloc_common::rng::{Role, stream};
    use swarmloc_common::{Belief, Pose};

    fn belief_of(n_p: usize, mu: &Pose, sigma: &Matrix3<f64>) -> Belief {
        let mut b = Belief::zeros(BeliefLayout::new(n_p, 2));
        for k in 0..n_p {
            for i in 0..2 {
                b.set_agent(i, k, mu, sigma);
            }
        }
        b
    }

    /// The copies' mixture keeps the Gaussian's mean and covariance: the sample mean
    /// of the split means is μ within a few standard errors, their covariance plus λΣ
    /// is Σ within 5 %, and every component's covariance is exactly λΣ.
    #[test]
    fn a_split_keeps_the_mean_and_the_covariance_of_the_copies() {
        let n_p = 20_000;
        let mu = Pose::new(3.0, -2.0, 0.7);
        let sigma = Matrix3::new(2.0, 0.3, 0.1, 0.3, 1.0, -0.05, 0.1, -0.05, 0.04);
        let keep = 0.75;
        let mut b = belief_of(n_p, &mu, &sigma);
        let layout = b.layout;
        split_gaussians(&mut b.data, layout, keep, &mut stream(7, Role::Estimator));
        for i in 0..2 {
            let means: Vec<Pose> = (0..n_p)
                .map(|k| {
                    assert_eq!(b.view().sigma(i, k), sigma * keep, "agent {i} particle {k}");
                    b.view().mu(i, k)
                })
                .collect();
            let mean = means.iter().sum::<Pose>() / n_p as f64;
            let cov = means
                .iter()
                .map(|m| (m - mean) * (m - mean).transpose())
                .sum::<Matrix3<f64>>()
                / n_p as f64;
            for a in 0..3 {
                let se = (sigma[(a, a)] * (1.0 - keep) / n_p as f64).sqrt();
                assert!(
                    (mean[a] - mu[a]).abs() < 4.0 * se,
                    "agent {i} mean {mean} vs {mu}"
                );
            }
            let total = cov + sigma * keep;
            assert!(
                (total - sigma).norm() < 0.05 * sigma.norm(),
                "agent {i}: {total} vs {sigma}"
            );
        }
        // The two agents drew their own noise.
        assert_ne!(b.view().mu(0, 0), b.view().mu(1, 0));
    }

    /// No factor, no split and no draw: Σ = 0 (noise 0) and λ = 1 leave the belief and
    /// the stream as they were.
    #[test]
    fn a_zero_covariance_or_keeping_all_of_it_changes_nothing_and_draws_nothing() {
        let mu = Pose::new(1.0, 2.0, 0.3);
        let sigma = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.1);
        for (s, keep) in [(Matrix3::zeros(), 0.75), (sigma, 1.0)] {
            let mut b = belief_of(50, &mu, &s);
            let before = b.data.clone();
            let layout = b.layout;
            let mut rng = stream(3, Role::Estimator);
            split_gaussians(&mut b.data, layout, keep, &mut rng);
            assert_eq!(b.data, before);
            assert_eq!(rng.random::<u64>(), stream(3, Role::Estimator).random::<u64>());
        }
    }

    /// λ = 0 samples the poses: every component is a point drawn from N(μ, Σ).
    #[test]
    fn keeping_nothing_draws_points() {
        let mu = Pose::new(1.0, 2.0, 0.3);
        let sigma = Matrix3::new(1.0, 0.2, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, 0.1);
        let mut b = belief_of(10, &mu, &sigma);
        let layout = b.layout;
        split_gaussians(&mut b.data, layout, 0.0, &mut stream(5, Role::Estimator));
        let (m0, s0) = (b.view().mu(0, 0), b.view().sigma(0, 0));
        let m1 = b.view().mu(0, 1);
        assert_eq!(s0, Matrix3::zeros());
        assert_ne!(m0, m1);
        assert_ne!(m0, mu);
    }
}
