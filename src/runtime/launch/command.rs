//! `swarmloc launch`'s body: prepares the run directory, runs and records the swarm
//! ([`run_swarm`]), judges how it ended, writes `summary.json` (and `run.mcap`) and
//! prints the run's lines, the "output" line last.

use crate::output;
use crate::progress::{Counted, Progress};
use crate::runtime::cleanup::{remove_prefix, remove_stale_runs};
use crate::runtime::launch::plan::LaunchPlan;
use crate::runtime::launch::recorder::LiveHook;
use crate::runtime::launch::supervise::{Outcome, is_lost};
use crate::runtime::launch::swarm::{SwarmRun, run_swarm};
use crate::summary::{LiveReport, Summary, SwarmReport};
use anyhow::{Context, Result, bail};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicUsize;
use std::time::Instant;
use swarmloc_common::{Method, Scenario, wire};

/// `swarmloc launch`. Every failure removes the run's iceoryx2 files; a failure before
/// the swarm started (START) also removes what the launch wrote into its output
/// directory (or the directory, if it created it), so the corrected command can run at
/// once. Once the swarm has started, the partial trace and the logs stay.
pub fn run(plan: &LaunchPlan) -> Result<()> {
    let created = Created::snapshot(plan.out());
    launch(plan).map_err(|failure| {
        // Every port of the run is dropped by now; external processes that still hold
        // some find their files gone (they are told nothing else: the run failed).
        remove_prefix(&wire::iceoryx2_prefix(plan.role().run_id().as_str()));
        if !failure.started && created.remove() {
            tracing::info!(
                "swarmloc launch: the swarm never started; removed what this launch wrote to {}",
                plan.out().display()
            );
        }
        failure.error
    })
}

/// A launch that failed, and whether its swarm had started (START went out).
struct Failure {
    started: bool,
    error: anyhow::Error,
}

impl Failure {
    fn not_started(error: anyhow::Error) -> Self {
        Self {
            started: false,
            error,
        }
    }
}

/// A swarm run and recorded, the live view finished.
struct Recorded {
    swarm: SwarmRun,
    live: Option<LiveReport>,
    /// The launch's wall time up to the end of the swarm (ms).
    wall_ms: f64,
}

fn launch(plan: &LaunchPlan) -> Result<(), Failure> {
    let recorded = record(plan)?;
    let started = recorded.swarm.started;
    report(plan, recorded).map_err(|error| Failure { started, error })
}

/// Prepares the run directory, runs the swarm and records it.
fn record(plan: &LaunchPlan) -> Result<Recorded, Failure> {
    let live_hook = prepare(plan).map_err(Failure::not_started)?;
    let (live_view, live_hook) = live_hook.unzip();
    let began = Instant::now();
    // Rows of trace.csv, ticks 0..=T: the progress of a long launch.
    let rows = Arc::new(AtomicUsize::new(0));
    let bar = Progress::start(
        Arc::clone(&rows),
        plan.scenario().ticks() as usize + 1,
        Counted {
            command: "launch",
            unit: "ticks",
        },
    );
    let swarm = run_swarm(plan, &rows, live_hook);
    bar.finish();
    // The recorder (and with it the live view's sender) is gone: the publisher ends
    // after the last tick.
    let started = swarm.as_ref().is_ok_and(|s| s.started);
    let live = finish_live(live_view).map_err(|error| Failure { started, error })?;
    let swarm = swarm.map_err(Failure::not_started)?;
    let wall_ms = began.elapsed().as_secs_f64() * 1e3;
    // Every port and node of the run is dropped now; the library leaves its
    // management files behind, so remove everything with the run's prefix.
    remove_prefix(&wire::iceoryx2_prefix(plan.role().run_id().as_str()));
    Ok(Recorded { swarm, live, wall_ms })
}

/// The run directory with `logs/`, `scenario.toml` and `run-id`, no checkpoint of an
/// earlier run, and the live view, if any, started; what dead runs left in iceoryx2's
/// files is removed.
fn prepare(plan: &LaunchPlan) -> Result<Option<(LiveView, LiveHook)>> {
    let (role, scenario) = (plan.role(), plan.scenario());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let processes = scenario.n_agents() + 2;
    if role.swarm().adaptive_wait() && processes > cores {
        tracing::warn!(
            "launch: --adaptive-wait with {processes} processes on {cores} cores: spinning takes the \
             cores the working processes need (measured slower, BENCHMARKS.md)"
        );
    }
    let (out, logs) = (plan.out(), plan.logs());
    std::fs::create_dir_all(&logs).with_context(|| format!("failed to create {}", logs.display()))?;
    crate::runtime::estimator::resume::remove_checkpoints(out);
    output::write_file(out, "scenario.toml", &scenario.to_toml())?;
    output::write_file(out, "run-id", &format!("{}\n", role.run_id()))?;
    let live = start_live(plan.live(), scenario, role.swarm().method())?;
    let removed = remove_stale_runs();
    if removed > 0 {
        tracing::info!("swarmloc launch: removed {removed} iceoryx2 files of dead runs");
    }
    Ok(live)
}

