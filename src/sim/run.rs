//! `swarmloc run`: one trial in one process.

use crate::args::{InputError, MethodSelection, ScenarioArgs};
use crate::output;
use crate::record::export;
use crate::record::inputlog::{self, Record, TickInputs};
use crate::sim::trial::{self, MethodRun, Observer, World};
use crate::summary::{MethodSummary, Summary};
use crate::trace;
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::time::Instant;
use swarmloc_common::belief::BeliefJson;
use swarmloc_common::{BeliefView, Method, Scenario};

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Which filter and planner to run: proposed, pf-only, lookahead, or both (the
    /// paper's two).
    #[arg(long, default_value = "both")]
    pub method: MethodSelection,
    /// Output directory (default: runs/<UTC timestamp>/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Also write the belief after this tick (0 = the prior) as belief-<method>-t<TICK>.json.
    #[arg(long, value_name = "TICK")]
    pub dump_belief: Option<u32>,
    /// Also write run.mcap (for Foxglove; see `swarmloc export mcap`).
    #[arg(long)]
    pub mcap: bool,
}

/// Captures the belief file at one tick.
struct BeliefDump {
    tick: u32,
    json: Option<String>,
}

impl Observer for BeliefDump {
    fn observe(&mut self, tick: u32, belief: &BeliefView<'_>, _: &World<'_>) {
        if tick == self.tick {
            let j = BeliefJson::from_belief(belief, u64::from(tick));
            self.json = Some(serde_json::to_string(&j).expect("a belief always serializes"));
        }
    }
}

/// Runs each method on its own thread (they share nothing) and returns them in order.
pub fn run_methods(
    scenario: &Scenario,
    methods: &[Method],
    dump_tick: Option<u32>,
) -> Vec<(MethodRun, f64, Option<String>)> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = methods
            .iter()
            .map(|&m| {
                scope.spawn(move || {
                    let start = Instant::now();
                    let mut dump = BeliefDump {
                        tick: dump_tick.unwrap_or(u32::MAX),
                        json: None,
                    };
                    let run = trial::run_method(scenario, m, &mut dump);
                    (run, start.elapsed().as_secs_f64() * 1e3, dump.json)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a trial thread panicked"))
            .collect()
    })
}

/// The input log of in-process runs: a header per method, then per tick (as in the
/// trace) the commanded controls and every agent's sample; a simulated agent applies
/// exactly its command.
fn write_input_log(dir: &std::path::Path, scenario: &Scenario, runs: &[MethodRun]) -> Result<()> {
    let mut log = inputlog::LogWriter::create(dir)?;
    for run in runs {
        let n_agents = scenario.n_agents() as u32;
        log.write(&Record::Header {
            format: inputlog::FORMAT,
            method: run.method,
            seed: scenario.seed(),
            n_agents,
        })?;
    }
    let ticks = runs.first().map_or(0, |r| r.records.len());
    for t in 1..ticks {
        for run in runs {
            let r = &run.records[t];
            let samples = (0..r.controls.len())
                .filter_map(|i| {
                    r.samples[i].map(|snr| inputlog::Sample {
                        agent: i as u32,
                        bank_rad: r.controls[i],
                        snr,
                    })
                })
                .collect();
            log.write(&Record::Tick(TickInputs {
                method: run.method,
                tick: r.tick,
                controls: r.controls.clone(),
                samples,
            }))?;
        }
    }
    Ok(())
}

/// `run`'s options, validated: the scenario after its overrides, and a belief dump
/// tick that the trial reaches.
#[derive(Debug, Clone)]
pub struct RunConfig {
    scenario: Scenario,
    origin: String,
    methods: Vec<Method>,
    out: PathBuf,
    dump_belief: Option<u32>,
    mcap: bool,
}

impl RunConfig {
    /// Validates `args` once; nothing after reads them.
    pub fn from_args(args: &RunArgs) -> Result<Self> {
        let scenario = args.scenario.load()?;
        if let Some(t) = args.dump_belief.filter(|&t| t > scenario.ticks()) {
            return Err(InputError(format!(
                "`--dump-belief` must be <= ticks ({}), got {t}",
                scenario.ticks()
            ))
            .into());
        }
        if scenario.n_emitters() > 1 && (args.dump_belief.is_some() || args.mcap) {
            return Err(InputError(format!(
                "`--dump-belief` and `--mcap` carry one emitter; the scenario has {}",
                scenario.n_emitters()
            ))
            .into());
        }
        crate::resources::check_fits(&scenario, args.method.0.len() as u64, 0, "`run`")?;
        Ok(Self {
            origin: args.scenario.origin(),
            scenario,
            methods: args.method.0.clone(),
            out: args
                .out
                .clone()
                .unwrap_or_else(|| output::fresh_run_dir(std::path::Path::new("runs"), "")),
            dump_belief: args.dump_belief,
            mcap: args.mcap,
        })
    }
}

pub fn run(cfg: &RunConfig) -> Result<()> {
    let (scenario, out) = (&cfg.scenario, &cfg.out);
    let results = run_methods(scenario, &cfg.methods, cfg.dump_belief);
    let runs: Vec<MethodRun> = results.iter().map(|(r, _, _)| r.clone()).collect();
    let records: Vec<&[trace::TickRecord]> = runs.iter().map(|r| &r.records[..]).collect();
    output::write_file(
        out,
        "trace.csv",
        &trace::trace_csv(&records, trace::Columns::of(scenario)),
    )?;
    // The input log carries one SNR per agent and tick: the paper's one emitter. Its
    // several-emitter form is not built yet, so such a run writes none (replay and
    // export say the log is missing).
    if scenario.n_emitters() == 1 {
        write_input_log(out, scenario, &runs)?;
    }
    output::write_file(out, "scenario.toml", &scenario.to_toml())?;
    for ((run, _, dump), tick) in results.iter().zip(std::iter::repeat(cfg.dump_belief)) {
        if let (Some(json), Some(t)) = (dump, tick) {
            output::write_file(out, &format!("belief-{}-t{t}.json", run.method), json)?;
        }
    }
    let summary = Summary::new(
        scenario,
        cfg.origin.clone(),
        results
            .iter()
            .map(|(r, ms, _)| MethodSummary::of(scenario, r.method, &r.records, *ms))
            .collect(),
    );
    output::write_file(out, "summary.json", &serde_json::to_string_pretty(&summary)?)?;
    if cfg.mcap {
        export::write_run_mcap(out).context("failed to write run.mcap")?;
    }
    println!(
        "swarmloc run: seed {}, noise {} x P0, {} particles, {} agents, {} ticks",
        scenario.seed(),
        scenario.noise().level,
        scenario.filter().particles,
        scenario.n_agents(),
        scenario.ticks()
    );
    println!(
        "  {:<10} {:>16} {:>16} {:>10}",
        "method", "target err (m)", "agent err (m)", "time (s)"
    );
    for m in &summary.methods {
        println!(
            "  {:<10} {:>16.3} {:>16.3} {:>10.2}",
            m.method.name(),
            m.final_target_err_m,
            m.final_agent_err_m,
            m.elapsed_ms / 1e3
        );
    }
    println!(
        "  (errors at t = {}; agent error is the mean over agents)",
        scenario.ticks()
    );
    println!("output: {}", out.display());
    Ok(())
}
