//! The posterior Cramér–Rao bound of the joint state (θ_1 … θ_K: 2 each, then each
//! agent's pose: 3) along a trial's true trajectory: the information recursion of
//! Tichavský, Muravchik & Nehorai (1998, IEEE TSP 46(5)) for additive Gaussian noise,
//!
//!   J_{t+1} = (Q + F J_t⁻¹ Fᵀ)⁻¹ + Hᵀ R⁻¹ H,
//!
//! with F = blockdiag(I_2K, F_1 … F_n) the motion Jacobian, Q = blockdiag(Q_θ1 … Q_θK,
//! Q … Q) the process noise (Q_θe = (σ_e dt)² I for an emitter on a random walk, 0 for
//! a static one; Q the agents' true motion noise) and H the SNR Jacobians, one row per
//! heard (agent i, emitter e): −H_xy in θ_e's columns (h depends on θ_e and agent i's
//! position through θ_e − (x, y) only), H_x in agent i's, zero elsewhere. F and H are
//! evaluated at the true state (the expectations of the recursion taken at the one true
//! trajectory, as is usual for a deterministic target). Within a tick the emitters move
//! first, then the agents; both are one prediction since their blocks are independent.
//! It is run in covariance form, P = J⁻¹: P̄ = F P Fᵀ + Q, then one scalar update per
//! measurement. The covariance form needs no inverse of P, so it holds when Q is
//! singular (a static θ never moves, and at noise level 0 the agents do not either) and
//! when P is (a known start, Σ0 = 0).
//!
//! **Static emitters: the structure it keeps.** The agents move independently, and each
//! measurement involves θ = (θ_1 … θ_K) and one agent only, so given θ the agents stay
//! independent of each other at every tick (they are at the prior, and neither step
//! couples them otherwise). The joint covariance is therefore held as θ's block M
//! (2K × 2K) and, per agent, the regression of its pose on θ, x_i = A_i θ + e_i, with
//! A_i (3 × 2K) and e_i's covariance C_i (3 × 3), e_i independent of θ and of each
//! other; the dense P is P_θθ = M, P_iθ = A_i M, P_ij = A_i M A_jᵀ (i ≠ j),
//! P_ii = A_i M A_iᵀ + C_i. Then
//!
//! - the prediction is block-wise: A_i ← F_i A_i, C_i ← F_i C_i F_iᵀ + Q_i;
//! - the measurement of emitter e by agent k, z = g_eᵀ θ_e + h_kᵀ x_k + v = gᵀ θ +
//!   h_kᵀ e_k + v with g = G_e + A_kᵀ h_k (G_e: g_e in θ_e's rows), touches only
//!   (θ, e_k), whose covariance is diag(M, C_k): with u = M g, w = C_k h_k,
//!   s_e = h_kᵀ w + r and s = gᵀ u + s_e,
//!
//!     M ← M − u uᵀ / s,  A_k ← A_k − w gᵀ / s_e,  C_k ← C_k − w wᵀ / s_e
//!
//!   (the joint update of (θ, e_k), after which e_k is split again into its regression
//!   on θ and a rest independent of θ; by Sherman–Morrison the regression's gain is
//!   −w gᵀ / s_e and the rest is e_k updated as if θ were known). The other agents'
//!   parts do not change.
//!
//! With one emitter the update is the rank-one Joseph form of the 5 × 5 covariance
//! diag(M, C_k) followed by the regression M⁻¹ taken out, in fixed-size arithmetic: the
//! bound of every one-emitter output, bit for bit as before there were several. A tick
//! costs O(n K²) instead of the O(n · d³) of dense products (d = 2K + 3n). It is the
//! same bound (tested against the dense recursion to 1e-9 relative).
//!
//! **Moving emitters: dense.** Given θ_t the agents are no longer independent once an
//! emitter walks: each agent's pose is correlated with the emitter's past positions,
//! which θ_t does not hold. With any emitter on a random walk the whole covariance is
//! kept, d × d, and each step uses its sparsity: F's prediction touches each agent's
//! three rows and columns (O(n d)), each measurement's row H has five nonzeros, so
//! P H costs O(d) and the update P ← P − (P H)(P H)ᵀ / s O(d²) (on the lower triangle,
//! which is all that is kept between steps): O(n K d²) per tick.
//!
//! The prior: each emitter's from `EmitterPrior::mean_and_var` (a uniform prior over a
//! box of sides L is replaced by the Gaussian of the same variance, L²/12 per axis: the
//! Bayesian bound needs a prior with finite Fisher information; this is the usual
//! stand-in; a Gaussian prior's σ² is its own), uncorrelated; the agents start at Σ0.
//! Pure maths: no I/O.

use nalgebra::{DMatrix, Matrix2, Matrix3, Matrix3x2, Matrix5, RowVector3, Vector2, Vector5};
use swarmloc_common::{Emitter, MotionModel, Pose, Scenario, SensorModel};

/// One emitter as the bound models it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmitterModel {
    /// The prior's variance per axis (m²), θ_e's axes uncorrelated.
    pub prior_var: [f64; 2],
    /// The variance per axis of its walk's step over one tick, (σ_e dt)² (m²; 0 when
    /// static).
    pub step_var: f64,
}

impl EmitterModel {
    /// `emitter`'s prior variance and its walk's over a tick of `dt_s`.
    pub fn of(emitter: &Emitter, dt_s: f64) -> Self {
        let sigma = emitter.step_sigma_m(dt_s);
        Self {
            prior_var: emitter.prior().mean_and_var().1,
            step_var: sigma * sigma,
        }
    }

    fn is_static(&self) -> bool {
        self.step_var == 0.0
    }
}

/// The true models a step of the bound is evaluated with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthModels {
    pub motion: MotionModel,
    pub sensor: SensorModel,
    /// The agents' true motion noise covariance.
    pub q: Matrix3<f64>,
}

impl TruthModels {
    /// `scenario`'s motion and sensor models and its true motion noise.
    pub fn of(scenario: &Scenario) -> Self {
        Self {
            motion: scenario.motion_model(),
            sensor: scenario.sensor_model(),
            q: scenario.motion_noise_cov(),
        }
    }
}

