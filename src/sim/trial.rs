//! One closed-loop trial in one process: plan, move and measure, update, record.
//! No I/O: the caller decides what to write.

use crate::trace::{Estimates, TickRecord, tick_record};
use nalgebra::Vector2;
use swarmloc_agent::{SimAgent, true_emitter_start};
use swarmloc_common::{BeliefView, Method, Scenario};
use swarmloc_estimator::pcrb::Pcrb;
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
#[derive(Debug, Clone, Copy)]
pub struct Ended {
    pub target: Vector2<f64>,
    pub resamples: u32,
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
    let mut kept = Kept::default();
    let ended = run_method_into(scenario, method, observer, bound, &mut kept);
    MethodRun {
        method,
        target: ended.target,
        records: kept.records,
        resamples: ended.resamples,
        pcrb_target_m: kept.pcrb_target_m,
        pcrb_agent_m: kept.pcrb_agent_m,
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
    let n_v = scenario.n_agents();
    let target = true_emitter_start(scenario, 0, seed);
    let mut agents: Vec<SimAgent> = (0..n_v).map(|i| SimAgent::new(scenario, i, seed)).collect();
    let (mut filter, mut est_rng) = Filter::prior(scenario, method);
    let mut planner = Planner::new(PlannerConfig::new(scenario, method));
    let prior = UpdateReport::prior(scenario.filter().particles);
    let r = record(0, method, &filter, &target, &agents, &vec![0.0; n_v], prior);
    let mut resamples = 0;
    let mut samples = vec![None; n_v];
    // The bound along the truth: metrics, like the errors; the filter never sees it.
    let mut pcrb = Pcrb::prior(scenario);
    let (motion, sensor, q) = (
        scenario.motion_model(),
        scenario.sensor_model(),
        scenario.motion_noise_cov(),
    );
    let mut more = rows.row(r, pcrb.target_bound_m(), pcrb.agent_bound_m());
    observer.observe(0, &filter.belief(), &agents);
    let measured = vec![true; n_v];
    for tick in 1..=scenario.ticks() {
        if !more {
            break;
        }
        let plan = planner.plan(&filter.belief());
        let before: Vec<_> = agents.iter().map(|a| a.pose).collect();
        for (i, agent) in agents.iter_mut().enumerate() {
            samples[i] = Some(agent.step(plan.controls[i], &target));
        }
        if bound == Bound::Computed {
            let after: Vec<_> = agents.iter().map(|a| a.pose).collect();
            pcrb.step_truth(&motion, &sensor, &q, &before, &after, &target, &measured);
        }
        // The planner's predictions of this belief spare the filter their part of the
        // EKF step (the same bits as without them).
        let rep = filter.update_with(
            &plan.controls,
            &samples,
            &mut est_rng,
            std::slice::from_ref(planner.predictions()),
        );
        resamples += u32::from(rep.resampled);
        let mut r = record(tick, method, &filter, &target, &agents, &plan.controls, rep);
        r.samples.clone_from(&samples);
        more = rows.row(r, pcrb.target_bound_m(), pcrb.agent_bound_m());
        observer.observe(tick, &filter.belief(), &agents);
    }
    Ended { target, resamples }
}
