//! The objective for K emitters: the mutual information of the next measurements
//! about every emitter heard, [eq:optimization_approx] extended to the n_v × K
//! measurements z_ie (docs/emitters.md, "The planner").
//!
//! Each emitter e has its own particle set, so its measurements' moment matrix Σ̂^e
//! (n_v × n_v over e's particles) and Σ_k w_k log Σ̃_iek are today's, from a
//! [`FastEvaluator`] on `belief.emitter(e)`. Measurements of the same agent and two
//! emitters e ≠ f are coupled through the agent's shared pose:
//!
//!   c_i^{ef}(a) = H̄_ie(a) P_i H̄_if(a)ᵀ,
//!
//! H̄_ie(a) the weighted mean over e's particles of the SNR's Jacobian wrt the pose for
//! action a, P_i = (P_i^e + P_i^f)/2 with P_i^e = Σ_k w_ek Σ̄_iek the predicted pose
//! covariance given θ. Entries of different agents and different emitters are 0 (the
//! emitters' particle sets are separate). The score is
//!
//!   Σ_e [log|Σ̂^e(a)| − Σ_p Σ_k w_ek log Σ̃_pek(a_p)] + Σ_p corr_p(a_p),
//!
//! corr_p(a) = log|R̂_p(a)| − log|R̄_p(a)|, R̂_p the correlation matrix (over the
//! emitters heard) of the covariance with diagonal Σ̂^e_pp(a) and off-diagonals
//! c_p^{ef}(a), R̄_p the same with the conditional variances Σ_k w_ek Σ̃_pek(a) on the
//! diagonal: log|Σ̂| of the whole n_v K × n_v K matrix is Σ_e log|Σ̂^e| + Σ_p log|R̂_p|
//! when each Σ̂^e is diagonal (exact for one agent), and the conditional term's
//! coupling is log|R̄_p|. A correlation matrix that is not numerically positive
//! definite makes corr_p(a) = 0 (the per-emitter sum). corr_p depends on agent p's
//! action alone, so it joins Σ w log Σ̃ in the objective's per-agent term u_p (see
//! `objective.rs`) and every search keeps its arithmetic and guarantees: per emitter
//! its Cholesky factor, the sum over emitters, the per-agent term.
//!
//! With one emitter in the objective nothing is added: the score is the one-emitter
//! score, bit for bit. `planner.emitters = "sum"` leaves corr out.

use crate::PlannerConfig;
use crate::fast::{FastEvaluator, Moments};
use crate::objective::{Objective, block_sum};
use swarmloc_common::BeliefView;
use swarmloc_common::models::Predictions;
use swarmloc_common::scenario::EmitterObjective;

/// Every emitter's evaluator, which of them are in the objective, and the per-agent
/// term u_p(a).
#[derive(Debug, Clone, Default)]
pub struct Joint {
    evs: Vec<FastEvaluator>,
    /// The emitters in the objective of the plan at hand, ascending.
    entering: Vec<usize>,
    /// Per emitter, the predictions its evaluator made of the belief planned for
    /// (empty for an emitter left out).
    predictions: Vec<Predictions>,
    /// u_p(a) at [p·n_a + a], with two emitters or more in the objective.
    unary: Vec<f64>,
    /// corr_p(a), same layout (0 with `sum`).
    corr: Vec<f64>,
    /// Two K × K scratch matrices.
    r_hat: Vec<f64>,
    r_bar: Vec<f64>,
}

impl Joint {
    /// The evaluators of a belief of `n_emitters` emitters (each emitter's walk from
    /// `cfg`; an emitter `cfg` does not list is static).
    fn ensure(&mut self, cfg: &PlannerConfig, n_emitters: usize) {
        while self.evs.len() < n_emitters {
            let e = self.evs.len();
            self.evs.push(FastEvaluator::for_emitter(cfg, e));
        }
        self.predictions.resize_with(n_emitters, Predictions::default);
    }

