//! The factored evaluation of [eq:optimization_approx].
//!
//! Everything about agent i depends only on its own action a_i, so the per-particle
//! work is done once per (agent, action) rather than once per joint action:
//! m_ik(a), Σ̃_ik(a) and the weighted sums Σw m, Σw (Σ̃ + m²), Σw log Σ̃. The coupling
//! Σ_k w_k m_ik(a) m_jk(b) is one dot product per agent pair and action pair, computed
//! when a search first asks for it (the exhaustive search asks for all of them, the
//! scalable ones for the pairs their sweeps visit). Each joint action is then an
//! n_v×n_v matrix Σ̂ and its log-determinant.
//!
//! Resampled copies. After resampling, a particle is often a bit-for-bit copy of the
//! one before it (same θ and, for every agent, the same μ and Σ), and copies stay
//! copies: the filter's update is deterministic given those values. Such a run of
//! copies predicts the same m and Σ̃ for every agent and action, so it enters every sum
//! once, with the run's total weight: the sums run over the G runs ("groups") instead
//! of the n_p particles ([`Moments::FoldCopies`]). After a few ticks of the closed loop
//! G is a few hundred or fewer (the whole set can collapse to 2–10 distinct particles),
//! which is where most of the speed of the scalable searches comes from.
//!
//! Folding changes the order of the additions, so the scores move by rounding, and
//! once the particle set has collapsed the scores themselves are of the order of the
//! tie tolerance (the information left is ~1e-9): rounding then decides ties. So the
//! exhaustive search folds, and where its choice is not clear by a margin
//! ([`crate::choice_is_clear`]) scores again particle by particle, in particle order
//! ([`Moments::PerParticle`], sharing only the predictions of copies). Its choice is
//! then the per-particle sums' choice whenever folding moves no score by more than the
//! margin, which `swarmloc bench planner` measures on real beliefs (largest move
//! found: well inside it).
//!
//! With this motion model the predicted position, F and Σ̄ do not depend on the action
//! (the bank angle changes only the next heading), and H = h·(c ∇φ + q) with
//! c = −2φ ln γ, ∇φ = (∂bearing/∂x, ∂bearing/∂y, −1) and q = −∇ln(d² + β) both
//! action-independent. So per (agent, group) the three quadratic forms
//! A = ∇φᵀΣ̄∇φ, B = ∇φᵀΣ̄q, C = qᵀΣ̄q are computed once, and per action
//! Σ̃ = h²(c²A + 2cB + C) + R costs one exp, one log and a few flops.

use crate::PlannerConfig;
use nalgebra::Vector3;
use swarmloc_common::BeliefView;
use swarmloc_common::belief::AGENT_BLOCKS;
use swarmloc_common::models::{Predicted, Predictions, wrap_angle};

/// The values one agent's prediction under one particle reads: θx, θy and the agent's
/// [`AGENT_BLOCKS`] (μ, Σ's upper triangle).
const INPUTS: usize = 2 + AGENT_BLOCKS;

/// How the weighted sums over the particles are taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Moments {
    /// Particle by particle, in particle order.
    PerParticle,
    /// Each run of consecutive bit-for-bit copies once, with its total weight.
    FoldCopies,
}

/// Scratch memory and per-(agent, action) moments of one belief.
#[derive(Debug, Clone, Default)]
pub struct FastEvaluator {
    n_a: usize,
    /// The agents planned for (belief indices), ascending: all of them unless told
    /// otherwise; the others are left out of the objective, as if they were not in the
    /// swarm. Below, `p` and `q` are positions in this list.
    active: Vec<usize>,
    /// Heading change per action, (g/V) tan u · dt.
    turns: Vec<f64>,
    /// The first particle of each group of consecutive copies, and the group's weight.
    group_first: Vec<usize>,
    group_w: Vec<f64>,
    /// Per particle: differs from its predecessor (scratch of the grouping).
    differs: Vec<bool>,
    /// m_pg(a) at [(p·n_a + a)·G + g].
    m: Vec<f64>,
    /// W_g m_pg(a), same layout.
    wm: Vec<f64>,
    /// μ̂_p(a) = Σ W m, at [p·n_a + a].
    s1: Vec<f64>,
    /// Σ W (Σ̃ + m²).
    s2: Vec<f64>,
    /// Σ W log Σ̃.
    lsum: Vec<f64>,
    /// Σ̂_pp(a) = s2 − s1².
    var: Vec<f64>,
    /// Σ_g W_g m_pg(a) m_qg(b) for p < q, at [(pair(p, q)·n_a + a)·n_a + b], valid where
    /// `cross_stamp` equals `generation`.
    cross: Vec<f64>,
    cross_stamp: Vec<u32>,
    generation: u32,
    /// How many cross moments this belief has needed so far (each one dot product).
    n_cross: u64,
    /// m × m scratch for Σ̂ and the Cholesky rows of the exhaustive search.
    mat: Vec<f64>,
    /// h, Σ̃ and ln Σ̃ per action of the (agent, group) at hand.
    pred_h: Vec<f64>,
    pred_s: Vec<f64>,
    pred_ln_s: Vec<f64>,
    /// Per group: its values for the agent at hand differ from the previous group's.
    changed: Vec<bool>,
    /// Σ̃ and ln Σ̃ of the agent at hand, at [a·G + g].
    pred_rows_s: Vec<f64>,
    pred_rows_ln_s: Vec<f64>,
    /// The action-independent predictions of the last belief prepared, per agent.
    shared: Predictions,
}