/// One tick of the true trajectory.
#[derive(Debug, Clone, Copy)]
pub struct TruthTick<'a> {
    /// Every agent's true pose before the tick's move (F is evaluated there) ...
    pub before: &'a [Pose],
    /// ... and after it, where it measures.
    pub after: &'a [Pose],
    /// Every emitter's true position at this tick (after its walk's step), in index
    /// order: one per emitter.
    pub emitters: &'a [Vector2<f64>],
    /// Whether agent i heard emitter e, agent-major at `i * K + e` (an entry past the
    /// end: not heard).
    pub heard: &'a [bool],
}

/// The bound's covariance of the joint state.
#[derive(Debug, Clone, PartialEq)]
pub struct Pcrb {
    /// Per emitter, (σ_e dt)².
    step_var: Vec<f64>,
    form: Form,
}

#[derive(Debug, Clone, PartialEq)]
enum Form {
    /// Every emitter static: the agents independent given θ.
    Static(Structured),
    /// Some emitter moves: the whole covariance.
    Moving(Dense),
}

/// The joint covariance as θ's block and each agent's regression on θ.
#[derive(Debug, Clone, PartialEq)]
struct Structured {
    /// K.
    k: usize,
    /// M = P_θθ in K × K blocks of 2 × 2: `m[e * K + f]` = Cov(θ_e, θ_f).
    m: Vec<Matrix2<f64>>,
    /// A_i in blocks, agent-major: `a[i * K + e]` is θ_e's 3 × 2 in x_i = A_i θ + e_i.
    a: Vec<Matrix3x2<f64>>,
    /// C_i = Cov(e_i), e_i independent of θ and of the other agents' rests.
    c: Vec<Matrix3<f64>>,
    /// An update's g and M g, one block per emitter (scratch).
    g: Vec<Vector2<f64>>,
    u: Vec<Vector2<f64>>,
}

/// The whole (2K + 3n) × (2K + 3n) covariance: θ_e at 2e, agent i at 2K + 3i.
#[derive(Debug, Clone, PartialEq)]
struct Dense {
    k: usize,
    /// P's lower triangle (with the diagonal) is P between steps; the upper one is
    /// filled in for the prediction only, the measurements update the lower half.
    p: DMatrix<f64>,
    /// An update's P H (scratch).
    u: Vec<f64>,
}

fn symmetrized<const N: usize>(x: nalgebra::SMatrix<f64, N, N>) -> nalgebra::SMatrix<f64, N, N> {
    (x + x.transpose()) * 0.5
}

impl Structured {
    fn new(n_agents: usize, emitters: &[EmitterModel], start_cov: &Matrix3<f64>) -> Self {
        let k = emitters.len();
        let mut m = vec![Matrix2::zeros(); k * k];
        for (e, em) in emitters.iter().enumerate() {
            m[e * k + e] = Matrix2::new(em.prior_var[0], 0.0, 0.0, em.prior_var[1]);
        }
        Self {
            k,
            m,
            a: vec![Matrix3x2::zeros(); n_agents * k],
            c: vec![*start_cov; n_agents],
            g: vec![Vector2::zeros(); k],
            u: vec![Vector2::zeros(); k],
        }
    }

    /// x_i ← F x_i + w: the regression follows F, the rest gains Q.
    fn predict_agent(&mut self, i: usize, f: &Matrix3<f64>, q: &Matrix3<f64>) {
        for a in &mut self.a[i * self.k..(i + 1) * self.k] {
            *a = f * *a;
        }
        self.c[i] = symmetrized(f * self.c[i] * f.transpose() + q);
    }

    fn update(&mut self, i: usize, e: usize, g_theta: &Vector2<f64>, h_x: &RowVector3<f64>, r: f64) {
        if self.k == 1 {
            self.update_one(i, g_theta, h_x, r);
            return;
        }
        let k = self.k;
        let ht = h_x.transpose();
        // z = gᵀθ + h_xᵀ e_i + v with g = G_e + A_iᵀ h_x.
        let a = &mut self.a[i * k..(i + 1) * k];
        for (g, af) in self.g.iter_mut().zip(a.iter()) {
            *g = af.transpose() * ht;
        }
        self.g[e] += g_theta;
        let mut gug = 0.0;
        for f in 0..k {
            let mut u = self.m[f * k] * self.g[0];
            for j in 1..k {
                u += self.m[f * k + j] * self.g[j];
            }
            gug += self.g[f].dot(&u);
            self.u[f] = u;
        }
        let c = self.c[i];
        let w = c * ht;
        let s_e = h_x.dot(&w.transpose()) + r;
        let s = gug + s_e;
        // u_f[a] u_j[b] / s is the same number as u_j[b] u_f[a] / s: M stays symmetric.
        for f in 0..k {
            for j in 0..k {
                self.m[f * k + j] -= self.u[f] * self.u[j].transpose() / s;
            }
        }
        let gain = w / s_e;
        for (af, g) in a.iter_mut().zip(&self.g) {
            *af -= gain * g.transpose();
        }
        self.c[i] = c - w * w.transpose() / s_e;
    }

    /// One emitter: the Joseph form on (θ, e_i), symmetrized, then e_i's regression on
    /// θ taken out again (the arithmetic of every one-emitter bound so far).
    fn update_one(&mut self, i: usize, g_theta: &Vector2<f64>, h_x: &RowVector3<f64>, r: f64) {
        let (a, c) = (&mut self.a[i], &mut self.c[i]);
        // z = gᵀθ + h_xᵀ e_i + v with g = g_θ + A_iᵀ h_x; (θ, e_i) ~ N(·, diag(M, C_i)).
        let g = g_theta + a.transpose() * h_x.transpose();
        let h = Vector5::new(g.x, g.y, h_x[0], h_x[1], h_x[2]);
        let mut y = Matrix5::zeros();
        y.fixed_view_mut::<2, 2>(0, 0).copy_from(&self.m[0]);
        y.fixed_view_mut::<3, 3>(2, 2).copy_from(c);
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
        *a += l;
        *c = symmetrized(y.fixed_view::<3, 3>(2, 2) - l * x.transpose());
        self.m[0] = m;
    }