    /// The emitters in the objective of a plan for tick `next_tick`: those that
    /// transmit then (an emitter `cfg` does not list transmits every tick); all of
    /// them when none does, or without a tick. Range is not modelled.
    pub(crate) fn select(&mut self, cfg: &PlannerConfig, n_emitters: usize, next_tick: Option<u32>) {
        self.ensure(cfg, n_emitters);
        self.entering.clear();
        if let Some(t) = next_tick {
            let transmits = |e: usize| cfg.emitters.get(e).is_none_or(|em| em.spec.transmits_at(t));
            self.entering.extend((0..n_emitters).filter(|&e| transmits(e)));
        }
        if self.entering.is_empty() {
            self.entering.extend(0..n_emitters);
        }
    }

    /// Prepares every emitter in the objective (its predictions handed to
    /// [`Self::predictions`]); the others' predictions are emptied.
    pub(crate) fn prepare(
        &mut self,
        cfg: &PlannerConfig,
        belief: &BeliefView<'_>,
        active: &[bool],
        moments: Moments,
    ) {
        let coupled = self.coupled(cfg);
        for (e, p) in self.predictions.iter_mut().enumerate() {
            let ev = &mut self.evs[e];
            std::mem::swap(&mut ev.shared, p);
            if self.entering.contains(&e) {
                ev.coupled = coupled;
                ev.prepare_with(cfg, &belief.emitter(e), active, moments);
            } else {
                ev.shared.models = None;
                ev.shared.per_agent.iter_mut().for_each(Vec::clear);
            }
            std::mem::swap(&mut ev.shared, p);
        }
        self.finish(cfg);
    }

    /// [`Self::prepare`] folding copies, for a belief from outside the process:
    /// `false` when a value of any emitter's belief is not finite (in the grouping's
    /// pass for the emitters in the objective, a scan of its own for the others).
    pub(crate) fn prepare_checked(
        &mut self,
        cfg: &PlannerConfig,
        belief: &BeliefView<'_>,
        active: &[bool],
    ) -> bool {
        let coupled = self.coupled(cfg);
        for (e, p) in self.predictions.iter_mut().enumerate() {
            let view = belief.emitter(e);
            let ev = &mut self.evs[e];
            std::mem::swap(&mut ev.shared, p);
            let ok = if self.entering.contains(&e) {
                ev.coupled = coupled;
                ev.prepare_checked(cfg, &view, active)
            } else {
                ev.shared.models = None;
                ev.shared.per_agent.iter_mut().for_each(Vec::clear);
                crate::fast::all_finite(view.data)
            };
            std::mem::swap(&mut ev.shared, p);
            if !ok {
                return false;
            }
        }
        self.finish(cfg);
        true
    }

    /// Prepares again, particle by particle, every emitter in the objective whose
    /// particles were folded (an emitter without copies has the same sums either way).
    pub(crate) fn prepare_per_particle(
        &mut self,
        cfg: &PlannerConfig,
        belief: &BeliefView<'_>,
        active: &[bool],
    ) {
        let n_p = belief.layout.n_particles;
        let coupled = self.coupled(cfg);
        for &e in &self.entering {
            let ev = &mut self.evs[e];
            if ev.n_groups() < n_p {
                std::mem::swap(&mut ev.shared, &mut self.predictions[e]);
                ev.coupled = coupled;
                ev.prepare_with(cfg, &belief.emitter(e), active, Moments::PerParticle);
                std::mem::swap(&mut ev.shared, &mut self.predictions[e]);
            }
        }
        self.finish(cfg);
    }

    /// Whether some emitter in the objective folded copies of `n_p` particles.
    pub(crate) fn folded(&self, n_p: usize) -> bool {
        self.entering.iter().any(|&e| self.evs[e].n_groups() < n_p)
    }

    /// Whether the coupling enters: `joint`, with two emitters or more in the objective.
    fn coupled(&self, cfg: &PlannerConfig) -> bool {
        cfg.objective == EmitterObjective::Joint && self.entering.len() > 1
    }

