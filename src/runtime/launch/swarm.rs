//! One swarm run as the launcher sees it: it opens its own ports (the lifecycle, the
//! ready barrier, the estimates, controls and true poses it records), holds the agents'
//! services open for external agents, starts the processes, records every tick until
//! the run is complete, and stops the processes. Everything that holds iceoryx2
//! resources lives in [`run_swarm`], so all of it is dropped when it returns.

use crate::runtime::estimator::resume;
use crate::runtime::ipc::{HeldServices, Ipc, IxContext, RECORDER_TOPIC_BUFFER, Sub};
use crate::runtime::launch::external::{self, EXTERNAL_GRACE};
use crate::runtime::launch::plan::LaunchPlan;
use crate::runtime::launch::recorder::{LiveHook, Recorder};
use crate::runtime::launch::supervise::{Outcome, Progress, Proof, Statuses, Stopped, Supervisor, is_lost};
use crate::runtime::lifecycle::RelayedReadies;
use crate::runtime::lifecycle::{Woke, drain, wait};
#[cfg(feature = "remote")]
use crate::runtime::remote::bridge::{Bridge, BridgeSpec, LinkEvent};
use crate::summary::{LostAgent, Missing, RefusedLink, Restart, SummaryAcc};
use anyhow::{Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
#[cfg(feature = "remote")]
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicUsize;
use std::time::{Duration, Instant};
use swarmloc_common::wire::{self, AgentStart, Control, EstimateSummary, Truth};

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
    /// How the swarm ended (`outcome`), with what the stopped processes and the
    /// `recorder` say; `started`: whether START went out.
    fn new(
        outcome: Outcome,
        stopped: Stopped,
        started: bool,
        recorder: &mut Recorder,
        refused_links: Vec<RefusedLink>,
    ) -> Self {
        let ticks_ms = match (recorder.first_row, recorder.last_row) {
            (Some(first), Some(last)) => (last - first).as_secs_f64() * 1e3,
            _ => 0.0,
        };
        Self {
            outcome,
            statuses: stopped.statuses,
            summary: std::mem::take(&mut recorder.summary),
            missing: std::mem::take(&mut recorder.missing),
            rejected: recorder.rejected,
            lost: stopped.lost,
            restarts: stopped.restarts,
            ticks_ms,
            started,
            refused_links,
        }
    }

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
    mut stopped: Stopped,
    outcome: Outcome,
) -> (Outcome, Stopped, Vec<RefusedLink>) {
    stopped.lost.extend(links.lost);
    let Some(mut b) = bridge else {
        return (outcome, stopped, links.refused);
    };
    let events = std::mem::replace(&mut b.events, std::sync::mpsc::channel().1);
    let outcome = match b.finish() {
        Err(e) if matches!(outcome, Outcome::Complete) => {
            Outcome::Failed(e.context("the bridge to the remote agents failed"))
        }
        _ => outcome,
    };
    // Refusals after the last row (a claim during the grace after STOP) count too.
    links.refused.extend(events.try_iter().filter_map(|e| match e {
        LinkEvent::Refused(r) => Some(r),
        _ => None,
    }));
    (outcome, stopped, links.refused)
}

/// The bridge of the remote agents, started: their ports are its, open before anyone
/// is told to join.
#[cfg(feature = "remote")]
fn start_bridge(plan: &LaunchPlan, relayed: &Arc<RelayedReadies>) -> Result<Option<Bridge>> {
    let Some(r) = plan.remote() else { return Ok(None) };
    let role = plan.role();
    Ok(Some(Bridge::start(&BridgeSpec {
        run_id: role.run_id().as_str(),
        n_agents: plan.scenario().n_agents(),
        remote: &r.agents,
        listen: &r.listen,
        zenoh_config: r.zenoh_config.as_deref(),
        latency_dir: role.latency_dir().map(Path::to_path_buf),
        grace: EXTERNAL_GRACE,
        relayed: Arc::clone(relayed),
    })?))
}

