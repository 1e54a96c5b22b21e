//! `swarmloc launch`: starts a swarm (estimator, planner, one process per agent) from
//! this binary, waits until every process has joined, starts the ticks, records the
//! trial from the wire (the recorder is this process), stops everything and removes
//! every iceoryx2 file of the run.

pub mod external;
#[cfg(feature = "foxglove")]
pub mod live;
pub mod recorder;
pub mod supervise;
pub mod swarm;

use crate::args::{InputError, ScenarioArgs};
use crate::output;
use crate::progress::{Counted, Progress};
use crate::runtime::cleanup::{files_with_prefix, remove_paths, remove_prefix, remove_stale_runs};
use crate::runtime::config::{RoleConfig, RunId};
use crate::runtime::launch::supervise::{Outcome, RestartPolicy, Restarts, is_lost};
use crate::runtime::launch::swarm::{RemoteAgents, run_swarm};
use crate::runtime::options::SwarmOptions;
use crate::summary::{Summary, SwarmReport};
use anyhow::{Context, Result, bail};
use clap::Args;
use std::net::SocketAddr;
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
    pub ground: crate::runtime::remote::options::GroundArgs,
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
    /// Serve the running swarm live to Foxglove over its WebSocket protocol on ADDR
    /// (IP:PORT, default 127.0.0.1:8765; port 0 picks a free one). No authentication:
    /// keep it on loopback and reach it through an SSH tunnel (README). Needs a build
    /// with `--features foxglove`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub foxglove: Option<String>,
}

/// A launch, checked: everything `launch` does is decided from this.
pub struct LaunchPlan {
    role: RoleConfig,
    out: PathBuf,
    join_timeout_s: f64,
    /// Sorted, distinct, each < the agent count.
    external: Vec<usize>,
    /// Sorted, distinct, none external; with the `remote` feature only.
    remote: Option<RemoteAgents>,
    restarts: Restarts,
    mcap: bool,
    /// Where the live view listens (`--foxglove`; with the `foxglove` feature only).
    live: Option<SocketAddr>,
}

/// `--foxglove`'s ADDR: an IP address and a port.
fn parse_live_addr(addr: &str) -> Result<SocketAddr, InputError> {
    addr.parse().map_err(|_| {
        InputError(format!(
            "`--foxglove` takes IP:PORT (e.g. 127.0.0.1:8765, or 0.0.0.0:8765 for every interface), got `{addr}`"
        ))
    })
}

/// The live view on `addr`, started, with the recorder's hook.
#[cfg(feature = "foxglove")]
fn start_live(
    addr: Option<SocketAddr>,
    scenario: &swarmloc_common::Scenario,
    method: swarmloc_common::Method,
) -> Result<Option<(live::LiveView, recorder::LiveHook)>> {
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
    let hook: recorder::LiveHook = Box::new(move |rec, inputs| {
        tx.send(live::LiveTick {
            row: rec.into(),
            inputs: inputs.cloned(),
        })
    });
    Ok(Some((view, hook)))
}

/// Without the feature the plan never holds an address ([`LaunchPlan::from_args`]).
#[cfg(not(feature = "foxglove"))]
fn start_live(
    _addr: Option<SocketAddr>,
    _scenario: &swarmloc_common::Scenario,
    _method: swarmloc_common::Method,
) -> Result<Option<((), recorder::LiveHook)>> {
    Ok(None)
}

#[cfg(feature = "foxglove")]
fn finish_live(view: Option<live::LiveView>) -> Result<Option<crate::summary::LiveReport>> {
    view.map(live::LiveView::finish).transpose()
}

#[cfg(not(feature = "foxglove"))]
fn finish_live(_view: Option<()>) -> Result<Option<crate::summary::LiveReport>> {
    Ok(None)
}

/// Agent indices from the command line: sorted, distinct, each < `n_v`.
fn agent_list(option: &str, given: &[usize], n_v: usize) -> Result<Vec<usize>> {
    let mut v = given.to_vec();
    v.sort_unstable();
    v.dedup();
    if let Some(&i) = v.iter().find(|&&i| i >= n_v) {
        return Err(InputError(format!("`{option}` must be < {n_v} agents, got {i}")).into());
    }
    Ok(v)
}

