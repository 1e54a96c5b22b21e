//! `swarmloc launch`: starts a swarm (estimator, planner, one process per agent) from
//! this binary, waits until every process has joined, starts the ticks, records the
//! trial from the wire (the recorder is this process), stops everything and removes
//! every iceoryx2 file of the run.

pub mod external;
pub mod recorder;
pub mod supervise;
pub mod swarm;

use crate::args::{InputError, ScenarioArgs};
use crate::output;
use crate::progress::{Counted, Progress};
use crate::runtime::cleanup::{files_with_prefix, remove_prefix, remove_stale_runs};
use crate::runtime::launch::supervise::{Outcome, RestartPolicy, Restarts, is_lost};
use crate::runtime::launch::swarm::{RemoteAgents, run_swarm};
use crate::runtime::options::{RoleArgs, SwarmOptions};
use crate::summary::{Summary, SwarmReport};
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicUsize;
use std::time::Instant;
use swarmloc_common::wire;

#[derive(Debug, Clone, Args)]
pub struct LaunchArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    #[command(flatten)]
    pub swarm: SwarmOptions,
    /// Output directory (default: runs/launch-<UTC timestamp>/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run id (default: a fresh one from this process's id and the clock).
    #[arg(long)]
    pub run_id: Option<String>,
    /// How long every process has to join before the launch gives up (s).
    #[arg(long, default_value_t = 30.0)]
    pub join_timeout_s: f64,
    /// Do not start agent I: an external process (a shim, a vehicle's driver) speaks
    /// for it. The launcher prints what it must open and waits for it to join.
    /// Repeatable.
    #[arg(long, value_name = "I")]
    pub external_agent: Vec<usize>,
    /// Agents on other hosts, over Zenoh (README, "Two machines").
    #[command(flatten)]
    pub ground: crate::runtime::remote::link::GroundArgs,
    /// Pin the estimator, the planner and every agent process to CPU N (the launcher
    /// and its recorder stay free): they take turns in lockstep, and hand over faster
    /// on one core than by waking an idle one (BENCHMARKS.md, "Latency").
    #[arg(long, value_name = "N")]
    pub pin_roles: Option<usize>,
    /// What a crashed estimator or planner gets: `on-failure` starts it again (the
    /// estimator rebuilds its exact state from the input log, so the run's trace is
    /// the uninterrupted one's); `never` fails the run.
    #[arg(long, value_enum, default_value_t = RestartPolicy::OnFailure)]
    pub restart: RestartPolicy,
    /// Restarts of the estimator, and of the planner, before the run gives it up.
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub max_restarts: u32,
    /// Also write run.mcap once the run is recorded (for Foxglove; see `swarmloc export mcap`).
    #[arg(long)]
    pub mcap: bool,
}

/// A fresh run id: this process's id (so a later launch can tell whether the run's
/// launcher is still alive) and the clock.
fn fresh_run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    format!("{}-{:x}", std::process::id(), nanos & 0xffff_ffff_ffff)
}

