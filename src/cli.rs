//! Command-line parsing, scenario loading and exit codes.
//!
//! Exit codes: 0 success; 2 bad input (arguments, scenario or belief files), reported
//! before any work starts; 1 any other failure.

use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use swarmloc_common::Scenario;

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
    Run(crate::cmd_run::RunArgs),
    /// Score every joint action of a belief file with the MI objective.
    Score(crate::cmd_score::ScoreArgs),
    /// Start a swarm of processes (estimator, planner, one per agent) over iceoryx2 and
    /// record its trial.
    Launch(crate::cmd_launch::LaunchArgs),
    /// Process role: one simulated UAV (started by `launch`).
    Agent(crate::roles::agent::AgentArgs),
    /// Process role: the filter (started by `launch`).
    Estimator(crate::roles::RoleArgs),
    /// Process role: the MI planner (started by `launch`).
    Planner(crate::roles::RoleArgs),
    /// The paper's Monte Carlo study: Table 1, error curves and snapshots.
    Montecarlo(crate::cmd_montecarlo::MonteCarloArgs),
    /// Redraw a study's figures from its CSV files.
    Plot(crate::cmd_plot::PlotArgs),
    /// Re-run the estimator and planner on a run's recorded inputs and compare.
    Replay(crate::cmd_replay::ReplayArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Ping-pong between two processes over iceoryx2 against a Unix socket with bincode.
    Ipc(crate::bench_ipc::IpcArgs),
    /// Launch a swarm (pace asap) and report per-hop and per-stage latency.
    Latency(crate::bench_latency::LatencyArgs),
    /// The scalable searches against exhaustive on beliefs of closed-loop runs.
    Planner(crate::bench_planner::PlannerStudyArgs),
    /// The echo side of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcEcho(crate::bench_ipc::EchoArgs),
}

/// The scenario options every command shares.
#[derive(Debug, Clone, Args)]
pub struct ScenarioArgs {
    /// Scenario TOML file (default: the embedded paper setup).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Master seed (overrides the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Motion noise level, as a multiple of P0 (overrides the scenario's).
    #[arg(long, value_name = "LEVEL")]
    pub noise: Option<f64>,
    /// Number of particles (overrides the scenario's).
    #[arg(long, value_name = "N")]
    pub particles: Option<usize>,
    /// Number of agents (overrides the scenario's).
    #[arg(long, value_name = "N")]
    pub agents: Option<usize>,
    /// Number of ticks (overrides the scenario's).
    #[arg(long, value_name = "N")]
    pub ticks: Option<u32>,
}

/// Bad input from the user: exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct InputError(pub String);

impl ScenarioArgs {
    /// The scenario file (or the embedded default) with the overrides applied, validated.
    pub fn load(&self) -> Result<Scenario> {
        let mut s = match &self.scenario {
            None => Scenario::default_paper(),
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| InputError(format!("cannot read scenario file {}: {e}", path.display())))?;
                Scenario::from_toml(&text, &path.display().to_string())
                    .map_err(|e| InputError(e.to_string()))?
            }
        };
        if let Some(v) = self.seed {
            s.seed = v;
        }
        if let Some(v) = self.noise {
            s.noise.level = v;
        }
        if let Some(v) = self.particles {
            s.filter.particles = v;
        }
        if let Some(v) = self.agents {
            s.agents.count = v;
        }
        if let Some(v) = self.ticks {
            s.ticks = v;
        }
        s.validate()
            .map_err(|e| InputError(format!("{e} (after command-line overrides)")))?;
        Ok(s)
    }

    /// These options as command-line arguments, for the processes `launch` starts.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        if let Some(p) = &self.scenario {
            a.push("--scenario".to_string());
            a.push(p.display().to_string());
        }
        let mut opt = |name: &str, v: Option<String>| {
            if let Some(v) = v {
                a.push(name.to_string());
                a.push(v);
            }
        };
        opt("--seed", self.seed.map(|v| v.to_string()));
        opt("--noise", self.noise.map(|v| v.to_string()));
        opt("--particles", self.particles.map(|v| v.to_string()));
        opt("--agents", self.agents.map(|v| v.to_string()));
        opt("--ticks", self.ticks.map(|v| v.to_string()));
        a
    }

    /// How a command line names this scenario, for reproduction hints.
    pub fn origin(&self) -> String {
        self.scenario
            .as_ref()
            .map_or_else(|| "<embedded default>".to_string(), |p| p.display().to_string())
    }
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run(a) => crate::cmd_run::run(&a),
        Command::Score(a) => crate::cmd_score::run(&a),
        Command::Launch(a) => crate::cmd_launch::run(&a),
        Command::Agent(a) => crate::roles::agent::run(&a),
        Command::Estimator(a) => crate::roles::estimator::run(&a),
        Command::Planner(a) => crate::roles::planner::run(&a),
        Command::Montecarlo(a) => crate::cmd_montecarlo::run(&a),
        Command::Plot(a) => crate::cmd_plot::run(&a),
        Command::Replay(a) => crate::cmd_replay::run(&a),
        Command::Bench(BenchCommand::Ipc(a)) => crate::bench_ipc::run(&a),
        Command::Bench(BenchCommand::Latency(a)) => crate::bench_latency::run(&a),
        Command::Bench(BenchCommand::Planner(a)) => crate::bench_planner::run(&a),
        Command::Bench(BenchCommand::IpcEcho(a)) => crate::bench_ipc::echo(&a),
    }
}

/// Parses the command line, runs it and maps the outcome to an exit code.
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            let input = e.chain().any(|c| c.is::<InputError>());
            match e.chain().find_map(|c| c.downcast_ref::<InputError>()) {
                Some(ie) => eprintln!("swarmloc: error: {ie}"),
                None => eprintln!("swarmloc: error: {e:#}"),
            }
            std::process::ExitCode::from(if input { 2 } else { 1 })
        }
    }
}
