//! The factored evaluation of [eq:optimization_approx].
//!
//! Everything about agent i depends only on its own action a_i, so the per-particle
//! work is done once per (agent, action) rather than once per joint action:
//! m_ik(a), Σ̃_ik(a) and the weighted sums Σw m, Σw (Σ̃ + m²), Σw log Σ̃. The coupling
//! Σ_k w_k m_ik(a) m_jk(b) is one dot product per agent pair and action pair. Each
//! joint action is then an n_v×n_v matrix and one Cholesky log-determinant.
//!
//! With this motion model the predicted position, F and Σ̄ do not depend on the action
//! (the bank angle changes only the next heading), and H = h·(c ∇φ + q) with
//! c = −2φ ln γ, ∇φ = (∂bearing/∂x, ∂bearing/∂y, −1) and q = −∇ln(d² + β) both
//! action-independent. So per (agent, particle) the three quadratic forms
//! A = ∇φᵀΣ̄∇φ, B = ∇φᵀΣ̄q, C = qᵀΣ̄q are computed once, and per action
//! Σ̃ = h²(c²A + 2cB + C) + R costs one exp and a few flops.

use crate::{PlannerConfig, TIE_TOLERANCE, cholesky_logdet};
use nalgebra::Vector3;
use swarmloc_common::BeliefView;
use swarmloc_common::models::wrap_angle;

/// Scratch memory and per-(agent, action) moments of one belief.
#[derive(Debug, Clone, Default)]
pub struct FastEvaluator {
    n_p: usize,
    n_v: usize,
    n_a: usize,
    /// The agents planned for, ascending (all of them unless told otherwise); the
    /// others are left out of the objective, as if they were not in the swarm.
    active: Vec<usize>,
    /// Heading change per action, (g/V) tan u · dt.
    turns: Vec<f64>,
    /// m_ik(a) at [(i·n_a + a)·n_p + k].
    m: Vec<f64>,
    /// w_k m_ik(a), same layout.
    wm: Vec<f64>,
    /// μ̂_i(a) = Σ w m, at [i·n_a + a].
    s1: Vec<f64>,
    /// Σ w (Σ̃ + m²).
    s2: Vec<f64>,
    /// Σ w log Σ̃.
    lsum: Vec<f64>,
    /// Σ_k w_k m_ik(a) m_jk(b) for i < j, at [((i·n_v + j)·n_a + a)·n_a + b].
    cross: Vec<f64>,
    /// n_v × n_v scratch for Σ̂.
    mat: Vec<f64>,
    /// h, Σ̃ and ln Σ̃ per action of the (agent, particle) at hand.
    pred_h: Vec<f64>,
    pred_s: Vec<f64>,
    pred_ln_s: Vec<f64>,
}

/// (θx, θy, μ, Σ upper triangle) of agent i under particle k.
#[inline]
fn particle_input(belief: &BeliefView<'_>, i: usize, k: usize) -> [f64; 11] {
    let n_p = belief.layout.n_particles;
    let base = belief.layout.agent_base(i);
    let mut v = [0.0; 11];
    v[0] = belief.theta_x()[k];
    v[1] = belief.theta_y()[k];
    for c in 0..9 {
        v[2 + c] = belief.data[(base + c) * n_p + k];
    }
    v
}

