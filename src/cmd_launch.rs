//! `swarmloc launch`: starts a swarm (estimator, planner, one process per agent) from
//! this binary, waits until every process has joined, starts the ticks, records the
//! trial from the wire (the recorder is this process), stops everything and removes
//! every iceoryx2 file of the run.

use crate::cli::{InputError, ScenarioArgs};
use crate::cmd_run::Summary;
use crate::output;
use crate::recorder::Recorder;
use crate::roles::{self, Ipc, IxContext, RoleArgs, Sub, SwarmOptions, Woke, drain, wait};
use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use swarmloc_common::Scenario;
use swarmloc_common::wire::{self, Truth};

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
    /// Pin the estimator, the planner and every agent process to CPU N (the launcher
    /// and its recorder stay free): they take turns in lockstep, and hand over faster
    /// on one core than by waking an idle one (BENCHMARKS.md, "Latency").
    #[arg(long, value_name = "N")]
    pub pin_roles: Option<usize>,
}

/// An agent process that exited while the swarm ran: the swarm carried on without it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LostAgent {
    pub agent: usize,
    /// How the process ended, as the OS says.
    pub exit: String,
    /// The last tick whose row was written when the launcher noticed.
    pub noticed_after_tick: u32,
}

/// Whether the process named `role` is one of the `lost` agents (its exit status is
/// reported as a loss, not as a failure of the run).
fn is_lost(lost: &[LostAgent], role: &str) -> bool {
    lost.iter().any(|l| role == format!("agent-{}", l.agent))
}

/// What `summary.json` says about the swarm as a runtime (the `run` summary has none).
#[derive(Debug, Clone, serde::Serialize)]
pub struct SwarmReport {
    pub run_id: String,
    pub external_agents: Vec<usize>,
    pub sample_timeout_ms: f64,
    pub lost_agents: Vec<LostAgent>,
    /// Per agent: ticks at which the filter had no sample of it.
    pub missing_samples: Vec<crate::recorder::Missing>,
    /// Samples the estimator rejected, by reason.
    pub rejected_samples: std::collections::BTreeMap<&'static str, u32>,
}

/// A started process of the swarm.
struct Proc {
    role: String,
    /// The agent index of an agent process.
    agent: Option<usize>,
    child: Child,
    status: Option<std::process::ExitStatus>,
}

impl Proc {
    fn poll(&mut self) -> Result<Option<std::process::ExitStatus>> {
        if self.status.is_none() {
            self.status = self
                .child
                .try_wait()
                .with_context(|| format!("failed to poll {}", self.role))?;
        }
        Ok(self.status)
    }
}

/// A fresh run id: this process's id (so a later launch can tell whether the run's
/// launcher is still alive) and the clock.
fn fresh_run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    format!("{}-{:x}", std::process::id(), nanos & 0xffff_ffff_ffff)
}

/// The iceoryx2 file locations: shared memory and the root path (configs, nodes).
fn iceoryx2_dirs() -> Vec<PathBuf> {
    vec![PathBuf::from("/dev/shm"), PathBuf::from("/tmp/iceoryx2")]
}

/// Every file or directory under the iceoryx2 locations whose name starts with `prefix`.
pub fn files_with_prefix(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, depth: u32, out: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        for e in rd.flatten() {
            let p = e.path();
            let name = e.file_name();
            let name = name.to_string_lossy();
            if name.starts_with(prefix) {
                out.push(p);
            } else if depth < 4 && e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&p, prefix, depth + 1, out);
            }
        }
    }
    let mut out = Vec::new();
    for d in iceoryx2_dirs() {
        walk(&d, prefix, 0, &mut out);
    }
    out
}

/// Removes `paths`; a directory of the root path that this leaves empty (iceoryx2
/// keeps a node's files in a directory named by the node id, not the prefix) goes too.
fn remove_paths(paths: &[PathBuf]) -> usize {
    let mut n = 0;
    for p in paths {
        let r = if p.is_dir() {
            std::fs::remove_dir_all(p)
        } else {
            std::fs::remove_file(p)
        };
        n += usize::from(r.is_ok());
        if let Some(parent) = p.parent()
            && parent.parent() == Some(Path::new("/tmp/iceoryx2/nodes"))
        {
            // Fails, harmlessly, while the directory holds anything else.
            let _ = std::fs::remove_dir(parent);
        }
    }
    n
}

