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
use crate::objective::{self, Objective};
use nalgebra::{Matrix3, Vector3};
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
    pred_c: Vec<f64>,
    /// Per group: its values for the agent at hand differ from the previous group's.
    changed: Vec<bool>,
    /// Σ̃, ln Σ̃ and c = −2φ ln γ of the agent at hand, at [a·G + g].
    pred_rows_s: Vec<f64>,
    pred_rows_ln_s: Vec<f64>,
    pred_rows_c: Vec<f64>,
    /// The action-independent predictions of the last belief prepared, per agent.
    pub(crate) shared: Predictions,
    /// (σ dt)² of this emitter's random walk per axis (0: static).
    walk_var: f64,
    /// Whether [`Self::prepare_with`] also takes the sums the coupling between
    /// emitters needs ([`Self::hbar`], [`Self::vbar`], [`Self::pbar`]).
    pub(crate) coupled: bool,
    /// H̄_p(a) = Σ W H, at [p·n_a + a] (with `coupled`).
    hbar: Vec<Vector3<f64>>,
    /// Σ W Σ̃, at [p·n_a + a] (with `coupled`).
    vbar: Vec<f64>,
    /// Σ W Σ̄ per agent (with `coupled`).
    pbar: Vec<Matrix3<f64>>,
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

/// What one emitter's predictions share: the models, each action's heading change
/// (g/V) tan u · dt, and the variance (σ dt)² of the emitter's random walk per axis.
#[derive(Clone, Copy)]
struct Predictor<'a> {
    cfg: &'a PlannerConfig,
    turns: &'a [f64],
    walk_var: f64,
}

/// Per action of the (agent, particle) at hand: m = h, Σ̃, ln Σ̃ and c = −2φ ln γ
/// (H = h (c ∇φ + q)).
struct PerAction<'a> {
    h: &'a mut [f64],
    s: &'a mut [f64],
    ln_s: &'a mut [f64],
    c: &'a mut [f64],
}

impl Predictor<'_> {
    /// m = h, Σ̃, ln Σ̃ and c for every action of one agent under particle `k`,
    /// `input` = (θx, θy, μ, Σ upper triangle); returns the action-independent part,
    /// which the filter's next update shares. A moving emitter's walk adds
    /// |∂h/∂θ|² (σ dt)² to Σ̃ (given θ_t, θ_{t+1} is θ_t plus the walk; ∂h/∂θ =
    /// −∂h/∂(x, y)): the quadratic forms take Σ̄ + (σ dt)² diag(1, 1, 0).
    #[inline]
    fn predict(&self, k: usize, input: &[f64; INPUTS], out: PerAction<'_>) -> Predicted {
        let cfg = self.cfg;
        let theta = nalgebra::Vector2::new(input[0], input[1]);
        let (mu, sigma) =
            swarmloc_common::belief::unpack_agent(input[2..].try_into().expect("nine agent values"));
        let (mu_bar, f_x) = cfg.motion.f_and_jacobian(&mu, 0.0);
        // [eq:EKFprior] Σ̄ = F Σ Fᵀ + P, shared by every action
        let sigma_bar = cfg.motion.predict_cov(&f_x, &sigma, &cfg.process_noise);
        let g = cfg.sensor.geometry(mu_bar.x, mu_bar.y, &theta);
        let grad_phi = Vector3::new(g.dbearing_dxy.x, g.dbearing_dxy.y, -1.0);
        let q = Vector3::new(g.dlnrange_dxy.x, g.dlnrange_dxy.y, 0.0);
        let quad = if self.walk_var > 0.0 {
            sigma_bar + Matrix3::from_diagonal(&Vector3::new(self.walk_var, self.walk_var, 0.0))
        } else {
            sigma_bar
        };
        let sg = quad * grad_phi;
        let (qa, qb, qc) = (grad_phi.dot(&sg), q.dot(&sg), q.dot(&(quad * q)));
        let psi = wrap_angle(mu.z);
        let (ln_gamma, r) = (cfg.sensor.ln_gamma(), cfg.sensor.noise_var());
        for (a, &turn) in self.turns.iter().enumerate() {
            let phi = wrap_angle(g.bearing_rad - (psi + turn));
            let h = cfg.sensor.h_from(&g, phi);
            let c = -2.0 * phi * ln_gamma;
            // Σ̃ = H Σ̄ Hᵀ + R with H = h (c ∇φ + q)
            let s = h * h * (c * c * qa + 2.0 * c * qb + qc) + r;
            out.h[a] = h;
            out.s[a] = s;
            out.ln_s[a] = s.ln();
            out.c[a] = c;
        }
        Predicted {
            k,
            input: *input,
            mu_bar_xy: [mu_bar.x, mu_bar.y],
            sigma_bar,
            geometry: g,
        }
    }
}

