//! `swarmloc replay RUN_DIR`: re-runs the estimator and the planner in one process on
//! a run's recorded inputs and reports whether every control and every estimate
//! matches the recording, or the first tick where one does not.

use crate::args::{InputError, ScenarioInputError};
use crate::output::Csv;
use crate::record::inputlog::{self, Record, TickInputs};
use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use swarmloc_common::{Method, Scenario};
use swarmloc_estimator::Filter;
use swarmloc_planner::{ActiveAgents, Planner, PlannerConfig};

#[derive(Debug, Clone, Args)]
pub struct ReplayArgs {
    /// A run directory (it holds scenario.toml, inputs.bin and trace.csv).
    pub run_dir: PathBuf,
    /// Feed agent I from FILE instead of the log: a CSV with columns tick,bank_rad,snr.
    #[arg(long, num_args = 2, value_names = ["I", "FILE"])]
    pub from_shim: Option<Vec<String>>,
}

/// The first disagreement between a replay and its recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    pub tick: u32,
    pub what: String,
}

/// What replaying one method found.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodReplay {
    pub method: Method,
    pub ticks: u32,
    pub first_mismatch: Option<Mismatch>,
}

/// Agent I's samples from a shim CSV (tick,bank_rad,snr), by tick.
fn read_shim(agent: u32, path: &Path) -> Result<BTreeMap<u32, inputlog::Sample>> {
    let csv = Csv::read(path).map_err(|e| InputError(format!("{e:#}")))?;
    let (t, b, z) = (csv.col("tick")?, csv.col("bank_rad")?, csv.col("snr")?);
    (0..csv.rows.len())
        .map(|r| {
            let tick = csv.f64(r, t)?;
            if !(tick >= 1.0 && tick.fract() == 0.0 && tick <= f64::from(u32::MAX)) {
                bail!(
                    "{}: line {}: tick must be a whole number >= 1, got {tick}",
                    csv.path,
                    r + 2
                );
            }
            Ok((
                tick as u32,
                inputlog::Sample {
                    agent,
                    bank_rad: csv.f64(r, b)?,
                    snr: csv.f64(r, z)?,
                },
            ))
        })
        .collect::<Result<_>>()
        .map_err(|e| InputError(format!("{e:#}")).into())
}

/// The recorded estimate columns of trace.csv for one method, by tick.
fn recorded_estimates(
    trace: &Csv,
    method: Method,
    n_agents: usize,
) -> Result<BTreeMap<u32, Vec<(String, String)>>> {
    let mut names = vec![
        "target_x".to_string(),
        "target_y".into(),
        "n_eff".into(),
        "resampled".into(),
    ];
    for i in 0..n_agents {
        names.push(format!("est_x_{i}"));
        names.push(format!("est_y_{i}"));
    }
    let cols: Vec<usize> = names.iter().map(|n| trace.col(n)).collect::<Result<_>>()?;
    let (tick_col, method_col) = (trace.col("tick")?, trace.col("method")?);
    let mut out = BTreeMap::new();
    for r in 0..trace.rows.len() {
        if trace.method(r, method_col)? != method {
            continue;
        }
        let tick = trace.f64(r, tick_col)? as u32;
        out.insert(
            tick,
            names
                .iter()
                .cloned()
                .zip(cols.iter().map(|&c| trace.rows[r][c].clone()))
                .collect(),
        );
    }
    Ok(out)
}