/// Removes what runs whose launcher is dead left behind (a launcher killed with
/// SIGKILL cleans nothing). Only names of the form `swl_<pid>-<hex>_…` are considered.
fn remove_stale_runs() -> usize {
    let mut stale = Vec::new();
    for p in files_with_prefix("swl_") {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let Some(pid) = name
            .strip_prefix("swl_")
            .and_then(|r| r.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if !Path::new(&format!("/proc/{pid}")).exists() {
            stale.push(p);
        }
    }
    remove_paths(&stale)
}

/// The last lines of a log, for error messages.
fn log_tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(5)..].join("\n    ")
}

/// How the swarm's run ended.
enum Outcome {
    Complete,
    Interrupted,
    Failed(anyhow::Error),
}

pub fn run(args: &LaunchArgs) -> Result<()> {
    let run_id = args.run_id.clone().unwrap_or_else(fresh_run_id);
    let mut role = RoleArgs {
        run_id: run_id.clone(),
        scenario: args.scenario.clone(),
        swarm: args.swarm.clone(),
        cpu: args.pin_roles,
        latency_dir: None,
    };
    let scenario = role.load()?;
    role.check_cpu()?;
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
    let (outcome, rec, statuses, ticks_ms) = run_swarm(args, &role, &scenario, &external, &out, &logs)?;
    let acc = &rec.summary;
    let wall_ms = started.elapsed().as_secs_f64() * 1e3;
    // Every port and node of the run is dropped now; the library leaves its
    // management files behind, so remove everything with the run's prefix.
    remove_paths(&files_with_prefix(&prefix));

    let mut failed_children: Vec<String> = statuses
        .iter()
        .filter(|(r, s)| !s.is_some_and(|s| s.success()) && !is_lost(&rec.lost, r))
        .map(|(r, s)| match s {
            Some(s) => format!("{r} ({s}, see {})", logs.join(format!("{r}.log")).display()),
            None => format!("{r} (killed after it did not stop)"),
        })
        .collect();
    failed_children.sort();
    match outcome {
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

    let method = args.swarm.method.method();
    // The ticks alone (from the row of tick 0 to the last), as `run` times its trial.
    let mut summary = Summary::new(
        &scenario,
        args.scenario.origin(),
        vec![acc.summary(method, ticks_ms)],
    );
    let report = SwarmReport {
        run_id: run_id.clone(),
        external_agents: external.clone(),
        sample_timeout_ms: args.swarm.sample_timeout_ms,
        lost_agents: rec.lost.clone(),
        missing_samples: rec.missing.clone(),
        rejected_samples: wire::Rejection::ALL
            .iter()
            .map(|&r| (r.name(), rec.rejected[r as usize]))
            .collect(),
    };
    summary.swarm = Some(report.clone());
    output::write_file(&out, "summary.json", &serde_json::to_string_pretty(&summary)?)?;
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
        ticks_ms / f64::from(scenario.ticks.max(1)),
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

/// What the recording part of a swarm run hands back.
pub struct Recorded {
    pub summary: crate::cmd_run::SummaryAcc,
    pub missing: Vec<crate::recorder::Missing>,
    pub rejected: [u32; wire::REJECTION_KINDS],
    pub lost: Vec<LostAgent>,
}

type Statuses = Vec<(String, Option<std::process::ExitStatus>)>;

impl Recorded {
    fn empty(n_v: usize) -> Self {
        Self {
            summary: Default::default(),
            missing: vec![Default::default(); n_v],
            rejected: Default::default(),
            lost: Vec::new(),
        }
    }
}

/// Everything that holds iceoryx2 resources lives in here, so all of it is dropped
/// when it returns.
fn run_swarm(
    args: &LaunchArgs,
    role: &RoleArgs,
    scenario: &Scenario,
    external: &[usize],
    out: &Path,
    logs: &Path,
) -> Result<(Outcome, Recorded, Statuses, f64)> {
    let n_v = scenario.n_agents();
    let mut ipc = Ipc::new(&role.run_id, n_v, "launcher")?;
    let lifecycle = ipc.lifecycle_notifier()?;
    let ready = ipc.ready_listener()?;
    let truth_subs: Vec<Sub<Truth>> = (0..n_v).map(|i| ipc.truth_subscriber(i)).collect::<Result<_>>()?;
    // Every service an agent opens exists before anyone is told to open it.
    let _held = ipc.hold_agent_services()?;
    let (estimate_sub, estimate_listener) = ipc.estimate_subscriber()?;
    // Read when an estimate wakes the launcher (a tick's control precedes its estimate).
    let control_sub = ipc.control_subscriber(roles::RECORDER_BUFFER)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .ix("failed to create a waitset")?;
    let _g = [&ready, &estimate_listener]
        .into_iter()
        .map(|l| waitset.attach_notification(l).ix("failed to attach"))
        .collect::<Result<Vec<_>>>()?;
    // The first wait installs iceoryx2's SIGINT/SIGTERM handler: do it before any child
    // exists, so a signal from now on stops the swarm instead of killing the launcher.
    if wait(&waitset, Duration::ZERO, false)? == Woke::Terminate {
        return Ok((Outcome::Interrupted, Recorded::empty(n_v), Vec::new(), 0.0));
    }
    let mut recorder = Recorder::new(scenario, role.swarm.method.method(), &out.join("trace.csv"))?;
    recorder.log_inputs(out)?;

    for &i in external {
        println!("{}", crate::external::instructions(role, i, args.join_timeout_s));
    }
    std::io::Write::flush(&mut std::io::stdout()).context("failed to write to stdout")?;
    let mut members: Vec<(usize, String)> = vec![
        (wire::ready_id::ESTIMATOR, "estimator".into()),
        (wire::ready_id::PLANNER, "planner".into()),
    ];
    for i in 0..n_v {
        let name = if external.contains(&i) {
            crate::external::waited_for(&role.run_id, i)
        } else {
            format!("agent-{i}")
        };
        members.push((wire::ready_id::AGENT_BASE + i, name));
    }

    let mut procs = Vec::with_capacity(n_v + 2);
    let mut lost = Vec::new();
    let spawn_result = spawn_all(role, n_v, external, logs, &mut procs);
    let outcome = match spawn_result {
        Err(e) => Outcome::Failed(e),
        Ok(()) => drive(
            args,
            &members,
            &waitset,
            &lifecycle,
            &ready,
            &mut procs,
            logs,
            &mut lost,
            |gone| {
                for &i in gone {
                    recorder.agent_gone(i);
                }
                // One estimate at a time, then the controls and true poses (a row's
                // were sent before its estimate, so they are in by now), then write what
                // is complete: however far the recorder fell behind, it holds only a
                // tick or two of estimates (the rest wait in shared memory).
                drain(&estimate_listener)?;
                loop {
                    let got = estimate_sub.receive().ix("failed to receive an estimate")?;
                    if let Some(s) = &got {
                        recorder.estimate(s.payload());
                    }
                    while let Some(s) = control_sub.receive().ix("failed to receive a control")? {
                        recorder.control(s.payload());
                    }
                    for sub in &truth_subs {
                        while let Some(s) = sub.receive().ix("failed to receive a true pose")? {
                            recorder.truth(s.payload());
                        }
                    }
                    if got.is_none() || recorder.flush_ready()? {
                        break;
                    }
                }
                Ok((recorder.flush_ready()?, recorder.next_tick()))
            },
        ),
    };
    // Stop: tell everyone, give them a moment, then kill whoever is left.
    let _ = lifecycle.notify_with_custom_event_id(EventId::new(wire::lifecycle::STOP));
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let mut all = true;
        for p in procs.iter_mut() {
            all &= p.poll()?.is_some();
        }
        if all || Instant::now() >= deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut statuses = Vec::new();
    for mut p in procs {
        if p.poll()?.is_none() {
            let _ = p.child.kill();
            let _ = p.child.wait();
            statuses.push((p.role, None));
        } else {
            statuses.push((p.role, p.status));
        }
    }
    let mut outcome = outcome;
    // Every process wrote its histograms on its way out: merge them.
    // (A lost agent's histograms died with it; the rest are merged.)
    if matches!(outcome, Outcome::Complete)
        && statuses
            .iter()
            .all(|(r, s)| s.is_some_and(|s| s.success()) || is_lost(&lost, r))
        && let Err(e) = crate::latency::write_json(out, scenario, &recorder.timing)
    {
        outcome = Outcome::Failed(e);
    }
    let ticks_ms = match (recorder.first_row, recorder.last_row) {
        (Some(a), Some(b)) => (b - a).as_secs_f64() * 1e3,
        _ => 0.0,
    };
    let rec = Recorded {
        summary: std::mem::take(&mut recorder.summary),
        missing: std::mem::take(&mut recorder.missing),
        rejected: recorder.rejected,
        lost,
    };
    Ok((outcome, rec, statuses, ticks_ms))
}

fn spawn_all(
    role: &RoleArgs,
    n_v: usize,
    external: &[usize],
    logs: &Path,
    procs: &mut Vec<Proc>,
) -> Result<()> {
    let exe = std::env::current_exe().context("failed to find this executable")?;
    let mut common = vec!["--run-id".to_string(), role.run_id.clone()];
    common.extend(role.swarm.to_args());
    common.extend(role.scenario.to_args());
    if let Some(cpu) = role.cpu {
        common.extend(["--cpu".into(), cpu.to_string()]);
    }
    if let Some(d) = &role.latency_dir {
        common.extend(["--latency-dir".into(), d.display().to_string()]);
    }
    let mut list: Vec<(String, Option<usize>, Vec<String>)> = vec![
        ("estimator".into(), None, vec!["estimator".into()]),
        ("planner".into(), None, vec!["planner".into()]),
    ];
    for i in (0..n_v).filter(|i| !external.contains(i)) {
        list.push((
            format!("agent-{i}"),
            Some(i),
            vec!["agent".into(), "--id".into(), i.to_string()],
        ));
    }
    let mut pids = String::new();
    for (name, agent, mut argv) in list {
        argv.extend(common.iter().cloned());
        let log_path = logs.join(format!("{name}.log"));
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("failed to create {}", log_path.display()))?;
        let child = Command::new(&exe)
            .args(&argv)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("failed to start the {name} process"))?;
        pids.push_str(&format!("{} {name}\n", child.id()));
        procs.push(Proc {
            role: name,
            agent,
            child,
            status: None,
        });
    }
    output::write_file(logs, "pids.txt", &pids)?;
    Ok(())
}

