//! One closed-loop trial in one process: plan, move and measure, update, record.
//! No I/O: the caller decides what to write.

use nalgebra::Vector2;
use swarmloc_agent::{SimAgent, true_target};
use swarmloc_common::rng::{self, Role};
use swarmloc_common::{BeliefView, Method, Scenario};
use swarmloc_estimator::{Filter, FilterConfig, UpdateReport};
use swarmloc_planner::{Planner, PlannerConfig};

/// What one tick of one method left behind; tick 0 is the prior, before any command.
#[derive(Debug, Clone, PartialEq)]
pub struct TickRecord {
    pub tick: u32,
    pub method: Method,
    /// ‖θ̂ − θ‖ (m).
    pub target_err_m: f64,
    /// Mean over agents of ‖x̂_i − x_i‖, position only (m).
    pub agent_err_m: f64,
    pub target_est: Vector2<f64>,
    /// N_eff after the weight update, before resampling.
    pub n_eff: f64,
    pub resampled: bool,
    /// Bank angle applied this tick, per agent (0 at tick 0).
    pub controls: Vec<f64>,
    /// The SNR each agent measured this tick (`None` at tick 0 or when missing).
    pub samples: Vec<Option<f64>>,
    /// Mixture-mean position estimate per agent.
    pub agent_est: Vec<Vector2<f64>>,
    /// True position per agent.
    pub agent_true: Vec<Vector2<f64>>,
}

/// A whole trial of one method.
#[derive(Debug, Clone)]
pub struct MethodRun {
    pub method: Method,
    pub target: Vector2<f64>,
    /// Ticks 0..=ticks.
    pub records: Vec<TickRecord>,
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

/// The one place a [`TickRecord`] is built: `swarmloc run` calls it with the filter's
/// belief and the simulated agents, the launcher's recorder with what arrived on the
/// wire. Both pass the same f64 values, so both write the same bytes.
#[allow(clippy::too_many_arguments)]
pub fn tick_record(
    tick: u32,
    method: Method,
    target_est: Vector2<f64>,
    agent_est: Vec<Vector2<f64>>,
    agent_true: Vec<Vector2<f64>>,
    target: &Vector2<f64>,
    controls: &[f64],
    n_eff: f64,
    resampled: bool,
) -> TickRecord {
    // Over the agents whose true position is known (all of them in a simulation; a
    // lost agent or a shim without true poses is NaN), so NaN only when none is.
    let known = agent_true
        .iter()
        .filter(|t| t.iter().all(|v| v.is_finite()))
        .count();
    let agent_err_m = agent_est
        .iter()
        .zip(&agent_true)
        .filter(|(_, t)| t.iter().all(|v| v.is_finite()))
        .map(|(e, t)| (e - t).norm())
        .sum::<f64>()
        / known as f64;
    TickRecord {
        tick,
        method,
        target_err_m: (target_est - target).norm(),
        agent_err_m,
        target_est,
        n_eff,
        resampled,
        controls: controls.to_vec(),
        samples: vec![None; agent_true.len()],
        agent_est,
        agent_true,
    }
}

/// The estimates a trace row reads from a belief: θ̂ and every agent's mixture-mean
/// position. The estimator process ships exactly these values.
pub fn belief_estimates(b: &BeliefView<'_>) -> (Vector2<f64>, Vec<Vector2<f64>>) {
    let target_est = b.target_mean();
    let agent_est = (0..b.layout.n_agents).map(|i| b.agent_mean(i).xy()).collect();
    (target_est, agent_est)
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
    let (target_est, agent_est) = belief_estimates(&filter.belief());
    let agent_true: Vec<Vector2<f64>> = agents.iter().map(|a| a.pose.xy()).collect();
    tick_record(
        tick,
        method,
        target_est,
        agent_est,
        agent_true,
        target,
        controls,
        rep.n_eff,
        rep.resampled,
    )
}

/// The filter's prior for `scenario` and the estimator stream it continues to draw
/// from: what every process that runs the estimator starts with.
pub fn new_filter(scenario: &Scenario, method: Method) -> (Filter, rng::StreamRng) {
    let mut est_rng = rng::stream(scenario.seed, Role::Estimator);
    let filter = Filter::new(
        FilterConfig::new(scenario, method),
        scenario.filter.particles,
        &scenario.initial_poses(),
        &scenario.region,
        &mut est_rng,
    );
    (filter, est_rng)
}

/// Runs one method for `scenario.ticks` ticks with master seed `scenario.seed`.
pub fn run_method(scenario: &Scenario, method: Method, observer: &mut impl Observer) -> MethodRun {
    let seed = scenario.seed;
    let n_v = scenario.n_agents();
    let target = true_target(scenario, seed);
    let mut agents: Vec<SimAgent> = (0..n_v).map(|i| SimAgent::new(scenario, i, seed)).collect();
    let (mut filter, mut est_rng) = new_filter(scenario, method);
    let mut planner = Planner::new(PlannerConfig::new(scenario, method));
    let mut records = Vec::with_capacity(scenario.ticks as usize + 1);
    let prior = UpdateReport {
        n_eff: scenario.filter.particles as f64,
        resampled: false,
        non_finite_samples: 0,
    };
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
    for tick in 1..=scenario.ticks {
        let plan = planner.plan(&filter.belief());
        for (i, agent) in agents.iter_mut().enumerate() {
            samples[i] = Some(agent.step(plan.controls[i], &target));
        }
        let rep = filter.update(&plan.controls, &samples, &mut est_rng);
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
    }
}
