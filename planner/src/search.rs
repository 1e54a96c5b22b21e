//! The scalable searches, for when |A|^n_v joint actions are too many to score.
//!
//! Both move one agent at a time, and changing one agent's action changes one row and
//! column of Σ̂. So they keep the Cholesky factor L of Σ̂ over the other agents and
//! score a candidate action b of agent p by the Schur complement
//!
//!   log|Σ̂| = log|Σ̂₋ₚ| + log S_b,   S_b = Σ̂_pp(b) − c_bᵀ Σ̂₋ₚ⁻¹ c_b = Σ̂_pp(b) − ‖L⁻¹c_b‖²,
//!
//! where c_b is agent p's column of Σ̂ against the others' current actions: one
//! triangular solve, O(n_v²), instead of a new O(n_v³) factorization. The cross moments
//! in c_b are computed when first needed ([`FastEvaluator::sigma_hat`]): agent p's
//! candidates against the others' current actions only.
//!
//! - Coordinate ascent ([`coordinate_ascent`]): from a start (each agent's own best
//!   action, or the greedy choice), sweep the agents in order; take agent p out of the
//!   factor (a rank-1 update of the rows after it, O(n_v²)), score its candidates,
//!   move it to the best one (tie rule) only when that beats its current action beyond
//!   the tie tolerance, put it back as the factor's last row. Stops when a sweep
//!   changes nothing: a joint action no single agent can improve, which in the
//!   potential game whose potential is the score (each agent's utility its marginal
//!   information gain) is a pure Nash equilibrium.
//! - Greedy ([`greedy`]): commit one (agent, action) at a time, the one that adds the
//!   most to the score of the agents committed so far (log S_b − Σw log Σ̃_b is that
//!   gain). Each candidate keeps its solve L⁻¹c_b and S_b; committing an agent appends
//!   one row to L and updates every candidate in O(n_v). The exact mutual information
//!   of conditionally independent measurements is monotone submodular in the set
//!   measured, for which greedy over one-action-per-agent (a partition matroid) is
//!   within 1/2 of the optimum (Fisher, Nemhauser & Wolsey 1978); the score is its
//!   Gaussian approximation, so that bound is a guide, not a guarantee here.

use crate::objective::{self, Objective, block_sum};
use crate::{TIE_TOLERANCE, select_argmax};

/// A Cholesky factor of Σ̂ over some of the agents, in the order they were added.
#[derive(Debug, Clone, Default)]
pub(crate) struct Factor {
    /// Row-major, stride `cap`; rows and columns 0..len in use, lower triangle.
    l: Vec<f64>,
    cap: usize,
    /// The agent (position) of each row.
    order: Vec<usize>,
}

impl Factor {
    pub(crate) fn reset(&mut self, cap: usize) {
        if self.cap != cap {
            self.l = vec![0.0; cap * cap];
            self.cap = cap;
        }
        self.order.clear();
    }

    pub(crate) fn len(&self) -> usize {
        self.order.len()
    }

    pub(crate) fn order(&self) -> &[usize] {
        &self.order
    }

    /// log|Σ̂| of the agents in the factor.
    pub(crate) fn logdet(&self) -> f64 {
        (0..self.len())
            .map(|k| {
                let d = self.l[k * self.cap + k];
                (d * d).ln()
            })
            .sum()
    }

    /// x = L⁻¹c into `x`, and returns ‖x‖².
    pub(crate) fn solve(&self, c: &[f64], x: &mut [f64]) -> f64 {
        let n = self.len();
        let mut norm = 0.0;
        for j in 0..n {
            let row = &self.l[j * self.cap..j * self.cap + j];
            let v = (c[j] - crate::fast::dot(row, &x[..j])) / self.l[j * self.cap + j];
            x[j] = v;
            norm += v * v;
        }
        norm
    }