/// Judges how the swarm ended, writes `summary.json` (and `run.mcap`) and prints the
/// run's lines; the "output" line goes last, once nothing can fail.
fn report(plan: &LaunchPlan, recorded: Recorded) -> Result<()> {
    let Recorded {
        mut swarm,
        live,
        wall_ms,
    } = recorded;
    let outcome = std::mem::replace(&mut swarm.outcome, Outcome::Complete);
    check_ending(plan, outcome, &swarm)?;
    let method = plan.role().swarm().method();
    // The ticks alone (from the row of tick 0 to the last), as `run` times its trial.
    let mut summary = Summary::new(
        plan.scenario(),
        plan.role().origin().to_string(),
        vec![swarm.summary.summary(method, swarm.ticks_ms)],
    );
    let report = swarm_report(plan, &swarm, live);
    summary.swarm = Some(report.clone());
    let out = plan.out();
    output::write_file(out, "summary.json", &serde_json::to_string_pretty(&summary)?)?;
    if plan.mcap() {
        crate::record::export::write_run_mcap(out).context("failed to write run.mcap")?;
    }
    print_run(plan, &summary, &report, wall_ms, swarm.ticks_ms);
    check_silent_agents(plan, &report)?;
    println!("output: {}", out.display());
    Ok(())
}

/// An error unless the swarm ran to its end (`outcome`) and every process exited
/// cleanly (a lost agent's exit is no failure).
fn check_ending(plan: &LaunchPlan, outcome: Outcome, swarm: &SwarmRun) -> Result<()> {
    let logs = plan.logs();
    let mut failed_children: Vec<String> = swarm
        .statuses
        .iter()
        .filter(|(role, status)| !status.is_some_and(|s| s.success()) && !is_lost(&swarm.lost, *role))
        .map(|(role, status)| match status {
            Some(s) => format!("{role} ({s}, see {})", logs.join(role.log_file()).display()),
            None => format!("{role} (killed after it did not stop)"),
        })
        .collect();
    failed_children.sort();
    match outcome {
        Outcome::Complete => {}
        Outcome::Interrupted => bail!(
            "interrupted: the swarm was stopped after tick {} (trace.csv holds every finished tick)",
            swarm.summary.rows.saturating_sub(1)
        ),
        Outcome::Failed(e) if !swarm.started => return Err(e.context("the swarm did not start")),
        Outcome::Failed(e) => return Err(e.context(format!("the swarm failed; logs in {}", logs.display()))),
    }
    if !failed_children.is_empty() {
        bail!(
            "these processes did not exit cleanly: {}",
            failed_children.join(", ")
        );
    }
    Ok(())
}

/// The `swarm` part of `summary.json`.
fn swarm_report(plan: &LaunchPlan, swarm: &SwarmRun, live: Option<LiveReport>) -> SwarmReport {
    SwarmReport {
        run_id: plan.role().run_id().to_string(),
        external_agents: plan.external().to_vec(),
        remote_agents: plan.remote_agents().to_vec(),
        sample_timeout_ms: plan.role().swarm().sample_timeout_ms(),
        lost_agents: swarm.lost.clone(),
        refused_links: swarm.refused_links.clone(),
        restarts: swarm.restarts.clone(),
        missing_samples: swarm.missing.clone(),
        rejected_samples: wire::Rejection::ALL
            .iter()
            .map(|&r| (r.name(), swarm.rejected[r as usize]))
            .collect(),
        live_view: live,
    }
}

/// The run's lines on stdout: the scenario, the errors at the end, the times, the lost
/// agents, the missing and rejected samples.
fn print_run(plan: &LaunchPlan, summary: &Summary, report: &SwarmReport, wall_ms: f64, ticks_ms: f64) {
    let scenario = plan.scenario();
    let final_errors = &summary.methods[0];
    println!(
        "swarmloc launch: run {}, {} agents, {} particles, {} ticks, method {}",
        report.run_id,
        scenario.n_agents(),
        scenario.filter().particles,
        scenario.ticks(),
        plan.role().swarm().method()
    );
    println!(
        "  target err {:.3} m, agent err {:.3} m at t = {}",
        final_errors.final_target_err_m,
        final_errors.final_agent_err_m,
        scenario.ticks()
    );
    println!(
        "  {:.2} s wall: {:.3} ms per tick over {} ticks, the rest start-up and shutdown",
        wall_ms / 1e3,
        ticks_ms / f64::from(scenario.ticks().max(1)),
        scenario.ticks()
    );
    for l in &report.lost_agents {
        println!(
            "  lost agent {} ({}) after tick {}: {} ticks without its samples",
            l.agent, l.exit, l.noticed_after_tick, report.missing_samples[l.agent].count
        );
    }
    for r in &report.refused_links {
        println!(
            "  refused a link for agent {} from {} at tick {} (linked from {} since tick {})",
            r.agent, r.address, r.tick, r.held_by, r.held_since_tick
        );
    }
    for (agent_idx, m) in report.missing_samples.iter().enumerate() {
        if m.count > 0 && !report.lost_agents.iter().any(|l| l.agent == agent_idx) {
            println!("  agent {agent_idx}: {} ticks without its sample", m.count);
        }
    }
    let rejected: Vec<String> = report
        .rejected_samples
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(kind, n)| format!("{n} {kind}"))
        .collect();
    if !rejected.is_empty() {
        println!(
            "  rejected samples: {} (logs/estimator.log has the first of each)",
            rejected.join(", ")
        );
    }
}

