//! Planning over a horizon of H ticks (the `lookahead` method's `lookahead.horizon`):
//! each agent picks an open-loop sequence of H bank angles, and the objective is the
//! mutual information between the target and all agents' measurements over the
//! horizon, under the paper's Gaussian approximation [eq:optimization_approx]:
//!
//!   score(σ) = log|Σ̂(σ)| − Σ_k w_k Σ_i Σ_h log Σ̃_ikh(σ_i),
//!
//! Σ̂ the (n_v·H)² weighted covariance of the predicted measurements m_ikh (row i·H + h)
//! with Σ̃_ikh on its diagonal, as the paper's Σ̂ has Σ̃_ik on its diagonal. Along a
//! sequence each agent's EKF is rolled forward open loop: μ̄ = f(μ, u_h),
//! Σ̄ = FΣFᵀ + P, m = h(μ̄, θ_k), Σ̃ = HΣ̄Hᵀ + R, then Σ ← Σ̄ − Σ̄Hᵀ HΣ̄ / Σ̃ (the
//! covariance after that measurement, which does not depend on its value) and μ ← μ̄
//! (its expectation). As in the paper, the measurements are taken as conditionally
//! independent given θ (exact across agents; across one agent's ticks it leaves out the
//! pose error they share). With H = 1 this is the paper's objective: [`reference_scores`]
//! is then `reference.rs` bit for bit (tested), and the planner runs today's search.
//!
//! The search is the scalable one of the planning issue, over sequences: coordinate
//! ascent from each agent's own best sequence, sweeping single-agent improvements
//! (each an (n_v·H)² Cholesky) until none is better by more than the tie tolerance.
//! Copies are folded into groups with their total weight (see `fast.rs`); a belief
//! with more than [`MAX_GROUPS`] distinct particles (after a move step, or before the
//! first resamplings) is planned on [`MAX_GROUPS`] of them picked deterministically by
//! weight, which bounds the cost of a plan. The plan's
//! controls are the first action of each agent's best sequence (receding horizon).

use crate::{PlannerConfig, TIE_TOLERANCE, cholesky_logdet, select_argmax};
use nalgebra::{Matrix3, Vector2};
use swarmloc_common::belief::{AGENT_BLOCKS, TARGET_BLOCKS};
use swarmloc_common::{BeliefView, Pose};

/// The most distinct particles the horizon objective is rolled out for; a belief with
/// more is planned on this many picked by weight (see [`HorizonEvaluator::prepare`]).
pub const MAX_GROUPS: usize = 100;

/// One open-loop step of an agent's EKF: (μ̄, Σ after the measurement, m, Σ̃).
#[inline]
fn roll(
    cfg: &PlannerConfig,
    mu: &Pose,
    sigma: &Matrix3<f64>,
    u: f64,
    theta: &Vector2<f64>,
) -> (Pose, Matrix3<f64>, f64, f64) {
    let mu_bar = cfg.motion.f(mu, u);
    let f_x = cfg.motion.jacobian(mu);
    let sigma_bar = f_x * sigma * f_x.transpose() + cfg.process_noise;
    let (m, h_x) = cfg.sensor.h_and_jacobian(&mu_bar, theta);
    let sh = sigma_bar * h_x.transpose();
    let s = (h_x * sigma_bar * h_x.transpose()).x + cfg.sensor.noise_var();
    (mu_bar, sigma_bar - sh * sh.transpose() / s, m, s)
}

/// The digits of sequence `index` (first tick slowest) over `n_a` actions.
fn sequence(mut index: usize, n_a: usize, h: usize) -> Vec<usize> {
    let mut d = vec![0; h];
    for v in d.iter_mut().rev() {
        *v = index % n_a;
        index /= n_a;
    }
    d
}