pub fn run(args: &LaunchArgs) -> Result<()> {
    let run_id = args.run_id.clone().unwrap_or_else(fresh_run_id);
    let mut role = RoleArgs {
        run_id: run_id.clone(),
        scenario: args.scenario.clone(),
        swarm: args.swarm.clone(),
        cpu: args.pin_roles,
        latency_dir: None,
        resume: Default::default(),
    };
    let scenario = role.load()?;
    role.check_cpu()?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let processes = scenario.n_agents() + 2;
    if args.swarm.adaptive_wait && processes > cores {
        eprintln!(
            "launch: --adaptive-wait with {processes} processes on {cores} cores: spinning takes the \
             cores the working processes need (measured slower, BENCHMARKS.md)"
        );
    }
    if !(args.join_timeout_s.is_finite() && args.join_timeout_s > 0.0) {
        return Err(InputError(format!(
            "`--join-timeout-s` must be > 0, got {}",
            args.join_timeout_s
        ))
        .into());
    }
    let mut external = args.external_agent.clone();
    external.sort_unstable();
    external.dedup();
    if let Some(&i) = external.iter().find(|&&i| i >= scenario.n_agents()) {
        return Err(InputError(format!(
            "`--external-agent` must be < {} agents, got {i}",
            scenario.n_agents()
        ))
        .into());
    }
    let mut remote = args.ground.remote_agent.clone();
    remote.sort_unstable();
    remote.dedup();
    if let Some(&i) = remote.iter().find(|&&i| i >= scenario.n_agents()) {
        return Err(InputError(format!(
            "`--remote-agent` must be < {} agents, got {i}",
            scenario.n_agents()
        ))
        .into());
    }
    if let Some(&i) = remote.iter().find(|i| external.contains(i)) {
        return Err(InputError(format!(
            "agent {i} cannot be both `--external-agent` and `--remote-agent`"
        ))
        .into());
    }
    let listen = args.ground.listen.clone().unwrap_or_default();
    let remote_agents = RemoteAgents {
        agents: &remote,
        listen: &listen,
        zenoh_config: args.ground.ground_zenoh_config.as_deref(),
    };
    if !remote.is_empty() {
        // A bad endpoint or configuration file is an input error, before anything starts.
        crate::runtime::remote::link::config(
            remote_agents.zenoh_config,
            crate::runtime::remote::link::End::Listen(&listen),
        )?;
    }
    // The estimator's filter and the planner, and the belief samples in /dev/shm.
    let shm = crate::resources::SHM_BELIEFS * crate::resources::belief_bytes(&scenario);
    crate::resources::check_fits(&scenario, 1, shm, "`launch`")?;
    let prefix = wire::iceoryx2_prefix(&run_id);
    if !files_with_prefix(&prefix).is_empty() {
        return Err(InputError(format!(
            "run id {run_id} is in use (iceoryx2 files with prefix {prefix} exist)"
        ))
        .into());
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| output::fresh_run_dir(Path::new("runs"), "launch-"));
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("failed to create {}", logs.display()))?;
    output::write_file(&out, "scenario.toml", &scenario.to_toml())?;
    output::write_file(&out, "run-id", &format!("{run_id}\n"))?;
    role.latency_dir = Some(out.join("latency"));
    let removed = remove_stale_runs();
    if removed > 0 {
        eprintln!("swarmloc launch: removed {removed} iceoryx2 files of dead runs");
    }

    let started = Instant::now();
    // Rows of trace.csv, ticks 0..=T: the progress of a long launch.
    let rows = Arc::new(AtomicUsize::new(0));
    let bar = Progress::start(
        Arc::clone(&rows),
        scenario.ticks as usize + 1,
        Counted {
            command: "launch",
            unit: "ticks",
        },
    );
    let restarts = Restarts {
        policy: args.restart,
        max: args.max_restarts,
        backoff: std::time::Duration::from_millis(20),
        start_ns: None,
    };
    let rec = run_swarm(
        &role,
        &scenario,
        &external,
        (!remote.is_empty()).then_some(&remote_agents),
        args.join_timeout_s,
        restarts,
        &out,
        &rows,
    );
    bar.finish();
    let rec = rec?;
    let acc = &rec.summary;
    let wall_ms = started.elapsed().as_secs_f64() * 1e3;
    // Every port and node of the run is dropped now; the library leaves its
    // management files behind, so remove everything with the run's prefix.
    remove_prefix(&prefix);

    let mut failed_children: Vec<String> = rec
        .statuses
        .iter()
        .filter(|(r, s)| !s.is_some_and(|s| s.success()) && !is_lost(&rec.lost, r))
        .map(|(r, s)| match s {
            Some(s) => format!("{r} ({s}, see {})", logs.join(format!("{r}.log")).display()),
            None => format!("{r} (killed after it did not stop)"),
        })
        .collect();
    failed_children.sort();
    match rec.outcome {
        Outcome::Complete => {}
        Outcome::Interrupted => bail!(
            "interrupted: the swarm was stopped after tick {} (trace.csv holds every finished tick)",
            acc.rows.saturating_sub(1)
        ),
        Outcome::Failed(e) => return Err(e.context(format!("the swarm failed; logs in {}", logs.display()))),
    }
    if !failed_children.is_empty() {
        bail!(
            "these processes did not exit cleanly: {}",
            failed_children.join(", ")
        );
    }

    let method = args.swarm.method;
    // The ticks alone (from the row of tick 0 to the last), as `run` times its trial.
    let mut summary = Summary::new(
        &scenario,
        args.scenario.origin(),
        vec![acc.summary(method, rec.ticks_ms)],
    );
    let report = SwarmReport {
        run_id: run_id.clone(),
        external_agents: external.clone(),
        remote_agents: remote.clone(),
        sample_timeout_ms: args.swarm.sample_timeout_ms,
        lost_agents: rec.lost.clone(),
        restarts: rec.restarts.clone(),
        missing_samples: rec.missing.clone(),
        rejected_samples: wire::Rejection::ALL
            .iter()
            .map(|&r| (r.name(), rec.rejected[r as usize]))
            .collect(),
    };
    summary.swarm = Some(report.clone());
    output::write_file(&out, "summary.json", &serde_json::to_string_pretty(&summary)?)?;
    if args.mcap {
        crate::record::export::write_run_mcap(&out).context("failed to write run.mcap")?;
    }
    let m = &summary.methods[0];
    println!(
        "swarmloc launch: run {run_id}, {} agents, {} particles, {} ticks, method {}",
        scenario.n_agents(),
        scenario.filter.particles,
        scenario.ticks,
        method
    );
    println!(
        "  target err {:.3} m, agent err {:.3} m at t = {}",
        m.final_target_err_m, m.final_agent_err_m, scenario.ticks
    );
    println!(
        "  {:.2} s wall: {:.3} ms per tick over {} ticks, the rest start-up and shutdown",
        wall_ms / 1e3,
        rec.ticks_ms / f64::from(scenario.ticks.max(1)),
        scenario.ticks
    );
    for l in &report.lost_agents {
        println!(
            "  lost agent {} ({}) after tick {}: {} ticks without its samples",
            l.agent, l.exit, l.noticed_after_tick, report.missing_samples[l.agent].count
        );
    }
    for (i, m) in report.missing_samples.iter().enumerate() {
        if m.count > 0 && !report.lost_agents.iter().any(|l| l.agent == i) {
            println!("  agent {i}: {} ticks without its sample", m.count);
        }
    }
    let rejected: Vec<String> = report
        .rejected_samples
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(k, n)| format!("{n} {k}"))
        .collect();
    if !rejected.is_empty() {
        println!(
            "  rejected samples: {} (logs/estimator.log has the first of each)",
            rejected.join(", ")
        );
    }
    println!("output: {}", out.display());
    Ok(())
}
