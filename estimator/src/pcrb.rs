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
//! covariance form needs no inverse of P, so it holds when Q is singular (θ never
//! moves, and at noise level 0 the agents do not either) and when P is (a known start,
//! Σ0 = 0).
//!
//! **The structure it keeps.** The agents move independently, and each measurement
//! involves θ and one agent only, so given θ the agents stay independent of each other
//! at every tick (they are at the prior, and neither step couples them otherwise). The
//! joint covariance is therefore held as θ's block M (2 × 2) and, per agent, the
//! regression of its pose on θ, x_i = A_i θ + e_i, with A_i (3 × 2) and e_i's
//! covariance C_i (3 × 3), e_i independent of θ and of each other; the dense P is
//! P_θθ = M, P_iθ = A_i M, P_ij = A_i M A_jᵀ (i ≠ j), P_ii = A_i M A_iᵀ + C_i. Then
//!
//! - the prediction is block-wise: A_i ← F_i A_i, C_i ← F_i C_i F_iᵀ + Q_i;
//! - agent k's measurement, z = g_θᵀ θ + h_kᵀ x_k + v = (g_θ + A_kᵀ h_k)ᵀ θ + h_kᵀ e_k + v,
//!   touches only (θ, e_k): one rank-one Joseph update of their 5 × 5 covariance
//!   diag(M, C_k), after which e_k is split again into its regression on θ and a rest
//!   independent of θ (A_k, C_k change; the other agents' do not),
//!
//! so a tick costs O(n) instead of the O(n · d³) of dense products (d = 2 + 3n). It is
//! the same bound (tested against the dense recursion to 1e-9 relative).
//!
//! The prior: the uniform target prior over a region of width L is replaced by the
//! Gaussian of the same variance, L²/12 per axis (the Bayesian bound needs a prior
//! with finite Fisher information; this is the usual stand-in); the agents start at Σ0.
//! Pure maths: no I/O.

use nalgebra::{DMatrix, Matrix2, Matrix3, Matrix3x2, Matrix5, RowVector3, Vector2, Vector5};
use swarmloc_common::{MotionModel, Pose, Scenario, SensorModel};

/// One agent's part of the joint covariance: its pose's regression on θ.
#[derive(Debug, Clone, PartialEq)]
struct AgentPart {
    /// A_i: x_i = A_i θ + e_i.
    a: Matrix3x2<f64>,
    /// C_i = Cov(e_i), e_i independent of θ and of the other agents' rests.
    c: Matrix3<f64>,
}

/// The bound's covariance of the joint state.
#[derive(Debug, Clone, PartialEq)]
pub struct Pcrb {
    /// M = P_θθ.
    m: Matrix2<f64>,
    agents: Vec<AgentPart>,
}

impl AgentPart {
    /// x ← F x + w: the regression follows F, the rest gains Q.
    fn predict(&mut self, f: &Matrix3<f64>, q: &Matrix3<f64>) {
        self.a = f * self.a;
        self.c = symmetrized(f * self.c * f.transpose() + q);
    }
}

fn symmetrized<const N: usize>(x: nalgebra::SMatrix<f64, N, N>) -> nalgebra::SMatrix<f64, N, N> {
    (x + x.transpose()) * 0.5
}

impl Pcrb {
    /// The prior: θ with variance `target_var` per axis, uncorrelated with the agents,
    /// each agent at `start_cov`.
    pub fn new(n_agents: usize, target_var: [f64; 2], start_cov: &Matrix3<f64>) -> Self {
        let part = AgentPart {
            a: Matrix3x2::zeros(),
            c: *start_cov,
        };
        Self {
            m: Matrix2::new(target_var[0], 0.0, 0.0, target_var[1]),
            agents: vec![part; n_agents],
        }
    }

    /// The prior of `scenario`: L²/12 per axis for the region's sides, Σ0 per agent.
    pub fn prior(scenario: &Scenario) -> Self {
        let r = scenario.region();
        let (w, h) = (r.x_max_m - r.x_min_m, r.y_max_m - r.y_min_m);
        Self::new(
            scenario.n_agents(),
            [w * w / 12.0, h * h / 12.0],
            &scenario.start_cov(),
        )
    }

