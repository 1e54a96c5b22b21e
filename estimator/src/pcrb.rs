//! The posterior Cramér–Rao bound of the joint state (θ: 2, then each agent's pose: 3)
//! along a trial's true trajectory: the information recursion of Tichavský, Muravchik
//! & Nehorai (1998, IEEE TSP 46(5)) for additive Gaussian noise,
//!
//!   J_{t+1} = (Q + F J_t⁻¹ Fᵀ)⁻¹ + Hᵀ R⁻¹ H,
//!
//! with F = blockdiag(I₂, F_1 … F_n) the motion Jacobian and H the SNR Jacobians, both
//! evaluated at the true state (the expectations of the recursion taken at the one true
//! trajectory, as is usual for a deterministic target). It is run in covariance form,
//! P = J⁻¹: P̄ = F P Fᵀ + Q, then one Joseph-form scalar update per measurement. The
//! covariance form needs no inverse, so it holds when Q is singular (θ never moves, and
//! at noise level 0 the agents do not either) and when P is (a known start, Σ0 = 0).
//!
//! The prior: the uniform target prior over a region of width L is replaced by the
//! Gaussian of the same variance, L²/12 per axis (the Bayesian bound needs a prior
//! with finite Fisher information; this is the usual stand-in); the agents start at Σ0.
//! Pure maths: no I/O.

use nalgebra::{DMatrix, DVector, Matrix3, Vector2};
use swarmloc_common::{MotionModel, Pose, Scenario, SensorModel};

/// The bound's covariance of the joint state.
#[derive(Debug, Clone, PartialEq)]
pub struct Pcrb {
    n_agents: usize,
    /// P = J⁻¹, (2 + 3n) × (2 + 3n): θ first, then agent i at 2 + 3i.
    p: DMatrix<f64>,
}

impl Pcrb {
    /// The prior: θ with variance `target_var` per axis, uncorrelated with the agents,
    /// each agent at `start_cov`.
    pub fn new(n_agents: usize, target_var: [f64; 2], start_cov: &Matrix3<f64>) -> Self {
        let d = 2 + 3 * n_agents;
        let mut p = DMatrix::zeros(d, d);
        p[(0, 0)] = target_var[0];
        p[(1, 1)] = target_var[1];
        for i in 0..n_agents {
            p.view_mut((2 + 3 * i, 2 + 3 * i), (3, 3)).copy_from(start_cov);
        }
        Self { n_agents, p }
    }

    /// The prior of `scenario`: L²/12 per axis for the region's sides, Σ0 per agent.
    pub fn prior(scenario: &Scenario) -> Self {
        let r = &scenario.region;
        let (w, h) = (r.x_max_m - r.x_min_m, r.y_max_m - r.y_min_m);
        Self::new(
            scenario.n_agents(),
            [w * w / 12.0, h * h / 12.0],
            &scenario.start_cov(),
        )
    }