/// Replays one method's ticks; stops at the first mismatch.
pub fn replay_method(
    scenario: &Scenario,
    method: Method,
    ticks: &[&TickInputs],
    recorded: &BTreeMap<u32, Vec<(String, String)>>,
) -> MethodReplay {
    let n_v = scenario.n_agents();
    let (mut filter, mut est_rng) = Filter::prior(scenario, method);
    let mut planner = Planner::new(PlannerConfig::new(scenario, method));
    // The swarm's planner planned for these agents (the estimator applied this rule).
    let mut active = ActiveAgents::new(n_v);
    let mut active_now = vec![true; n_v];
    let mismatch = |tick, what: String| MethodReplay {
        method,
        ticks: tick,
        first_mismatch: Some(Mismatch { tick, what }),
    };
    for (n, t) in ticks.iter().enumerate() {
        if t.tick != n as u32 + 1 || t.controls.len() != n_v {
            return mismatch(
                t.tick,
                format!(
                    "the log's tick {} is out of sequence or has {} controls",
                    t.tick,
                    t.controls.len()
                ),
            );
        }
        for (i, a) in active_now.iter_mut().enumerate() {
            *a = active.is_active(i);
        }
        // A tick the planner skipped (realtime, behind) has no command: NaN controls,
        // nothing to compare; the agents held their previous one.
        let commanded = !t.controls.iter().all(|u| u.is_nan());
        let plan = planner.plan_for(&filter.belief(), &active_now);
        if let Some(i) = (0..n_v)
            .filter(|_| commanded)
            .find(|&i| plan.controls[i].to_bits() != t.controls[i].to_bits())
        {
            return mismatch(
                t.tick,
                format!(
                    "control of agent {i}: replayed {}, recorded {}",
                    plan.controls[i], t.controls[i]
                ),
            );
        }
        // The filter predicts with what each agent applied (its command if it sent
        // nothing); a NaN SNR is a tick the filter had no measurement of that agent.
        let (applied, samples) = t.filter_inputs(n_v);
        let rep = filter.update(&applied, &samples, &mut est_rng);
        active.update(samples.iter().map(Option::is_some));
        let b = filter.belief();
        let target = b.target_mean();
        let mut replayed = vec![
            target.x.to_string(),
            target.y.to_string(),
            rep.n_eff.to_string(),
            u8::from(rep.resampled).to_string(),
        ];
        for i in 0..n_v {
            let m = b.agent_moments(i).0;
            replayed.push(m.x.to_string());
            replayed.push(m.y.to_string());
        }
        let Some(rec) = recorded.get(&t.tick) else {
            return mismatch(t.tick, "trace.csv has no row for this tick".into());
        };
        if let Some(((name, want), got)) = rec.iter().zip(&replayed).find(|((_, want), got)| want != *got) {
            return mismatch(t.tick, format!("{name}: replayed {got}, recorded {want}"));
        }
    }
    MethodReplay {
        method,
        ticks: ticks.len() as u32,
        first_mismatch: None,
    }
}

pub fn run(args: &ReplayArgs) -> Result<()> {
    let dir = &args.run_dir;
    let scenario_path = dir.join("scenario.toml");
    let text = std::fs::read_to_string(&scenario_path)
        .map_err(|e| InputError(format!("cannot read {}: {e}", scenario_path.display())))?;
    let scenario = Scenario::from_toml(&text, &scenario_path.display().to_string())
        .map_err(ScenarioInputError::Invalid)?;
    let mut records = inputlog::read(dir).map_err(|e| InputError(format!("{e:#}")))?;
    let trace = Csv::read(&dir.join("trace.csv")).map_err(|e| InputError(format!("{e:#}")))?;
    if let Some(v) = &args.from_shim {
        let agent: u32 = v[0]
            .parse()
            .map_err(|_| InputError(format!("`--from-shim` agent must be an index, got {:?}", v[0])))?;
        if agent as usize >= scenario.n_agents() {
            return Err(InputError(format!(
                "`--from-shim` agent {agent} is not below the {} agents",
                scenario.n_agents()
            ))
            .into());
        }
        let shim = read_shim(agent, Path::new(&v[1]))?;
        for r in &mut records {
            if let Record::Tick(t) = r {
                t.samples.retain(|s| s.agent != agent);
                t.samples.extend(shim.get(&t.tick).copied());
                t.samples.sort_by_key(|s| s.agent);
            }
        }
    }
    let methods = inputlog::methods(&records, dir).map_err(|e| InputError(format!("{e:#}")))?;
    let mut all_match = true;
    for method in methods {
        let ticks: Vec<&TickInputs> = records
            .iter()
            .filter_map(|r| if let Record::Tick(t) = r { Some(t) } else { None })
            .filter(|t| t.method == method)
            .collect();
        let recorded =
            recorded_estimates(&trace, method, scenario.n_agents()).context("reading trace.csv")?;
        // The prior the estimator built: the scenario's starts, with those the agents
        // reported (start records) in their place.
        let prior = inputlog::effective_scenario(&scenario, &records, method);
        let r = replay_method(&prior, method, &ticks, &recorded);
        match &r.first_mismatch {
            None => println!(
                "{method}: {} ticks replayed; every control and estimate matches the recording",
                r.ticks
            ),
            Some(m) => {
                all_match = false;
                println!("{method}: first difference at tick {}: {}", m.tick, m.what);
            }
        }
    }
    if all_match {
        Ok(())
    } else {
        Err(anyhow!("the replay does not match the recording"))
    }
}
