//! The simulated UAV: its true pose, its noisy motion and its noisy SNR measurement.
//!
//! Each agent draws, every tick and in this order, three standard normals for its
//! motion noise ν ~ N(0, level · P0) and one for its sensor noise n ~ N(0, R), from its
//! own stream. The draws do not depend on the control, so the PF-only and the proposed
//! method see identical noise for the same seed.

use nalgebra::{Vector2, Vector3};
use rand::RngExt;
use rand_distr::StandardNormal;
use swarmloc_common::rng::{self, Role, StreamRng};
use swarmloc_common::{MotionModel, Pose, Scenario, SensorModel};

/// The true target position for `seed`: the scenario's fixed `[target]` if it has one
/// (the target stream is then not drawn), otherwise uniform over the region from the
/// target stream.
pub fn true_target(scenario: &Scenario, seed: u64) -> Vector2<f64> {
    if let Some(t) = &scenario.target {
        return Vector2::new(t.x_m, t.y_m);
    }
    let mut r = rng::stream(seed, Role::Target);
    let reg = &scenario.region;
    let x = reg.x_min_m + (reg.x_max_m - reg.x_min_m) * r.random::<f64>();
    let y = reg.y_min_m + (reg.y_max_m - reg.y_min_m) * r.random::<f64>();
    Vector2::new(x, y)
}

/// Agent `agent_idx`'s true starting pose for `seed`: its scenario start, or with a
/// start covariance Σ0 a draw from N(start, Σ0) (three standard normals from the
/// agent's own start stream, so no other draw moves). Without Σ0 nothing is drawn.
pub fn true_start(scenario: &Scenario, agent_idx: usize, seed: u64) -> Pose {
    let start = scenario.initial_poses()[agent_idx];
    if scenario.agents.start_cov.is_none() {
        return start;
    }
    // Validation guarantees Σ0 is positive definite.
    let Some(chol) = scenario.start_cov().cholesky() else {
        return start;
    };
    let mut r = rng::stream(seed, Role::Start(agent_idx));
    let z = Vector3::from_fn(|_, _| r.sample::<f64, _>(StandardNormal));
    start + chol.l() * z
}

/// One simulated UAV.
#[derive(Debug, Clone)]
pub struct SimAgent {
    pub pose: Pose,
    motion: MotionModel,
    sensor: SensorModel,
    motion_std: Vector3<f64>,
    rng: StreamRng,
}

impl SimAgent {
    /// Agent `agent_idx` of `scenario` at its initial pose, with its noise stream for `seed`.
    pub fn new(scenario: &Scenario, agent_idx: usize, seed: u64) -> Self {
        Self {
            pose: true_start(scenario, agent_idx, seed),
            motion: scenario.motion_model(),
            sensor: scenario.sensor_model(),
            motion_std: scenario.motion_noise_std(),
            rng: rng::stream(seed, Role::Agent(agent_idx)),
        }
    }

    /// Applies bank angle `bank_rad` for one tick and returns the SNR measured at the
    /// new pose: x ← f(x, u) + ν, z = h(x, θ) + n.
    pub fn step(&mut self, bank_rad: f64, target: &Vector2<f64>) -> f64 {
        let nu = Vector3::from_fn(|c, _| self.motion_std[c] * self.rng.sample::<f64, _>(StandardNormal));
        let n: f64 = self.sensor.noise_var().sqrt() * self.rng.sample::<f64, _>(StandardNormal);
        self.pose = self.motion.f(&self.pose, bank_rad) + nu;
        self.sensor.h(&self.pose, target) + n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_does_not_depend_on_the_control() {
        let s = Scenario::default_paper();
        let t = true_target(&s, 3);
        let mut a = SimAgent::new(&s, 1, 3);
        let mut b = SimAgent::new(&s, 1, 3);
        let za = a.step(0.03, &t);
        let zb = b.step(-0.03, &t);
        // Same noise draws: the difference is only the model's response to the control.
        let ha = s.sensor_model().h(&a.pose, &t);
        let hb = s.sensor_model().h(&b.pose, &t);
        assert!(((za - ha) - (zb - hb)).abs() < 1e-12);
    }

    #[test]
    fn a_fixed_target_is_the_target_and_a_start_cov_moves_only_the_start() {
        let mut s = Scenario::default_paper();
        s.target = Some(swarmloc_common::scenario::FixedTarget { x_m: 1.5, y_m: -2.0 });
        assert_eq!(true_target(&s, 9), Vector2::new(1.5, -2.0));
        let plain = Scenario::default_paper();
        let mut a = SimAgent::new(&plain, 1, 3);
        s.agents.start_cov = Some([[0.25, 0.0, 0.0], [0.0, 0.25, 0.0], [0.0, 0.0, 0.01]]);
        let mut b = SimAgent::new(&s, 1, 3);
        assert_ne!(a.pose, b.pose, "the start is drawn");
        // The start has its own stream: the agent's noise draws are unchanged.
        let t = Vector2::new(0.0, 0.0);
        let (za, zb) = (a.step(0.0, &t), b.step(0.0, &t));
        let (ha, hb) = (s.sensor_model().h(&a.pose, &t), s.sensor_model().h(&b.pose, &t));
        assert!(((za - ha) - (zb - hb)).abs() < 1e-12);
    }

    #[test]
    fn target_lies_in_the_region() {
        let s = Scenario::default_paper();
        for seed in 0..50 {
            let t = true_target(&s, seed);
            assert!(t.x.abs() <= 20.0 && t.y.abs() <= 20.0);
        }
    }
}
