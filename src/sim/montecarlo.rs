//! `swarmloc montecarlo`: the paper's Monte Carlo study in one command.

use crate::args::{InputError, NoiseLevels, ScenarioBaseArgs};
use crate::output;
use crate::progress::{Counted, Progress};
use crate::sim::study::{StudyPlan, run_snapshots, run_study};
use crate::sim::{plot, report};
use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;
use swarmloc_common::Method;

/// The snapshot times of the paper's figure 2P.
pub const SNAPSHOT_TICKS: [u32; 3] = [3, 17, 55];

#[derive(Debug, Clone, Args)]
pub struct MonteCarloArgs {
    /// The scenario and its overrides; the seed is trial 0's (trial j uses seed + j at
    /// every level, for every method).
    #[command(flatten)]
    pub scenario: ScenarioBaseArgs,
    /// Trials per noise level.
    #[arg(long, value_name = "N", default_value_t = 100)]
    pub trials: usize,
    #[command(flatten)]
    pub levels: NoiseLevels,
    /// Methods to compare.
    #[arg(
        long,
        value_name = "LIST",
        value_enum,
        value_delimiter = ',',
        default_value = "pf-only,proposed,lookahead"
    )]
    pub methods: Vec<Method>,
    /// Worker threads (default: every core).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Output directory (default: runs/montecarlo-<UTC timestamp>/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Serialize)]
struct StudyInfo {
    swarmloc_version: &'static str,
    scenario_origin: String,
    levels: Vec<f64>,
    methods: Vec<Method>,
    trials_per_level: usize,
    base_seed: u64,
    n_particles: usize,
    ticks: u32,
    jobs: usize,
    cores: usize,
    finished_runs: usize,
    planned_runs: usize,
    interrupted: bool,
    wall_s: f64,
}

fn validate(args: &MonteCarloArgs) -> Result<()> {
    let bad = |m: String| -> Result<()> { Err(InputError(m).into()) };
    if args.trials == 0 {
        return bad("`--trials` must be > 0, got 0".into());
    }
    args.levels.validate()?;
    if args.methods.is_empty() {
        return bad("`--methods` must list at least one method".into());
    }
    if args.jobs == Some(0) {
        return bad("`--jobs` must be > 0, got 0".into());
    }
    Ok(())
}

pub fn run(args: &MonteCarloArgs) -> Result<()> {
    validate(args)?;
    let scenario = args.scenario.load_with_noise(None)?;
    let plan = StudyPlan {
        base_seed: scenario.seed,
        levels: args.levels.noise.clone(),
        methods: args.methods.clone(),
        trials: args.trials,
        snapshot_ticks: SNAPSHOT_TICKS.to_vec(),
        scenario,
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| output::fresh_run_dir(Path::new("runs"), "montecarlo-"));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = args.jobs.unwrap_or(cores);
    // Each worker runs one trial at a time.
    crate::resources::check_fits(&plan.scenario, jobs as u64, 0, "`montecarlo`")?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .context("failed to start worker threads")?;

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        // Best effort: a process that already has a handler keeps it.
        let _ = ctrlc::set_handler(move || {
            if !stop.swap(true, Ordering::SeqCst) {
                eprintln!("montecarlo: interrupted; finishing the running trials and keeping what finished");
            }
        });
    }
    let total = plan.levels.len() * plan.trials * plan.methods.len();
    eprintln!(
        "montecarlo: {} levels x {} trials x {} methods = {total} runs of {} ticks, {} particles, {jobs} threads",
        plan.levels.len(),
        plan.trials,
        plan.methods.len(),
        plan.scenario.ticks,
        plan.scenario.filter.particles
    );
    let start = Instant::now();
    let snapshots = pool.install(|| run_snapshots(&plan));
    let done = Arc::new(AtomicUsize::new(0));
    let bar = Progress::start(
        Arc::clone(&done),
        total,
        Counted {
            command: "montecarlo",
            unit: "runs",
        },
    );
    let results = pool.install(|| run_study(&plan, &stop, &done));
    bar.finish();
    let wall_s = start.elapsed().as_secs_f64();

    let table = report::table1(&plan, &results);
    let md = report::table1_md(&plan, &table, &results);
    output::write_file(&out, "table1.csv", &report::table1_csv(&table))?;
    output::write_file(&out, "table1.md", &md)?;
    output::write_file(
        &out,
        "errors.csv",
        &report::errors_csv(&report::curves(&plan, &results)),
    )?;
    output::write_file(&out, "trials.csv", &report::trials_csv(&plan, &results))?;
    output::write_file(&out, "scenario.toml", &plan.scenario.to_toml())?;
    for (name, text) in report::snapshot_csvs(&snapshots) {
        output::write_file(&out, name, &text)?;
    }
    let info = StudyInfo {
        swarmloc_version: env!("CARGO_PKG_VERSION"),
        scenario_origin: args.scenario.origin(),
        levels: plan.levels.clone(),
        methods: plan.methods.clone(),
        trials_per_level: plan.trials,
        base_seed: plan.base_seed,
        n_particles: plan.scenario.filter.particles,
        ticks: plan.scenario.ticks,
        jobs,
        cores,
        finished_runs: results.len(),
        planned_runs: total,
        interrupted: stop.load(Ordering::SeqCst),
        wall_s,
    };
    output::write_file(&out, "study.json", &serde_json::to_string_pretty(&info)?)?;
    if !results.is_empty() {
        plot::plot_dir(&out)?;
    }

    println!("{md}");
    println!(
        "{} of {total} runs in {wall_s:.1} s on {jobs} threads ({cores} cores){}",
        results.len(),
        if info.interrupted {
            " (interrupted: the tables hold the runs that finished)"
        } else {
            ""
        }
    );
    let extra = [
        args.scenario
            .scenario
            .as_ref()
            .map(|p| format!(" --scenario {}", p.display())),
        args.scenario.particles.map(|n| format!(" --particles {n}")),
        args.scenario.agents.map(|n| format!(" --agents {n}")),
        args.scenario.ticks.map(|n| format!(" --ticks {n}")),
    ]
    .into_iter()
    .flatten()
    .collect::<String>();
    println!(
        "reproduce trial j at level L alone: swarmloc run --seed $(({} + j)) --noise L{extra}",
        plan.base_seed
    );
    println!("output: {}", out.display());
    Ok(())
}