    /// Appends agent `p` with its solved column `x` (L⁻¹c) and Schur complement `s`.
    pub(crate) fn push(&mut self, p: usize, x: &[f64], s: f64) {
        let n = self.len();
        debug_assert!(s > 0.0 && n < self.cap);
        self.l[n * self.cap..n * self.cap + n].copy_from_slice(&x[..n]);
        self.l[n * self.cap + n] = s.sqrt();
        self.order.push(p);
    }

    /// Removes the row and column at `pos`: the rows after it take a rank-1 update,
    /// L₃₃' L₃₃'ᵀ = L₃₃ L₃₃ᵀ + l₃₂ l₃₂ᵀ (stable: an update, not a downdate), then move
    /// up one.
    pub(crate) fn remove(&mut self, pos: usize, scratch: &mut Vec<f64>) {
        let (n, cap) = (self.len(), self.cap);
        scratch.clear();
        scratch.extend((pos + 1..n).map(|i| self.l[i * cap + pos]));
        let x = scratch;
        for k in pos + 1..n {
            let xk = x[k - pos - 1];
            let lkk = self.l[k * cap + k];
            let r = lkk.hypot(xk);
            let (c, s) = (r / lkk, xk / lkk);
            self.l[k * cap + k] = r;
            for i in k + 1..n {
                let lik = (self.l[i * cap + k] + s * x[i - pos - 1]) / c;
                self.l[i * cap + k] = lik;
                x[i - pos - 1] = c * x[i - pos - 1] - s * lik;
            }
        }
        for i in pos + 1..n {
            self.l.copy_within(i * cap..i * cap + pos, (i - 1) * cap);
            self.l
                .copy_within(i * cap + pos + 1..i * cap + i + 1, (i - 1) * cap + pos);
        }
        self.order.remove(pos);
    }
}

/// Candidate scratch of the searches: one factor per block, and per block and action,
/// L⁻¹c and the Schur complement.
#[derive(Debug, Clone, Default)]
pub(crate) struct Scratch {
    pub(crate) factors: Vec<Factor>,
    c: Vec<f64>,
    x: Vec<f64>,
    s: Vec<f64>,
    cand: Vec<f64>,
    tmp: Vec<f64>,
}

/// Whether `new` beats `current` beyond the tie tolerance (any finite score beats a
/// non-finite one).
fn improves(new: f64, current: f64) -> bool {
    if current.is_finite() {
        new > current + TIE_TOLERANCE * (1.0 + current.abs())
    } else {
        new.is_finite()
    }
}

fn usable(s: f64) -> bool {
    s > 0.0 && s.is_finite()
}

/// Builds every block's factor of Σ̂^e(a) over every agent in order; `false` when one
/// is not numerically positive definite.
fn factor_all<O: Objective>(ev: &mut O, a: &[usize], sc: &mut Scratch) -> bool {
    let m = a.len();
    sc.factors.resize_with(ev.n_blocks(), Factor::default);
    sc.c.resize(m, 0.0);
    sc.x.resize(m, 0.0);
    for (e, factor) in sc.factors.iter_mut().enumerate() {
        factor.reset(m);
        for p in 0..m {
            for q in 0..p {
                sc.c[q] = ev.sigma_hat(e, p, a[p], q, a[q]);
            }
            let s = ev.var(e, p, a[p]) - factor.solve(&sc.c[..p], &mut sc.x);
            if !usable(s) {
                return false;
            }
            factor.push(p, &sc.x, s);
        }
    }
    true
}