/// Algorithm 1 of the paper as written, over sequences: for joint sequence `seq[i]`
/// (a sequence index per agent), every particle rolled out in full. Slow on purpose:
/// the definition the planner's evaluation is tested against. At H = 1 its arithmetic
/// is `reference.rs`'s, operation for operation.
#[allow(clippy::needless_range_loop)] // reference.rs's loops, index for index
pub fn reference_scores(
    cfg: &PlannerConfig,
    belief: &BeliefView<'_>,
    horizon: usize,
    joint: &[Vec<usize>],
) -> Vec<f64> {
    let (n_p, n_v) = (belief.layout.n_particles, belief.layout.n_agents);
    let w = belief.weights();
    let n_a = cfg.actions.len();
    let d = n_v * horizon;
    let mut m = vec![0.0; d * n_p];
    let mut s = vec![0.0; d * n_p];
    joint
        .iter()
        .map(|seq| {
            for i in 0..n_v {
                let acts = sequence(seq[i], n_a, horizon);
                for k in 0..n_p {
                    let (mut mu, mut sigma) = (belief.mu(i, k), belief.sigma(i, k));
                    for (h, &a) in acts.iter().enumerate() {
                        let u = cfg.actions[a];
                        // [eq:EKFprior], in reference.rs's order
                        let mu_bar = cfg.motion.f(&mu, u);
                        let f_x = cfg.motion.jacobian(&mu);
                        let sigma_bar = f_x * sigma * f_x.transpose() + cfg.process_noise;
                        let (mu_tilde, h_x) = cfg.sensor.h_and_jacobian(&mu_bar, &belief.theta(k));
                        let r = (i * horizon + h) * n_p + k;
                        m[r] = mu_tilde;
                        s[r] = (h_x * sigma_bar * h_x.transpose()).x + cfg.sensor.noise_var();
                        let sh = sigma_bar * h_x.transpose();
                        sigma = sigma_bar - sh * sh.transpose() / s[r];
                        mu = mu_bar;
                    }
                }
            }
            crate::reference::gaussian_objective(w, &m, &s, d)
        })
        .collect()
}

/// Per-belief moments of every (agent, sequence) and the search over them.
#[derive(Debug, Clone, Default)]
pub struct HorizonEvaluator {
    horizon: usize,
    n_seq: usize,
    /// The agents planned for (belief indices).
    active: Vec<usize>,
    group_first: Vec<usize>,
    group_w: Vec<f64>,
    /// W_g m_pgh(σ) at [((p·n_seq + σ)·H + h)·G + g].
    wm: Vec<f64>,
    /// m at the same index.
    m: Vec<f64>,
    /// Σ W m and Σ W (Σ̃ + m²) per (p, σ, h); Σ W Σ_h log Σ̃ per (p, σ).
    s1: Vec<f64>,
    s2: Vec<f64>,
    lsum: Vec<f64>,
    mat: Vec<f64>,
    scores: Vec<f64>,
}