    /// u_p(a) = Σ_e Σ_k w_ek log Σ̃_pek(a) − corr_p(a), with two emitters or more.
    fn finish(&mut self, cfg: &PlannerConfig) {
        if self.entering.len() < 2 {
            return;
        }
        let first = &self.evs[self.entering[0]];
        let (m, n_a) = (first.active().len(), first.n_actions());
        self.unary.clear();
        self.corr.clear();
        let coupled = self.coupled(cfg);
        for p in 0..m {
            for a in 0..n_a {
                let corr = if coupled { self.correction(p, a) } else { 0.0 };
                let entering = &self.entering;
                let lsum = block_sum(entering.len(), |e| self.evs[entering[e]].lsum(p, a));
                self.corr.push(corr);
                self.unary.push(lsum - corr);
            }
        }
    }

    /// corr_p(a) (see the module doc); 0 where a correlation matrix is not
    /// numerically positive definite.
    fn correction(&mut self, p: usize, a: usize) -> f64 {
        let k = self.entering.len();
        self.r_hat.resize(k * k, 0.0);
        self.r_bar.resize(k * k, 0.0);
        for (i, &e) in self.entering.iter().enumerate() {
            let ev = &self.evs[e];
            let (d_e, v_e) = (ev.var(p, a), ev.vbar(p, a));
            for (j, &f) in self.entering.iter().enumerate().take(i + 1) {
                let fv = &self.evs[f];
                if i == j {
                    self.r_hat[i * k + i] = 1.0;
                    self.r_bar[i * k + i] = 1.0;
                    continue;
                }
                // c^{ef} = H̄_e (P_e + P_f)/2 H̄_fᵀ
                let p_ef = (ev.pbar(p) + fv.pbar(p)) * 0.5;
                let c = ev.hbar(p, a).dot(&(p_ef * fv.hbar(p, a)));
                let (d_f, v_f) = (fv.var(p, a), fv.vbar(p, a));
                let (rh, rb) = (c / (d_e * d_f).sqrt(), c / (v_e * v_f).sqrt());
                (self.r_hat[i * k + j], self.r_hat[j * k + i]) = (rh, rh);
                (self.r_bar[i * k + j], self.r_bar[j * k + i]) = (rb, rb);
            }
        }
        match (
            crate::cholesky_logdet(&mut self.r_hat, k),
            crate::cholesky_logdet(&mut self.r_bar, k),
        ) {
            (Some(hat), Some(bar)) => hat - bar,
            _ => 0.0,
        }
    }

    /// Every emitter's evaluator, in index order.
    pub fn evaluators(&self) -> &[FastEvaluator] {
        &self.evs
    }

    /// The emitters in the objective of the last plan.
    pub fn entering(&self) -> &[usize] {
        &self.entering
    }

    /// Per emitter, the predictions of the last belief planned for.
    pub fn predictions(&self) -> &[Predictions] {
        &self.predictions
    }

    /// corr_p(a) of the last belief prepared (0 with fewer than two emitters).
    pub fn corr(&self, p: usize, a: usize) -> f64 {
        let n_a = self.evs.first().map_or(0, FastEvaluator::n_actions);
        self.corr.get(p * n_a + a).copied().unwrap_or(0.0)
    }

    /// The agents planned for.
    pub(crate) fn active(&self) -> &[usize] {
        self.evs[self.entering[0]].active()
    }
}

/// The K-block objective (one block per emitter in it).
impl Objective for Joint {
    fn n_actions(&self) -> usize {
        self.evs[self.entering[0]].n_actions()
    }
    fn n_agents(&self) -> usize {
        self.active().len()
    }
    fn n_blocks(&self) -> usize {
        self.entering.len()
    }
    #[inline]
    fn var(&self, e: usize, p: usize, a: usize) -> f64 {
        self.evs[self.entering[e]].var(p, a)
    }
    #[inline]
    fn sigma_hat(&mut self, e: usize, p: usize, a: usize, q: usize, b: usize) -> f64 {
        self.evs[self.entering[e]].sigma_hat(p, a, q, b)
    }
    #[inline]
    fn unary(&self, p: usize, a: usize) -> f64 {
        if self.entering.len() == 1 {
            self.evs[self.entering[0]].lsum(p, a)
        } else {
            self.unary[p * self.n_actions() + a]
        }
    }
    fn fill_cross(&mut self) {
        for &e in &self.entering {
            Objective::fill_cross(&mut self.evs[e]);
        }
    }
}