/// The action count with a single fused pass per agent ([`agent_pass`]; the default
/// scenario's five); other counts predict into rows first and sum them after.
const FUSED_ACTIONS: usize = 5;

/// How many actions' sums [`Rows::sums`] takes at once.
const SUM_ROWS: usize = 5;

/// One agent's predictions, at [a·G + g], and the group weights.
struct Rows<'a> {
    w: &'a [f64],
    m: &'a [f64],
    s: &'a [f64],
    ln_s: &'a [f64],
}

impl Rows<'_> {
    /// For actions a0..a0 + R: W m into `wm` (R rows of G) and the three sums
    /// (Σ W m, Σ W (Σ̃ + m²), Σ W ln Σ̃), each added up from 0 in group order.
    #[inline]
    fn sums<const R: usize>(&self, a0: usize, wm: &mut [f64]) -> [[f64; 3]; R] {
        let n_g = self.w.len();
        let row = |v: &[f64], r: usize| -> std::ops::Range<usize> {
            debug_assert!(v.len() >= (a0 + r + 1) * n_g);
            (a0 + r) * n_g..(a0 + r + 1) * n_g
        };
        let m: [&[f64]; R] = std::array::from_fn(|r| &self.m[row(self.m, r)]);
        let s: [&[f64]; R] = std::array::from_fn(|r| &self.s[row(self.s, r)]);
        let l: [&[f64]; R] = std::array::from_fn(|r| &self.ln_s[row(self.ln_s, r)]);
        let mut acc = [[0.0f64; 3]; R];
        for (g, &wg) in self.w.iter().enumerate() {
            for r in 0..R {
                let (h, sv, ln) = (m[r][g], s[r][g], l[r][g]);
                wm[r * n_g + g] = wg * h;
                acc[r][0] += wg * h;
                acc[r][1] += wg * (sv + h * h);
                acc[r][2] += wg * ln;
            }
        }
        acc
    }
}