    /// The bound's covariance of the joint state, (2 + 3n) × (2 + 3n): θ first, then
    /// agent i at 2 + 3i (assembled from the parts; O(n²), for inspection and tests).
    pub fn covariance(&self) -> DMatrix<f64> {
        let n = self.agents.len();
        let d = 2 + 3 * n;
        let mut p = DMatrix::zeros(d, d);
        p.fixed_view_mut::<2, 2>(0, 0).copy_from(&self.m);
        for (i, pi) in self.agents.iter().enumerate() {
            let bi = 2 + 3 * i;
            let am = pi.a * self.m;
            p.fixed_view_mut::<3, 2>(bi, 0).copy_from(&am);
            p.fixed_view_mut::<2, 3>(0, bi).copy_from(&am.transpose());
            for (j, pj) in self.agents.iter().enumerate() {
                let bj = 2 + 3 * j;
                let mut block = am * pj.a.transpose();
                if i == j {
                    block += pi.c;
                }
                p.fixed_view_mut::<3, 3>(bi, bj).copy_from(&block);
            }
        }
        p
    }

    /// P̄ = F P Fᵀ + Q with F = blockdiag(I₂, f[0] … f[n−1]) and Q = blockdiag(0, q …),
    /// block by block: θ does not move, each agent's regression and rest follow its F.
    pub fn predict(&mut self, f: &[Matrix3<f64>], q: &Matrix3<f64>) {
        for (part, fi) in self.agents.iter_mut().zip(f) {
            part.predict(fi, q);
        }
    }

    /// The update for one scalar measurement z = g_θᵀ θ + h_xᵀ x_i + v, v ~ N(0, r),
    /// of agent `i` (`g_theta` its Jacobian in θ, `h_x` in agent i's pose): Joseph
    /// form on (θ, e_i), symmetrized, then e_i's regression on θ taken out again.
    pub fn update_agent(&mut self, i: usize, g_theta: &Vector2<f64>, h_x: &RowVector3<f64>, r: f64) {
        let part = &mut self.agents[i];
        // z = gᵀθ + h_xᵀ e_i + v with g = g_θ + A_iᵀ h_x; (θ, e_i) ~ N(·, diag(M, C_i)).
        let g = g_theta + part.a.transpose() * h_x.transpose();
        let h = Vector5::new(g.x, g.y, h_x[0], h_x[1], h_x[2]);
        let mut y = Matrix5::zeros();
        y.fixed_view_mut::<2, 2>(0, 0).copy_from(&self.m);
        y.fixed_view_mut::<3, 3>(2, 2).copy_from(&part.c);
        let ph = y * h;
        let s = h.dot(&ph) + r;
        let k = ph / s;
        let i_kh = Matrix5::identity() - k * h.transpose();
        let y = symmetrized(i_kh * y * i_kh.transpose() + k * k.transpose() * r);
        let m = y.fixed_view::<2, 2>(0, 0).into_owned();
        // Cov(e_i, θ) after the update: e_i = L θ + e_i', L = Cov(e_i, θ) M⁻¹.
        let x = y.fixed_view::<3, 2>(2, 0).into_owned();
        let m_inv = m
            .try_inverse()
            .expect("θ's covariance stays positive definite: its prior is, and r > 0");
        let l = x * m_inv;
        part.a += l;
        part.c = symmetrized(y.fixed_view::<3, 3>(2, 2) - l * x.transpose());
        self.m = m;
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
        for (part, x) in self.agents.iter_mut().zip(before) {
            part.predict(&motion.jacobian(x), q);
        }
        for (i, x) in after.iter().enumerate() {
            if !measured.get(i).copied().unwrap_or(false) {
                continue;
            }
            let (_, h_x) = sensor.h_and_jacobian(x, target);
            // h depends on the target and the agent's position through θ − (x, y) only.
            let g = Vector2::new(-h_x[0], -h_x[1]);
            self.update_agent(i, &g, &h_x, sensor.noise_var());
        }
    }

