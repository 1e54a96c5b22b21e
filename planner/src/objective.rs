//! The objective every search maximizes, for one emitter or several:
//!
//!   score(a) = Σ_e log|Σ̂^e(a)| − Σ_p u_p(a_p),
//!
//! with one n_v × n_v moment matrix Σ̂^e per *block* (per emitter in the objective:
//! emitter e's measurements of the agents planned for, over emitter e's particles) and
//! u_p(a) what depends on agent p's action alone. With one emitter, u_p = Σ_k w_k
//! log Σ̃_pk, today's [eq:optimization_approx]; with several, the sum over emitters of
//! theirs minus the coupling of agent p's measurements through its pose (`joint.rs`).
//! [`FastEvaluator`](crate::FastEvaluator) is the one-block objective; the joint
//! evaluator the K-block one. The functions here are written so that with one block
//! they are the one-emitter arithmetic, operation for operation.

/// What the scoring and the searches read of an objective.
pub(crate) trait Objective {
    /// Actions per agent.
    fn n_actions(&self) -> usize;
    /// Agents planned for (positions p, q below).
    fn n_agents(&self) -> usize;
    /// Moment matrices (emitters in the objective).
    fn n_blocks(&self) -> usize;
    /// Σ̂^e_pp(a).
    fn var(&self, e: usize, p: usize, a: usize) -> f64;
    /// Σ̂^e_pq for agent p taking action a and agent q action b (p ≠ q).
    fn sigma_hat(&mut self, e: usize, p: usize, a: usize, q: usize, b: usize) -> f64;
    /// u_p(a).
    fn unary(&self, p: usize, a: usize) -> f64;
    /// Computes every cross moment ahead (the exhaustive search needs them all).
    fn fill_cross(&mut self);
}

/// Σ_e v_e from block 0's value on (one block: that value, bit for bit).
#[inline]
pub(crate) fn block_sum(n_blocks: usize, mut v: impl FnMut(usize) -> f64) -> f64 {
    let mut total = v(0);
    for e in 1..n_blocks {
        total += v(e);
    }
    total
}

/// The score of one joint action (`a[p]` the action of the p-th agent planned for):
/// one Cholesky factorization per block, in `mat`; −∞ when a Σ̂^e is not numerically
/// positive definite.
pub(crate) fn score<O: Objective>(ev: &mut O, a: &[usize], mat: &mut Vec<f64>) -> f64 {
    let m = a.len();
    mat.resize(m * m, 0.0);
    let mut logdet = 0.0;
    for e in 0..ev.n_blocks() {
        for p in 0..m {
            mat[p * m + p] = ev.var(e, p, a[p]);
            for q in p + 1..m {
                let c = ev.sigma_hat(e, p, a[p], q, a[q]);
                mat[p * m + q] = c;
                mat[q * m + p] = c;
            }
        }
        match crate::cholesky_logdet(mat, m) {
            Some(ld) if e == 0 => logdet = ld,
            Some(ld) => logdet += ld,
            None => return f64::NEG_INFINITY,
        }
    }
    let mut cond = 0.0;
    for (p, &ap) in a.iter().enumerate() {
        cond += ev.unary(p, ap);
    }
    logdet - cond
}

/// The exhaustive scorer's state: per block the Cholesky rows L^e (m × m), per row the
/// log-determinant of rows 0..=p per block and Σ u of agents 0..=p, and whether rows
/// 0..=p factor.
struct Rows {
    m: usize,
    l: Vec<f64>,
    logdet: Vec<f64>,
    cond: Vec<f64>,
    ok: Vec<bool>,
}

impl Rows {
    /// Row p of every block's factor for the digits `d` (rows before p current), the
    /// same arithmetic as [`crate::cholesky_logdet`]'s columns, in the same order.
    fn row<O: Objective>(&mut self, ev: &mut O, d: &[usize], p: usize) {
        let m = self.m;
        if p > 0 && !self.ok[p - 1] {
            self.ok[p] = false;
            return;
        }
        let d_p = d[p];
        for e in 0..ev.n_blocks() {
            let l = &mut self.l[e * m * m..(e + 1) * m * m];
            for q in 0..p {
                let mut v = ev.sigma_hat(e, q, d[q], p, d_p);
                for r in 0..q {
                    v -= l[p * m + r] * l[q * m + r];
                }
                l[p * m + q] = v / l[q * m + q];
            }
            let mut piv = ev.var(e, p, d_p);
            for r in 0..p {
                piv -= l[p * m + r] * l[p * m + r];
            }
            if !(piv > 0.0 && piv.is_finite()) {
                self.ok[p] = false;
                return;
            }
            l[p * m + p] = piv.sqrt();
            let ld0 = if p == 0 { 0.0 } else { self.logdet[e * m + p - 1] };
            self.logdet[e * m + p] = ld0 + piv.ln();
        }
        let c0 = if p == 0 { 0.0 } else { self.cond[p - 1] };
        self.cond[p] = c0 + ev.unary(p, d_p);
        self.ok[p] = true;
    }
}

/// Scores every joint action of the agents planned for into `out` (length |A|^m, the
/// first agent's action slowest), each equal, bit for bit, to [`score`] of that joint
/// action. Row p of each block's Cholesky factor depends only on the actions of agents
/// 0..=p, so in index order it is recomputed only when one of those changes: per joint
/// action only the last row of each block, one log each and a few flops. `scratch`
/// holds the rows between calls.
pub(crate) fn score_exhaustive<O: Objective>(ev: &mut O, out: &mut [f64], scratch: &mut Vec<f64>) {
    let (m, n_a, n_b) = (ev.n_agents(), ev.n_actions(), ev.n_blocks());
    if m == 0 {
        out.fill(0.0);
        return;
    }
    ev.fill_cross();
    let mut l = std::mem::take(scratch);
    l.resize(n_b * m * m, 0.0);
    let mut rows = Rows {
        m,
        l,
        logdet: vec![0.0; n_b * m],
        cond: vec![0.0; m],
        ok: vec![false; m],
    };
    let mut digits = vec![0usize; m];
    let mut from = 0;
    for slot in out.iter_mut() {
        for p in from..m {
            rows.row(ev, &digits, p);
        }
        *slot = if rows.ok[m - 1] {
            block_sum(n_b, |e| rows.logdet[e * m + m - 1]) - rows.cond[m - 1]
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
    *scratch = rows.l;
}

/// Each agent's own best action: the argmax (tie rule) of Σ_e log Σ̂^e_pp(a) − u_p(a),
/// its score were it alone.
pub(crate) fn marginal_best<O: Objective>(ev: &O) -> Vec<usize> {
    let (n_a, n_b) = (ev.n_actions(), ev.n_blocks());
    (0..ev.n_agents())
        .map(|p| {
            let marginal: Vec<f64> = (0..n_a)
                .map(|b| block_sum(n_b, |e| ev.var(e, p, b).ln()) - ev.unary(p, b))
                .collect();
            crate::select_argmax(&marginal)
        })
        .collect()
}
