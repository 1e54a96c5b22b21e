//! One swarm run as the launcher sees it: it opens its own ports (the lifecycle, the
//! ready barrier, the estimates, controls and true poses it records), holds the agents'
//! services open for external agents, starts the processes, records every tick until
//! the run is complete, and stops the processes. Everything that holds iceoryx2
//! resources lives in [`run_swarm`], so all of it is dropped when it returns.

use crate::runtime::config::RoleConfig;
use crate::runtime::ipc::{Ipc, IxContext, RECORDER_TOPIC_BUFFER, Sub};
use crate::runtime::launch::external::{self, EXTERNAL_GRACE};
use crate::runtime::launch::recorder::{LiveHook, Recorder};
use crate::runtime::launch::supervise::{Outcome, Progress, Proof, Restarts, Statuses, Supervisor, is_lost};
use crate::runtime::lifecycle::RelayedReadies;
use crate::runtime::lifecycle::{Woke, drain, wait};
#[cfg(feature = "remote")]
use crate::runtime::remote::bridge::{Bridge, BridgeSpec, LinkEvent};
use crate::summary::{LostAgent, Missing, RefusedLink, Restart, SummaryAcc};
use anyhow::{Context, Result};
use iceoryx2::prelude::*;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicUsize;
use std::time::{Duration, Instant};
use swarmloc_common::wire::{self, AgentStart, Truth};