impl LaunchPlan {
    /// `swarmloc launch`'s command line, checked before any work.
    pub fn from_args(args: &LaunchArgs) -> Result<Self> {
        let run_id = match &args.run_id {
            Some(id) => RunId::parse(id)?,
            None => RunId::fresh(),
        };
        let role = RoleConfig::new(run_id, &args.scenario, &args.swarm, args.pin_roles)?;
        let scenario = role.scenario();
        if !(args.join_timeout_s.is_finite() && args.join_timeout_s > 0.0) {
            return Err(InputError(format!(
                "`--join-timeout-s` must be > 0, got {}",
                args.join_timeout_s
            ))
            .into());
        }
        let live = match &args.foxglove {
            None => None,
            Some(addr) => {
                crate::features::require(
                    crate::features::foxglove(),
                    "foxglove",
                    "`launch --foxglove` (the live view)",
                )?;
                Some(parse_live_addr(addr)?)
            }
        };
        let n_v = scenario.n_agents();
        let external = agent_list("--external-agent", &args.external_agent, n_v)?;
        let remote = agent_list("--remote-agent", &args.ground.remote_agent, n_v)?;
        if let Some(&i) = remote.iter().find(|i| external.contains(i)) {
            return Err(InputError(format!(
                "agent {i} cannot be both `--external-agent` and `--remote-agent`"
            ))
            .into());
        }
        let remote = if remote.is_empty() {
            None
        } else {
            crate::features::require(
                crate::features::remote(),
                "remote",
                "`launch --remote-agent` (agents on other hosts over Zenoh)",
            )?;
            let r = RemoteAgents {
                agents: remote,
                listen: args.ground.listen.clone().unwrap_or_default(),
                zenoh_config: args.ground.ground_zenoh_config.clone(),
            };
            // A bad endpoint or configuration file is an input error, before anything starts.
            #[cfg(feature = "remote")]
            crate::runtime::remote::link::config(
                r.zenoh_config.as_deref(),
                crate::runtime::remote::link::End::Listen(&r.listen),
            )?;
            Some(r)
        };
        // The estimator's filter and the planner, and the belief samples in /dev/shm.
        let shm = crate::resources::SHM_BELIEFS * crate::resources::belief_bytes(scenario);
        crate::resources::check_fits(scenario, 1, shm, "`launch`")?;
        claim_run_id(role.run_id())?;
        let out = args
            .out
            .clone()
            .unwrap_or_else(|| output::fresh_run_dir(Path::new("runs"), "launch-"));
        let role = role.with_latency_dir(out.join("latency"));
        let role = role.with_checkpoint_dir(out.to_path_buf());
        Ok(Self {
            role,
            out,
            join_timeout_s: args.join_timeout_s,
            external,
            remote,
            restarts: Restarts {
                policy: args.restart,
                max: args.max_restarts,
                backoff: std::time::Duration::from_millis(20),
            },
            mcap: args.mcap,
            live,
        })
    }
}

