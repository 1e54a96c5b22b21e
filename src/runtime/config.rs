//! The runtime's validated configurations. Each role's command line ([`RoleArgs`]) is
//! read once into a [`RoleConfig`] whose fields are private: everything after sees
//! only checked values (a [`RunId`], a [`Pace`], the scenario with its overrides
//! applied). A child process's command line is produced from a `RoleConfig` in one
//! place, [`RoleConfig::child_command`].

use crate::args::{InputError, ScenarioArgs};
use crate::runtime::options::{PaceArg, ResumeArgs, RoleArgs, SwarmOptions};
use crate::runtime::role::Role;
use anyhow::{Result, anyhow};
use std::path::{Path, PathBuf};
use std::time::Duration;
use swarmloc_common::wire;
use swarmloc_common::{Method, Scenario};

/// A run's id: 1 to 40 ASCII letters, digits or `-`, so it fits service and file names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunId(String);

impl RunId {
    /// `--run-id`, checked.
    pub fn parse(s: &str) -> Result<Self, InputError> {
        if wire::valid_run_id(s) {
            Ok(Self(s.to_string()))
        } else {
            Err(InputError(format!(
                "`--run-id` must be 1 to 40 letters, digits or `-`, got {s:?}"
            )))
        }
    }

    /// A fresh id: this process's id (so a later launch can tell whether the run's
    /// launcher is still alive) and the clock.
    pub fn fresh() -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        Self(format!("{}-{:x}", std::process::id(), nanos & 0xffff_ffff_ffff))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// How ticks are paced, and so when a tick's samples are due.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// Each tick as soon as the last is done; a tick's samples are due `sample_timeout`
    /// after its control.
    Asap { sample_timeout: Duration },
    /// One tick per `period` = dt / `time_scale` of wall time; a tick's samples are
    /// due at its end.
    Realtime { time_scale: f64, period: Duration },
}

impl Pace {
    /// The wall time of one tick, under `Realtime`.
    pub fn tick_period(&self) -> Option<Duration> {
        match *self {
            Pace::Asap { .. } => None,
            Pace::Realtime { period, .. } => Some(period),
        }
    }

    pub fn is_asap(&self) -> bool {
        matches!(self, Pace::Asap { .. })
    }
}

/// A finite number > 0, or an input error naming `option`.
fn positive(option: &str, v: f64) -> Result<f64, InputError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(InputError(format!(
            "`{option}` must be a finite number > 0, got {v}"
        )))
    }
}

/// How the swarm runs, checked: what `launch` passes to every process it starts.
#[derive(Debug, Clone)]
pub struct SwarmConfig {
    method: Method,
    pace: Pace,
    /// `--time-scale` and `--sample-timeout-ms` as given (both are passed on whatever
    /// the pace, and the sample timeout is reported in `summary.json`).
    time_scale: f64,
    sample_timeout_ms: f64,
    spin: bool,
    adaptive_wait: bool,
}

impl SwarmConfig {
    fn new(o: &SwarmOptions, scenario: &Scenario) -> Result<Self, InputError> {
        let time_scale = positive("--time-scale", o.time_scale)?;
        let sample_timeout_ms = positive("--sample-timeout-ms", o.sample_timeout_ms)?;
        let pace = match o.pace {
            PaceArg::Asap => Pace::Asap {
                sample_timeout: Duration::from_secs_f64(sample_timeout_ms / 1e3),
            },
            PaceArg::Realtime => Pace::Realtime {
                time_scale,
                period: Duration::from_secs_f64(scenario.motion().dt_s / time_scale),
            },
        };
        Ok(Self {
            method: o.method,
            pace,
            time_scale,
            sample_timeout_ms,
            spin: o.spin,
            adaptive_wait: o.adaptive_wait,
        })
    }

