//! What a scenario derives: the models, the action set, the noise, the starts.

use super::*;

impl Scenario {
    /// How far `pose` is from agent `agent_idx`'s start under its prior: the squared
    /// Mahalanobis distance under Σ0 + diag([`START_FLOOR_SIGMA`]²) (the floor stands
    /// for rounding, so a known start still admits its own value), with the heading
    /// difference wrapped to [−π, π). Compare with [`START_GATE_CHI2`].
    pub fn start_distance2(&self, agent_idx: usize, pose: &Pose) -> f64 {
        let start = self.initial_poses()[agent_idx];
        let mut d = pose - start;
        d.z = crate::models::wrap_angle(d.z);
        let [fx, fy, fz] = START_FLOOR_SIGMA;
        let cov = self.start_cov() + Matrix3::from_diagonal(&Vector3::new(fx * fx, fy * fy, fz * fz));
        cov.cholesky().map_or(f64::INFINITY, |c| d.dot(&c.solve(&d)))
    }

    /// This scenario with agent `agent_idx` starting at `pose` and every other agent
    /// where it started before: the prior the estimator builds when that agent
    /// reported its own start (the wire's `AgentStart`), a replay and a restarted
    /// estimator too (the input log's start records). The other agents' starts, and so
    /// their priors, keep their bits.
    pub fn with_start(&self, agent_idx: usize, pose: &Pose) -> Scenario {
        let mut s = self.clone();
        s.fields.agents.start = self
            .initial_poses()
            .iter()
            .map(|p| Start {
                x_m: p.x,
                y_m: p.y,
                heading_rad: p.z,
            })
            .collect();
        if let Some(st) = s.fields.agents.start.get_mut(agent_idx) {
            *st = Start {
                x_m: pose.x,
                y_m: pose.y,
                heading_rad: pose.z,
            };
        }
        s
    }

    /// Σ0, the prior covariance of every agent's starting pose (zero: a known start).
    pub fn start_cov(&self) -> Matrix3<f64> {
        self.fields
            .agents
            .start_cov
            .map_or_else(Matrix3::zeros, |c| Matrix3::from_fn(|i, j| c[i][j]))
    }

    pub fn n_agents(&self) -> usize {
        self.fields.agents.count
    }

    pub fn motion_model(&self) -> MotionModel {
        MotionModel {
            speed_mps: self.fields.motion.speed_mps,
            gravity_mps2: self.fields.motion.gravity_mps2,
            dt_s: self.fields.motion.dt_s,
        }
    }

    pub fn sensor_model(&self) -> SensorModel {
        let c = &self.fields.sensor;
        SensorModel::new(c.alpha, c.beta, c.gamma, c.noise_var)
    }

    /// u_max = atan(V² / (g r_min)).
    pub fn max_bank_rad(&self) -> f64 {
        self.motion_model().max_bank_rad(self.fields.motion.r_min_m)
    }

    /// The bank-angle action set: `planner.actions` angles evenly spaced over
    /// [−u_max, u_max], ascending (one action: straight flight).
    pub fn action_set(&self) -> Vec<f64> {
        let n = self.fields.planner.actions;
        let u_max = self.max_bank_rad();
        if n == 1 {
            return vec![0.0];
        }
        (0..n)
            .map(|j| -u_max + 2.0 * u_max * j as f64 / (n - 1) as f64)
            .collect()
    }

    /// P0 = diag(σx², σy², σψ²).
    pub fn p0(&self) -> Matrix3<f64> {
        let [sx, sy, sp] = self.fields.noise.p0_sigma;
        Matrix3::from_diagonal(&Vector3::new(sx * sx, sy * sy, sp * sp))
    }

    /// The true motion noise covariance P = level · P0.
    pub fn motion_noise_cov(&self) -> Matrix3<f64> {
        self.p0() * self.fields.noise.level
    }

    /// Standard deviations of the true motion noise, √(level · P0ᵢᵢ).
    pub fn motion_noise_std(&self) -> Vector3<f64> {
        self.motion_noise_cov().diagonal().map(f64::sqrt)
    }

    /// Initial poses: `[[agents.start]]` when given; otherwise evenly spaced along the
    /// region's boundary, counter-clockwise from (x_min, y_min), each heading to the
    /// centre.
    pub fn initial_poses(&self) -> Vec<Pose> {
        if !self.fields.agents.start.is_empty() {
            return self
                .fields
                .agents
                .start
                .iter()
                .map(|s| Pose::new(s.x_m, s.y_m, s.heading_rad))
                .collect();
        }
        let r = &self.fields.region;
        let (w, h) = (r.x_max_m - r.x_min_m, r.y_max_m - r.y_min_m);
        let perimeter = 2.0 * (w + h);
        let (cx, cy) = ((r.x_min_m + r.x_max_m) / 2.0, (r.y_min_m + r.y_max_m) / 2.0);
        (0..self.n_agents())
            .map(|i| {
                let s = perimeter * i as f64 / self.n_agents() as f64;
                let (x, y) = if s < w {
                    (r.x_min_m + s, r.y_min_m)
                } else if s < w + h {
                    (r.x_max_m, r.y_min_m + (s - w))
                } else if s < 2.0 * w + h {
                    (r.x_max_m - (s - w - h), r.y_max_m)
                } else {
                    (r.x_min_m, r.y_max_m - (s - 2.0 * w - h))
                };
                Pose::new(x, y, (cy - y).atan2(cx - x))
            })
            .collect()
    }
}