/// Makes sure no live process holds run id `run_id`: its iceoryx2 files, if any, are
/// then what a dead run left behind (a launch that failed, a killed launcher), and are
/// removed with a one-line note. A live process in the run is an input error naming it.
fn claim_run_id(run_id: &RunId) -> Result<()> {
    let prefix = wire::iceoryx2_prefix(run_id.as_str());
    let leftovers = files_with_prefix(&prefix);
    if leftovers.is_empty() {
        return Ok(());
    }
    let live = crate::runtime::ipc::live_nodes(run_id.as_str())?;
    if !live.is_empty() {
        return Err(InputError(format!(
            "run id {run_id} is in use by a live process: {} (iceoryx2 files with prefix {prefix} exist)",
            live.join(", ")
        ))
        .into());
    }
    let n = remove_paths(&leftovers);
    tracing::warn!(
        "swarmloc launch: run id {run_id}: removed {n} iceoryx2 files of a dead run (no live process held them)"
    );
    Ok(())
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

/// `swarmloc launch`. Every failure removes the run's iceoryx2 files; a failure before
/// the swarm started (START) also removes what the launch wrote into its output
/// directory (or the directory, if it created it), so the corrected command can run at
/// once. Once the swarm has started, the partial trace and the logs stay.
pub fn run(plan: &LaunchPlan) -> Result<()> {
    let created = Created::snapshot(&plan.out);
    let mut started = false;
    let r = launch(plan, &mut started);
    if r.is_err() {
        // Every port of the run is dropped by now; external processes that still hold
        // some find their files gone (they are told nothing else: the run failed).
        remove_prefix(&wire::iceoryx2_prefix(plan.role.run_id().as_str()));
        if !started && created.remove() {
            tracing::info!(
                "swarmloc launch: the swarm never started; removed what this launch wrote to {}",
                plan.out.display()
            );
        }
    }
    r
}

fn launch(plan: &LaunchPlan, swarm_started: &mut bool) -> Result<()> {
    let role = &plan.role;
    let scenario = role.scenario();
    let run_id = role.run_id();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let processes = scenario.n_agents() + 2;
    if role.swarm().adaptive_wait() && processes > cores {
        tracing::warn!(
            "launch: --adaptive-wait with {processes} processes on {cores} cores: spinning takes the \
             cores the working processes need (measured slower, BENCHMARKS.md)"
        );
    }
    let prefix = wire::iceoryx2_prefix(run_id.as_str());
    let out = &plan.out;
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("failed to create {}", logs.display()))?;
    crate::runtime::estimator::resume::remove_checkpoints(out);
    output::write_file(out, "scenario.toml", &scenario.to_toml())?;
    output::write_file(out, "run-id", &format!("{run_id}\n"))?;
    let (live_view, live_hook) = start_live(plan.live, scenario, role.swarm().method())?.unzip();
    let removed = remove_stale_runs();
    if removed > 0 {
        tracing::info!("swarmloc launch: removed {removed} iceoryx2 files of dead runs");
    }

    let started = Instant::now();
    // Rows of trace.csv, ticks 0..=T: the progress of a long launch.
    let rows = Arc::new(AtomicUsize::new(0));
    let bar = Progress::start(
        Arc::clone(&rows),
        scenario.ticks() as usize + 1,
        Counted {
            command: "launch",
            unit: "ticks",
        },
    );
    let rec = run_swarm(
        role,
        &plan.external,
        plan.remote.as_ref(),
        plan.join_timeout_s,
        plan.restarts,
        out,
        &rows,
        live_hook,
    );
    bar.finish();
    // The recorder (and with it the live view's sender) is gone: the publisher ends
    // after the last tick.
    let live_report = finish_live(live_view)?;
    let rec = rec?;
    *swarm_started = rec.started;
    let acc = &rec.summary;
    let wall_ms = started.elapsed().as_secs_f64() * 1e3;
    // Every port and node of the run is dropped now; the library leaves its
    // management files behind, so remove everything with the run's prefix.
    remove_prefix(&prefix);

    let mut failed_children: Vec<String> = rec
        .statuses
        .iter()
        .filter(|(r, s)| !s.is_some_and(|s| s.success()) && !is_lost(&rec.lost, *r))
        .map(|(r, s)| match s {
            Some(s) => format!("{r} ({s}, see {})", logs.join(r.log_file()).display()),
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
        Outcome::Failed(e) if !rec.started => return Err(e.context("the swarm did not start")),
        Outcome::Failed(e) => return Err(e.context(format!("the swarm failed; logs in {}", logs.display()))),
    }
    if !failed_children.is_empty() {
        bail!(
            "these processes did not exit cleanly: {}",
            failed_children.join(", ")
        );
    }

    let method = role.swarm().method();
    // The ticks alone (from the row of tick 0 to the last), as `run` times its trial.
    let mut summary = Summary::new(
        scenario,
        role.origin().to_string(),
        vec![acc.summary(method, rec.ticks_ms)],
    );
    let report = SwarmReport {
        run_id: run_id.to_string(),
        external_agents: plan.external.clone(),
        remote_agents: plan.remote.as_ref().map_or_else(Vec::new, |r| r.agents.clone()),
        sample_timeout_ms: role.swarm().sample_timeout_ms(),
        lost_agents: rec.lost.clone(),
        refused_links: rec.refused_links.clone(),
        restarts: rec.restarts.clone(),
        missing_samples: rec.missing.clone(),
        rejected_samples: wire::Rejection::ALL
            .iter()
            .map(|&r| (r.name(), rec.rejected[r as usize]))
            .collect(),
        live_view: live_report,
    };
    summary.swarm = Some(report.clone());
    output::write_file(out, "summary.json", &serde_json::to_string_pretty(&summary)?)?;
    if plan.mcap {
        crate::record::export::write_run_mcap(out).context("failed to write run.mcap")?;
    }
    let m = &summary.methods[0];
    println!(
        "swarmloc launch: run {run_id}, {} agents, {} particles, {} ticks, method {}",
        scenario.n_agents(),
        scenario.filter().particles,
        scenario.ticks(),
        method
    );
    println!(
        "  target err {:.3} m, agent err {:.3} m at t = {}",
        m.final_target_err_m,
        m.final_agent_err_m,
        scenario.ticks()
    );
    println!(
        "  {:.2} s wall: {:.3} ms per tick over {} ticks, the rest start-up and shutdown",
        wall_ms / 1e3,
        rec.ticks_ms / f64::from(scenario.ticks().max(1)),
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
    // An agent spoken for from outside that never got one sample through the gate
    // took part in nothing: a process holding its slot without being it, a driver
    // that never answers, one speaking the wrong protocol.
    let silent: Vec<String> = plan
        .external
        .iter()
        .map(|&i| (i, "external"))
        .chain(
            plan.remote
                .iter()
                .flat_map(|r| r.agents.iter().map(|&i| (i, "remote"))),
        )
        .filter(|&(i, _)| scenario.ticks() > 0 && report.missing_samples[i].count >= scenario.ticks())
        .map(|(i, kind)| format!("{kind} agent {i}"))
        .collect();
    if !silent.is_empty() {
        bail!(
            "{} never sent a valid sample in {} ticks (summary.json: swarm.rejected_samples; \
             logs/estimator.log has the first rejection of each reason)",
            silent.join(", "),
            scenario.ticks()
        );
    }
    Ok(())
}