/// The launcher's own ports: the lifecycle, the ready barrier, the estimates, controls,
/// starts and true poses it records, and the agents' services it holds open.
struct LauncherPorts {
    ipc: Ipc,
    lifecycle: Notifier<ipc::Service>,
    ready: Listener<ipc::Service>,
    truth_subs: Vec<Sub<Truth>>,
    /// The starts agents report (before their tick-0 true pose, and before the
    /// estimate of tick 0, which the estimator sends once it has them).
    start_subs: Vec<Sub<AgentStart>>,
    estimate_sub: Sub<EstimateSummary>,
    estimate_listener: Listener<ipc::Service>,
    /// Read when an estimate wakes the launcher (a tick's control precedes its estimate).
    control_sub: Sub<Control>,
    /// With the services above, every service an agent opens exists before anyone is
    /// told to open it.
    held: HeldServices,
}

impl LauncherPorts {
    fn open(plan: &LaunchPlan) -> Result<Self> {
        let n_v = plan.scenario().n_agents();
        let mut ipc = Ipc::new(
            plan.role().run_id().as_str(),
            n_v,
            crate::runtime::ipc::LAUNCHER_NODE,
        )?;
        let lifecycle = ipc.lifecycle_notifier()?;
        let ready = ipc.ready_listener()?;
        let truth_subs = (0..n_v).map(|i| ipc.truth_subscriber(i)).collect::<Result<_>>()?;
        let start_subs = (0..n_v).map(|i| ipc.start_subscriber(i)).collect::<Result<_>>()?;
        let (estimate_sub, estimate_listener) = ipc.estimate_subscriber()?;
        let control_sub = ipc.control_subscriber(RECORDER_TOPIC_BUFFER)?;
        let held = ipc.hold_agent_services()?;
        Ok(Self {
            ipc,
            lifecycle,
            ready,
            truth_subs,
            start_subs,
            estimate_sub,
            estimate_listener,
            control_sub,
            held,
        })
    }

