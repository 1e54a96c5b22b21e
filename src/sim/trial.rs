//! One closed-loop trial in one process: plan, move and measure, update, record.
//! No I/O: the caller decides what to write.

use crate::trace::{Estimates, TickRecord, Truth, tick_record};
use nalgebra::Vector2;
use swarmloc_agent::{SimAgent, TrueEmitters};
use swarmloc_common::{BeliefView, Method, Scenario};
use swarmloc_estimator::Filter;
use swarmloc_estimator::pcrb::{Pcrb, TruthModels, TruthTick};
use swarmloc_planner::{Planner, PlannerConfig};

/// A whole trial of one method.
#[derive(Debug, Clone)]
pub struct MethodRun {
    pub method: Method,
    /// Each emitter's true start (tick 0).
    pub targets: Vec<Vector2<f64>>,
    /// Ticks 0..=ticks.
    pub records: Vec<TickRecord>,
    pub resamples: u32,
    /// The posterior Cramér–Rao bound along this run's true trajectory, per tick
    /// 0..=ticks: √trace of the target's position block (with several emitters, the
    /// mean over emitters), and the mean over agents of √trace of each agent's
    /// (`swarmloc_estimator::pcrb`).
    pub pcrb_target_m: Vec<f64>,
    pub pcrb_agent_m: Vec<f64>,
    /// Per emitter, per tick: √trace of its position block.
    pub pcrb_emitters_m: Vec<Vec<f64>>,
}

/// Called after every tick with the tick, the filter's belief (after resampling) and
/// the true world; lets callers take snapshots without the trial doing I/O.
pub trait Observer {
    fn observe(&mut self, tick: u32, belief: &BeliefView<'_>, world: &World<'_>);
}

impl Observer for () {
    fn observe(&mut self, _: u32, _: &BeliefView<'_>, _: &World<'_>) {}
}

/// The true world at a tick: the emitters and the agents.
pub struct World<'a> {
    pub emitters: &'a TrueEmitters,
    pub agents: &'a [SimAgent],
}

/// Builds the record of the current state.
fn record(tick: u32, method: Method, filter: &Filter, world: &World<'_>, controls: &[f64]) -> TickRecord {
    let est = filter.belief().estimates();
    let reports = filter.reports();
    let estimates = Estimates {
        targets: est.targets,
        agent_est: est.agents,
        n_eff: reports.iter().map(|r| r.n_eff).collect(),
        resampled: reports.iter().map(|r| r.resampled).collect(),
    };
    let truth = Truth {
        targets: world.emitters.positions().to_vec(),
        agents: world.agents.iter().map(|a| a.pose.xy()).collect(),
    };
    tick_record(tick, method, estimates, truth, controls)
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
    let (n_v, n_e) = (scenario.n_agents(), scenario.n_emitters());
    let mut emitters = TrueEmitters::new(scenario, seed);
    let targets = emitters.positions().to_vec();
    let mut agents: Vec<SimAgent> = (0..n_v).map(|i| SimAgent::new(scenario, i, seed)).collect();
    let (mut filter, mut est_rng) = Filter::prior(scenario, method);
    let mut planner = Planner::new(PlannerConfig::new(scenario, method));
    let mut records = Vec::with_capacity(scenario.ticks() as usize + 1);
    let world = World {
        emitters: &emitters,
        agents: &agents,
    };
    records.push(record(0, method, &filter, &world, &vec![0.0; n_v]));
    observer.observe(0, &filter.belief(), &world);
    let mut resamples = 0;
    let mut samples = vec![None; n_v * n_e];
    // The bound along the truth: metrics, like the errors; the filter never sees it.
    let mut pcrb = Pcrb::prior(scenario);
    let models = TruthModels::of(scenario);
    let mut pcrb_emitters_m: Vec<Vec<f64>> = (0..n_e).map(|e| vec![pcrb.target_bound_m(e)]).collect();
    let mut pcrb_agent_m = vec![pcrb.agent_bound_m()];
    for tick in 1..=scenario.ticks() {
        let plan = planner.plan(&filter.belief());
        let before: Vec<_> = agents.iter().map(|a| a.pose).collect();
        emitters.advance();
        for (i, agent) in agents.iter_mut().enumerate() {
            agent.step_all(plan.controls[i], &emitters, &mut samples[i * n_e..(i + 1) * n_e]);
        }
        if bound == Bound::Computed {
            let after: Vec<_> = agents.iter().map(|a| a.pose).collect();
            // Heard (agent-major, i · K + e): in a simulation a sample is missing only
            // where its emitter was not heard (its period or range).
            let heard: Vec<bool> = samples.iter().map(Option::is_some).collect();
            let truth = TruthTick {
                before: &before,
                after: &after,
                emitters: emitters.positions(),
                heard: &heard,
            };
            pcrb.step_truth(&models, &truth);
        }
        for (e, b) in pcrb_emitters_m.iter_mut().enumerate() {
            b.push(pcrb.target_bound_m(e));
        }
        pcrb_agent_m.push(pcrb.agent_bound_m());
        // The planner's predictions of this belief spare the filter their part of the
        // EKF step (the same bits as without them).
        let rep = filter.update_with(&plan.controls, &samples, &mut est_rng, planner.predictions());
        resamples += u32::from(rep.resampled);
        let world = World {
            emitters: &emitters,
            agents: &agents,
        };
        let mut r = record(tick, method, &filter, &world, &plan.controls);
        r.samples.clone_from(&samples);
        records.push(r);
        observer.observe(tick, &filter.belief(), &world);
    }
    MethodRun {
        method,
        targets,
        records,
        resamples,
        pcrb_target_m: mean_over_emitters(&pcrb_emitters_m),
        pcrb_agent_m,
        pcrb_emitters_m,
    }
}

/// Per tick, the mean of the emitters' series (one emitter: its own, bit for bit).
fn mean_over_emitters(per_emitter: &[Vec<f64>]) -> Vec<f64> {
    match per_emitter {
        [one] => one.clone(),
        all => (0..all[0].len())
            .map(|t| all.iter().map(|b| b[t]).sum::<f64>() / all.len() as f64)
            .collect(),
    }
}