/// Σ x_k y_k with four running sums in a fixed order: deterministic, and fast.
#[inline]
pub(crate) fn dot(x: &[f64], y: &[f64]) -> f64 {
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

/// m = h, Σ̃ and ln Σ̃ for every action (heading change `turns[a]`) of one agent
/// under particle `k`, `input` = (θx, θy, μ, Σ upper triangle); returns the
/// action-independent part, which the filter's next update shares.
#[inline]
fn predict_into(
    cfg: &PlannerConfig,
    turns: &[f64],
    k: usize,
    input: &[f64; INPUTS],
    pred_h: &mut [f64],
    pred_s: &mut [f64],
    pred_ln_s: &mut [f64],
) -> Predicted {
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
    for (a, &turn) in turns.iter().enumerate() {
        let phi = wrap_angle(g.bearing_rad - (psi + turn));
        let h = cfg.sensor.h_from(&g, phi);
        let c = -2.0 * phi * ln_gamma;
        // Σ̃ = H Σ̄ Hᵀ + R with H = h (c ∇φ + q)
        let s = h * h * (c * c * qa + 2.0 * c * qb + qc) + r;
        pred_h[a] = h;
        pred_s[a] = s;
        pred_ln_s[a] = s.ln();
    }
    Predicted {
        k,
        input: *input,
        mu_bar_xy: [mu_bar.x, mu_bar.y],
        sigma_bar,
        geometry: g,
    }
}

/// One agent's pass over the groups with N actions: a prediction where the agent's
/// values change (`changed`), then per group and action m and W m into `m` and `wm`
/// (rows of G) and the three sums Σ W m, Σ W (Σ̃ + m²), Σ W ln Σ̃, each a running total
/// from 0 in group order.
#[allow(clippy::too_many_arguments)]
#[inline]
fn agent_pass<const N: usize>(
    cfg: &PlannerConfig,
    turns: &[f64],
    changed: &[bool],
    first: &[usize],
    w: &[f64],
    columns: &[&[f64]; INPUTS],
    m: &mut [f64],
    wm: &mut [f64],
    shared: &mut Vec<Predicted>,
) -> [[f64; 3]; N] {
    let n_g = w.len();
    let mut acc = [[0.0f64; 3]; N];
    let (mut h, mut s, mut l) = ([0.0f64; N], [0.0f64; N], [0.0f64; N]);
    for g in 0..n_g {
        if changed[g] {
            let k = first[g];
            let input: [f64; INPUTS] = std::array::from_fn(|c| columns[c][k]);
            shared.push(predict_into(cfg, turns, k, &input, &mut h, &mut s, &mut l));
        }
        let wg = w[g];
        for r in 0..N {
            m[r * n_g + g] = h[r];
            wm[r * n_g + g] = wg * h[r];
            acc[r][0] += wg * h[r];
            acc[r][1] += wg * (s[r] + h[r] * h[r]);
            acc[r][2] += wg * l[r];
        }
    }
    acc
}

/// How many dot products [`dots`] takes at once.
const DOT_ROWS: usize = 5;

/// [`dot`] of each x with the same y, in one pass over y; each result bit for bit
/// that of [`dot`].
#[inline]
fn dots<const R: usize>(xs: [&[f64]; R], y: &[f64]) -> [f64; R] {
    let n = y.len();
    let body = n - n % 4;
    let mut acc = [[0.0f64; 4]; R];
    for c in (0..body).step_by(4) {
        let yc = &y[c..c + 4];
        for (acc_r, x) in acc.iter_mut().zip(&xs) {
            let xc = &x[c..c + 4];
            for l in 0..4 {
                acc_r[l] += xc[l] * yc[l];
            }
        }
    }
    std::array::from_fn(|r| {
        let tail: f64 = xs[r][body..n].iter().zip(&y[body..]).map(|(a, b)| a * b).sum();
        let a = &acc[r];
        (a[0] + a[1]) + (a[2] + a[3]) + tail
    })
}

/// Whether every value is finite: x · 0 is ±0 for a finite x and NaN otherwise, and
/// eight independent sums of those let the compiler vectorize the scan (an early-exit
/// `all(is_finite)` does not).
pub fn all_finite(data: &[f64]) -> bool {
    let mut acc = [0.0f64; 8];
    let chunks = data.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v * 0.0;
        }
    }
    acc.iter().all(|a| *a == 0.0) && rest.iter().all(|v| v.is_finite())
}

