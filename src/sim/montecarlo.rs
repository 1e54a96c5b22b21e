//! `swarmloc montecarlo`: the paper's Monte Carlo study in one command; or one shard
//! of it (`--shard I/N`, `shard.rs`) for a cluster's job array, and `montecarlo
//! merge` (`merge.rs`) of the shards into the same files.

use crate::args::{InputError, NoiseLevels, ScenarioBaseArgs};
use crate::output;
use crate::progress::{Counted, Done, Progress};
use crate::sim::merge::{self, MergeArgs, MergeOptions};
use crate::sim::report;
use crate::sim::shard::{self, Shard, ShardRun};
use crate::sim::study::{SNAPSHOT_TICKS, StudyPlan, run_snapshots, run_study};
use crate::sim::study_files::{StudyInfo, StudyRun, write_study};
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use swarmloc_common::Method;

#[derive(Debug, Clone, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct MonteCarloArgs {
    #[command(subcommand)]
    pub command: Option<MonteCarloCommand>,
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
    /// Output directory (default: runs/montecarlo-<UTC timestamp>/; required with
    /// `--shard`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run only shard I of N (0 <= I < N): the trials j with j mod N = I, at every level
    /// and for every method, into a shard directory for `montecarlo merge`. A shard
    /// directory that is already finished is not run again; an interrupted one resumes.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
}

#[derive(Debug, Clone, Subcommand)]
pub enum MonteCarloCommand {
    /// Merge the shard directories of one study into OUT: the files an unsharded study
    /// writes, byte for byte (study.json's times aside).
    Merge(MergeArgs),
}

/// A study's options, checked once: nothing after this reads the raw arguments.
#[derive(Debug)]
pub struct StudyOptions {
    plan: StudyPlan,
    out: PathBuf,
    jobs: usize,
    cores: usize,
    origin: String,
    /// The scenario options of the reproduction hint (` --particles 300` …).
    rerun_options: String,
    shard: Option<Shard>,
}

impl StudyOptions {
    pub fn from_args(args: &MonteCarloArgs) -> Result<Self> {
        validate(args)?;
        let scenario = args.scenario.load_with_noise(None)?;
        if let Some(s) = args.shard {
            if args.out.is_none() {
                return Err(InputError(
                    "`--shard` needs `--out DIR`: a requeued shard must find its own directory".into(),
                )
                .into());
            }
            if s.count > args.trials {
                return Err(InputError(format!(
                    "`--shard {s}`: {} shards for {} trials would leave shards empty",
                    s.count, args.trials
                ))
                .into());
            }
        }
        let plan = StudyPlan::new(
            scenario.clone(),
            args.levels.noise.clone(),
            args.methods.clone(),
            args.trials,
            scenario.seed(),
            SNAPSHOT_TICKS.to_vec(),
        )
        .map_err(|e| InputError(e.to_string()))?;
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let a = &args.scenario;
        let rerun_options = [
            a.scenario
                .as_ref()
                .map(|p| format!(" --scenario {}", p.display())),
            a.particles.map(|n| format!(" --particles {n}")),
            a.agents.map(|n| format!(" --agents {n}")),
            a.ticks.map(|n| format!(" --ticks {n}")),
        ]
        .into_iter()
        .flatten()
        .collect::<String>();
        Ok(Self {
            out: args
                .out
                .clone()
                .unwrap_or_else(|| output::fresh_run_dir(Path::new("runs"), "montecarlo-")),
            jobs: args.jobs.unwrap_or(cores),
            cores,
            origin: a.origin(),
            rerun_options,
            shard: args.shard,
            plan,
        })
    }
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

/// `swarmloc montecarlo [merge]`.
pub fn run(args: &MonteCarloArgs) -> Result<()> {
    match &args.command {
        Some(MonteCarloCommand::Merge(m)) => merge::run(&MergeOptions::from_args(m)?),
        None => study(&StudyOptions::from_args(args)?),
    }
}

/// The worker pool and the Ctrl-C flag of a study or shard.
fn start_workers(opts: &StudyOptions) -> Result<(rayon::ThreadPool, Arc<AtomicBool>)> {
    let plan = &opts.plan;
    let trials = opts
        .shard
        .map_or(plan.trials(), |s| s.trials(plan.trials()).len());
    let runs = (plan.levels().len() * trials * plan.methods().len()) as u64;
    plan.need("`montecarlo`", runs, opts.jobs as u64, opts.shard.is_none())
        .check()?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs)
        .build()
        .context("failed to start worker threads")?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        // Best effort: a process that already has a handler keeps it.
        let _ = ctrlc::set_handler(move || {
            if !stop.swap(true, Ordering::SeqCst) {
                tracing::warn!(
                    "montecarlo: interrupted; finishing the running trials and keeping what finished"
                );
            }
        });
    }
    Ok((pool, stop))
}

fn study(opts: &StudyOptions) -> Result<()> {
    let (pool, stop) = start_workers(opts)?;
    let plan = &opts.plan;
    if let Some(shard) = opts.shard {
        return shard::run(&ShardRun {
            plan,
            shard,
            out: &opts.out,
            jobs: opts.jobs,
            cores: opts.cores,
            origin: &opts.origin,
            pool: &pool,
            stop: &stop,
        });
    }
    let (jobs, cores, out) = (opts.jobs, opts.cores, &opts.out);
    let total = plan.levels().len() * plan.trials() * plan.methods().len();
    tracing::info!(
        "montecarlo: {} levels x {} trials x {} methods = {total} runs of {} ticks, {} particles, {jobs} threads",
        plan.levels().len(),
        plan.trials(),
        plan.methods().len(),
        plan.scenario().ticks(),
        plan.scenario().filter().particles
    );
    let start = Instant::now();
    let snapshots = pool.install(|| run_snapshots(plan));
    let done = Arc::new(Done::default());
    let bar = Progress::start_ticks(
        Arc::clone(&done),
        total,
        total as u64 * (u64::from(plan.scenario().ticks()) + 1),
        Counted {
            command: "montecarlo",
            unit: "runs",
        },
    );
    let results = pool.install(|| run_study(plan, &stop, &done));
    bar.finish();
    let wall_s = start.elapsed().as_secs_f64();

    let info = StudyInfo::new(
        plan,
        opts.origin.clone(),
        StudyRun {
            jobs,
            cores,
            finished_runs: results.len(),
            interrupted: stop.load(Ordering::SeqCst),
            wall_s,
            shards: None,
        },
    );
    let md = write_study(out, plan, &results, &report::snapshot_csvs(&snapshots), &info)?;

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
    println!(
        "reproduce trial j at level L alone: swarmloc run --seed $(({} + j)) --noise L{}",
        plan.base_seed(),
        opts.rerun_options
    );
    println!("output: {}", out.display());
    Ok(())
}