    /// (A_i M)'s block of θ_f: Σ_e A_ie M_ef.
    fn am(&self, i: usize, f: usize) -> Matrix3x2<f64> {
        let (k, a) = (self.k, &self.a[i * self.k..(i + 1) * self.k]);
        let mut am = a[0] * self.m[f];
        for (e, ae) in a.iter().enumerate().skip(1) {
            am += ae * self.m[e * k + f];
        }
        am
    }

    /// P_ij = A_i M A_jᵀ (+ C_i when i = j).
    fn agent_block(&self, i: usize, j: usize) -> Matrix3<f64> {
        let aj = &self.a[j * self.k..(j + 1) * self.k];
        let mut p = self.am(i, 0) * aj[0].transpose();
        for (f, ajf) in aj.iter().enumerate().skip(1) {
            p += self.am(i, f) * ajf.transpose();
        }
        if i == j { p + self.c[i] } else { p }
    }

    fn n_agents(&self) -> usize {
        self.c.len()
    }

    fn covariance(&self) -> DMatrix<f64> {
        let (k, n) = (self.k, self.n_agents());
        let d = 2 * k + 3 * n;
        let mut p = DMatrix::zeros(d, d);
        for e in 0..k {
            for f in 0..k {
                p.fixed_view_mut::<2, 2>(2 * e, 2 * f)
                    .copy_from(&self.m[e * k + f]);
            }
        }
        for i in 0..n {
            let bi = 2 * k + 3 * i;
            for f in 0..k {
                let am = self.am(i, f);
                p.fixed_view_mut::<3, 2>(bi, 2 * f).copy_from(&am);
                p.fixed_view_mut::<2, 3>(2 * f, bi).copy_from(&am.transpose());
            }
            for j in 0..n {
                p.fixed_view_mut::<3, 3>(bi, 2 * k + 3 * j)
                    .copy_from(&self.agent_block(i, j));
            }
        }
        p
    }

    fn target_trace(&self, e: usize) -> f64 {
        let m = &self.m[e * self.k + e];
        m[(0, 0)] + m[(1, 1)]
    }

    fn agent_trace(&self, i: usize) -> f64 {
        let p = self.agent_block(i, i);
        p[(0, 0)] + p[(1, 1)]
    }
}

impl Dense {
    fn new(n_agents: usize, emitters: &[EmitterModel], start_cov: &Matrix3<f64>) -> Self {
        let k = emitters.len();
        let d = 2 * k + 3 * n_agents;
        let mut p = DMatrix::zeros(d, d);
        for (e, em) in emitters.iter().enumerate() {
            p[(2 * e, 2 * e)] = em.prior_var[0];
            p[(2 * e + 1, 2 * e + 1)] = em.prior_var[1];
        }
        for i in 0..n_agents {
            let b = 2 * k + 3 * i;
            p.fixed_view_mut::<3, 3>(b, b).copy_from(start_cov);
        }
        Self {
            k,
            p,
            u: vec![0.0; d],
        }
    }

    fn n_agents(&self) -> usize {
        (self.p.nrows() - 2 * self.k) / 3
    }

    /// The symmetric P whole (its upper triangle from the lower).
    fn full(&self) -> DMatrix<f64> {
        let mut p = self.p.clone();
        p.fill_upper_triangle_with_lower_triangle();
        p
    }

    /// The emitters' walks, then P ← F P Fᵀ + Q for the agents `f` gives an F (block
    /// rows, then block columns, on the whole P), then the lower triangle of its
    /// symmetric part.
    fn predict(&mut self, step_var: &[f64], f: &[(usize, Matrix3<f64>)], q: &Matrix3<f64>) {
        let d = self.p.nrows();
        self.p.fill_upper_triangle_with_lower_triangle();
        for (e, v) in step_var.iter().enumerate() {
            self.p[(2 * e, 2 * e)] += v;
            self.p[(2 * e + 1, 2 * e + 1)] += v;
        }
        let k2 = 2 * self.k;
        let p = self.p.as_mut_slice();
        // Column-major: (r, c) at c d + r.
        for (i, fi) in f {
            let b = k2 + 3 * i;
            for col in p.chunks_exact_mut(d) {
                let x = nalgebra::Vector3::new(col[b], col[b + 1], col[b + 2]);
                let y = fi * x;
                col[b..b + 3].copy_from_slice(y.as_slice());
            }
        }
        for (i, fi) in f {
            let b = k2 + 3 * i;
            let (_, rest) = p.split_at_mut(b * d);
            let (c0, rest) = rest.split_at_mut(d);
            let (c1, rest) = rest.split_at_mut(d);
            let c2 = &mut rest[..d];
            for r in 0..d {
                let (x0, x1, x2) = (c0[r], c1[r], c2[r]);
                c0[r] = fi[(0, 0)] * x0 + fi[(0, 1)] * x1 + fi[(0, 2)] * x2;
                c1[r] = fi[(1, 0)] * x0 + fi[(1, 1)] * x1 + fi[(1, 2)] * x2;
                c2[r] = fi[(2, 0)] * x0 + fi[(2, 1)] * x1 + fi[(2, 2)] * x2;
            }
        }
        for (i, _) in f {
            let b = k2 + 3 * i;
            let mut block = self.p.fixed_view_mut::<3, 3>(b, b);
            block += q;
        }
        for c in 0..d {
            for r in c + 1..d {
                self.p[(r, c)] = (self.p[(r, c)] + self.p[(c, r)]) * 0.5;
            }
        }
    }

