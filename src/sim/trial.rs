//! One closed-loop trial in one process: plan, move and measure, update, record.
//! No I/O: the caller decides what to write.

use crate::trace::{Estimates, TickRecord, tick_record};
use nalgebra::Vector2;
use swarmloc_agent::{SimAgent, true_emitter_start};
use swarmloc_common::{BeliefView, Method, Scenario};
use swarmloc_estimator::pcrb::{Pcrb, TruthModels, TruthTick};
use swarmloc_estimator::{Filter, UpdateReport};
use swarmloc_planner::{Planner, PlannerConfig};

/// A whole trial of one method.
#[derive(Debug, Clone)]
pub struct MethodRun {
    pub method: Method,
    pub target: Vector2<f64>,
    /// Ticks 0..=ticks.
    pub records: Vec<TickRecord>,
    pub resamples: u32,
    /// The posterior Cramér–Rao bound along this run's true trajectory, per tick
    /// 0..=ticks: √trace of the target's position block, and the mean over agents of
    /// √trace of each agent's (`swarmloc_estimator::pcrb`).
    pub pcrb_target_m: Vec<f64>,
    pub pcrb_agent_m: Vec<f64>,
}

/// Called after every tick with the tick, the filter's belief (after resampling) and
/// the true poses; lets callers take snapshots without the trial doing I/O.
pub trait Observer {
    fn observe(&mut self, tick: u32, belief: &BeliefView<'_>, agents: &[SimAgent]);
}

impl Observer for () {
    fn observe(&mut self, _: u32, _: &BeliefView<'_>, _: &[SimAgent]) {}
}

/// Builds the record of the current state.
fn record(
    tick: u32,
    method: Method,
    filter: &Filter,
    target: &Vector2<f64>,
    agents: &[SimAgent],
    controls: &[f64],
    rep: UpdateReport,
) -> TickRecord {
    let (target_est, agent_est) = filter.belief().position_estimates();
    let agent_true: Vec<Vector2<f64>> = agents.iter().map(|a| a.pose.xy()).collect();
    let estimates = Estimates {
        target_est,
        agent_est,
        n_eff: rep.n_eff,
        resampled: rep.resampled,
    };
    tick_record(tick, method, estimates, agent_true, target, controls)
}

/// Runs one method for `scenario.ticks` ticks with master seed `scenario.seed`.
pub fn run_method(scenario: &Scenario, method: Method, observer: &mut impl Observer) -> MethodRun {
    run_method_with(scenario, method, observer, Bound::Computed)
}

/// Whether a trial computes the PCRB along its truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bound {
    Computed,
    /// Not computed (`pcrb_*` stay at the prior): what `bench latency`'s in-process
    /// reference runs, since the swarm does not compute it either.
    Skipped,
}

/// [`run_method`], computing the bound or not.
pub fn run_method_with(
    scenario: &Scenario,
    method: Method,
    observer: &mut impl Observer,
    bound: Bound,
) -> MethodRun {
    let seed = scenario.seed();
    let n_v = scenario.n_agents();
    let target = true_emitter_start(scenario, 0, seed);
    let mut agents: Vec<SimAgent> = (0..n_v).map(|i| SimAgent::new(scenario, i, seed)).collect();
    let (mut filter, mut est_rng) = Filter::prior(scenario, method);
    let mut planner = Planner::new(PlannerConfig::new(scenario, method));
    let mut records = Vec::with_capacity(scenario.ticks() as usize + 1);
    let prior = UpdateReport::prior(scenario.filter().particles);
    records.push(record(
        0,
        method,
        &filter,
        &target,
        &agents,
        &vec![0.0; n_v],
        prior,
    ));
    observer.observe(0, &filter.belief(), &agents);
    let mut resamples = 0;
    let mut samples = vec![None; n_v];
    // The bound along the truth: metrics, like the errors; the filter never sees it.
    let mut pcrb = Pcrb::prior(scenario);
    let models = TruthModels::of(scenario);
    let mut pcrb_target_m = vec![pcrb.target_bound_m(0)];
    let mut pcrb_agent_m = vec![pcrb.agent_bound_m()];
    let measured = vec![true; n_v];
    for tick in 1..=scenario.ticks() {
        let plan = planner.plan(&filter.belief());
        let before: Vec<_> = agents.iter().map(|a| a.pose).collect();
        for (i, agent) in agents.iter_mut().enumerate() {
            samples[i] = Some(agent.step(plan.controls[i], &target));
        }
        if bound == Bound::Computed {
            let after: Vec<_> = agents.iter().map(|a| a.pose).collect();
            let truth = TruthTick {
                before: &before,
                after: &after,
                emitters: std::slice::from_ref(&target),
                heard: &measured,
            };
            pcrb.step_truth(&models, &truth);
        }
        pcrb_target_m.push(pcrb.target_bound_m(0));
        pcrb_agent_m.push(pcrb.agent_bound_m());
        // The planner's predictions of this belief spare the filter their part of the
        // EKF step (the same bits as without them).
        let rep = filter.update_with(&plan.controls, &samples, &mut est_rng, planner.predictions());
        resamples += u32::from(rep.resampled);
        let mut r = record(tick, method, &filter, &target, &agents, &plan.controls, rep);
        r.samples.clone_from(&samples);
        records.push(r);
        observer.observe(tick, &filter.belief(), &agents);
    }
    MethodRun {
        method,
        target,
        records,
        resamples,
        pcrb_target_m,
        pcrb_agent_m,
    }
}