    /// One estimate at a time, then the controls, starts and true poses (a row's were
    /// sent before its estimate, so they are in by now), then writes what is
    /// complete: however far the recorder fell behind, it holds only a tick or two of
    /// estimates (the rest wait in shared memory).
    fn record(&self, recorder: &mut Recorder) -> Result<Progress> {
        drain(&self.estimate_listener)?;
        loop {
            let got = self.estimate_sub.receive().ix("failed to receive an estimate")?;
            if let Some(s) = &got {
                recorder.estimate(s.payload());
            }
            while let Some(s) = self.control_sub.receive().ix("failed to receive a control")? {
                recorder.control(s.payload());
            }
            for (agent_idx, sub) in self.start_subs.iter().enumerate() {
                while let Some(s) = sub.receive().ix("failed to receive a start")? {
                    recorder.start(agent_idx, s.payload());
                }
            }
            for sub in &self.truth_subs {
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
    }
}

/// The recorder of `plan`'s run: `trace.csv`, the input log and its index; it counts
/// its rows into `rows_written` and hands each to `live`.
fn open_recorder(
    plan: &LaunchPlan,
    rows_written: &Arc<AtomicUsize>,
    live: Option<LiveHook>,
) -> Result<Recorder> {
    let out = plan.out();
    let mut recorder = Recorder::new(
        plan.scenario(),
        plan.role().swarm().method(),
        &out.join("trace.csv"),
    )?
    .count_rows(Arc::clone(rows_written))
    .check_starts(&plan.not_started());
    recorder.log_inputs(out)?;
    recorder.index_inputs(&resume::index_path(out), resume::CHECKPOINT_EVERY)?;
    recorder.live(live);
    Ok(recorder)
}

/// What every external and remote agent must do to join, on stdout.
fn print_instructions(plan: &LaunchPlan) -> Result<()> {
    let (role, join_timeout_s) = (plan.role(), plan.join_timeout_s());
    for &agent_idx in plan.external() {
        println!("{}", external::instructions(role, agent_idx, join_timeout_s));
    }
    if let Some(r) = plan.remote() {
        for &agent_idx in &r.agents {
            println!(
                "{}",
                external::remote_instructions(role, agent_idx, &r.listen, join_timeout_s)
            );
        }
    }
    std::io::Write::flush(&mut std::io::stdout()).context("failed to write to stdout")
}

/// Runs the swarm of `plan` and records it into its run directory; `rows_written`
/// counts the rows, `live` gets each (the live view). Everything that holds iceoryx2
/// resources is dropped when it returns.
pub fn run_swarm(
    plan: &LaunchPlan,
    rows_written: &Arc<AtomicUsize>,
    live: Option<LiveHook>,
) -> Result<SwarmRun> {
    let n_v = plan.scenario().n_agents();
    let ports = LauncherPorts::open(plan)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .ix("failed to create a waitset")?;
    let _guards = [&ports.ready, &ports.estimate_listener]
        .into_iter()
        .map(|l| waitset.attach_notification(l).ix("failed to attach"))
        .collect::<Result<Vec<_>>>()?;
    // The first wait installs iceoryx2's SIGINT/SIGTERM handler: do it before any child
    // exists, so a signal from now on stops the swarm instead of killing the launcher.
    if wait(&waitset, Duration::ZERO, false)? == Woke::Terminate {
        return Ok(SwarmRun::interrupted_before_start(n_v));
    }
    let mut recorder = open_recorder(plan, rows_written, live)?;
    // The ready events the bridge relays (the launcher believes no other for a remote
    // agent).
    let relayed = Arc::new(RelayedReadies::new(n_v));
    #[cfg(feature = "remote")]
    let bridge = start_bridge(plan, &relayed)?;
    print_instructions(plan)?;
    let mut supervisor = Supervisor::new(plan);
    #[cfg(feature = "remote")]
    let mut links = Links::default();
    let proof = Proof {
        held: &ports.held,
        ipc: &ports.ipc,
        relayed: &relayed,
    };
    let outcome = match supervisor.spawn_all(&plan.not_started()) {
        Err(e) => Outcome::Failed(e),
        Ok(()) => supervisor.drive(&waitset, &ports.lifecycle, &ports.ready, &proof, |gone| {
            for &agent_idx in gone {
                recorder.agent_gone(agent_idx);
            }
            #[cfg(feature = "remote")]
            if let Some(b) = &bridge {
                let after = recorder.next_tick().saturating_sub(1);
                while let Ok(e) = b.events.try_recv() {
                    links.apply(e, after, &mut recorder);
                }
            }
            ports.record(&mut recorder)
        }),
    };
    let started = supervisor.started();
    let stopped = supervisor.stop(&ports.lifecycle)?;
    #[cfg(feature = "remote")]
    let (outcome, stopped, refused_links) = finish_links(bridge, links, stopped, outcome);
    #[cfg(not(feature = "remote"))]
    let refused_links = Vec::new();
    if !plan.external().is_empty() {
        wait_for_external_agents(&ports.ipc)?;
    }
    let outcome = merge_latency(plan, outcome, &stopped, &recorder);
    Ok(SwarmRun::new(
        outcome,
        stopped,
        started,
        &mut recorder,
        refused_links,
    ))
}

/// Every process wrote its histograms on its way out: merges them into
/// `latency.json` once the run is complete and every process exited cleanly (a lost
/// agent's histograms died with it; the rest are merged). A failure fails the run.
fn merge_latency(plan: &LaunchPlan, outcome: Outcome, stopped: &Stopped, recorder: &Recorder) -> Outcome {
    let clean = stopped
        .statuses
        .iter()
        .all(|(role, status)| status.is_some_and(|s| s.success()) || is_lost(&stopped.lost, *role));
    if matches!(outcome, Outcome::Complete)
        && clean
        && let Err(e) = crate::runtime::latency::write_json(plan.out(), plan.scenario(), &recorder.timing)
    {
        return Outcome::Failed(e);
    }
    outcome
}