/// Agent p's candidates against the others' current actions, agent p out of every
/// factor: per block and action b the solve L⁻¹c_b into `x[(e·n_a + b)·m..]` and the
/// Schur complement into `s[e·n_a + b]`, and each candidate's score into `cand`.
fn score_candidates<O: Objective>(ev: &mut O, a: &[usize], p: usize, sc: &mut Scratch) {
    let (m, n_a, n_b) = (a.len(), ev.n_actions(), ev.n_blocks());
    let others: f64 = (0..m).filter(|&q| q != p).map(|q| ev.unary(q, a[q])).sum::<f64>();
    let base = block_sum(n_b, |e| sc.factors[e].logdet()) - others;
    for e in 0..n_b {
        for b in 0..n_a {
            for (j, &q) in sc.factors[e].order().iter().enumerate() {
                sc.c[j] = ev.sigma_hat(e, p, b, q, a[q]);
            }
            let x = &mut sc.x[(e * n_a + b) * m..(e * n_a + b + 1) * m];
            sc.s[e * n_a + b] = ev.var(e, p, b) - sc.factors[e].solve(&sc.c[..m - 1], x);
        }
    }
    for b in 0..n_a {
        let ok = (0..n_b).all(|e| usable(sc.s[e * n_a + b]));
        sc.cand[b] = if ok {
            base + block_sum(n_b, |e| sc.s[e * n_a + b].ln()) - ev.unary(p, b)
        } else {
            f64::NEG_INFINITY
        };
    }
}

/// Coordinate ascent from `a` (see the module doc), in place; at most `max_sweeps`.
/// Falls back to scoring each candidate with a full factorization when a Σ̂^e is not
/// numerically positive definite.
pub(crate) fn coordinate_ascent<O: Objective>(
    ev: &mut O,
    a: &mut [usize],
    sc: &mut Scratch,
    max_sweeps: usize,
) {
    let (m, n_a, n_b) = (a.len(), ev.n_actions(), ev.n_blocks());
    if m == 0 {
        return;
    }
    if !factor_all(ev, a, sc) {
        return coordinate_ascent_plain(ev, a, max_sweeps);
    }
    sc.x.resize(n_b * n_a * m, 0.0);
    sc.s.resize(n_b * n_a, 0.0);
    sc.cand.resize(n_a, 0.0);
    for _sweep in 0..max_sweeps {
        let mut changed = false;
        for p in 0..m {
            for factor in &mut sc.factors {
                let pos = factor
                    .order()
                    .iter()
                    .position(|&q| q == p)
                    .expect("p is in the factor");
                factor.remove(pos, &mut sc.tmp);
            }
            score_candidates(ev, a, p, sc);
            let pick = select_argmax(&sc.cand);
            if improves(sc.cand[pick], sc.cand[a[p]]) {
                a[p] = pick;
                changed = true;
            }
            if !(0..n_b).all(|e| usable(sc.s[e * n_a + a[p]])) {
                return coordinate_ascent_plain(ev, a, max_sweeps);
            }
            for (e, factor) in sc.factors.iter_mut().enumerate() {
                let row = (e * n_a + a[p]) * m;
                factor.push(p, &sc.x[row..row + m], sc.s[e * n_a + a[p]]);
            }
        }
        if !changed {
            break;
        }
    }
}

/// Coordinate ascent with one full factorization per candidate: the definition the
/// incremental one is tested against, and its fallback.
pub(crate) fn coordinate_ascent_plain<O: Objective>(ev: &mut O, a: &mut [usize], max_sweeps: usize) {
    let n_a = ev.n_actions();
    let mut mat = Vec::new();
    let mut best = objective::score(ev, a, &mut mat);
    let mut candidates = vec![0.0; n_a];
    for _sweep in 0..max_sweeps {
        let mut changed = false;
        for p in 0..a.len() {
            let keep = a[p];
            for (b, c) in candidates.iter_mut().enumerate() {
                a[p] = b;
                *c = objective::score(ev, a, &mut mat);
            }
            let pick = select_argmax(&candidates);
            if improves(candidates[pick], best) {
                a[p] = pick;
                best = candidates[pick];
                changed = true;
            } else {
                a[p] = keep;
            }
        }
        if !changed {
            break;
        }
    }
}