impl HorizonEvaluator {
    /// Groups copies, then rolls every active agent's EKF along every sequence.
    pub fn prepare(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>, active: &[bool], horizon: usize) {
        let (n_p, n_v) = (belief.layout.n_particles, belief.layout.n_agents);
        let n_a = cfg.actions.len();
        self.horizon = horizon;
        self.n_seq = n_a.pow(horizon as u32);
        self.active.clear();
        self.active
            .extend((0..n_v).filter(|&i| active.get(i).copied().unwrap_or(true)));
        // Groups of consecutive bit-for-bit copies (θ, every agent's μ and Σ).
        self.group_first.clear();
        self.group_w.clear();
        let w = belief.weights();
        let blocks = TARGET_BLOCKS + AGENT_BLOCKS * n_v;
        let copy = |k: usize, j: usize| {
            (0..blocks)
                .filter(|&b| b != 2)
                .all(|b| belief.data[b * n_p + k] == belief.data[b * n_p + j])
        };
        let distinct = (0..n_p).filter(|&k| k == 0 || !copy(k, k - 1)).count();
        if distinct <= MAX_GROUPS {
            for (k, &wk) in w.iter().enumerate() {
                if k > 0 && copy(k, k - 1) {
                    *self.group_w.last_mut().expect("a group before a copy") += wk;
                } else {
                    self.group_first.push(k);
                    self.group_w.push(wk);
                }
            }
        } else {
            // Too many distinct particles to roll out every sequence for: plan on
            // MAX_GROUPS of them picked deterministically by the weight CDF (pointers at
            // (j + ½)/MAX_GROUPS, no random draw), each with weight 1/MAX_GROUPS.
            let step = 1.0 / MAX_GROUPS as f64;
            let (mut k, mut cdf) = (0, w[0]);
            for j in 0..MAX_GROUPS {
                let u = (j as f64 + 0.5) * step;
                while u > cdf && k < n_p - 1 {
                    k += 1;
                    cdf += w[k];
                }
                if self.group_first.last().is_some_and(|&f| copy(f, k)) {
                    *self.group_w.last_mut().expect("a group before a copy") += step;
                } else {
                    self.group_first.push(k);
                    self.group_w.push(step);
                }
            }
        }
        let n_g = self.group_first.len();
        let (n_act, h_len, n_seq) = (self.active.len(), horizon, self.n_seq);
        let rows = n_act * n_seq * h_len;
        self.m.clear();
        self.m.resize(rows * n_g, 0.0);
        self.wm.clear();
        self.wm.resize(rows * n_g, 0.0);
        self.s1.clear();
        self.s1.resize(rows, 0.0);
        self.s2.clear();
        self.s2.resize(rows, 0.0);
        self.lsum.clear();
        self.lsum.resize(n_act * n_seq, 0.0);
        // Per group, a depth-first walk of the sequence tree shares every prefix.
        let mut stack: Vec<(Pose, Matrix3<f64>)> = Vec::with_capacity(h_len + 1);
        let mut ln_prefix = vec![0.0; h_len + 1];
        let (mut ms, mut ss) = (vec![0.0; h_len], vec![0.0; h_len]);
        for (p, &i) in self.active.iter().enumerate() {
            for (g, (&k, &wg)) in self.group_first.iter().zip(&self.group_w).enumerate() {
                let theta = belief.theta(k);
                stack.clear();
                stack.push((belief.mu(i, k), belief.sigma(i, k)));
                // Walk sequences in order; recompute from the deepest shared prefix
                // (the values of the shared ticks stay in `ms`, `ss`, `ln_prefix`).
                let mut prev: Vec<usize> = Vec::new();
                for seq in 0..n_seq {
                    let acts = sequence(seq, n_a, h_len);
                    let shared = prev.iter().zip(&acts).take_while(|(a, b)| a == b).count();
                    stack.truncate(shared + 1);
                    for (h, &a) in acts.iter().enumerate().skip(shared) {
                        let (mu, sigma) = stack[h];
                        let (mu2, sigma2, m, s) = roll(cfg, &mu, &sigma, cfg.actions[a], &theta);
                        stack.push((mu2, sigma2));
                        ms[h] = m;
                        ss[h] = s;
                        ln_prefix[h + 1] = ln_prefix[h] + s.ln();
                    }
                    for h in 0..h_len {
                        let (m, s) = (ms[h], ss[h]);
                        let r = (p * n_seq + seq) * h_len + h;
                        self.m[r * n_g + g] = m;
                        self.wm[r * n_g + g] = wg * m;
                        self.s1[r] += wg * m;
                        self.s2[r] += wg * (s + m * m);
                    }
                    self.lsum[p * n_seq + seq] += wg * ln_prefix[h_len];
                    prev = acts;
                }
            }
        }
    }

    /// Σ_g W m_a m_b for two rows (flat row indices).
    fn cross(&self, a: usize, b: usize) -> f64 {
        let n_g = self.group_w.len();
        crate::fast::dot(&self.wm[a * n_g..(a + 1) * n_g], &self.m[b * n_g..(b + 1) * n_g])
    }