/// Σ x_k y_k with four running sums in a fixed order: deterministic, and fast.
#[inline]
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let xs = x.chunks_exact(4);
    let ys = y.chunks_exact(4);
    let tail: f64 = xs
        .remainder()
        .iter()
        .zip(ys.remainder())
        .map(|(a, b)| a * b)
        .sum();
    for (a, b) in xs.zip(ys) {
        for l in 0..4 {
            acc[l] += a[l] * b[l];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

impl FastEvaluator {
    pub fn new(cfg: &PlannerConfig) -> Self {
        let n_a = cfg.actions.len();
        Self {
            turns: cfg.actions.iter().map(|&u| cfg.motion.turn_rad(u)).collect(),
            n_a,
            pred_h: vec![0.0; n_a],
            pred_s: vec![0.0; n_a],
            pred_ln_s: vec![0.0; n_a],
            ..Self::default()
        }
    }

    fn resize(&mut self, n_p: usize, n_v: usize) {
        if (n_p, n_v) == (self.n_p, self.n_v) {
            return;
        }
        let n_a = self.n_a;
        (self.n_p, self.n_v) = (n_p, n_v);
        self.m = vec![0.0; n_v * n_a * n_p];
        self.wm = vec![0.0; n_v * n_a * n_p];
        self.s1 = vec![0.0; n_v * n_a];
        self.s2 = vec![0.0; n_v * n_a];
        self.lsum = vec![0.0; n_v * n_a];
        self.cross = vec![0.0; n_v * n_v * n_a * n_a];
        self.mat = vec![0.0; n_v * n_v];
    }

    /// m = h and Σ̃ for every action of one (agent, particle), into `pred_*`.
    fn predict(&mut self, cfg: &PlannerConfig, input: &[f64; 11]) {
        let theta = nalgebra::Vector2::new(input[0], input[1]);
        let (mu, sigma) =
            swarmloc_common::belief::unpack_agent(input[2..].try_into().expect("nine agent values"));
        let (mu_bar, f_x) = cfg.motion.f_and_jacobian(&mu, 0.0);
        // [eq:EKFprior] Σ̄ = F Σ Fᵀ + P, shared by every action
        let sigma_bar = cfg.motion.predict_cov(&f_x, &sigma, &cfg.process_noise);
        let g = cfg.sensor.geometry(mu_bar.x, mu_bar.y, &theta);
        let grad_phi = Vector3::new(g.dbearing_dxy.x, g.dbearing_dxy.y, -1.0);
        let q = Vector3::new(g.dlnrange_dxy.x, g.dlnrange_dxy.y, 0.0);
        let sg = sigma_bar * grad_phi;
        let (qa, qb, qc) = (grad_phi.dot(&sg), q.dot(&sg), q.dot(&(sigma_bar * q)));
        let psi = wrap_angle(mu.z);
        let (ln_gamma, r) = (cfg.sensor.ln_gamma(), cfg.sensor.noise_var());
        for a in 0..self.n_a {
            let phi = wrap_angle(g.bearing_rad - (psi + self.turns[a]));
            let h = cfg.sensor.h_from(&g, phi);
            let c = -2.0 * phi * ln_gamma;
            // Σ̃ = H Σ̄ Hᵀ + R with H = h (c ∇φ + q)
            let s = h * h * (c * c * qa + 2.0 * c * qb + qc) + r;
            self.pred_h[a] = h;
            self.pred_s[a] = s;
            self.pred_ln_s[a] = s.ln();
        }
    }

    /// Computes every per-(agent, action) moment and every cross moment of `belief`,
    /// for every agent.
    pub fn prepare(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>) {
        self.prepare_for(cfg, belief, &vec![true; belief.layout.n_agents]);
    }

    /// The same for the agents with `active[i]` only; [`Self::score`] and the searches
    /// then range over those agents' actions.
    pub fn prepare_for(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>, active: &[bool]) {
        let (n_p, n_v) = (belief.layout.n_particles, belief.layout.n_agents);
        self.resize(n_p, n_v);
        self.active.clear();
        self.active
            .extend((0..n_v).filter(|&i| active.get(i).copied().unwrap_or(true)));
        let n_a = self.n_a;
        let w = belief.weights();
        self.s1.fill(0.0);
        self.s2.fill(0.0);
        self.lsum.fill(0.0);
        for p in 0..self.active.len() {
            let i = self.active[p];
            let mut prev_in = [f64::NAN; 11];
            for (k, &wk) in w.iter().enumerate() {
                // A resampled copy of the previous particle (same θ, μ, Σ) has the same
                // predictions: reuse them (exact; see the estimator's ekf_step_agent).
                let input = particle_input(belief, i, k);
                if input != prev_in {
                    prev_in = input;
                    self.predict(cfg, &input);
                }
                for a in 0..n_a {
                    let (h, s, ln_s) = (self.pred_h[a], self.pred_s[a], self.pred_ln_s[a]);
                    let idx = (i * n_a + a) * n_p + k;
                    self.m[idx] = h;
                    self.wm[idx] = wk * h;
                    self.s1[i * n_a + a] += wk * h;
                    self.s2[i * n_a + a] += wk * (s + h * h);
                    self.lsum[i * n_a + a] += wk * ln_s;
                }
            }
        }
        for (p, &i) in self.active.iter().enumerate() {
            for &j in &self.active[p + 1..] {
                for a in 0..n_a {
                    let x = &self.wm[(i * n_a + a) * n_p..(i * n_a + a + 1) * n_p];
                    for b in 0..n_a {
                        let y = &self.m[(j * n_a + b) * n_p..(j * n_a + b + 1) * n_p];
                        self.cross[((i * n_v + j) * n_a + a) * n_a + b] = dot(x, y);
                    }
                }
            }
        }
    }

    /// The agents planned for.
    pub fn active(&self) -> &[usize] {
        &self.active
    }

    /// The score of one joint action: `a[p]` is the action index of the p-th agent
    /// planned for.
    pub fn score(&mut self, a: &[usize]) -> f64 {
        let (n_v, n_a, m) = (self.n_v, self.n_a, self.active.len());
        let mut cond = 0.0;
        for p in 0..m {
            let i = self.active[p];
            let ii = i * n_a + a[p];
            // [eq:gaussian_approx] Σ̂_ii = Σw(Σ̃ + m²) − μ̂²
            self.mat[p * m + p] = self.s2[ii] - self.s1[ii] * self.s1[ii];
            cond += self.lsum[ii];
            for q in p + 1..m {
                let j = self.active[q];
                let jj = j * n_a + a[q];
                // Σ̂_ij = Σw m_i m_j − μ̂_i μ̂_j
                let c = self.cross[((i * n_v + j) * n_a + a[p]) * n_a + a[q]] - self.s1[ii] * self.s1[jj];
                self.mat[p * m + q] = c;
                self.mat[q * m + p] = c;
            }
        }
        match cholesky_logdet(&mut self.mat, m) {
            Some(logdet) => logdet - cond,
            None => f64::NEG_INFINITY,
        }
    }

    /// Scores every joint action of the agents planned for into `out` (length
    /// |A|^n_active), the first agent's action slowest.
    pub fn score_exhaustive(&mut self, out: &mut [f64]) {
        let mut digits = vec![0usize; self.active.len()];
        for slot in out.iter_mut() {
            *slot = self.score(&digits);
            for d in digits.iter_mut().rev() {
                *d += 1;
                if *d < self.n_a {
                    break;
                }
                *d = 0;
            }
        }
    }

    /// Coordinate ascent over agents: start each agent at its own best action, then
    /// sweep agents in order, moving one agent to its best action given the others
    /// (ties to the smallest index) only when that beats the current score beyond the
    /// tie tolerance. Stops when a sweep changes nothing; returns actions and score.
    pub fn coordinate_ascent(&mut self) -> (Vec<usize>, f64) {
        let (m, n_a) = (self.active.len(), self.n_a);
        let mut a: Vec<usize> = self
            .active
            .clone()
            .into_iter()
            .map(|i| {
                let marginal: Vec<f64> = (0..n_a)
                    .map(|b| {
                        let ii = i * n_a + b;
                        (self.s2[ii] - self.s1[ii] * self.s1[ii]).ln() - self.lsum[ii]
                    })
                    .collect();
                crate::select_argmax(&marginal)
            })
            .collect();
        let mut best = self.score(&a);
        let mut candidates = vec![0.0; n_a];
        for _sweep in 0..100 {
            let mut changed = false;
            for i in 0..m {
                let keep = a[i];
                for (b, c) in candidates.iter_mut().enumerate() {
                    a[i] = b;
                    *c = self.score(&a);
                }
                let pick = crate::select_argmax(&candidates);
                let improves = if best.is_finite() {
                    candidates[pick] > best + TIE_TOLERANCE * (1.0 + best.abs())
                } else {
                    candidates[pick].is_finite()
                };
                if improves {
                    a[i] = pick;
                    best = candidates[pick];
                    changed = true;
                } else {
                    a[i] = keep;
                }
            }
            if !changed {
                break;
            }
        }
        (a, best)
    }
}