    pub fn method(&self) -> Method {
        self.method
    }
    pub fn pace(&self) -> Pace {
        self.pace
    }
    /// The asap sample deadline after a tick's control (`--sample-timeout-ms`).
    pub fn sample_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.sample_timeout_ms / 1e3)
    }
    pub fn sample_timeout_ms(&self) -> f64 {
        self.sample_timeout_ms
    }
    pub fn spin(&self) -> bool {
        self.spin
    }
    pub fn adaptive_wait(&self) -> bool {
        self.adaptive_wait
    }

    /// These options as command-line arguments.
    fn to_args(&self) -> Vec<String> {
        let pace = if self.pace.is_asap() { "asap" } else { "realtime" };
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

/// What a restarted estimator needs to rebuild the state of the one that died.
#[derive(Debug, Clone, PartialEq)]
pub struct Resume {
    /// The run directory whose input log it replays.
    pub from: PathBuf,
    /// The rejection counts of the last recorded estimate.
    pub rejected: [u32; wire::REJECTION_KINDS],
    /// When the run started (CLOCK_MONOTONIC ns): realtime ticks keep counting from it.
    pub start_ns: Option<u64>,
}

impl Resume {
    fn from_args(a: &ResumeArgs) -> Result<Option<Self>, InputError> {
        let Some(from) = &a.resume_from else {
            return Ok(None);
        };
        if a.resume_rejected.len() > wire::REJECTION_KINDS {
            return Err(InputError(format!(
                "`--resume-rejected` takes at most {} counts, got {}",
                wire::REJECTION_KINDS,
                a.resume_rejected.len()
            )));
        }
        let mut rejected = [0; wire::REJECTION_KINDS];
        rejected[..a.resume_rejected.len()].copy_from_slice(&a.resume_rejected);
        Ok(Some(Self {
            from: from.clone(),
            rejected,
            start_ns: a.resume_start_ns,
        }))
    }

    fn to_args(&self) -> Vec<String> {
        let counts: Vec<String> = self.rejected.iter().map(u32::to_string).collect();
        let mut a = vec![
            "--resume-from".into(),
            self.from.display().to_string(),
            "--resume-rejected".into(),
            counts.join(","),
        ];
        if let Some(ns) = self.start_ns {
            a.extend(["--resume-start-ns".into(), ns.to_string()]);
        }
        a
    }
}

/// A process role's configuration, checked: the run, the scenario (file, overrides,
/// validated once), how the swarm runs, and this process's own options.
#[derive(Debug, Clone)]
pub struct RoleConfig {
    run_id: RunId,
    scenario: Scenario,
    /// The scenario options that give `scenario` (for children and printed commands).
    scenario_argv: Vec<String>,
    /// How a command line names the scenario (`summary.json`).
    origin: String,
    swarm: SwarmConfig,
    cpu: Option<usize>,
    latency_dir: Option<PathBuf>,
    resume: Option<Resume>,
    /// Where the estimator writes its checkpoints (`estimator::resume`).
    checkpoint_dir: Option<PathBuf>,
}

impl RoleConfig {
    /// A role's command line, checked.
    pub fn from_args(a: &RoleArgs) -> Result<Self> {
        let run_id = RunId::parse(&a.run_id)?;
        let mut c = Self::new(run_id, &a.scenario, &a.swarm, a.cpu)?;
        c.latency_dir = a.latency_dir.clone();
        c.resume = Resume::from_args(&a.resume)?;
        c.checkpoint_dir = a.resume.checkpoint_dir.clone();
        Ok(c)
    }

    /// The configuration `launch` passes on, from its own options.
    pub fn new(
        run_id: RunId,
        scenario: &ScenarioArgs,
        swarm: &SwarmOptions,
        cpu: Option<usize>,
    ) -> Result<Self> {
        // The pace options first: they are the cheap ones.
        positive("--time-scale", swarm.time_scale)?;
        positive("--sample-timeout-ms", swarm.sample_timeout_ms)?;
        let s = scenario.load()?;
        crate::args::runtime_carries(&s)?;
        if s.n_agents() > wire::MAX_AGENTS {
            return Err(InputError(format!(
                "the runtime carries at most {} agents, got {}",
                wire::MAX_AGENTS,
                s.n_agents()
            ))
            .into());
        }
        if let Some(cpu) = cpu {
            check_cpu(cpu)?;
        }
        Ok(Self {
            run_id,
            swarm: SwarmConfig::new(swarm, &s)?,
            scenario: s,
            scenario_argv: scenario.to_args(),
            origin: scenario.origin(),
            cpu,
            latency_dir: None,
            resume: None,
            checkpoint_dir: None,
        })
    }

    /// The same configuration, with every process writing its latency histograms
    /// into `dir`.
    pub fn with_latency_dir(mut self, dir: PathBuf) -> Self {
        self.latency_dir = Some(dir);
        self
    }

    /// The estimator writes its checkpoints into `dir` (the run directory).
    pub fn with_checkpoint_dir(mut self, dir: PathBuf) -> Self {
        self.checkpoint_dir = Some(dir);
        self
    }

    /// Where the estimator writes its checkpoints, if anywhere.
    pub fn checkpoint_dir(&self) -> Option<&Path> {
        self.checkpoint_dir.as_deref()
    }

    pub fn run_id(&self) -> &RunId {
        &self.run_id
    }
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    /// The scenario options, as a command line gives them.
    pub fn scenario_argv(&self) -> &[String] {
        &self.scenario_argv
    }
    pub fn origin(&self) -> &str {
        &self.origin
    }
    pub fn swarm(&self) -> &SwarmConfig {
        &self.swarm
    }
    pub fn latency_dir(&self) -> Option<&Path> {
        self.latency_dir.as_deref()
    }
    /// For a restarted estimator: how to rebuild the state of the one that died.
    pub fn resume(&self) -> Option<&Resume> {
        self.resume.as_ref()
    }

    /// Whether this process is pinned to a CPU (`--pin-roles`: every role on the same one).
    pub fn is_pinned(&self) -> bool {
        self.cpu.is_some()
    }

    /// Applies the CPU pinning, if any.
    pub fn pin(&self) -> Result<()> {
        let Some(cpu) = self.cpu else { return Ok(()) };
        let mut set = rustix::thread::CpuSet::new();
        set.set(cpu);
        rustix::thread::sched_setaffinity(None, &set).map_err(|e| anyhow!("failed to pin to CPU {cpu}: {e}"))
    }

    /// The command line (after the executable) that starts `role` in this run;
    /// `resume` for a restarted estimator.
    pub fn child_command(&self, role: Role, resume: Option<&Resume>) -> Vec<String> {
        let mut a = role.subcommand();
        a.extend(["--run-id".to_string(), self.run_id.to_string()]);
        a.extend(self.swarm.to_args());
        a.extend(self.scenario_argv.iter().cloned());
        if let Some(cpu) = self.cpu {
            a.extend(["--cpu".into(), cpu.to_string()]);
        }
        if let Some(d) = &self.latency_dir {
            a.extend(["--latency-dir".into(), d.display().to_string()]);
        }
        if let Some(r) = resume {
            a.extend(r.to_args());
        }
        if let (Role::Estimator, Some(d)) = (role, &self.checkpoint_dir) {
            a.extend(["--checkpoint-dir".into(), d.display().to_string()]);
        }
        a
    }
}

/// Whether `cpu` is one this process may run on (an input error if not).
fn check_cpu(cpu: usize) -> Result<()> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::args::ScenarioInputError;
    use clap::Parser;
    use swarmloc_common::scenario::ScenarioError;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        role: RoleArgs,
    }

    fn config(args: &[&str]) -> Result<RoleConfig> {
        let cli = Cli::try_parse_from(std::iter::once("x").chain(args.iter().copied())).unwrap();
        RoleConfig::from_args(&cli.role)
    }

    #[test]
    fn a_child_command_line_parses_back_into_the_same_configuration() {
        let c = config(&[
            "--run-id",
            "r-1",
            "--pace",
            "realtime",
            "--time-scale",
            "4",
            "--agents",
            "3",
            "--seed",
            "7",
            "--spin",
        ])
        .unwrap()
        .with_latency_dir(PathBuf::from("/tmp/lat"));
        let resume = Resume {
            from: PathBuf::from("/tmp/run"),
            rejected: [1; wire::REJECTION_KINDS],
            start_ns: Some(5),
        };
        let argv = c.child_command(Role::Estimator, Some(&resume));
        assert_eq!(argv[0], "estimator");
        let back = config(&argv[1..].iter().map(String::as_str).collect::<Vec<_>>()).unwrap();
        assert_eq!(back.run_id().as_str(), "r-1");
        assert_eq!(back.scenario().n_agents(), 3);
        assert_eq!(back.scenario().seed(), 7);
        assert_eq!(back.swarm().pace(), c.swarm().pace());
        assert!(back.swarm().spin());
        assert_eq!(back.latency_dir(), Some(Path::new("/tmp/lat")));
        assert_eq!(back.resume(), Some(&resume));
        assert_eq!(back.child_command(Role::Estimator, Some(&resume)), argv);
        let agent = c.child_command(Role::Agent(2), None);
        assert_eq!(agent[..3], ["agent", "--id", "2"]);
    }

    #[test]
    fn bad_role_options_are_input_errors_naming_the_option() {
        for (args, line) in [
            (
                &["--run-id", "a b"][..],
                "`--run-id` must be 1 to 40 letters, digits or `-`, got \"a b\"",
            ),
            (
                &["--run-id", "r", "--time-scale", "0"][..],
                "`--time-scale` must be a finite number > 0, got 0",
            ),
            (
                &["--run-id", "r", "--sample-timeout-ms", "NaN"][..],
                "`--sample-timeout-ms` must be a finite number > 0, got NaN",
            ),
        ] {
            let e = config(args).unwrap_err();
            assert!(e.chain().any(|c| c.is::<InputError>()), "{args:?}: {e:#}");
            assert_eq!(crate::args::input_line(&e).as_deref(), Some(line), "{args:?}");
        }
        // An override that breaks the scenario: its error, kept as the source.
        let e = config(&["--run-id", "r", "--agents", "65"]).unwrap_err();
        let scenario = e.chain().find_map(|c| c.downcast_ref::<ScenarioInputError>());
        assert!(
            matches!(
                scenario,
                Some(ScenarioInputError::InvalidAfterOverrides(ScenarioError::Count {
                    field: "agents.count",
                    max: 64,
                    got: 65
                }))
            ),
            "{e:#}"
        );
        assert_eq!(
            crate::args::input_line(&e).as_deref(),
            Some("scenario: `agents.count` must be in 1..=64, got 65 (after command-line overrides)")
        );
    }

    #[test]
    fn realtime_pace_is_one_tick_per_scaled_dt() {
        let c = config(&["--run-id", "r", "--pace", "realtime", "--time-scale", "10"]).unwrap();
        let dt = c.scenario().motion().dt_s;
        assert_eq!(
            c.swarm().pace().tick_period(),
            Some(Duration::from_secs_f64(dt / 10.0))
        );
        let c = config(&["--run-id", "r", "--sample-timeout-ms", "250"]).unwrap();
        assert_eq!(
            c.swarm().pace(),
            Pace::Asap {
                sample_timeout: Duration::from_millis(250)
            }
        );
    }
}