/// The barrier, the start and the recording loop. `members` are the ready ids the
/// barrier waits for, with how to name each one that is missing.
#[allow(clippy::too_many_arguments)]
fn drive(
    args: &LaunchArgs,
    members: &[(usize, String)],
    waitset: &WaitSet<ipc::Service>,
    lifecycle: &iceoryx2::port::notifier::Notifier<ipc::Service>,
    ready: &iceoryx2::port::listener::Listener<ipc::Service>,
    procs: &mut [Proc],
    logs: &Path,
    lost: &mut Vec<LostAgent>,
    mut record: impl FnMut(&[usize]) -> Result<(bool, u32)>,
) -> Outcome {
    let r = (|| -> Result<Outcome> {
        let mut joined = vec![false; members.len()];
        let join_deadline = Instant::now() + Duration::from_secs_f64(args.join_timeout_s);
        let mut started = false;
        loop {
            if wait(waitset, roles::WAKE_PERIOD, false)? == Woke::Terminate {
                return Ok(Outcome::Interrupted);
            }
            for p in procs.iter_mut() {
                let known = p.status.is_some();
                if let Some(s) = p.poll()? {
                    if known {
                        continue;
                    }
                    // Ctrl-C in a terminal reaches the whole process group: a child
                    // may exit on it before this process sees its own signal.
                    if wait(waitset, Duration::ZERO, false)? == Woke::Terminate {
                        return Ok(Outcome::Interrupted);
                    }
                    if let (Some(i), true) = (p.agent, started) {
                        // A lost UAV: the estimator stops waiting for it after one
                        // sample deadline, and the swarm carries on.
                        let (_, next) = record(&[i])?;
                        let after = next.saturating_sub(1);
                        eprintln!(
                            "swarmloc launch: lost agent {i}: its process exited after tick {after} ({s}); \
                             the swarm carries on without it"
                        );
                        lost.push(LostAgent {
                            agent: i,
                            exit: s.to_string(),
                            noticed_after_tick: after,
                        });
                        continue;
                    }
                    let tail = log_tail(&logs.join(format!("{}.log", p.role)));
                    let tail = if tail.is_empty() {
                        String::new()
                    } else {
                        format!(":\n    {tail}")
                    };
                    return Err(anyhow!("the {} process exited early ({s}){tail}", p.role));
                }
            }
            let ids = drain(ready)?;
            if started {
                // A restarted external agent announces itself again.
                for id in ids {
                    if let Some(m) = members.iter().find(|m| m.0 == id) {
                        eprintln!("swarmloc launch: {} joined the running swarm", m.1);
                    }
                }
            } else {
                for id in ids {
                    if let Some(k) = members.iter().position(|m| m.0 == id) {
                        joined[k] = true;
                    }
                }
                if joined.iter().all(|&j| j) {
                    lifecycle
                        .notify_with_custom_event_id(EventId::new(wire::lifecycle::START))
                        .ix("failed to start the swarm")?;
                    started = true;
                } else if Instant::now() >= join_deadline {
                    let missing: Vec<&str> = members
                        .iter()
                        .zip(&joined)
                        .filter(|(_, j)| !**j)
                        .map(|(m, _)| m.1.as_str())
                        .collect();
                    bail!(
                        "not every process joined within {} s; missing: {}",
                        args.join_timeout_s,
                        missing.join(", ")
                    );
                }
                continue;
            }
            if record(&[])?.0 {
                return Ok(Outcome::Complete);
            }
        }
    })();
    r.unwrap_or_else(Outcome::Failed)
}