    /// P ← P − (P h)(P h)ᵀ / s for h = (g_θ in θ_e's columns, h_x in agent i's), on
    /// the lower triangle.
    fn update(&mut self, i: usize, e: usize, g_theta: &Vector2<f64>, h_x: &RowVector3<f64>, r: f64) {
        let d = self.p.nrows();
        let b = 2 * self.k + 3 * i;
        let nonzero = [
            (2 * e, g_theta.x),
            (2 * e + 1, g_theta.y),
            (b, h_x[0]),
            (b + 1, h_x[1]),
            (b + 2, h_x[2]),
        ];
        let p = self.p.as_mut_slice();
        let u = &mut self.u;
        u.fill(0.0);
        // Column c of P: its rows from c down are stored in column c, those above c as
        // row c of the columns before it (column-major: (r, c) at c d + r).
        for &(c, hc) in &nonzero {
            for (r, ur) in u[..c].iter_mut().enumerate() {
                *ur += p[r * d + c] * hc;
            }
            for (ur, pr) in u[c..].iter_mut().zip(&p[c * d + c..(c + 1) * d]) {
                *ur += pr * hc;
            }
        }
        let s = nonzero.iter().map(|&(c, hc)| hc * u[c]).sum::<f64>() + r;
        for (c, col) in p.chunks_exact_mut(d).enumerate() {
            let v = u[c] / s;
            for (pr, ur) in col[c..].iter_mut().zip(&u[c..]) {
                *pr -= ur * v;
            }
        }
    }

    fn target_trace(&self, e: usize) -> f64 {
        self.p[(2 * e, 2 * e)] + self.p[(2 * e + 1, 2 * e + 1)]
    }

    fn agent_trace(&self, i: usize) -> f64 {
        let b = 2 * self.k + 3 * i;
        self.p[(b, b)] + self.p[(b + 1, b + 1)]
    }
}

impl Pcrb {
    /// The prior: each emitter with its variance per axis, uncorrelated with the other
    /// emitters and the agents, each agent at `start_cov`. Static emitters get the
    /// structured form, any walk the dense one.
    pub fn new(n_agents: usize, emitters: &[EmitterModel], start_cov: &Matrix3<f64>) -> Self {
        let form = if emitters.iter().all(EmitterModel::is_static) {
            Form::Static(Structured::new(n_agents, emitters, start_cov))
        } else {
            Form::Moving(Dense::new(n_agents, emitters, start_cov))
        };
        Self {
            step_var: emitters.iter().map(|e| e.step_var).collect(),
            form,
        }
    }

    /// [`Self::new`] in the dense form whatever the emitters (tests: it must equal the
    /// structured one where both apply).
    #[cfg(test)]
    fn new_dense(n_agents: usize, emitters: &[EmitterModel], start_cov: &Matrix3<f64>) -> Self {
        Self {
            step_var: emitters.iter().map(|e| e.step_var).collect(),
            form: Form::Moving(Dense::new(n_agents, emitters, start_cov)),
        }
    }

    /// The prior of `scenario`: each emitter's prior variance
    /// ([`swarmloc_common::scenario::EmitterPrior::mean_and_var`]: L²/12 per axis for
    /// a uniform prior over sides L, σ² for a Gaussian) and its walk's, Σ0 per agent.
    pub fn prior(scenario: &Scenario) -> Self {
        let dt = scenario.motion().dt_s;
        let emitters: Vec<EmitterModel> = scenario
            .emitters()
            .iter()
            .map(|e| EmitterModel::of(e, dt))
            .collect();
        Self::new(scenario.n_agents(), &emitters, &scenario.start_cov())
    }

    pub fn n_emitters(&self) -> usize {
        self.step_var.len()
    }

    pub fn n_agents(&self) -> usize {
        match &self.form {
            Form::Static(s) => s.n_agents(),
            Form::Moving(d) => d.n_agents(),
        }
    }

    /// The bound's covariance of the joint state, (2K + 3n) × (2K + 3n): θ_e at 2e,
    /// then agent i at 2K + 3i (the structured form assembled from its parts, O(n²), for
    /// inspection and tests).
    pub fn covariance(&self) -> DMatrix<f64> {
        match &self.form {
            Form::Static(s) => s.covariance(),
            Form::Moving(d) => d.full(),
        }
    }

    /// P̄ = F P Fᵀ + Q with F = blockdiag(I_2K, f[0] … f[n−1]) and Q = blockdiag(Q_θ1 …
    /// Q_θK, q …): every emitter takes its walk's step (a static one none), each agent
    /// follows its F.
    pub fn predict(&mut self, f: &[Matrix3<f64>], q: &Matrix3<f64>) {
        self.predict_each(f.iter().copied().enumerate(), q);
    }

    fn predict_each(&mut self, f: impl Iterator<Item = (usize, Matrix3<f64>)>, q: &Matrix3<f64>) {
        match &mut self.form {
            // Static: θ's block does not move.
            Form::Static(s) => {
                for (i, fi) in f {
                    s.predict_agent(i, &fi, q);
                }
            }
            Form::Moving(d) => {
                let f: Vec<(usize, Matrix3<f64>)> = f.collect();
                d.predict(&self.step_var, &f, q);
            }
        }
    }

    /// The update for one scalar measurement z = g_θᵀ θ_e + h_xᵀ x_i + v, v ~ N(0, r),
    /// of emitter `e` by agent `i` (`g_theta` its Jacobian in θ_e, `h_x` in agent i's
    /// pose).
    pub fn update(&mut self, i: usize, e: usize, g_theta: &Vector2<f64>, h_x: &RowVector3<f64>, r: f64) {
        match &mut self.form {
            Form::Static(s) => s.update(i, e, g_theta, h_x, r),
            Form::Moving(d) => d.update(i, e, g_theta, h_x, r),
        }
    }

    /// One tick along the truth: every emitter takes its walk's step and every agent
    /// moves from `tick.before[i]` (F at the true pose), then every agent measures, in
    /// agent-major order, each emitter it heard at its true pose `tick.after[i]` and the
    /// emitter's true position. Panics unless `tick.emitters` has one position per
    /// emitter (a caller's bug).
    pub fn step_truth(&mut self, models: &TruthModels, tick: &TruthTick<'_>) {
        let k = self.n_emitters();
        assert_eq!(tick.emitters.len(), k, "one true position per emitter");
        let n = self.n_agents();
        let motion = &models.motion;
        self.predict_each(
            tick.before.iter().take(n).map(|x| motion.jacobian(x)).enumerate(),
            &models.q,
        );
        let r = models.sensor.noise_var();
        for (i, x) in tick.after.iter().enumerate() {
            for (e, theta) in tick.emitters.iter().enumerate() {
                if !tick.heard.get(i * k + e).copied().unwrap_or(false) {
                    continue;
                }
                let (_, h_x) = models.sensor.h_and_jacobian(x, theta);
                // h depends on θ_e and the agent's position through θ_e − (x, y) only.
                let g = Vector2::new(-h_x[0], -h_x[1]);
                self.update(i, e, &g, &h_x, r);
            }
        }
    }

