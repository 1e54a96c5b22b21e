//! Command-line parsing and dispatch, nothing else: each subcommand's arguments and
//! work live in its wing (`sim`, `runtime`, `record`, `bench`).
//!
//! Exit codes: 0 success; 2 bad input (arguments, scenario or belief files), reported
//! before any work starts; 1 any other failure.

use crate::args::input_line;
use crate::runtime::config::RoleConfig;
use crate::{bench, record, runtime, sim};
use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "swarmloc",
    version,
    about = "Target localization with a GPS-denied UAV swarm"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// One trial in one process; by default both methods side by side on identical noise.
    Run(sim::run::RunArgs),
    /// Score every joint action of a belief file with the MI objective.
    Score(sim::score::ScoreArgs),
    /// Start a swarm of processes (estimator, planner, one per agent) over iceoryx2 and
    /// record its trial.
    Launch(runtime::launch::LaunchArgs),
    /// Watch a running swarm on this host, read-only: ticks, missing and rejected
    /// samples, how old the newest estimate is when read.
    Monitor(runtime::monitor::MonitorArgs),
    /// Process role: one simulated UAV (started by `launch`).
    Agent(runtime::agent::AgentArgs),
    /// Process role: the filter (started by `launch`).
    Estimator(runtime::options::RoleArgs),
    /// Process role: the MI planner (started by `launch`).
    Planner(runtime::options::RoleArgs),
    /// The paper's Monte Carlo study: Table 1, error curves and snapshots.
    Montecarlo(sim::montecarlo::MonteCarloArgs),
    /// Redraw a study's figures from its CSV files.
    Plot(sim::plot::PlotArgs),
    /// Re-run the estimator and planner on a run's recorded inputs and compare.
    Replay(record::replay::ReplayArgs),
    /// Convert a finished run directory.
    #[command(subcommand)]
    Export(record::export::ExportCommand),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Ping-pong between two processes over iceoryx2 against a Unix socket with bincode.
    Ipc(bench::ipc::IpcArgs),
    /// Launch a swarm (pace asap) and report per-hop and per-stage latency.
    Latency(bench::latency::LatencyArgs),
    /// The scalable searches against exhaustive on beliefs of closed-loop runs.
    Planner(bench::planner::PlannerStudyArgs),
    /// The echo side of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcEcho(bench::ipc::EchoArgs),
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run(a) => sim::run::run(&sim::run::RunConfig::from_args(&a)?),
        Command::Score(a) => sim::score::run(&sim::score::ScoreConfig::from_args(&a)?),
        Command::Launch(a) => runtime::launch::run(&runtime::launch::LaunchPlan::from_args(&a)?),
        Command::Monitor(a) => runtime::monitor::run(&a),
        Command::Agent(a) => runtime::agent::run(&runtime::agent::AgentConfig::from_args(&a)?),
        Command::Estimator(a) => runtime::estimator::run(&RoleConfig::from_args(&a)?),
        Command::Planner(a) => runtime::planner::run(&RoleConfig::from_args(&a)?),
        Command::Montecarlo(a) => sim::montecarlo::run(&a),
        Command::Plot(a) => sim::plot::run(&a),
        Command::Replay(a) => record::replay::run(&a),
        Command::Export(c) => record::export::run(&c),
        Command::Bench(BenchCommand::Ipc(a)) => bench::run_ipc(&a),
        Command::Bench(BenchCommand::Latency(a)) => {
            bench::latency::run(&bench::latency::LatencyConfig::from_args(&a)?)
        }
        Command::Bench(BenchCommand::Planner(a)) => {
            bench::planner::run(&bench::planner::PlannerStudyConfig::from_args(&a)?)
        }
        Command::Bench(BenchCommand::IpcEcho(a)) => bench::ipc_echo(&a),
    }
}

impl Command {
    /// Who reads what this command logs: a process role started by `launch` (or
    /// `bench ipc`) logs into its log file, a command a user runs to the terminal.
    fn audience(&self) -> crate::log::Audience {
        match self {
            Command::Agent(_)
            | Command::Estimator(_)
            | Command::Planner(_)
            | Command::Bench(BenchCommand::IpcEcho(_)) => crate::log::Audience::LogFile,
            _ => crate::log::Audience::Terminal,
        }
    }
}

/// Parses the command line, runs it and maps the outcome to an exit code: the error,
/// with its whole chain of causes, is one line on stderr.
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    crate::log::init(cli.command.audience());
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => match input_line(&e) {
            Some(line) => {
                eprintln!("swarmloc: error: {line}");
                std::process::ExitCode::from(2)
            }
            None => {
                eprintln!("swarmloc: error: {e:#}");
                std::process::ExitCode::from(1)
            }
        },
    }
}
