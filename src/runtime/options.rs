//! The options of the runtime's processes as the command line gives them: how the
//! swarm runs ([`SwarmOptions`]) and what each process role takes ([`RoleArgs`]).
//! They are read once, by [`crate::runtime::config`], into validated types; nothing
//! else reads them.

use crate::args::ScenarioArgs;
use clap::{Args, ValueEnum};
use std::path::PathBuf;
use swarmloc_common::Method;

/// `--pace`: whether ticks run as fast as the processes allow or one per dt of wall time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PaceArg {
    Asap,
    Realtime,
}

/// How the swarm runs: options `launch` takes and passes on to every process.
#[derive(Debug, Clone, Args)]
pub struct SwarmOptions {
    /// Which filter and planner the swarm runs.
    #[arg(long, value_enum, default_value_t = Method::Proposed)]
    pub method: Method,
    /// `asap`: each tick as soon as the last finished; `realtime`: one tick per dt.
    #[arg(long, value_enum, default_value_t = PaceArg::Asap)]
    pub pace: PaceArg,
    /// With `--pace realtime`: wall-clock speed-up (2 = two ticks per dt).
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Poll instead of blocking (burns the cores; for latency experiments).
    #[arg(long)]
    pub spin: bool,
    /// Every process spins on its waitset for a time learned from its recent waits
    /// (at most 200 µs) before it blocks. Off by default: it only pays when the
    /// processes have cores to themselves (BENCHMARKS.md, "The belief in shared
    /// memory").
    #[arg(long)]
    pub adaptive_wait: bool,
    /// Under `--pace asap`, how long the estimator waits for a tick's samples after
    /// its control (ms); an agent silent that long counts as missing and is not
    /// waited for until it sends again (a lost UAV). Under `--pace realtime` the
    /// deadline is the tick's end.
    #[arg(long, value_name = "MS", default_value_t = 1000.0)]
    pub sample_timeout_ms: f64,
}

/// The options every process role takes (the launcher passes its own through).
#[derive(Debug, Clone, Args)]
pub struct RoleArgs {
    /// The run this process belongs to (letters, digits, `-`).
    #[arg(long)]
    pub run_id: String,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    #[command(flatten)]
    pub swarm: SwarmOptions,
    /// Pin this process to CPU N (latency experiments: processes that take turns in
    /// lockstep hand over faster on one core than by waking an idle one).
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Where to write this process's latency histograms at its end (the launcher's
    /// run directory `latency/`).
    #[arg(long, value_name = "DIR")]
    pub latency_dir: Option<PathBuf>,
    /// A restarted estimator: how to rebuild the state of the one that died.
    #[command(flatten)]
    pub resume: ResumeArgs,
}

/// What the launcher tells an estimator it restarts (not meant to be given by hand).
#[derive(Debug, Clone, Default, Args)]
pub struct ResumeArgs {
    /// Rebuild the filter from the input log in this run directory, then carry on.
    #[arg(long, value_name = "DIR", hide = true)]
    pub resume_from: Option<PathBuf>,
    /// The rejection counts of the last recorded estimate, comma-separated.
    #[arg(long, value_name = "LIST", value_delimiter = ',', hide = true)]
    pub resume_rejected: Vec<u32>,
    /// When the run started (CLOCK_MONOTONIC ns): realtime ticks keep counting from it.
    #[arg(long, value_name = "NS", hide = true)]
    pub resume_start_ns: Option<u64>,
    /// Where the estimator writes its checkpoints (the run directory; set by `launch`).
    #[arg(long, hide = true)]
    pub checkpoint_dir: Option<PathBuf>,
}