    /// √(trace of θ_e's block): the bound on emitter `e`'s RMS position error.
    pub fn target_bound_m(&self, e: usize) -> f64 {
        let t = match &self.form {
            Form::Static(s) => s.target_trace(e),
            Form::Moving(d) => d.target_trace(e),
        };
        t.max(0.0).sqrt()
    }

    /// The mean over agents of √(trace of its position block), the bound beside the
    /// mean agent position error.
    pub fn agent_bound_m(&self) -> f64 {
        let n = self.n_agents();
        if n == 0 {
            return 0.0;
        }
        (0..n)
            .map(|i| {
                let t = match &self.form {
                    Form::Static(s) => s.agent_trace(i),
                    Form::Moving(d) => d.agent_trace(i),
                };
                t.max(0.0).sqrt()
            })
            .sum::<f64>()
            / n as f64
    }
}

/// The one-emitter recursion as it was before there were several (447d669), kept for
/// the tests only: the one-emitter bound must be its numbers bit for bit.
#[cfg(test)]
mod one_emitter_before {
    use nalgebra::{Matrix2, Matrix3, Matrix3x2, Matrix5, RowVector3, Vector2, Vector5};

    #[derive(Clone)]
    struct AgentPart {
        a: Matrix3x2<f64>,
        c: Matrix3<f64>,
    }

    pub struct Before {
        m: Matrix2<f64>,
        agents: Vec<AgentPart>,
    }

    fn symmetrized<const N: usize>(x: nalgebra::SMatrix<f64, N, N>) -> nalgebra::SMatrix<f64, N, N> {
        (x + x.transpose()) * 0.5
    }

    impl Before {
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

        pub fn predict_agent(&mut self, i: usize, f: &Matrix3<f64>, q: &Matrix3<f64>) {
            let p = &mut self.agents[i];
            p.a = f * p.a;
            p.c = symmetrized(f * p.c * f.transpose() + q);
        }

        pub fn update_agent(&mut self, i: usize, g_theta: &Vector2<f64>, h_x: &RowVector3<f64>, r: f64) {
            let part = &mut self.agents[i];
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
            let x = y.fixed_view::<3, 2>(2, 0).into_owned();
            let l = x * m.try_inverse().unwrap();
            part.a += l;
            part.c = symmetrized(y.fixed_view::<3, 3>(2, 2) - l * x.transpose());
            self.m = m;
        }

        pub fn target_bound_m(&self) -> f64 {
            (self.m[(0, 0)] + self.m[(1, 1)]).max(0.0).sqrt()
        }

        pub fn agent_bound_m(&self) -> f64 {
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
}

/// The recursion as it was before the structured form: dense d × d products for the
/// prediction and the Joseph update, F and Q assembled whole. Kept for the tests only,
/// as the reference the structured and the dense forms must equal.
#[cfg(test)]
mod reference {
    use super::{EmitterModel, TruthModels, TruthTick};
    use nalgebra::{DMatrix, DVector, Matrix3};

    pub struct Reference {
        k: usize,
        n_agents: usize,
        step_var: Vec<f64>,
        pub p: DMatrix<f64>,
    }

    impl Reference {
        pub fn new(n_agents: usize, emitters: &[EmitterModel], start_cov: &Matrix3<f64>) -> Self {
            let k = emitters.len();
            let d = 2 * k + 3 * n_agents;
            let mut p = DMatrix::zeros(d, d);
            for (e, em) in emitters.iter().enumerate() {
                p[(2 * e, 2 * e)] = em.prior_var[0];
                p[(2 * e + 1, 2 * e + 1)] = em.prior_var[1];
            }
            for i in 0..n_agents {
                let b = 2 * k + 3 * i;
                p.view_mut((b, b), (3, 3)).copy_from(start_cov);
            }
            Self {
                k,
                n_agents,
                step_var: emitters.iter().map(|e| e.step_var).collect(),
                p,
            }
        }

        fn predict(&mut self, f: &[Matrix3<f64>], q: &Matrix3<f64>) {
            let d = self.p.nrows();
            let mut big_f = DMatrix::identity(d, d);
            let mut big_q = DMatrix::zeros(d, d);
            for (e, v) in self.step_var.iter().enumerate() {
                big_q[(2 * e, 2 * e)] = *v;
                big_q[(2 * e + 1, 2 * e + 1)] = *v;
            }
            for (i, fi) in f.iter().enumerate().take(self.n_agents) {
                let b = 2 * self.k + 3 * i;
                big_f.view_mut((b, b), (3, 3)).copy_from(fi);
                big_q.view_mut((b, b), (3, 3)).copy_from(q);
            }
            self.p = &big_f * &self.p * big_f.transpose() + big_q;
        }

        fn update(&mut self, h: &DVector<f64>, r: f64) {
            let ph = &self.p * h;
            let s = h.dot(&ph) + r;
            let k = &ph / s;
            let d = self.p.nrows();
            let i_kh = DMatrix::identity(d, d) - &k * h.transpose();
            let joseph = &i_kh * &self.p * i_kh.transpose() + &k * k.transpose() * r;
            self.p = (&joseph + joseph.transpose()) * 0.5;
        }

        pub fn step_truth(&mut self, models: &TruthModels, tick: &TruthTick<'_>) {
            let f: Vec<Matrix3<f64>> = tick.before.iter().map(|x| models.motion.jacobian(x)).collect();
            self.predict(&f, &models.q);
            let d = self.p.nrows();
            for (i, x) in tick.after.iter().enumerate() {
                for (e, theta) in tick.emitters.iter().enumerate() {
                    if !tick.heard.get(i * self.k + e).copied().unwrap_or(false) {
                        continue;
                    }
                    let (_, h_x) = models.sensor.h_and_jacobian(x, theta);
                    let mut h = DVector::zeros(d);
                    h[2 * e] = -h_x[0];
                    h[2 * e + 1] = -h_x[1];
                    for c in 0..3 {
                        h[2 * self.k + 3 * i + c] = h_x[c];
                    }
                    self.update(&h, models.sensor.noise_var());
                }
            }
        }