/// After STOP and the launcher's own processes are gone: waits until no other process
/// has a live node in the run, at most [`EXTERNAL_GRACE`].
fn wait_for_external_agents(ipc: &Ipc) -> Result<()> {
    let deadline = Instant::now() + EXTERNAL_GRACE;
    loop {
        let left = ipc.other_live_nodes()?;
        if left == 0 {
            return Ok(());
        }
        if Instant::now() >= deadline {
            tracing::warn!(
                "swarmloc launch: {left} external process(es) still hold ports {} s after STOP; \
                 removing the run's files anyway",
                EXTERNAL_GRACE.as_secs_f64()
            );
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// What a swarm run hands back to the command.
pub struct SwarmRun {
    pub outcome: Outcome,
    /// How each started process ended.
    pub statuses: Statuses,
    /// The summary of the rows written.
    pub summary: SummaryAcc,
    /// Per agent, the ticks at which the filter had no sample of it.
    pub missing: Vec<Missing>,
    /// The estimator's rejection counts as of the last row.
    pub rejected: [u32; wire::REJECTION_KINDS],
    /// Agent processes that exited while the swarm ran.
    pub lost: Vec<LostAgent>,
    /// The estimator and planner restarts.
    pub restarts: Vec<Restart>,
    /// From the row of tick 0 to the last row (ms): the ticks alone.
    pub ticks_ms: f64,
    /// Whether START went out (every member joined).
    pub started: bool,
    /// Links refused because the remote agent they claimed was held by another.
    pub refused_links: Vec<RefusedLink>,
}

impl SwarmRun {
    fn interrupted_before_start(n_v: usize) -> Self {
        Self {
            outcome: Outcome::Interrupted,
            statuses: Vec::new(),
            summary: SummaryAcc::default(),
            missing: vec![Missing::default(); n_v],
            rejected: Default::default(),
            lost: Vec::new(),
            restarts: Vec::new(),
            ticks_ms: 0.0,
            started: false,
            refused_links: Vec::new(),
        }
    }
}

/// Agents on other hosts, and the one endpoint the ground station listens on for them.
pub struct RemoteAgents {
    /// Sorted, none of them external.
    pub agents: Vec<usize>,
    pub listen: String,
    pub zenoh_config: Option<std::path::PathBuf>,
}

/// What the launcher knows of each remote agent's link while the swarm runs.
#[cfg(feature = "remote")]
#[derive(Default)]
struct Links {
    /// Remote agents whose link closed while the swarm ran, in order.
    lost: Vec<LostAgent>,
    /// Per agent: its entry in `lost` while its link is down.
    down: std::collections::BTreeMap<usize, usize>,
    /// Claims on a held agent index, refused.
    refused: Vec<RefusedLink>,
}

#[cfg(feature = "remote")]
impl Links {
    /// Applies what the bridge said; `after` is the last tick written.
    fn apply(&mut self, e: LinkEvent, after: u32, recorder: &mut Recorder) {
        match e {
            LinkEvent::Left(i) if !self.down.contains_key(&i) => {
                tracing::warn!(
                    "swarmloc launch: lost agent {i}: its link closed after tick {after} (remote, over Zenoh); \
                     the swarm carries on without it"
                );
                recorder.agent_gone(i);
                self.down.insert(i, self.lost.len());
                self.lost.push(LostAgent {
                    agent: i,
                    exit: "its Zenoh link closed (the remote process ended or the link was lost)".into(),
                    noticed_after_tick: after,
                    rejoined_after_tick: None,
                });
            }
            LinkEvent::Joined(i) => {
                if let Some(k) = self.down.remove(&i) {
                    tracing::info!("swarmloc launch: remote agent {i} rejoined after tick {after}");
                    recorder.agent_back(i);
                    self.lost[k].rejoined_after_tick = Some(after);
                }
            }
            LinkEvent::Left(_) => {}
            LinkEvent::Refused(r) => self.refused.push(r),
        }
    }
}

/// The bridge relays STOP, waits for the remote agents to leave, and closes; the
/// agents lost are the processes' and the links'.
#[cfg(feature = "remote")]
fn finish_links(
    bridge: Option<Bridge>,
    mut links: Links,
    mut lost: Vec<LostAgent>,
    outcome: &mut Outcome,
) -> (Vec<LostAgent>, Vec<RefusedLink>) {
    if let Some(mut b) = bridge {
        let events = std::mem::replace(&mut b.events, std::sync::mpsc::channel().1);
        if let Err(e) = b.finish()
            && matches!(outcome, Outcome::Complete)
        {
            *outcome = Outcome::Failed(e.context("the bridge to the remote agents failed"));
        }
        // Refusals after the last row (a claim during the grace after STOP) count too.
        links.refused.extend(events.try_iter().filter_map(|e| match e {
            LinkEvent::Refused(r) => Some(r),
            _ => None,
        }));
    }
    lost.extend(links.lost);
    (lost, links.refused)
}

/// Runs the swarm of `role` (with `external` agents spoken for from outside, and
/// `remote` ones on other hosts) and records it into `out`.
// The live view's hook made it eight; each is a separate part of the launch plan.
#[allow(clippy::too_many_arguments)]
pub fn run_swarm(
    role: &RoleConfig,
    external: &[usize],
    remote: Option<&RemoteAgents>,
    join_timeout_s: f64,
    restarts: Restarts,
    out: &Path,
    rows_written: &Arc<AtomicUsize>,
    live: Option<LiveHook>,
) -> Result<SwarmRun> {
    let scenario = role.scenario();
    let n_v = scenario.n_agents();
    let mut ipc = Ipc::new(role.run_id().as_str(), n_v, crate::runtime::ipc::LAUNCHER_NODE)?;
    let lifecycle = ipc.lifecycle_notifier()?;
    let ready = ipc.ready_listener()?;
    let truth_subs: Vec<Sub<Truth>> = (0..n_v).map(|i| ipc.truth_subscriber(i)).collect::<Result<_>>()?;
    // The starts agents report (before their tick-0 true pose, and before the estimate
    // of tick 0, which the estimator sends once it has them).
    let start_subs: Vec<Sub<AgentStart>> =
        (0..n_v).map(|i| ipc.start_subscriber(i)).collect::<Result<_>>()?;
    let (estimate_sub, estimate_listener) = ipc.estimate_subscriber()?;
    // Read when an estimate wakes the launcher (a tick's control precedes its estimate).
    let control_sub = ipc.control_subscriber(RECORDER_TOPIC_BUFFER)?;
    // With the services above, every service an agent opens exists before anyone is
    // told to open it.
    let held = ipc.hold_agent_services()?;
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
        return Ok(SwarmRun::interrupted_before_start(n_v));
    }
    // Every agent this launcher does not start: external ones and remote ones.
    let remote_agents = remote.map_or(&[][..], |r| &r.agents[..]);
    let mut not_started: Vec<usize> = external.iter().chain(remote_agents).copied().collect();
    not_started.sort_unstable();
    let mut recorder = Recorder::new(scenario, role.swarm().method(), &out.join("trace.csv"))?
        .count_rows(Arc::clone(rows_written))
        .check_starts(&not_started);
    recorder.log_inputs(out)?;
    recorder.index_inputs(
        &crate::runtime::estimator::resume::index_path(out),
        crate::runtime::estimator::resume::CHECKPOINT_EVERY,
    )?;
    recorder.live(live);
    // The ready events the bridge relays (the launcher believes no other for a remote
    // agent).
    let relayed = Arc::new(RelayedReadies::new(n_v));
    // The remote agents' ports are the bridge's: open before anyone is told to join.
    #[cfg(feature = "remote")]
    let bridge = match remote {
        None => None,
        Some(r) => Some(Bridge::start(&BridgeSpec {
            run_id: role.run_id().as_str(),
            n_agents: n_v,
            remote: &r.agents,
            listen: &r.listen,
            zenoh_config: r.zenoh_config.as_deref(),
            latency_dir: role.latency_dir().map(Path::to_path_buf),
            grace: EXTERNAL_GRACE,
            relayed: Arc::clone(&relayed),
        })?),
    };

    for &i in external {
        println!("{}", external::instructions(role, i, join_timeout_s));
    }
    if let Some(r) = remote {
        for &i in &r.agents {
            println!(
                "{}",
                external::remote_instructions(role, i, &r.listen, join_timeout_s)
            );
        }
    }
    std::io::Write::flush(&mut std::io::stdout()).context("failed to write to stdout")?;

    let mut supervisor = Supervisor::new(role, &not_started, out, join_timeout_s, restarts);
    if let Some(r) = remote {
        for &i in &r.agents {
            supervisor.remote_member(i, external::remote_waited_for(i, &r.listen));
        }
    }
    #[cfg(feature = "remote")]
    let mut links = Links::default();
    let proof = Proof {
        held: &held,
        ipc: &ipc,
        relayed: &relayed,
    };
    let outcome = match supervisor.spawn_all(&not_started) {
        Err(e) => Outcome::Failed(e),
        Ok(()) => supervisor.drive(&waitset, &lifecycle, &ready, &proof, |gone| {
            for &i in gone {
                recorder.agent_gone(i);
            }
            #[cfg(feature = "remote")]
            if let Some(b) = &bridge {
                let after = recorder.next_tick().saturating_sub(1);
                while let Ok(e) = b.events.try_recv() {
                    links.apply(e, after, &mut recorder);
                }
            }
            // One estimate at a time, then the controls and true poses (a row's were
            // sent before its estimate, so they are in by now), then write what is
            // complete: however far the recorder fell behind, it holds only a tick or
            // two of estimates (the rest wait in shared memory).
            drain(&estimate_listener)?;
            loop {
                let got = estimate_sub.receive().ix("failed to receive an estimate")?;
                if let Some(s) = &got {
                    recorder.estimate(s.payload());
                }
                while let Some(s) = control_sub.receive().ix("failed to receive a control")? {
                    recorder.control(s.payload());
                }
                for (i, sub) in start_subs.iter().enumerate() {
                    while let Some(s) = sub.receive().ix("failed to receive a start")? {
                        recorder.start(i, s.payload());
                    }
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
            Ok(Progress {
                done: recorder.flush_ready()?,
                next_tick: recorder.next_tick(),
                rejected: recorder.rejected,
            })
        }),
    };
    let started = supervisor.started();
    let (statuses, lost, restarted) = supervisor.stop(&lifecycle)?;
    let mut outcome = outcome;
    #[cfg(feature = "remote")]
    let (lost, refused_links) = finish_links(bridge, links, lost, &mut outcome);
    #[cfg(not(feature = "remote"))]
    let refused_links = Vec::new();
    if !external.is_empty() {
        wait_for_external_agents(&ipc)?;
    }
    // Every process wrote its histograms on its way out: merge them.
    // (A lost agent's histograms died with it; the rest are merged.)
    if matches!(outcome, Outcome::Complete)
        && statuses
            .iter()
            .all(|(r, s)| s.is_some_and(|s| s.success()) || is_lost(&lost, *r))
        && let Err(e) = crate::runtime::latency::write_json(out, scenario, &recorder.timing)
    {
        outcome = Outcome::Failed(e);
    }
    let ticks_ms = match (recorder.first_row, recorder.last_row) {
        (Some(a), Some(b)) => (b - a).as_secs_f64() * 1e3,
        _ => 0.0,
    };
    Ok(SwarmRun {
        outcome,
        statuses,
        summary: std::mem::take(&mut recorder.summary),
        missing: std::mem::take(&mut recorder.missing),
        rejected: recorder.rejected,
        lost,
        restarts: restarted,
        ticks_ms,
        started,
        refused_links,
    })
}