/// An error if an agent spoken for from outside never got one sample through the
/// gate: it took part in nothing (a process holding its slot without being it, a
/// driver that never answers, one speaking the wrong protocol).
fn check_silent_agents(plan: &LaunchPlan, report: &SwarmReport) -> Result<()> {
    let ticks = plan.scenario().ticks();
    let silent: Vec<String> = plan
        .external()
        .iter()
        .map(|&agent_idx| (agent_idx, "external"))
        .chain(
            plan.remote_agents()
                .iter()
                .map(|&agent_idx| (agent_idx, "remote")),
        )
        .filter(|&(agent_idx, _)| ticks > 0 && report.missing_samples[agent_idx].count >= ticks)
        .map(|(agent_idx, kind)| format!("{kind} agent {agent_idx}"))
        .collect();
    if !silent.is_empty() {
        bail!(
            "{} never sent a valid sample in {ticks} ticks (summary.json: swarm.rejected_samples; \
             logs/estimator.log has the first rejection of each reason)",
            silent.join(", ")
        );
    }
    Ok(())
}

/// The live view of `launch --foxglove`.
#[cfg(feature = "foxglove")]
type LiveView = crate::runtime::launch::live::LiveView;
/// Without the feature the plan never holds an address ([`LaunchPlan::from_args`]).
#[cfg(not(feature = "foxglove"))]
type LiveView = ();

/// The live view on `addr`, started, with the recorder's hook.
#[cfg(feature = "foxglove")]
fn start_live(
    addr: Option<SocketAddr>,
    scenario: &Scenario,
    method: Method,
) -> Result<Option<(LiveView, LiveHook)>> {
    use crate::runtime::launch::live;
    let Some(addr) = addr else { return Ok(None) };
    let (view, tx) = live::LiveView::start(addr, scenario, method)?;
    if !addr.ip().is_loopback() {
        tracing::warn!(
            "swarmloc launch: the live view listens on {addr}, beyond loopback, without authentication \
             (README: reach it through an SSH tunnel instead)"
        );
    }
    tracing::info!(
        "swarmloc launch: live view on {} (Foxglove: Open connection)",
        view.url()
    );
    let hook: LiveHook = Box::new(move |row, inputs| {
        tx.send(live::LiveTick {
            row: row.into(),
            inputs: inputs.cloned(),
        })
    });
    Ok(Some((view, hook)))
}

#[cfg(not(feature = "foxglove"))]
fn start_live(
    _addr: Option<SocketAddr>,
    _scenario: &Scenario,
    _method: Method,
) -> Result<Option<(LiveView, LiveHook)>> {
    Ok(None)
}

#[cfg(feature = "foxglove")]
fn finish_live(view: Option<LiveView>) -> Result<Option<LiveReport>> {
    view.map(LiveView::finish).transpose()
}

#[cfg(not(feature = "foxglove"))]
fn finish_live(_view: Option<LiveView>) -> Result<Option<LiveReport>> {
    Ok(None)
}

/// What a launch created in its output directory, so that a launch that fails before
/// the swarm starts can remove it (what was there before stays).
struct Created {
    out: PathBuf,
    /// `None`: the directory did not exist; else its entries before the launch.
    before: Option<std::collections::BTreeSet<std::ffi::OsString>>,
}

impl Created {
    fn snapshot(out: &Path) -> Self {
        let before = std::fs::read_dir(out)
            .ok()
            .map(|rd| rd.flatten().map(|e| e.file_name()).collect());
        Self {
            out: out.to_path_buf(),
            before,
        }
    }

    /// Removes what the launch added; true if anything went.
    fn remove(&self) -> bool {
        match &self.before {
            None => std::fs::remove_dir_all(&self.out).is_ok(),
            Some(before) => {
                let Ok(rd) = std::fs::read_dir(&self.out) else {
                    return false;
                };
                let mut any = false;
                for e in rd.flatten() {
                    if before.contains(&e.file_name()) {
                        continue;
                    }
                    let p = e.path();
                    let r = if p.is_dir() {
                        std::fs::remove_dir_all(&p)
                    } else {
                        std::fs::remove_file(&p)
                    };
                    any |= r.is_ok();
                }
                any
            }
        }
    }
}