    /// The bound's covariance.
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.p
    }

    /// P̄ = F P Fᵀ + Q with F = blockdiag(I₂, f[0] … f[n−1]) and Q = blockdiag(0, q …).
    pub fn predict(&mut self, f: &[Matrix3<f64>], q: &Matrix3<f64>) {
        let d = self.p.nrows();
        let mut big_f = DMatrix::identity(d, d);
        let mut big_q = DMatrix::zeros(d, d);
        for (i, fi) in f.iter().enumerate().take(self.n_agents) {
            big_f.view_mut((2 + 3 * i, 2 + 3 * i), (3, 3)).copy_from(fi);
            big_q.view_mut((2 + 3 * i, 2 + 3 * i), (3, 3)).copy_from(q);
        }
        self.p = &big_f * &self.p * big_f.transpose() + big_q;
    }

    /// The update for one scalar measurement z = h(x) + v, v ~ N(0, r), with Jacobian
    /// `h` (a row of the joint state's length): Joseph form, symmetrized.
    pub fn update(&mut self, h: &DVector<f64>, r: f64) {
        let ph = &self.p * h;
        let s = h.dot(&ph) + r;
        let k = &ph / s;
        let d = self.p.nrows();
        let i_kh = DMatrix::identity(d, d) - &k * h.transpose();
        let joseph = &i_kh * &self.p * i_kh.transpose() + &k * k.transpose() * r;
        self.p = (&joseph + joseph.transpose()) * 0.5;
    }

    /// One tick along the truth: every agent moves from `before[i]` (F at the true
    /// pose), then every agent with `measured[i]` measures the SNR at its true pose
    /// `after[i]` of the true target. `q` is the true motion noise covariance.
    #[allow(clippy::too_many_arguments)]
    pub fn step_truth(
        &mut self,
        motion: &MotionModel,
        sensor: &SensorModel,
        q: &Matrix3<f64>,
        before: &[Pose],
        after: &[Pose],
        target: &Vector2<f64>,
        measured: &[bool],
    ) {
        let f: Vec<Matrix3<f64>> = before.iter().map(|x| motion.jacobian(x)).collect();
        self.predict(&f, q);
        let d = self.p.nrows();
        for (i, x) in after.iter().enumerate() {
            if !measured.get(i).copied().unwrap_or(false) {
                continue;
            }
            let (_, h_x) = sensor.h_and_jacobian(x, target);
            let mut h = DVector::zeros(d);
            // h depends on the target and the agent's position through θ − (x, y) only.
            h[0] = -h_x[0];
            h[1] = -h_x[1];
            for c in 0..3 {
                h[2 + 3 * i + c] = h_x[c];
            }
            self.update(&h, sensor.noise_var());
        }
    }

    /// √(trace of θ's block): the bound on the target's RMS position error.
    pub fn target_bound_m(&self) -> f64 {
        (self.p[(0, 0)] + self.p[(1, 1)]).max(0.0).sqrt()
    }

    /// The mean over agents of √(trace of its position block), the bound beside the
    /// mean agent position error.
    pub fn agent_bound_m(&self) -> f64 {
        if self.n_agents == 0 {
            return 0.0;
        }
        (0..self.n_agents)
            .map(|i| {
                let b = 2 + 3 * i;
                (self.p[(b, b)] + self.p[(b + 1, b + 1)]).max(0.0).sqrt()
            })
            .sum::<f64>()
            / self.n_agents as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A static state with linear scalar measurements z_t = a_tᵀx + v has the closed
    /// form P_T = (P0⁻¹ + Σ a_t a_tᵀ / r)⁻¹; with F = I and Q = 0 the recursion must
    /// reach it.
    #[test]
    fn the_recursion_matches_the_closed_form_of_a_linear_static_model() {
        let start = Matrix3::new(0.5, 0.1, 0.0, 0.1, 0.4, 0.05, 0.0, 0.05, 0.2);
        let mut b = Pcrb::new(1, [3.0, 2.0], &start);
        let mut info = b.covariance().clone().try_inverse().unwrap();
        let r = 0.7;
        for t in 0..40 {
            let a = DVector::from_fn(5, |j, _| ((t * 5 + j) as f64 * 0.618).sin() + 0.1 * j as f64);
            b.predict(&[Matrix3::identity()], &Matrix3::zeros());
            b.update(&a, r);
            info += &a * a.transpose() / r;
        }
        let closed = info.try_inverse().unwrap();
        assert!(
            (b.covariance() - &closed).abs().max() < 1e-10,
            "{} vs {closed}",
            b.covariance()
        );
    }

    /// With motion noise and a linear measurement the covariance form equals the
    /// information form J ← (Q + F J⁻¹ Fᵀ)⁻¹ + hhᵀ/r where Q is invertible.
    #[test]
    fn the_covariance_form_equals_the_information_form_when_q_is_invertible() {
        let f = Matrix3::new(1.0, 0.0, -0.3, 0.0, 1.0, 0.8, 0.0, 0.0, 1.0);
        let q = Matrix3::from_diagonal(&nalgebra::Vector3::new(0.01, 0.02, 0.003));
        let mut b = Pcrb::new(1, [5.0, 5.0], &Matrix3::identity());
        let mut j = b.covariance().clone().try_inverse().unwrap();
        let mut big_f = DMatrix::identity(5, 5);
        big_f.view_mut((2, 2), (3, 3)).copy_from(&f);
        let mut big_q = DMatrix::zeros(5, 5);
        big_q.view_mut((2, 2), (3, 3)).copy_from(&q);
        // θ never moves: give it a tiny Q in the information form only, to invert.
        big_q[(0, 0)] = 1e-12;
        big_q[(1, 1)] = 1e-12;
        for t in 0..30 {
            let h = DVector::from_fn(5, |c, _| ((t + 3 * c) as f64).cos());
            b.predict(&[f], &q);
            b.update(&h, 2.0);
            let prior = (&big_q + &big_f * j.clone().try_inverse().unwrap() * big_f.transpose())
                .try_inverse()
                .unwrap();
            j = prior + &h * h.transpose() / 2.0;
        }
        let p = j.try_inverse().unwrap();
        assert!(
            (b.covariance() - &p).abs().max() < 1e-6,
            "{} vs {p}",
            b.covariance()
        );
    }

    #[test]
    fn a_known_start_without_noise_keeps_the_agents_exact() {
        let s = Scenario::default_paper();
        let mut b = Pcrb::prior(&s);
        let (m, sensor) = (s.motion_model(), s.sensor_model());
        let mut poses = s.initial_poses();
        let target = Vector2::new(3.0, -4.0);
        let before_target = b.target_bound_m();
        for _ in 0..20 {
            let next: Vec<Pose> = poses.iter().map(|x| m.f(x, 0.05)).collect();
            b.step_truth(&m, &sensor, &Matrix3::zeros(), &poses, &next, &target, &[true; 4]);
            poses = next;
        }
        assert!(b.agent_bound_m().abs() < 1e-12, "{}", b.agent_bound_m());
        assert!(b.target_bound_m() < before_target, "{}", b.target_bound_m());
        assert!((before_target - (2.0f64 * 1600.0 / 12.0).sqrt()).abs() < 1e-12);
    }
}
