//! The options of the runtime's processes: how the swarm runs ([`SwarmOptions`], which
//! `launch` passes to every process it starts) and what each process role takes
//! ([`RoleArgs`]), validated in one place.

use crate::args::{InputError, ScenarioArgs};
use anyhow::{Result, anyhow};
use clap::{Args, ValueEnum};
use std::path::PathBuf;
use std::time::Duration;
use swarmloc_common::wire;
use swarmloc_common::{Method, Scenario};

/// Whether ticks run as fast as the processes allow or one per dt of wall time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Pace {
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
    #[arg(long, value_enum, default_value_t = Pace::Asap)]
    pub pace: Pace,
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

impl SwarmOptions {
    /// The same options as command-line arguments, for a child process.
    pub fn to_args(&self) -> Vec<String> {
        let pace = match self.pace {
            Pace::Asap => "asap",
            Pace::Realtime => "realtime",
        };
        let mut a: Vec<String> = [
            "--method",
            self.method.name(),
            "--pace",
            pace,
            "--time-scale",
            &self.time_scale.to_string(),
            "--sample-timeout-ms",
            &self.sample_timeout_ms.to_string(),
        ]
        .map(String::from)
        .into();
        if self.spin {
            a.push("--spin".into());
        }
        if self.adaptive_wait {
            a.push("--adaptive-wait".into());
        }
        a
    }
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
}

impl ResumeArgs {
    /// These options as command-line arguments.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        if let Some(d) = &self.resume_from {
            a.extend(["--resume-from".into(), d.display().to_string()]);
        }
        if !self.resume_rejected.is_empty() {
            let v: Vec<String> = self.resume_rejected.iter().map(u32::to_string).collect();
            a.extend(["--resume-rejected".into(), v.join(",")]);
        }
        if let Some(ns) = self.resume_start_ns {
            a.extend(["--resume-start-ns".into(), ns.to_string()]);
        }
        a
    }
}

impl RoleArgs {
    /// The scenario, checked against what the wire can carry.
    pub fn load(&self) -> Result<Scenario> {
        if !wire::valid_run_id(&self.run_id) {
            return Err(InputError(format!(
                "`--run-id` must be 1 to 40 letters, digits or `-`, got {:?}",
                self.run_id
            ))
            .into());
        }
        let o = &self.swarm;
        if !(o.time_scale.is_finite() && o.time_scale > 0.0) {
            return Err(InputError(format!(
                "`--time-scale` must be a finite number > 0, got {}",
                o.time_scale
            ))
            .into());
        }
        if !(o.sample_timeout_ms.is_finite() && o.sample_timeout_ms > 0.0) {
            return Err(InputError(format!(
                "`--sample-timeout-ms` must be a finite number > 0, got {}",
                o.sample_timeout_ms
            ))
            .into());
        }
        let s = self.scenario.load()?;
        if s.n_agents() > wire::MAX_AGENTS {
            return Err(InputError(format!(
                "the runtime carries at most {} agents, got {}",
                wire::MAX_AGENTS,
                s.n_agents()
            ))
            .into());
        }
        Ok(s)
    }

    /// Whether `--cpu` names a CPU this process may run on (an input error if not).
    pub fn check_cpu(&self) -> Result<()> {
        let Some(cpu) = self.cpu else { return Ok(()) };
        let allowed = rustix::thread::sched_getaffinity(None)
            .map_err(|e| anyhow!("failed to read this process's CPUs: {e}"))?;
        if cpu >= rustix::thread::CpuSet::MAX_CPU || !allowed.is_set(cpu) {
            let list: Vec<String> = (0..rustix::thread::CpuSet::MAX_CPU)
                .filter(|&c| allowed.is_set(c))
                .map(|c| c.to_string())
                .collect();
            return Err(InputError(format!(
                "CPU {cpu} is not one this process may run on (allowed: {})",
                list.join(", ")
            ))
            .into());
        }
        Ok(())
    }

    /// Applies `--cpu`, if given.
    pub fn pin(&self) -> Result<()> {
        let Some(cpu) = self.cpu else { return Ok(()) };
        self.check_cpu()?;
        let mut set = rustix::thread::CpuSet::new();
        set.set(cpu);
        rustix::thread::sched_setaffinity(None, &set).map_err(|e| anyhow!("failed to pin to CPU {cpu}: {e}"))
    }

    /// The asap sample deadline after a tick's control.
    pub fn sample_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.swarm.sample_timeout_ms / 1e3)
    }

    /// The wall time of one tick under `--pace realtime`.
    pub fn tick_period(&self, scenario: &Scenario) -> Option<Duration> {
        match self.swarm.pace {
            Pace::Asap => None,
            Pace::Realtime => Some(Duration::from_secs_f64(
                scenario.motion.dt_s / self.swarm.time_scale,
            )),
        }
    }
}
