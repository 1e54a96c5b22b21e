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
    /// mean over emitters; each emitter's is its rows' `pcrb_m`), and the mean over
    /// agents of √trace of each agent's (`swarmloc_estimator::pcrb`).
    pub pcrb_target_m: Vec<f64>,
    pub pcrb_agent_m: Vec<f64>,
}

/// Where a trial's rows go, tick by tick from the prior (tick 0) on: kept whole
/// ([`Kept`], a [`MethodRun`]'s) or handed on (`run` streams them to its files, a
/// study keeps only its errors), so a trial of any length holds no row it does not
/// need.
pub trait Rows {
    /// Takes the row of tick `record.tick` and the bound beside it (√trace of the
    /// target's and the mean of the agents' PCRB). `false` ends the trial after this
    /// tick.
    fn row(&mut self, record: TickRecord, pcrb_target_m: f64, pcrb_agent_m: f64) -> bool;
}

/// Rows nobody keeps.
impl Rows for () {
    fn row(&mut self, _: TickRecord, _: f64, _: f64) -> bool {
        true
    }
}

/// Every row of a trial, kept; with `until`, the trial ends after that tick.
#[derive(Debug, Default)]
pub struct Kept {
    pub until: Option<u32>,
    pub records: Vec<TickRecord>,
    pub pcrb_target_m: Vec<f64>,
    pub pcrb_agent_m: Vec<f64>,
}

impl Rows for Kept {
    fn row(&mut self, record: TickRecord, pcrb_target_m: f64, pcrb_agent_m: f64) -> bool {
        let more = self.until.is_none_or(|t| record.tick < t);
        self.records.push(record);
        self.pcrb_target_m.push(pcrb_target_m);
        self.pcrb_agent_m.push(pcrb_agent_m);
        more
    }
}

/// What a trial leaves beside its rows.
#[derive(Debug, Clone)]
pub struct Ended {
    /// Each emitter's true start (tick 0).
    pub targets: Vec<Vector2<f64>>,
    pub resamples: u32,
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
    let mut kept = Kept::default();
    let ended = run_method_into(scenario, method, observer, bound, &mut kept);
    kept.into_run(method, ended)
}

impl Kept {
    /// The whole run these rows are of, with what its trial left.
    pub fn into_run(self, method: Method, ended: Ended) -> MethodRun {
        MethodRun {
            method,
            targets: ended.targets,
            records: self.records,
            resamples: ended.resamples,
            pcrb_target_m: self.pcrb_target_m,
            pcrb_agent_m: self.pcrb_agent_m,
        }
    }
}

/// [`run_method_with`], each tick's row handed to `rows` (which may end the trial
/// early) rather than kept.
pub fn run_method_into(
    scenario: &Scenario,
    method: Method,
    observer: &mut impl Observer,
    bound: Bound,
    rows: &mut impl Rows,
) -> Ended {
    let seed = scenario.seed();
    let (n_v, n_e) = (scenario.n_agents(), scenario.n_emitters());
    let mut emitters = TrueEmitters::new(scenario, seed);
    let targets = emitters.positions().to_vec();
    let mut agents: Vec<SimAgent> = (0..n_v).map(|i| SimAgent::new(scenario, i, seed)).collect();
    let (mut filter, mut est_rng) = Filter::prior(scenario, method);
    let mut planner = Planner::new(PlannerConfig::new(scenario, method));
    let world = World {
        emitters: &emitters,
        agents: &agents,
    };
    let mut r = record(0, method, &filter, &world, &vec![0.0; n_v]);
    let mut resamples = 0;
    let mut samples = vec![None; n_v * n_e];
    // The bound along the truth: metrics, like the errors; the filter never sees it.
    let mut pcrb = Pcrb::prior(scenario);
    let models = TruthModels::of(scenario);
    let target_bound = with_bounds(&mut r, &pcrb);
    let mut more = rows.row(r, target_bound, pcrb.agent_bound_m());
    observer.observe(0, &filter.belief(), &world);
    for tick in 1..=scenario.ticks() {
        if !more {
            break;
        }
        // Only the emitters that transmit at this tick enter the objective (one
        // emitter: the plain plan, bit for bit).
        let plan = planner.plan_at(&filter.belief(), tick);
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
        let target_bound = with_bounds(&mut r, &pcrb);
        more = rows.row(r, target_bound, pcrb.agent_bound_m());
        observer.observe(tick, &filter.belief(), &world);
    }
    Ended { targets, resamples }
}

/// Puts each emitter's bound into its part of `r`; returns the target's bound of the
/// row: the mean over emitters (one emitter: its own, bit for bit).
fn with_bounds(r: &mut TickRecord, pcrb: &Pcrb) -> f64 {
    for (e, row) in r.emitters.iter_mut().enumerate() {
        row.pcrb_m = pcrb.target_bound_m(e);
    }
    match r.emitters.as_slice() {
        [one] => one.pcrb_m,
        all => all.iter().map(|e| e.pcrb_m).sum::<f64>() / all.len() as f64,
    }
}