        pub fn target_bound_m(&self, e: usize) -> f64 {
            (self.p[(2 * e, 2 * e)] + self.p[(2 * e + 1, 2 * e + 1)])
                .max(0.0)
                .sqrt()
        }

        pub fn agent_bound_m(&self) -> f64 {
            (0..self.n_agents)
                .map(|i| {
                    let b = 2 * self.k + 3 * i;
                    (self.p[(b, b)] + self.p[(b + 1, b + 1)]).max(0.0).sqrt()
                })
                .sum::<f64>()
                / self.n_agents as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::one_emitter_before::Before;
    use super::reference::Reference;
    use super::*;
    use nalgebra::DVector;
    use swarmloc_agent::{SimAgent, TrueEmitters};
    use swarmloc_common::scenario::DEFAULT_SCENARIO_TOML;

    fn split(a: &DVector<f64>) -> (Vector2<f64>, RowVector3<f64>) {
        (Vector2::new(a[0], a[1]), RowVector3::new(a[2], a[3], a[4]))
    }

    fn one_emitter(var: [f64; 2]) -> [EmitterModel; 1] {
        [EmitterModel {
            prior_var: var,
            step_var: 0.0,
        }]
    }

    fn emitter_models(s: &Scenario) -> Vec<EmitterModel> {
        s.emitters()
            .iter()
            .map(|e| EmitterModel::of(e, s.motion().dt_s))
            .collect()
    }

    /// The default scenario with `targets` appended (`[[targets]]` entries) and `edit`.
    fn with_targets(
        targets: &str,
        edit: impl FnOnce(&mut swarmloc_common::scenario::ScenarioFields),
    ) -> Scenario {
        Scenario::from_toml(&format!("{DEFAULT_SCENARIO_TOML}\n{targets}"), "x.toml")
            .unwrap()
            .modified(edit)
            .unwrap()
    }

    /// A static state with linear scalar measurements z_t = a_tᵀx + v has the closed
    /// form P_T = (P0⁻¹ + Σ a_t a_tᵀ / r)⁻¹; with F = I and Q = 0 the recursion must
    /// reach it.
    #[test]
    fn the_recursion_matches_the_closed_form_of_a_linear_static_model() {
        let start = Matrix3::new(0.5, 0.1, 0.0, 0.1, 0.4, 0.05, 0.0, 0.05, 0.2);
        let mut b = Pcrb::new(1, &one_emitter([3.0, 2.0]), &start);
        let mut info = b.covariance().try_inverse().unwrap();
        let r = 0.7;
        for t in 0..40 {
            let a = DVector::from_fn(5, |j, _| ((t * 5 + j) as f64 * 0.618).sin() + 0.1 * j as f64);
            b.predict(&[Matrix3::identity()], &Matrix3::zeros());
            let (g, h) = split(&a);
            b.update(0, 0, &g, &h, r);
            info += &a * a.transpose() / r;
        }
        let closed = info.try_inverse().unwrap();
        assert!(
            (b.covariance() - &closed).abs().max() < 1e-10,
            "{} vs {closed}",
            b.covariance()
        );
    }

    /// The same closed form for two static emitters and two agents, each measurement
    /// of one emitter by one agent: the general structured update.
    #[test]
    fn the_structured_update_of_two_emitters_matches_the_closed_form() {
        let start = Matrix3::new(0.5, 0.1, 0.0, 0.1, 0.4, 0.05, 0.0, 0.05, 0.2);
        let emitters = [
            EmitterModel {
                prior_var: [3.0, 2.0],
                step_var: 0.0,
            },
            EmitterModel {
                prior_var: [1.0, 4.0],
                step_var: 0.0,
            },
        ];
        let mut b = Pcrb::new(2, &emitters, &start);
        assert!(matches!(b.form, Form::Static(_)));
        let mut info = b.covariance().try_inverse().unwrap();
        let r = 0.7;
        for t in 0..40usize {
            let (i, e) = (t % 2, (t / 2) % 2);
            let a = DVector::from_fn(5, |j, _| ((t * 5 + j) as f64 * 0.618).sin() + 0.1 * j as f64);
            b.predict(&[Matrix3::identity(); 2], &Matrix3::zeros());
            let (g, h) = split(&a);
            b.update(i, e, &g, &h, r);
            let mut full = DVector::zeros(10);
            full[2 * e] = a[0];
            full[2 * e + 1] = a[1];
            for c in 0..3 {
                full[4 + 3 * i + c] = a[2 + c];
            }
            info += &full * full.transpose() / r;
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
        let mut b = Pcrb::new(1, &one_emitter([5.0, 5.0]), &Matrix3::identity());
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
            b.update(0, 0, &g, &hx, 2.0);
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

    /// A true trajectory of `s` as `swarmloc run` draws it (the simulated world: the
    /// emitters' walks, the agents with their motion noise, each emitter heard as its
    /// schedule and range say), flown with bank angles that vary per agent and tick;
    /// `keep(tick, agent, emitter)` drops further samples (lost agents, missing
    /// samples). `each` gets every tick.
    fn along_truth(
        s: &Scenario,
        keep: impl Fn(u32, usize, usize) -> bool,
        mut each: impl FnMut(u32, &TruthTick<'_>),
    ) {
        let (n, k) = (s.n_agents(), s.n_emitters());
        let mut world = TrueEmitters::new(s, s.seed());
        let mut agents: Vec<SimAgent> = (0..n).map(|i| SimAgent::new(s, i, s.seed())).collect();
        let u_max = s.max_bank_rad();
        let mut out = vec![None; k];
        let mut heard = vec![false; n * k];
        for tick in 1..=s.ticks() {
            let before: Vec<Pose> = agents.iter().map(|a| a.pose).collect();
            world.advance();
            for (i, a) in agents.iter_mut().enumerate() {
                let u = u_max * ((tick as f64 * 0.37 + i as f64 * 1.3).sin());
                a.step_all(u, &world, &mut out);
                for (e, z) in out.iter().enumerate() {
                    heard[i * k + e] = z.is_some() && keep(tick, i, e);
                }
            }
            let after: Vec<Pose> = agents.iter().map(|a| a.pose).collect();
            each(
                tick,
                &TruthTick {
                    before: &before,
                    after: &after,
                    emitters: world.positions(),
                    heard: &heard,
                },
            );
        }
    }

    fn close(a: f64, b: f64, what: &str) {
        let tol = 1e-9 * a.abs().max(b.abs());
        assert!((a - b).abs() <= tol, "{what}: fast {a:e}, reference {b:e}");
    }

    /// The bound of `s` (its own form: structured when every emitter is static, dense
    /// otherwise) and the dense form against the reference recursion at every tick of a
    /// true trajectory: every emitter's bound, the agents' and the whole covariance, to
    /// 1e-9 relative. Returns how many samples were heard.
    fn equals_reference_along_truth(s: &Scenario, keep: impl Fn(u32, usize, usize) -> bool) -> usize {
        let (n, k) = (s.n_agents(), s.n_emitters());
        let emitters = emitter_models(s);
        let models = TruthModels::of(s);
        let mut fast = Pcrb::prior(s);
        let all_static = s.emitters().iter().all(Emitter::is_static);
        assert_eq!(matches!(fast.form, Form::Static(_)), all_static);
        let mut dense = Pcrb::new_dense(n, &emitters, &s.start_cov());
        let mut reference = Reference::new(n, &emitters, &s.start_cov());
        let mut heard = 0;
        along_truth(s, keep, |tick, t| {
            heard += t.heard.iter().filter(|h| **h).count();
            reference.step_truth(&models, t);
            for (b, form) in [(&mut fast, "own form"), (&mut dense, "dense")] {
                b.step_truth(&models, t);
                for e in 0..k {
                    close(
                        b.target_bound_m(e),
                        reference.target_bound_m(e),
                        &format!("{form}: emitter {e}, tick {tick}"),
                    );
                }
                close(
                    b.agent_bound_m(),
                    reference.agent_bound_m(),
                    &format!("{form}: agents, tick {tick}"),
                );
                let (pf, pd) = (b.covariance(), &reference.p);
                let scale = pd.abs().max();
                let diff = (&pf - pd).abs().max();
                assert!(
                    diff <= 1e-9 * scale,
                    "{form}: covariance, tick {tick}: {diff:e} of {scale:e}"
                );
            }
        });
        heard
    }

    #[test]
    fn a_known_start_without_noise_keeps_the_agents_exact() {
        for targets in ["", "[[targets]]\nid = \"a\"\n[[targets]]\nid = \"b\"\n"] {
            let s = with_targets(targets, |f| {
                f.noise.level = 0.0;
                f.ticks = 20;
            });
            let mut b = Pcrb::prior(&s);
            let before_target = b.target_bound_m(0);
            along_truth(&s, |_, _, _| true, |_, t| b.step_truth(&TruthModels::of(&s), t));
            assert!(b.agent_bound_m().abs() < 1e-12, "{}", b.agent_bound_m());
            for e in 0..s.n_emitters() {
                assert!(b.target_bound_m(e) < before_target, "{}", b.target_bound_m(e));
            }
            assert!((before_target - (2.0f64 * 1600.0 / 12.0).sqrt()).abs() < 1e-12);
        }
    }

    #[test]
    fn the_structured_bound_equals_the_dense_one_on_the_default_trial() {
        equals_reference_along_truth(&Scenario::default_paper(), |_, _, _| true);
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
        equals_reference_along_truth(&s, |t, i, _| {
            !(i == 1 && t.is_multiple_of(3)) && (i != 4 || t < 30)
        });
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
        equals_reference_along_truth(&s, |t, i, _| !(t + i as u32).is_multiple_of(5));
    }

    #[test]
    fn the_structured_bound_equals_the_dense_one_at_32_agents() {
        let s = Scenario::default_paper()
            .modified(|f| {
                f.agents.count = 32;
                f.ticks = 8;
            })
            .unwrap();
        equals_reference_along_truth(&s, |_, _, _| true);
    }

    const THREE_STATIC: &str = "[[targets]]\nid = \"a\"\n\
        [[targets]]\nid = \"b\"\nprior = { mean_m = [5.0, -5.0], sigma_m = 6.0 }\nperiod_ticks = 2\n\
        [[targets]]\nid = \"c\"\nprior = { x_min_m = -20.0, x_max_m = 0.0, y_min_m = 0.0, y_max_m = 20.0 }\nrange_m = 25.0\n";

    #[test]
    fn the_structured_bound_equals_the_dense_one_for_three_static_emitters() {
        let s = with_targets(THREE_STATIC, |f| {
            f.agents.count = 6;
            f.ticks = 100;
            f.noise.level = 2.0;
            f.agents.start_cov = Some([[1.0, 0.2, 0.0], [0.2, 0.5, 0.0], [0.0, 0.0, 0.01]]);
        });
        // Agent 2 misses emitter 0 every fourth tick.
        let heard = equals_reference_along_truth(&s, |t, i, e| !(i == 2 && e == 0 && t.is_multiple_of(4)));
        // The schedule and the range leave samples out, and most are heard.
        assert!(heard > 6 * 100 && heard < 6 * 100 * 3, "{heard}");
    }

    #[test]
    fn the_dense_bound_equals_the_reference_for_a_moving_emitter() {
        let s = with_targets(
            "[[targets]]\nid = \"walker\"\nmotion = \"random-walk\"\nsigma_mps = 0.5\n",
            |f| {
                f.agents.count = 6;
                f.ticks = 100;
            },
        );
        equals_reference_along_truth(&s, |t, i, _| !(i == 1 && t.is_multiple_of(3)));
    }

    #[test]
    fn the_dense_bound_equals_the_reference_for_static_and_moving_emitters() {
        let s = with_targets(
            "[[targets]]\nid = \"a\"\n\
             [[targets]]\nid = \"b\"\nmotion = \"random-walk\"\nsigma_mps = 0.3\nperiod_ticks = 2\nphase_ticks = 1\n\
             [[targets]]\nid = \"c\"\nprior = { mean_m = [0.0, 10.0], sigma_m = 4.0 }\nmotion = \"random-walk\"\nsigma_mps = 0.1\nrange_m = 20.0\n",
            |f| {
                f.agents.count = 5;
                f.ticks = 80;
                f.noise.level = 2.0;
                f.agents.start_cov = Some([[1.0, 0.2, 0.0], [0.2, 0.5, 0.0], [0.0, 0.0, 0.01]]);
            },
        );
        equals_reference_along_truth(&s, |t, i, _| i != 3 || t < 40);
    }

    /// Unheard, a walking emitter's θ block gains Q_θ = (σ dt)² I a tick and nothing
    /// else: its trace grows by 2 (σ dt)² a tick; a static one's stays at the prior.
    #[test]
    fn an_unheard_random_walk_grows_by_its_process_noise_each_tick() {
        let s = with_targets(
            "[[targets]]\nid = \"walker\"\nmotion = \"random-walk\"\nsigma_mps = 0.3\n\
             [[targets]]\nid = \"still\"\nprior = { mean_m = [0.0, 0.0], sigma_m = 4.0 }\n",
            |f| {
                f.ticks = 50;
                f.motion.dt_s = 0.5;
            },
        );
        let step = 0.3 * 0.5;
        let mut b = Pcrb::prior(&s);
        let models = TruthModels::of(&s);
        let prior = [b.target_bound_m(0).powi(2), b.target_bound_m(1).powi(2)];
        assert!((prior[0] - 2.0 * 1600.0 / 12.0).abs() < 1e-9 && (prior[1] - 32.0).abs() < 1e-12);
        along_truth(
            &s,
            |_, _, _| false,
            |t, tick| {
                b.step_truth(&models, tick);
                let want = prior[0] + 2.0 * step * step * f64::from(t);
                let got = b.target_bound_m(0).powi(2);
                assert!((got - want).abs() <= 1e-12 * want, "tick {t}: {got} vs {want}");
                assert_eq!(b.target_bound_m(1).powi(2), prior[1], "tick {t}");
            },
        );
    }

    /// Static emitters all heard every tick: each emitter's bound never grows and ends
    /// below half its prior, and hearing the other two emitters too can only lower
    /// emitter 0's bound and the agents' (more beacons, better-localized aircraft).
    #[test]
    fn with_every_emitter_heard_the_static_bounds_shrink() {
        let s = with_targets(
            "[[targets]]\nid = \"a\"\n[[targets]]\nid = \"b\"\n[[targets]]\nid = \"c\"\n",
            |f| f.noise.level = 2.0,
        );
        let models = TruthModels::of(&s);
        let (mut all, mut only0) = (Pcrb::prior(&s), Pcrb::prior(&s));
        let prior: Vec<f64> = (0..3).map(|e| all.target_bound_m(e)).collect();
        let mut last = prior.clone();
        along_truth(
            &s,
            |_, _, _| true,
            |t, tick| {
                all.step_truth(&models, tick);
                let heard0: Vec<bool> = tick
                    .heard
                    .iter()
                    .enumerate()
                    .map(|(j, h)| *h && j % 3 == 0)
                    .collect();
                only0.step_truth(
                    &models,
                    &TruthTick {
                        heard: &heard0,
                        ..*tick
                    },
                );
                for (e, l) in last.iter_mut().enumerate() {
                    let b = all.target_bound_m(e);
                    assert!(b <= *l, "emitter {e}, tick {t}: {b} after {l}");
                    *l = b;
                }
                let tol = 1.0 + 1e-9;
                assert!(all.target_bound_m(0) <= only0.target_bound_m(0) * tol, "tick {t}");
                assert!(all.agent_bound_m() <= only0.agent_bound_m() * tol, "tick {t}");
            },
        );
        for e in 0..3 {
            assert!(
                last[e] < 0.5 * prior[e],
                "emitter {e}: {} of {}",
                last[e],
                prior[e]
            );
        }
        let (a3, a1) = (all.agent_bound_m(), only0.agent_bound_m());
        assert!(a3 < 0.95 * a1, "agents: {a3} with three heard, {a1} with one");
    }

    /// One emitter: the bound's numbers are those of the recursion before there were
    /// several, bit for bit, every tick (the study's outputs print them).
    #[test]
    fn one_emitter_bounds_are_the_old_ones_bit_for_bit() {
        let cases = [
            Scenario::default_paper(),
            Scenario::default_paper()
                .modified(|f| {
                    f.agents.count = 16;
                    f.ticks = 60;
                    f.noise.level = 3.0;
                    f.agents.start_cov = Some([[4.0, 0.5, 0.0], [0.5, 2.0, 0.01], [0.0, 0.01, 0.003]]);
                })
                .unwrap(),
        ];
        for s in &cases {
            let models = TruthModels::of(s);
            let mut new = Pcrb::prior(s);
            let r = s.region();
            let (w, h) = (r.x_max_m - r.x_min_m, r.y_max_m - r.y_min_m);
            let mut old = Before::new(s.n_agents(), [w * w / 12.0, h * h / 12.0], &s.start_cov());
            let mut compared = 0;
            along_truth(
                s,
                |t, i, _| !(t + i as u32).is_multiple_of(7),
                |t, tick| {
                    new.step_truth(&models, tick);
                    for (i, x) in tick.before.iter().enumerate() {
                        old.predict_agent(i, &models.motion.jacobian(x), &models.q);
                    }
                    for (i, x) in tick.after.iter().enumerate() {
                        if tick.heard[i] {
                            let (_, h_x) = models.sensor.h_and_jacobian(x, &tick.emitters[0]);
                            let g = Vector2::new(-h_x[0], -h_x[1]);
                            old.update_agent(i, &g, &h_x, models.sensor.noise_var());
                        }
                    }
                    assert_eq!(
                        new.target_bound_m(0).to_bits(),
                        old.target_bound_m().to_bits(),
                        "target, tick {t}"
                    );
                    assert_eq!(
                        new.agent_bound_m().to_bits(),
                        old.agent_bound_m().to_bits(),
                        "agents, tick {t}"
                    );
                    compared += 1;
                },
            );
            assert_eq!(compared, s.ticks());
        }
    }
}