/// What one agent's fused pass over the groups reads: the predictor, which groups'
/// values changed, each group's first particle and weight, and the belief's columns
/// (θx, θy, the agent's nine blocks).
struct Pass<'a> {
    pred: Predictor<'a>,
    changed: &'a [bool],
    first: &'a [usize],
    w: &'a [f64],
    columns: [&'a [f64]; INPUTS],
}

/// Where it writes: m and W m (rows of G per action), with `JOINT` Σ̃ and c too (the
/// joint pass's inputs), and the predictions.
struct PassOut<'a> {
    m: &'a mut [f64],
    wm: &'a mut [f64],
    s: &'a mut [f64],
    c: &'a mut [f64],
    shared: &'a mut Vec<Predicted>,
}

/// One agent's pass over the groups with N actions: a prediction where the agent's
/// values change (`changed`), then per group and action m and W m into `m` and `wm`
/// (rows of G) and the three sums Σ W m, Σ W (Σ̃ + m²), Σ W ln Σ̃, each a running total
/// from 0 in group order.
#[inline]
fn agent_pass<const N: usize, const JOINT: bool>(pass: &Pass<'_>, out: &mut PassOut<'_>) -> [[f64; 3]; N] {
    let n_g = pass.w.len();
    let mut acc = [[0.0f64; 3]; N];
    let (mut h, mut s, mut l, mut c) = ([0.0f64; N], [0.0f64; N], [0.0f64; N], [0.0f64; N]);
    for g in 0..n_g {
        if pass.changed[g] {
            let k = pass.first[g];
            let input: [f64; INPUTS] = std::array::from_fn(|col| pass.columns[col][k]);
            let per_action = PerAction {
                h: &mut h,
                s: &mut s,
                ln_s: &mut l,
                c: &mut c,
            };
            out.shared.push(pass.pred.predict(k, &input, per_action));
        }
        let wg = pass.w[g];
        for r in 0..N {
            out.m[r * n_g + g] = h[r];
            out.wm[r * n_g + g] = wg * h[r];
            if JOINT {
                out.s[r * n_g + g] = s[r];
                out.c[r * n_g + g] = c[r];
            }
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
    /// Emitter 0's evaluator (the one emitter of the paper's scenario).
    pub fn new(cfg: &PlannerConfig) -> Self {
        Self::for_emitter(cfg, 0)
    }

    /// Emitter `e`'s evaluator: its random walk, if it has one, enters Σ̃.
    pub fn for_emitter(cfg: &PlannerConfig, e: usize) -> Self {
        let n_a = cfg.actions.len();
        Self {
            turns: cfg.actions.iter().map(|&u| cfg.motion.turn_rad(u)).collect(),
            n_a,
            pred_h: vec![0.0; n_a],
            pred_s: vec![0.0; n_a],
            pred_ln_s: vec![0.0; n_a],
            pred_c: vec![0.0; n_a],
            walk_var: cfg.emitters.get(e).map_or(0.0, |em| em.walk_var_m2),
            ..Self::default()
        }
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
        self.reset_moments(cfg, belief);
        for p in 0..self.active.len() {
            let agent = self.active[p];
            self.mark_changed(belief, agent);
            match (self.n_a == FUSED_ACTIONS, self.coupled) {
                (true, false) => self.agent_fused::<false>(cfg, belief, p),
                (true, true) => self.agent_fused::<true>(cfg, belief, p),
                (false, _) => {
                    self.agent_rows(cfg, belief, p);
                    self.agent_sums(p);
                }
            }
            if self.coupled {
                self.agent_coupling(p);
            }
        }
        self.finish_moments();
    }

    /// Sizes and clears the sums of the agents planned for, and the predictions.
    fn reset_moments(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>) {
        let (n_a, m, n_g) = (self.n_a, self.active.len(), self.group_first.len());
        let per_agent = n_a * n_g;
        self.m.resize(m * per_agent, 0.0);
        self.wm.resize(m * per_agent, 0.0);
        for v in [
            &mut self.s1,
            &mut self.s2,
            &mut self.lsum,
            &mut self.var,
            &mut self.vbar,
        ] {
            v.clear();
            v.resize(m * n_a, 0.0);
        }
        self.hbar.clear();
        self.hbar.resize(m * n_a, Vector3::zeros());
        self.pbar.clear();
        self.pbar.resize(m, Matrix3::zeros());
        self.pred_rows_s.resize(per_agent, 0.0);
        self.pred_rows_ln_s.resize(per_agent, 0.0);
        self.pred_rows_c.resize(per_agent, 0.0);
        // A moving emitter's θ takes its walk before the filter predicts, so no
        // prediction of this belief is the filter's: none is handed on.
        self.shared.models = (self.walk_var == 0.0).then_some((cfg.motion, cfg.sensor, cfg.process_noise));
        self.shared
            .per_agent
            .resize_with(belief.layout.n_agents, Vec::new);
        for v in &mut self.shared.per_agent {
            v.clear();
        }
    }

    /// Which groups' values for `agent` differ from the previous group's, into
    /// `changed`: a group whose values equal the previous group's (a resampled copy,
    /// or a particle that differs only in another agent) predicts the same, so there
    /// is one prediction per run of equal groups (exact; see the estimator's
    /// ekf_step_agent). "Equal" is `==` on every value.
    fn mark_changed(&mut self, belief: &BeliefView<'_>, agent: usize) {
        let n_g = self.group_first.len();
        let base = belief.layout.agent_base(agent);
        let blocks: [&[f64]; AGENT_BLOCKS] = std::array::from_fn(|c| belief.block(base + c));
        let (tx, ty) = (belief.theta_x(), belief.theta_y());
        self.changed.clear();
        self.changed.resize(n_g, false);
        if n_g > 0 {
            self.changed[0] = true;
        }
        if n_g == belief.layout.n_particles {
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
    }

    /// The columns agent `agent`'s predictions read: θx, θy and its nine blocks.
    fn columns<'b>(belief: &BeliefView<'b>, agent: usize) -> [&'b [f64]; INPUTS] {
        let base = belief.layout.agent_base(agent);
        std::array::from_fn(|c| match c {
            0 => belief.theta_x(),
            1 => belief.theta_y(),
            _ => belief.block(base + c - 2),
        })
    }

    /// Agent p's predictions and sums in one pass ([`agent_pass`]), for the default
    /// action count.
    fn agent_fused<const JOINT: bool>(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>, p: usize) {
        let (n_a, agent) = (self.n_a, self.active[p]);
        let per_agent = n_a * self.group_first.len();
        let range = p * per_agent..(p + 1) * per_agent;
        let pass = Pass {
            pred: Predictor {
                cfg,
                turns: &self.turns,
                walk_var: self.walk_var,
            },
            changed: &self.changed,
            first: &self.group_first,
            w: &self.group_w,
            columns: Self::columns(belief, agent),
        };
        let mut out = PassOut {
            m: &mut self.m[range.clone()],
            wm: &mut self.wm[range],
            s: &mut self.pred_rows_s,
            c: &mut self.pred_rows_c,
            shared: &mut self.shared.per_agent[agent],
        };
        let sums = agent_pass::<FUSED_ACTIONS, JOINT>(&pass, &mut out);
        for (a, [s1, s2, l]) in sums.into_iter().enumerate() {
            (self.s1[p * n_a + a], self.s2[p * n_a + a], self.lsum[p * n_a + a]) = (s1, s2, l);
        }
    }

    /// Pass 1 for other action counts: m, Σ̃, ln Σ̃ and c of every (action, group), at
    /// [a·G + g], one prediction per run of equal groups.
    fn agent_rows(&mut self, cfg: &PlannerConfig, belief: &BeliefView<'_>, p: usize) {
        let (n_a, n_g, agent) = (self.n_a, self.group_first.len(), self.active[p]);
        let per_agent = n_a * n_g;
        let columns = Self::columns(belief, agent);
        let pred = Predictor {
            cfg,
            turns: &self.turns,
            walk_var: self.walk_var,
        };
        let mut g0 = 0;
        while g0 < n_g {
            let g1 = (g0 + 1..n_g).find(|&g| self.changed[g]).unwrap_or(n_g);
            let k = self.group_first[g0];
            let input: [f64; INPUTS] = std::array::from_fn(|c| columns[c][k]);
            let per_action = PerAction {
                h: &mut self.pred_h,
                s: &mut self.pred_s,
                ln_s: &mut self.pred_ln_s,
                c: &mut self.pred_c,
            };
            self.shared.per_agent[agent].push(pred.predict(k, &input, per_action));
            for a in 0..n_a {
                let run = a * n_g + g0..a * n_g + g1;
                self.m[p * per_agent + run.start..p * per_agent + run.end].fill(self.pred_h[a]);
                self.pred_rows_s[run.clone()].fill(self.pred_s[a]);
                self.pred_rows_ln_s[run.clone()].fill(self.pred_ln_s[a]);
                self.pred_rows_c[run].fill(self.pred_c[a]);
            }
            g0 = g1;
        }
    }

    /// Pass 2 for other action counts: the weighted sums, a few actions at a time so
    /// that each sum is one running total in a register (each still added up in group
    /// order).
    fn agent_sums(&mut self, p: usize) {
        let (n_a, n_g) = (self.n_a, self.group_first.len());
        let per_agent = n_a * n_g;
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
                    let i = p * n_a + a + j;
                    (self.s1[i], self.s2[i], self.lsum[i]) = (s1, s2, l);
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

    /// The sums the coupling between emitters needs, for agent p (the active agent at
    /// position p), from its rows and its predictions (one per run of equal groups):
    /// H̄(a) = Σ W h (c ∇φ + q), Σ W Σ̃(a) and Σ W Σ̄, each a running total from 0 in
    /// group order.
    fn agent_coupling(&mut self, p: usize) {
        let (n_a, n_g, agent) = (self.n_a, self.group_first.len(), self.active[p]);
        let per_agent = n_a * n_g;
        let m_rows = &self.m[p * per_agent..(p + 1) * per_agent];
        let preds = &self.shared.per_agent[agent];
        let hbar = &mut self.hbar[p * n_a..(p + 1) * n_a];
        let vbar = &mut self.vbar[p * n_a..(p + 1) * n_a];
        let mut pbar = Matrix3::zeros();
        let mut next = 0;
        let (mut grad, mut q, mut sigma_bar) = (Vector3::zeros(), Vector3::zeros(), Matrix3::zeros());
        for g in 0..n_g {
            if self.changed[g] {
                let pr = &preds[next];
                next += 1;
                let geo = &pr.geometry;
                grad = Vector3::new(geo.dbearing_dxy.x, geo.dbearing_dxy.y, -1.0);
                q = Vector3::new(geo.dlnrange_dxy.x, geo.dlnrange_dxy.y, 0.0);
                sigma_bar = pr.sigma_bar;
            }
            let wg = self.group_w[g];
            pbar += sigma_bar * wg;
            for a in 0..n_a {
                let i = a * n_g + g;
                let (h, c) = (m_rows[i], self.pred_rows_c[i]);
                hbar[a] += (grad * c + q) * (wg * h);
                vbar[a] += wg * self.pred_rows_s[i];
            }
        }
        self.pbar[p] = pbar;
    }

    /// Σ̂_pp = Σw(Σ̃ + m²) − μ̂² [eq:gaussian_approx], and the cross moments' table for
    /// this belief (computed on demand).
    fn finish_moments(&mut self) {
        let (n_a, m) = (self.n_a, self.active.len());
        for (v, (&s1, &s2)) in self.var.iter_mut().zip(self.s1.iter().zip(&self.s2)) {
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
        let mut mat = std::mem::take(&mut self.mat);
        let score = objective::score(self, a, &mut mat);
        self.mat = mat;
        score
    }

    /// Scores every joint action of the agents planned for into `out` (length
    /// |A|^n_active), the first agent's action slowest; each equal, bit for bit, to
    /// [`Self::score`] of that joint action (see [`objective::score_exhaustive`]).
    pub fn score_exhaustive(&mut self, out: &mut [f64]) {
        let mut mat = std::mem::take(&mut self.mat);
        objective::score_exhaustive(self, out, &mut mat);
        self.mat = mat;
    }

    /// Each agent's own best action: the argmax (tie rule) of log Σ̂_pp(a) − Σw log Σ̃,
    /// its score were it alone.
    #[cfg(test)]
    pub(crate) fn marginal_best(&self) -> Vec<usize> {
        objective::marginal_best(self)
    }

    /// H̄_p(a) = Σ_k w_k H_pk(a), the mean over the particles of the SNR's Jacobian wrt
    /// agent p's pose (prepared with `coupled`).
    #[inline]
    pub(crate) fn hbar(&self, p: usize, a: usize) -> &Vector3<f64> {
        &self.hbar[p * self.n_a + a]
    }

    /// Σ_k w_k Σ̃_pk(a), the mean conditional variance (prepared with `coupled`).
    #[inline]
    pub(crate) fn vbar(&self, p: usize, a: usize) -> f64 {
        self.vbar[p * self.n_a + a]
    }

    /// Σ_k w_k Σ̄_pk, agent p's predicted pose covariance given θ (prepared with
    /// `coupled`).
    #[inline]
    pub(crate) fn pbar(&self, p: usize) -> &Matrix3<f64> {
        &self.pbar[p]
    }
}

/// One emitter's objective: one block, u_p = Σ w log Σ̃.
impl Objective for FastEvaluator {
    fn n_actions(&self) -> usize {
        self.n_a
    }
    fn n_agents(&self) -> usize {
        self.active.len()
    }
    fn n_blocks(&self) -> usize {
        1
    }
    #[inline]
    fn var(&self, _e: usize, p: usize, a: usize) -> f64 {
        FastEvaluator::var(self, p, a)
    }
    #[inline]
    fn sigma_hat(&mut self, _e: usize, p: usize, a: usize, q: usize, b: usize) -> f64 {
        FastEvaluator::sigma_hat(self, p, a, q, b)
    }
    #[inline]
    fn unary(&self, p: usize, a: usize) -> f64 {
        self.lsum(p, a)
    }
    fn fill_cross(&mut self) {
        FastEvaluator::fill_cross(self);
    }
}
