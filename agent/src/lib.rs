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

/// The true target position for `seed`: uniform over the region, from the target stream.
pub fn true_target(scenario: &Scenario, seed: u64) -> Vector2<f64> {
    let mut r = rng::stream(seed, Role::Target);
    let reg = &scenario.region;
    let x = reg.x_min_m + (reg.x_max_m - reg.x_min_m) * r.random::<f64>();
    let y = reg.y_min_m + (reg.y_max_m - reg.y_min_m) * r.random::<f64>();
    Vector2::new(x, y)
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
            pose: scenario.initial_poses()[agent_idx],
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
    fn target_lies_in_the_region() {
        let s = Scenario::default_paper();
        for seed in 0..50 {
            let t = true_target(&s, seed);
            assert!(t.x.abs() <= 20.0 && t.y.abs() <= 20.0);
        }
    }
}