/// The index of the unordered pair p < q among m agents.
#[inline]
fn pair_index(p: usize, q: usize, m: usize) -> usize {
    debug_assert!(p < q && q < m);
    p * (2 * m - p - 1) / 2 + (q - p - 1)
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

    /// m = h and Σ̃ for every action of one (agent, particle), into `pred_*`.
    fn predict(&mut self, cfg: &PlannerConfig, k: usize, input: &[f64; INPUTS]) -> Predicted {
        predict_into(
            cfg,
            &self.turns,
            k,
            input,
            &mut self.pred_h,
            &mut self.pred_s,
            &mut self.pred_ln_s,
        )
    }

    /// The action-independent predictions the last prepared belief was scored with:
    /// per agent, one for every particle whose inputs differ from its predecessor's
    /// (see `Predictions`), for the filter's update of that same belief.
    pub fn predictions(&self) -> &Predictions {
        &self.shared
    }

    /// Computes every per-(agent, action) moment of `belief`, for every agent; cross
    /// moments follow on demand.
    pub fn prepare(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>) {
        self.prepare_for(cfg, belief, &vec![true; belief.layout.n_agents]);
    }

    /// Splits the particles into runs of consecutive bit-for-bit copies over θ and the
    /// active agents' blocks (or one group per particle); fills `group_first` and
    /// `group_w`.
    fn group(&mut self, belief: &BeliefView<'_>, moments: Moments) {
        match moments {
            Moments::PerParticle => self.one_group_per_particle(belief),
            Moments::FoldCopies => self.fold_copies(belief, |_| {}),
        }
    }

    /// [`Self::group`] folding copies, and whether every value of the belief is
    /// finite, in the same pass: each block is tested right after its comparison,
    /// while it is still in cache (a belief just written by another process costs its
    /// cache misses once, not twice); the blocks the grouping does not read (the
    /// weights, inactive agents') are scanned on their own.
    fn group_checked(&mut self, belief: &BeliefView<'_>) -> bool {
        let mut bad = false;
        self.fold_copies(belief, |block| bad |= !all_finite(block));
        if !bad {
            let n_p = belief.layout.n_particles;
            bad |= !all_finite(belief.weights());
            let n_v = belief.layout.n_agents;
            for i in (0..n_v).filter(|i| !self.active.contains(i)) {
                let base = belief.layout.agent_base(i);
                bad |= !all_finite(&belief.data[base * n_p..(base + AGENT_BLOCKS) * n_p]);
            }
        }
        !bad
    }

    fn one_group_per_particle(&mut self, belief: &BeliefView<'_>) {
        self.group_first.clear();
        self.group_w.clear();
        self.group_first.extend(0..belief.layout.n_particles);
        self.group_w.extend_from_slice(belief.weights());
    }

    /// The runs of copies; `visit` sees every block the comparison read, after it.
    fn fold_copies(&mut self, belief: &BeliefView<'_>, mut visit: impl FnMut(&[f64])) {
        let n_p = belief.layout.n_particles;
        self.group_first.clear();
        self.group_w.clear();
        if n_p == 0 {
            return;
        }
        self.differs.clear();
        self.differs.resize(n_p, false);
        let mut mark = |block: &[f64]| {
            let (next, prev) = (&block[1..], &block[..n_p - 1]);
            for ((d, x), y) in self.differs[1..].iter_mut().zip(next).zip(prev) {
                *d |= x.to_bits() != y.to_bits();
            }
            visit(block);
        };
        mark(belief.theta_x());
        mark(belief.theta_y());
        for &i in &self.active {
            let base = belief.layout.agent_base(i);
            for c in 0..AGENT_BLOCKS {
                mark(belief.block(base + c));
            }
        }
        for (k, &wk) in belief.weights().iter().enumerate() {
            if k == 0 || self.differs[k] {
                self.group_first.push(k);
                self.group_w.push(wk);
            } else {
                *self.group_w.last_mut().expect("a group is open") += wk;
            }
        }
    }

    /// The same for the agents with `active[i]` only; [`Self::score`] and the searches
    /// then range over those agents' actions. Sums particle by particle.
    pub fn prepare_for(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>, active: &[bool]) {
        self.prepare_with(cfg, belief, active, Moments::PerParticle);
    }

    /// [`Self::prepare_for`] with the sums taken as `moments` says.
    pub fn prepare_with(
        &mut self,
        cfg: &PlannerConfig,
        belief: &BeliefView<'_>,
        active: &[bool],
        moments: Moments,
    ) {
        self.set_active(belief, active);
        self.group(belief, moments);
        self.moments(cfg, belief);
    }

    /// [`Self::prepare_with`] folding copies, for a belief from outside the process:
    /// `false`, and nothing prepared, when a value of it is not finite (the check runs
    /// in the grouping's pass over the belief, see [`Self::group`]).
    pub fn prepare_checked(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>, active: &[bool]) -> bool {
        self.set_active(belief, active);
        if !self.group_checked(belief) {
            return false;
        }
        self.moments(cfg, belief);
        true
    }

    /// The agents planned for: those with `active[i]` (an index beyond `active` is).
    fn set_active(&mut self, belief: &BeliefView<'_>, active: &[bool]) {
        let n_v = belief.layout.n_agents;
        self.active.clear();
        self.active
            .extend((0..n_v).filter(|&i| active.get(i).copied().unwrap_or(true)));
    }

    /// Every per-(agent, action) moment over the groups.
    fn moments(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>) {
        let (n_a, m, n_g) = (self.n_a, self.active.len(), self.group_first.len());
        let per_agent = n_a * n_g;
        self.m.resize(m * per_agent, 0.0);
        self.wm.resize(m * per_agent, 0.0);
        for v in [&mut self.s1, &mut self.s2, &mut self.lsum, &mut self.var] {
            v.clear();
            v.resize(m * n_a, 0.0);
        }
        self.pred_rows_s.resize(per_agent, 0.0);
        self.pred_rows_ln_s.resize(per_agent, 0.0);
        let (tx, ty) = (belief.theta_x(), belief.theta_y());
        self.shared.models = Some((cfg.motion, cfg.sensor, cfg.process_noise));
        self.shared
            .per_agent
            .resize_with(belief.layout.n_agents, Vec::new);
        for v in &mut self.shared.per_agent {
            v.clear();
        }
        for p in 0..m {
            let agent = self.active[p];
            let base = belief.layout.agent_base(agent);
            let blocks: [&[f64]; AGENT_BLOCKS] = std::array::from_fn(|c| belief.block(base + c));
            // Pass 1: m, Σ̃ and ln Σ̃ of every (action, group), at [a·G + g]. A group
            // whose values for this agent equal the previous group's (a resampled copy,
            // or a particle that differs only in another agent) predicts the same: one
            // prediction per run of equal groups (exact; see the estimator's
            // ekf_step_agent). "Equal" is `==` on every value.
            self.changed.clear();
            self.changed.resize(n_g, false);
            if n_g > 0 {
                self.changed[0] = true;
            }
            let per_particle = n_g == belief.layout.n_particles;
            if per_particle {
                let all: [&[f64]; INPUTS] = std::array::from_fn(|c| match c {
                    0 => &tx[..n_g],
                    1 => &ty[..n_g],
                    _ => &blocks[c - 2][..n_g],
                });
                for (k, c) in self.changed.iter_mut().enumerate().skip(1) {
                    *c = all.iter().any(|b| b[k] != b[k - 1]);
                }
            } else {
                for g in 1..n_g {
                    let (k, k0) = (self.group_first[g], self.group_first[g - 1]);
                    self.changed[g] = [tx, ty].into_iter().chain(blocks).any(|b| b[k] != b[k0]);
                }
            }
            if n_a == FUSED_ACTIONS {
                let columns: [&[f64]; INPUTS] = std::array::from_fn(|c| match c {
                    0 => tx,
                    1 => ty,
                    _ => blocks[c - 2],
                });
                let range = p * per_agent..(p + 1) * per_agent;
                let sums = agent_pass::<FUSED_ACTIONS>(
                    cfg,
                    &self.turns,
                    &self.changed,
                    &self.group_first,
                    &self.group_w,
                    &columns,
                    &mut self.m[range.clone()],
                    &mut self.wm[range],
                    &mut self.shared.per_agent[agent],
                );
                for (a, [s1, s2, l]) in sums.into_iter().enumerate() {
                    (self.s1[p * n_a + a], self.s2[p * n_a + a], self.lsum[p * n_a + a]) = (s1, s2, l);
                }
                continue;
            }
            let mut g0 = 0;
            while g0 < n_g {
                let g1 = (g0 + 1..n_g).find(|&g| self.changed[g]).unwrap_or(n_g);
                let k = self.group_first[g0];
                let mut input = [0.0; INPUTS];
                (input[0], input[1]) = (tx[k], ty[k]);
                for (v, b) in input[2..].iter_mut().zip(&blocks) {
                    *v = b[k];
                }
                let shared = self.predict(cfg, k, &input);
                self.shared.per_agent[agent].push(shared);
                for a in 0..n_a {
                    let run = a * n_g + g0..a * n_g + g1;
                    self.m[p * per_agent + run.start..p * per_agent + run.end].fill(self.pred_h[a]);
                    self.pred_rows_s[run.clone()].fill(self.pred_s[a]);
                    self.pred_rows_ln_s[run].fill(self.pred_ln_s[a]);
                }
                g0 = g1;
            }
            // Pass 2: the weighted sums, a few actions at a time so that each sum is one
            // running total in a register (each still added up in group order).
            let rows = Rows {
                w: &self.group_w,
                m: &self.m[p * per_agent..(p + 1) * per_agent],
                s: &self.pred_rows_s,
                ln_s: &self.pred_rows_ln_s,
            };
            let wm = &mut self.wm[p * per_agent..(p + 1) * per_agent];
            let mut a = 0;
            while a < n_a {
                let r = if a + SUM_ROWS <= n_a {
                    let sums = rows.sums::<SUM_ROWS>(a, &mut wm[a * n_g..(a + SUM_ROWS) * n_g]);
                    for (j, [s1, s2, l]) in sums.into_iter().enumerate() {
                        (
                            self.s1[p * n_a + a + j],
                            self.s2[p * n_a + a + j],
                            self.lsum[p * n_a + a + j],
                        ) = (s1, s2, l);
                    }
                    SUM_ROWS
                } else {
                    let [[s1, s2, l]] = rows.sums::<1>(a, &mut wm[a * n_g..(a + 1) * n_g]);
                    (self.s1[p * n_a + a], self.s2[p * n_a + a], self.lsum[p * n_a + a]) = (s1, s2, l);
                    1
                };
                a += r;
            }
        }
        for (v, (&s1, &s2)) in self.var.iter_mut().zip(self.s1.iter().zip(&self.s2)) {
            // [eq:gaussian_approx] Σ̂_ii = Σw(Σ̃ + m²) − μ̂²
            *v = s2 - s1 * s1;
        }
        let n_cross = m * m.saturating_sub(1) / 2 * n_a * n_a;
        if self.cross.len() != n_cross {
            self.cross = vec![0.0; n_cross];
            self.cross_stamp = vec![0; n_cross];
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.cross_stamp.fill(0);
            self.generation = 1;
        }
        self.n_cross = 0;
        self.mat.resize(m * m, 0.0);
    }

    /// The agents planned for.
    pub fn active(&self) -> &[usize] {
        &self.active
    }

    /// How many actions each agent has.
    pub fn n_actions(&self) -> usize {
        self.n_a
    }

    /// The number of groups of copies the particles were folded into.
    pub fn n_groups(&self) -> usize {
        self.group_first.len()
    }

    /// How many cross moments (dot products over the groups) this belief has needed.
    pub fn n_cross_computed(&self) -> u64 {
        self.n_cross
    }

    /// Σ̂_pp(a).
    #[inline]
    pub(crate) fn var(&self, p: usize, a: usize) -> f64 {
        self.var[p * self.n_a + a]
    }

    /// Σ_k w_k log Σ̃_pk(a).
    #[inline]
    pub(crate) fn lsum(&self, p: usize, a: usize) -> f64 {
        self.lsum[p * self.n_a + a]
    }

    /// Σ̂_pq for agent p taking action a and agent q action b (p ≠ q): the cross moment,
    /// computed the first time it is asked for, minus μ̂_p μ̂_q.
    #[inline]
    pub(crate) fn sigma_hat(&mut self, p: usize, a: usize, q: usize, b: usize) -> f64 {
        let (p, a, q, b) = if p < q { (p, a, q, b) } else { (q, b, p, a) };
        let (n_a, m) = (self.n_a, self.active.len());
        let idx = (pair_index(p, q, m) * n_a + a) * n_a + b;
        if self.cross_stamp[idx] != self.generation {
            let n_g = self.group_first.len();
            let x = &self.wm[(p * n_a + a) * n_g..(p * n_a + a + 1) * n_g];
            let y = &self.m[(q * n_a + b) * n_g..(q * n_a + b + 1) * n_g];
            self.cross[idx] = dot(x, y);
            self.cross_stamp[idx] = self.generation;
            self.n_cross += 1;
        }
        // Σ̂_ij = Σw m_i m_j − μ̂_i μ̂_j
        self.cross[idx] - self.s1[p * n_a + a] * self.s1[q * n_a + b]
    }

    /// Every cross moment, for the exhaustive search: per agent pair and action b of
    /// the second agent, the dot products with every action of the first in one pass
    /// ([`dots`]: each the same arithmetic as [`dot`]).
    fn fill_cross(&mut self) {
        let (n_a, m, n_g) = (self.n_a, self.active.len(), self.group_first.len());
        let row = |p: usize, a: usize| (p * n_a + a) * n_g..(p * n_a + a + 1) * n_g;
        for p in 0..m {
            for q in p + 1..m {
                let pair = pair_index(p, q, m);
                for b in 0..n_a {
                    let y = &self.m[row(q, b)];
                    let mut a = 0;
                    while a < n_a {
                        let idx = |a: usize| (pair * n_a + a) * n_a + b;
                        if a + DOT_ROWS <= n_a {
                            let xs: [&[f64]; DOT_ROWS] = std::array::from_fn(|r| &self.wm[row(p, a + r)]);
                            let d = dots(xs, y);
                            for (r, v) in d.into_iter().enumerate() {
                                self.cross[idx(a + r)] = v;
                                self.cross_stamp[idx(a + r)] = self.generation;
                            }
                            a += DOT_ROWS;
                        } else {
                            self.cross[idx(a)] = dot(&self.wm[row(p, a)], y);
                            self.cross_stamp[idx(a)] = self.generation;
                            a += 1;
                        }
                    }
                }
            }
        }
        self.n_cross += (m * m.saturating_sub(1) / 2 * n_a * n_a) as u64;
    }

    /// The score of one joint action: `a[p]` is the action index of the p-th agent
    /// planned for. One Cholesky factorization of Σ̂.
    pub fn score(&mut self, a: &[usize]) -> f64 {
        let m = self.active.len();
        let mut mat = std::mem::take(&mut self.mat);
        let mut cond = 0.0;
        for p in 0..m {
            mat[p * m + p] = self.var(p, a[p]);
            cond += self.lsum(p, a[p]);
            for q in p + 1..m {
                let c = self.sigma_hat(p, a[p], q, a[q]);
                mat[p * m + q] = c;
                mat[q * m + p] = c;
            }
        }
        let logdet = crate::cholesky_logdet(&mut mat, m);
        self.mat = mat;
        match logdet {
            Some(logdet) => logdet - cond,
            None => f64::NEG_INFINITY,
        }
    }

    /// Scores every joint action of the agents planned for into `out` (length
    /// |A|^n_active), the first agent's action slowest; each equal, bit for bit, to
    /// [`Self::score`] of that joint action.
    ///
    /// Row p of the Cholesky factor L of Σ̂ depends only on the actions of agents 0..=p,
    /// so in index order it is recomputed only when one of those changes: per joint
    /// action only the last row, one log and a few flops. The rows are the same
    /// arithmetic as [`crate::cholesky_logdet`]'s columns, in the same order.
    pub fn score_exhaustive(&mut self, out: &mut [f64]) {
        let (m, n_a) = (self.active.len(), self.n_a);
        if m == 0 {
            out.fill(0.0);
            return;
        }
        self.fill_cross();
        let mut l = std::mem::take(&mut self.mat);
        let mut digits = vec![0usize; m];
        // Per row: log-determinant and Σ lsum of rows 0..=p (NaN once a pivot failed).
        let mut logdet = vec![0.0f64; m];
        let mut cond = vec![0.0f64; m];
        let mut ok = vec![false; m];
        let mut from = 0;
        for slot in out.iter_mut() {
            for p in from..m {
                if p > 0 && !ok[p - 1] {
                    ok[p] = false;
                    continue;
                }
                let d_p = digits[p];
                for q in 0..p {
                    let mut v = self.sigma_hat(q, digits[q], p, d_p);
                    for r in 0..q {
                        v -= l[p * m + r] * l[q * m + r];
                    }
                    l[p * m + q] = v / l[q * m + q];
                }
                let mut d = self.var(p, d_p);
                for r in 0..p {
                    d -= l[p * m + r] * l[p * m + r];
                }
                if !(d > 0.0 && d.is_finite()) {
                    ok[p] = false;
                    continue;
                }
                l[p * m + p] = d.sqrt();
                let (ld0, c0) = if p == 0 {
                    (0.0, 0.0)
                } else {
                    (logdet[p - 1], cond[p - 1])
                };
                logdet[p] = ld0 + d.ln();
                cond[p] = c0 + self.lsum(p, d_p);
                ok[p] = true;
            }
            *slot = if ok[m - 1] {
                logdet[m - 1] - cond[m - 1]
            } else {
                f64::NEG_INFINITY
            };
            // Next joint action; `from` is the slowest digit that changed.
            from = m;
            while from > 0 {
                from -= 1;
                digits[from] += 1;
                if digits[from] < n_a {
                    break;
                }
                digits[from] = 0;
            }
        }
        self.mat = l;
    }

    /// Each agent's own best action: the argmax (tie rule) of log Σ̂_pp(a) − Σw log Σ̃,
    /// its score were it alone.
    pub(crate) fn marginal_best(&self) -> Vec<usize> {
        let n_a = self.n_a;
        (0..self.active.len())
            .map(|p| {
                let marginal: Vec<f64> = (0..n_a).map(|b| self.var(p, b).ln() - self.lsum(p, b)).collect();
                crate::select_argmax(&marginal)
            })
            .collect()
    }
}