/// Greedy's candidates: per block and candidate (p, b), L⁻¹c over the committed agents
/// at `x[((e·m + p)·n_a + b)·m..]` and its Schur complement at `s[(e·m + p)·n_a + b]`.
struct Candidates<'a> {
    sc: &'a mut Scratch,
    m: usize,
    n_a: usize,
}

impl Candidates<'_> {
    fn at(&self, e: usize, p: usize, b: usize) -> usize {
        (e * self.m + p) * self.n_a + b
    }

    /// Each open candidate's score: the committed agents' `total` plus its gain.
    fn rank<O: Objective>(&mut self, ev: &O, committed: &[bool], total: f64) {
        let n_b = ev.n_blocks();
        for (p, &done) in committed.iter().enumerate() {
            for b in 0..self.n_a {
                let ok = !done && (0..n_b).all(|e| usable(self.sc.s[self.at(e, p, b)]));
                self.sc.cand[p * self.n_a + b] = if ok {
                    total + block_sum(n_b, |e| self.sc.s[self.at(e, p, b)].ln()) - ev.unary(p, b)
                } else {
                    f64::NEG_INFINITY
                };
            }
        }
    }

    /// Commits agent p with action b: appends its row to every block's factor and
    /// extends every open candidate's solve by it, y_n = (c_n − rowᵀ y) / L_nn.
    fn commit<O: Objective>(&mut self, ev: &mut O, committed: &[bool], p: usize, b: usize) {
        let m = self.m;
        for e in 0..ev.n_blocks() {
            let n = self.sc.factors[e].len();
            let best = self.at(e, p, b);
            let s_new = self.sc.s[best];
            let row: Vec<f64> = self.sc.x[best * m..best * m + n].to_vec();
            self.sc.factors[e].push(p, &row, s_new);
            let l_nn = s_new.sqrt();
            for q in (0..m).filter(|&q| !committed[q]) {
                for bq in 0..self.n_a {
                    let idx = self.at(e, q, bq);
                    let c_n = ev.sigma_hat(e, q, bq, p, b);
                    let y = &mut self.sc.x[idx * m..idx * m + n + 1];
                    let v = (c_n - crate::fast::dot(&row, &y[..n])) / l_nn;
                    y[n] = v;
                    self.sc.s[idx] -= v * v;
                }
            }
        }
    }
}

/// Greedy (see the module doc): returns the joint action. Candidates are ranked by the
/// score of the committed agents with the candidate added; among equals (tie rule) the
/// smallest agent, then the smallest action.
pub(crate) fn greedy<O: Objective>(ev: &mut O, sc: &mut Scratch) -> Vec<usize> {
    let (m, n_a, n_b) = (ev.n_agents(), ev.n_actions(), ev.n_blocks());
    let mut a = objective::marginal_best(ev);
    if m == 0 {
        return a;
    }
    sc.factors.resize_with(n_b, Factor::default);
    for factor in &mut sc.factors {
        factor.reset(m);
    }
    sc.x.clear();
    sc.x.resize(n_b * m * n_a * m, 0.0);
    sc.s.clear();
    for e in 0..n_b {
        sc.s.extend(
            (0..m)
                .flat_map(|p| (0..n_a).map(move |b| (p, b)))
                .map(|(p, b)| ev.var(e, p, b)),
        );
    }
    sc.cand.resize(m * n_a, 0.0);
    let mut committed = vec![false; m];
    let mut total = 0.0;
    let mut cands = Candidates { sc, m, n_a };
    for _round in 0..m {
        cands.rank(ev, &committed, total);
        let best = select_argmax(&cands.sc.cand);
        let (p, b) = (best / n_a, best % n_a);
        if committed[p] || !cands.sc.cand[best].is_finite() {
            // No candidate can be added (a Σ̂^e not positive definite): the rest keep
            // their own best actions.
            break;
        }
        committed[p] = true;
        a[p] = b;
        total = cands.sc.cand[best];
        cands.commit(ev, &committed, p, b);
    }
    a
}