    /// √(trace of θ's block): the bound on the target's RMS position error.
    pub fn target_bound_m(&self) -> f64 {
        (self.m[(0, 0)] + self.m[(1, 1)]).max(0.0).sqrt()
    }

    /// The mean over agents of √(trace of its position block), the bound beside the
    /// mean agent position error.
    pub fn agent_bound_m(&self) -> f64 {
        if self.agents.is_empty() {
            return 0.0;
        }
        self.agents
            .iter()
            .map(|p| {
                let pp = p.a * self.m * p.a.transpose() + p.c;
                (pp[(0, 0)] + pp[(1, 1)]).max(0.0).sqrt()
            })
            .sum::<f64>()
            / self.agents.len() as f64
    }
}

/// The recursion as it was before the structured form: dense d × d products for the
/// prediction and the Joseph update. Kept for the tests only, as the reference the
/// structured form must equal.
#[cfg(test)]
mod dense {
    use nalgebra::{DMatrix, DVector, Matrix3, Vector2};
    use swarmloc_common::{MotionModel, Pose, SensorModel};

    pub struct Dense {
        n_agents: usize,
        pub p: DMatrix<f64>,
    }

    impl Dense {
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

        pub fn update(&mut self, h: &DVector<f64>, r: f64) {
            let ph = &self.p * h;
            let s = h.dot(&ph) + r;
            let k = &ph / s;
            let d = self.p.nrows();
            let i_kh = DMatrix::identity(d, d) - &k * h.transpose();
            let joseph = &i_kh * &self.p * i_kh.transpose() + &k * k.transpose() * r;
            self.p = (&joseph + joseph.transpose()) * 0.5;
        }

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
                h[0] = -h_x[0];
                h[1] = -h_x[1];
                for c in 0..3 {
                    h[2 + 3 * i + c] = h_x[c];
                }
                self.update(&h, sensor.noise_var());
            }
        }

        pub fn target_bound_m(&self) -> f64 {
            (self.p[(0, 0)] + self.p[(1, 1)]).max(0.0).sqrt()
        }

        pub fn agent_bound_m(&self) -> f64 {
            (0..self.n_agents)
                .map(|i| {
                    let b = 2 + 3 * i;
                    (self.p[(b, b)] + self.p[(b + 1, b + 1)]).max(0.0).sqrt()
                })
                .sum::<f64>()
                / self.n_agents as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::dense::Dense;
    use super::*;
    use nalgebra::DVector;
    use swarmloc_agent::{SimAgent, true_emitter_start};

    fn split(a: &DVector<f64>) -> (Vector2<f64>, RowVector3<f64>) {
        (Vector2::new(a[0], a[1]), RowVector3::new(a[2], a[3], a[4]))
    }

    /// A static state with linear scalar measurements z_t = a_tᵀx + v has the closed
    /// form P_T = (P0⁻¹ + Σ a_t a_tᵀ / r)⁻¹; with F = I and Q = 0 the recursion must
    /// reach it.
    #[test]
    fn the_recursion_matches_the_closed_form_of_a_linear_static_model() {
        let start = Matrix3::new(0.5, 0.1, 0.0, 0.1, 0.4, 0.05, 0.0, 0.05, 0.2);
        let mut b = Pcrb::new(1, [3.0, 2.0], &start);
        let mut info = b.covariance().try_inverse().unwrap();
        let r = 0.7;
        for t in 0..40 {
            let a = DVector::from_fn(5, |j, _| ((t * 5 + j) as f64 * 0.618).sin() + 0.1 * j as f64);
            b.predict(&[Matrix3::identity()], &Matrix3::zeros());
            let (g, h) = split(&a);
            b.update_agent(0, &g, &h, r);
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
        let mut j = b.covariance().try_inverse().unwrap();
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
            let (g, hx) = split(&h);
            b.update_agent(0, &g, &hx, 2.0);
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

    fn close(a: f64, b: f64, what: &str) {
        let tol = 1e-9 * a.abs().max(b.abs());
        assert!((a - b).abs() <= tol, "{what}: structured {a:e}, dense {b:e}");
    }

    /// A true trajectory of `s` as `swarmloc run` draws it (the simulated agents with
    /// their motion noise), flown with bank angles that vary per agent and tick, and
    /// each agent measured unless `measured(tick, agent)` says not (lost agents,
    /// missing samples); the structured bound against the dense recursion at every
    /// tick: both bounds and the whole covariance, to 1e-9 relative.
    fn equals_dense_along_truth(s: &Scenario, measured: impl Fn(u32, usize) -> bool) {
        let n = s.n_agents();
        let (motion, sensor, q) = (s.motion_model(), s.sensor_model(), s.motion_noise_cov());
        let target = true_emitter_start(s, 0, s.seed());
        let mut agents: Vec<SimAgent> = (0..n).map(|i| SimAgent::new(s, i, s.seed())).collect();
        let mut fast = Pcrb::prior(s);
        let r = s.region();
        let (w, h) = (r.x_max_m - r.x_min_m, r.y_max_m - r.y_min_m);
        let mut dense = Dense::new(n, [w * w / 12.0, h * h / 12.0], &s.start_cov());
        let u_max = s.max_bank_rad();
        for tick in 1..=s.ticks() {
            let before: Vec<Pose> = agents.iter().map(|a| a.pose).collect();
            for (i, a) in agents.iter_mut().enumerate() {
                let u = u_max * ((tick as f64 * 0.37 + i as f64 * 1.3).sin());
                a.step(u, &target);
            }
            let after: Vec<Pose> = agents.iter().map(|a| a.pose).collect();
            let mask: Vec<bool> = (0..n).map(|i| measured(tick, i)).collect();
            fast.step_truth(&motion, &sensor, &q, &before, &after, &target, &mask);
            dense.step_truth(&motion, &sensor, &q, &before, &after, &target, &mask);
            close(
                fast.target_bound_m(),
                dense.target_bound_m(),
                &format!("target, tick {tick}"),
            );
            close(
                fast.agent_bound_m(),
                dense.agent_bound_m(),
                &format!("agents, tick {tick}"),
            );
            let (pf, pd) = (fast.covariance(), &dense.p);
            let scale = pd.abs().max();
            let diff = (&pf - pd).abs().max();
            assert!(
                diff <= 1e-9 * scale,
                "covariance, tick {tick}: {diff:e} of {scale:e}"
            );
        }
    }

    #[test]
    fn the_structured_bound_equals_the_dense_one_on_the_default_trial() {
        equals_dense_along_truth(&Scenario::default_paper(), |_, _| true);
    }

    #[test]
    fn the_structured_bound_equals_the_dense_one_with_missing_samples_and_lost_agents() {
        let s = Scenario::default_paper()
            .modified(|f| {
                f.agents.count = 6;
                f.ticks = 120;
            })
            .unwrap();
        // Agent 1 misses every third tick; agent 4 is lost from tick 30 on.
        equals_dense_along_truth(&s, |t, i| !(i == 1 && t.is_multiple_of(3)) && (i != 4 || t < 30));
    }

    #[test]
    fn the_structured_bound_equals_the_dense_one_with_a_start_covariance_and_more_noise() {
        let s = Scenario::default_paper()
            .modified(|f| {
                f.agents.count = 16;
                f.ticks = 60;
                f.noise.level = 3.0;
                f.agents.start_cov = Some([[4.0, 0.5, 0.0], [0.5, 2.0, 0.01], [0.0, 0.01, 0.003]]);
            })
            .unwrap();
        equals_dense_along_truth(&s, |t, i| !(t + i as u32).is_multiple_of(5));
    }

    #[test]
    fn the_structured_bound_equals_the_dense_one_at_32_agents() {
        let s = Scenario::default_paper()
            .modified(|f| {
                f.agents.count = 32;
                f.ticks = 8;
            })
            .unwrap();
        equals_dense_along_truth(&s, |_, _| true);
    }
}