    /// The objective of joint sequence `seq` (one sequence index per active agent).
    pub fn score(&mut self, seq: &[usize]) -> f64 {
        let (h_len, n_seq) = (self.horizon, self.n_seq);
        let d = seq.len() * h_len;
        let row = |p: usize, h: usize| (p * n_seq + seq[p]) * h_len + h;
        let mut mat = std::mem::take(&mut self.mat);
        mat.clear();
        mat.resize(d * d, 0.0);
        let mut cond = 0.0;
        for (p, &sp) in seq.iter().enumerate() {
            cond += self.lsum[p * n_seq + sp];
            for h in 0..h_len {
                let a = row(p, h);
                let ia = p * h_len + h;
                mat[ia * d + ia] = self.s2[a] - self.s1[a] * self.s1[a];
                for q in 0..=p {
                    for h2 in 0..h_len {
                        let ib = q * h_len + h2;
                        if ib >= ia {
                            continue;
                        }
                        let b = row(q, h2);
                        let v = self.cross(a, b) - self.s1[a] * self.s1[b];
                        mat[ia * d + ib] = v;
                        mat[ib * d + ia] = v;
                    }
                }
            }
        }
        let score = cholesky_logdet(&mut mat, d).map_or(f64::NEG_INFINITY, |ld| ld - cond);
        self.mat = mat;
        score
    }

    /// Coordinate ascent over the agents' sequences from each agent's own best one;
    /// returns (sequence index per active agent, score).
    pub fn search(&mut self, max_sweeps: usize) -> (Vec<usize>, f64) {
        let n_act = self.active.len();
        let n_seq = self.n_seq;
        // Each agent's own best sequence, as if it flew alone.
        let mut seq: Vec<usize> = (0..n_act)
            .map(|p| {
                let mut own = std::mem::take(&mut self.scores);
                own.clear();
                for s in 0..n_seq {
                    let v = self.score_single(p, s);
                    own.push(v);
                }
                let best = select_argmax(&own);
                self.scores = own;
                best
            })
            .collect();
        let mut best = self.score(&seq);
        for _ in 0..max_sweeps {
            let mut changed = false;
            for p in 0..n_act {
                let mut cand = std::mem::take(&mut self.scores);
                cand.clear();
                let current = seq[p];
                for s in 0..n_seq {
                    seq[p] = s;
                    cand.push(self.score(&seq));
                }
                let pick = select_argmax(&cand);
                let threshold = best + TIE_TOLERANCE * (1.0 + best.abs());
                if pick != current && cand[pick] > threshold {
                    seq[p] = pick;
                    best = cand[pick];
                    changed = true;
                } else {
                    seq[p] = current;
                }
                self.scores = cand;
            }
            if !changed {
                break;
            }
        }
        (seq, best)
    }

    /// The objective of agent p (its position in the active list) alone on sequence s.
    fn score_single(&mut self, p: usize, s: usize) -> f64 {
        let h_len = self.horizon;
        let n_seq = self.n_seq;
        let mut mat = std::mem::take(&mut self.mat);
        mat.clear();
        mat.resize(h_len * h_len, 0.0);
        for h in 0..h_len {
            let a = (p * n_seq + s) * h_len + h;
            mat[h * h_len + h] = self.s2[a] - self.s1[a] * self.s1[a];
            for h2 in 0..h {
                let b = (p * n_seq + s) * h_len + h2;
                let v = self.cross(a, b) - self.s1[a] * self.s1[b];
                mat[h * h_len + h2] = v;
                mat[h2 * h_len + h] = v;
            }
        }
        let cond = self.lsum[p * n_seq + s];
        let score = cholesky_logdet(&mut mat, h_len).map_or(f64::NEG_INFINITY, |ld| ld - cond);
        self.mat = mat;
        score
    }

    /// The first action of sequence `seq` (its slowest digit).
    pub fn first_action(&self, seq: usize, n_a: usize) -> usize {
        seq / n_a.pow(self.horizon as u32 - 1)
    }

    /// The agents planned for.
    pub fn active(&self) -> &[usize] {
        &self.active
    }
}
