//! The ground station's bridge: relays remote agents between Zenoh and the run's
//! iceoryx2 services, so the estimator, the planner and the recorder see them as any
//! other agent. It runs inside the launcher, in two threads with one iceoryx2 node
//! each (iceoryx2 ports stay on the thread that made them):
//!
//! - **up** (remote → ground): holds agent i's `sample` and `truth` publishers (each
//!   the service's only one) for every remote agent i, the `agents/event` and `ready`
//!   notifiers; relays every sample and true pose that comes over Zenoh, unchanged
//!   but for a size check (the estimator's `SampleGate` judges the samples, the
//!   recorder the true poses, as for local agents), and turns a remote agent's
//!   liveliness token into its ready event, and the token's end into a lost link; for
//!   an agent that reports its own start (its link's `agent/<i>/start-port/<zid>`
//!   token), it opens the agent's start publisher before that ready and relays its
//!   start (from the holder's link only, like the rest);
//! - **down** (ground → remote): relays the controls and the lifecycle events.
//!
//! Each remote agent index is bound to one live link at a time (`binding`): a token
//! `agent/<i>/link/<zid>` claims i for the link of session `zid`; the first holds it,
//! a later one while it is held is refused (one line here, the same line to that link
//! on its `verdict` key, a `refused_links` entry in `summary.json`). Only the holder's
//! claim is a ready event, and only messages on `agent/<i>/…` whose attachment names
//! the holder's link are relayed.
//!
//! A message on a key of another run never arrives (the subscriptions are under this
//! run's key prefix); one for an agent that is not remote, or not from the link that
//! holds it, is dropped and counted.

use crate::runtime::ipc::{Ipc, IxContext, Pub};
use crate::runtime::latency::{Probe, mono_ns};
use crate::runtime::lifecycle::{self, RelayedReadies, WAKE_PERIOD, Woke, drain, wait};
use crate::runtime::remote::binding::{Action, Bindings, Claim};
use crate::runtime::remote::link::{self, End, Verdict};
use crate::summary::RefusedLink;
use anyhow::{Context, Result, anyhow};
use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use swarmloc_common::wire::{self, AgentSample, AgentStart, Truth, names};
use zenoh::Wait;
use zenoh::sample::SampleKind;

/// The bridge's control buffer: a tick's control is relayed as soon as it comes, so
/// a few are plenty.
const CONTROL_BUFFER: usize = 16;

/// What the bridge tells the launcher.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkEvent {
    /// Remote agent i's token appeared: it joined (again).
    Joined(usize),
    /// Remote agent i's token went: its process ended or its link was lost.
    Left(usize),
    /// A link claimed a remote agent that another live link holds, and was refused.
    Refused(RefusedLink),
}

/// What the bridge was given.
pub struct BridgeSpec<'a> {
    pub run_id: &'a str,
    pub n_agents: usize,
    /// The remote agents, sorted.
    pub remote: &'a [usize],
    pub listen: &'a str,
    pub zenoh_config: Option<&'a Path>,
    /// Where the bridge writes its latency histograms at the end.
    pub latency_dir: Option<PathBuf>,
    /// How long the bridge waits after STOP for the remote agents to leave.
    pub grace: Duration,
    /// Where it counts each ready event it relays (the launcher's proof that a remote
    /// agent's ready came from this bridge, not from another local process).
    pub relayed: Arc<RelayedReadies>,
}

/// Messages from Zenoh's callbacks to the up thread.
enum Up {
    /// A payload on `agent/<i>/<tail>`, with the link its attachment names.
    Payload {
        agent: usize,
        tail: String,
        bytes: Vec<u8>,
        link: Option<String>,
    },
    /// A token `agent/<i>/link/<zid>` came or went (`link` is `None` for a token
    /// without a link id, `agent/<i>/link`).
    Token {
        agent: usize,
        alive: bool,
        link: Option<String>,
    },
}

/// The running bridge.
pub struct Bridge {
    session: zenoh::Session,
    stop: Arc<AtomicBool>,
    up: Option<JoinHandle<Result<()>>>,
    down: Option<JoinHandle<Result<()>>>,
    pub events: Receiver<LinkEvent>,
    _ground_token: zenoh::liveliness::LivelinessToken,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// The tick and time of the last control relayed down: the up thread measures the
/// remote round trip (control out, that tick's sample back) on the ground's clock.
type LastControl = Arc<Mutex<(u32, u64)>>;

impl Bridge {
    /// Listens on the endpoint, opens the ports of every remote agent and starts
    /// relaying. An error (the endpoint cannot be listened on, a port cannot be
    /// opened) stops nothing else: the launcher fails the run with it.
    pub fn start(spec: &BridgeSpec) -> Result<Self> {
        let end = End::Listen(spec.listen);
        let config = link::config(spec.zenoh_config, end)?;
        let session = link::open(config, end)?;
        let run = spec.run_id.to_string();
        let (tx, rx) = mpsc::channel::<Up>();
        let zerr = |what: &'static str| {
            move |e: zenoh::Error| anyhow!("{what}: {}", link::user_message(&e.to_string()))
        };
        let mut subs = Vec::new();
        for tail in ["sample", "truth", "start"] {
            let t = tx.clone();
            let r = run.clone();
            subs.push(
                session
                    .declare_subscriber(format!("swarmloc/{run}/agent/*/{tail}"))
                    .callback(move |s| {
                        if let Some((agent, tail)) = link::agent_key(&r, s.key_expr().as_str()) {
                            let _ = t.send(Up::Payload {
                                agent,
                                tail: tail.to_string(),
                                bytes: s.payload().to_bytes().into_owned(),
                                link: s.attachment().and_then(|a| link::attached_link(&a.to_bytes())),
                            });
                        }
                    })
                    .wait()
                    .map_err(zerr("failed to subscribe to the remote agents"))?,
            );
        }
        let t = tx.clone();
        let r = run.clone();
        subs.push(
            session
                .liveliness()
                .declare_subscriber(link::agent_tokens(&run))
                .history(true)
                .callback(move |s| {
                    if let Some((agent, tail)) = link::agent_key(&r, s.key_expr().as_str()) {
                        let link = match tail.strip_prefix("link") {
                            Some("") => None,
                            Some(rest) => match rest.strip_prefix('/') {
                                Some(zid) if !zid.contains('/') => Some(zid.to_string()),
                                _ => return,
                            },
                            None => return,
                        };
                        let _ = t.send(Up::Token {
                            agent,
                            alive: s.kind() == SampleKind::Put,
                            link,
                        });
                    }
                })
                .wait()
                .map_err(zerr("failed to watch the remote agents"))?,
        );
        drop(tx);
        let ground_token = session
            .liveliness()
            .declare_token(link::ground_token(&run))
            .wait()
            .map_err(zerr("failed to declare the ground station's token"))?;
        let stop = Arc::new(AtomicBool::new(false));
        // Set by the down thread as it relays STOP: from then on no claim is granted.
        let stop_relayed = Arc::new(AtomicBool::new(false));
        let last_control: LastControl = Arc::new(Mutex::new((0, 0)));
        let (events_tx, events) = mpsc::channel();

        // The up thread opens its ports before the launcher goes on: a port that
        // cannot be opened fails the launch at once.
        let (ready_tx, ready_rx) = mpsc::channel::<Result<()>>();
        let up = {
            let (run, n, remote) = (run.clone(), spec.n_agents, spec.remote.to_vec());
            let (stop, last) = (Arc::clone(&stop), Arc::clone(&last_control));
            let (dir, grace, relayed) = (spec.latency_dir.clone(), spec.grace, Arc::clone(&spec.relayed));
            let (session, stop_relayed) = (session.clone(), Arc::clone(&stop_relayed));
            std::thread::Builder::new()
                .name("bridge-up".into())
                .spawn(move || {
                    let ends = UpEnds {
                        events: events_tx,
                        ready: ready_tx,
                        grace,
                        latency_dir: dir,
                        relayed,
                        session,
                        stop_relayed,
                    };
                    up_thread(&run, n, &remote, rx, ends, &stop, &last)
                })
                .context("failed to start the bridge")?
        };
        let down = {
            let (run, n) = (run.clone(), spec.n_agents);
            let (stop, last) = (Arc::clone(&stop), Arc::clone(&last_control));
            let (session, stop_relayed) = (session.clone(), Arc::clone(&stop_relayed));
            let (ready_tx, ready_rx2) = mpsc::channel::<Result<()>>();
            let h = std::thread::Builder::new()
                .name("bridge-down".into())
                .spawn(move || down_thread(&run, n, &session, &stop, &stop_relayed, &last, ready_tx))
                .context("failed to start the bridge")?;
            ready_rx2
                .recv()
                .map_err(|_| anyhow!("the bridge's down thread ended before it was ready"))??;
            h
        };
        ready_rx
            .recv()
            .map_err(|_| anyhow!("the bridge's up thread ended before it was ready"))??;
        Ok(Self {
            session,
            stop,
            up: Some(up),
            down: Some(down),
            events,
            _ground_token: ground_token,
            _subs: subs,
        })
    }

    /// After STOP went out: relays it, gives the remote agents up to the grace to
    /// leave, then closes everything. The first error of either thread, if any.
    pub fn finish(mut self) -> Result<()> {
        self.stop.store(true, Ordering::SeqCst);
        let join = |h: Option<JoinHandle<Result<()>>>| -> Result<()> {
            match h {
                Some(h) => h.join().map_err(|_| anyhow!("the bridge panicked"))?,
                None => Ok(()),
            }
        };
        let down = join(self.down.take());
        // The up thread waits (at most the grace) for the remote agents' tokens to go.
        let up = join(self.up.take());
        let _ = self.session.close().wait();
        down.and(up)
    }
}

/// Drops and counts what cannot be relayed; logs the first of each kind.
#[derive(Default)]
struct Dropped {
    counts: std::collections::BTreeMap<&'static str, u64>,
}

impl Dropped {
    fn add(&mut self, kind: &'static str, detail: &str) {
        let n = self.counts.entry(kind).or_insert(0);
        if *n == 0 {
            tracing::warn!(
                "swarmloc launch: bridge dropped {detail} ({kind}; further ones are only counted)"
            );
        }
        *n += 1;
    }
}

/// What the up thread reports to, and how it ends.
struct UpEnds {
    events: Sender<LinkEvent>,
    /// Whether its ports are open.
    ready: Sender<Result<()>>,
    grace: Duration,
    latency_dir: Option<PathBuf>,
    relayed: Arc<RelayedReadies>,
    /// For the links' addresses, the verdicts and the agents' start-port tokens.
    session: zenoh::Session,
    /// Whether STOP went out to the remote agents (the down thread sets it).
    stop_relayed: Arc<AtomicBool>,
}

/// How long the bridge looks for a granted link's start-port token.
const START_PORT_QUERY: Duration = Duration::from_secs(2);

/// Whether the link `zid` that now holds remote agent `i` of `run` declared a
/// start-port token (its agent reports its own start): asked of Zenoh when the link is
/// granted the agent, so the answer does not depend on which of its two tokens reached
/// the bridge first.
fn reports_start(session: &zenoh::Session, run: &str, i: usize, zid: &str) -> Result<bool> {
    let replies = session
        .liveliness()
        .get(link::start_port_token(run, i, zid))
        .timeout(START_PORT_QUERY)
        .wait()
        .map_err(|e| {
            anyhow!(
                "failed to look for a remote agent's start port: {}",
                link::user_message(&e.to_string())
            )
        })?;
    Ok(replies.iter().any(|r| r.result().is_ok()))
}

/// The address the link of session `zid` comes from, as Zenoh gives it, or a clause
/// saying it is not known.
fn address_of(session: &zenoh::Session, zid: &str) -> String {
    session
        .info()
        .links()
        .wait()
        .find(|l| l.zid().to_string() == zid)
        .map_or_else(
            || format!("an unknown address (Zenoh session {zid}, not linked here)"),
            |l| l.dst().to_string(),
        )
}

/// Tells the link of session `zid` what became of its claim on `agent`.
fn tell(session: &zenoh::Session, run: &str, agent: usize, zid: &str, v: &Verdict) -> Result<()> {
    session
        .put(link::verdict_key(run, agent, zid), v.bytes())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| {
            anyhow!(
                "failed to answer a remote agent's link: {}",
                link::user_message(&e.to_string())
            )
        })
}

fn up_thread(
    run: &str,
    n: usize,
    remote: &[usize],
    rx: Receiver<Up>,
    ends: UpEnds,
    stop: &AtomicBool,
    last_control: &LastControl,
) -> Result<()> {
    let UpEnds {
        events,
        ready,
        grace,
        latency_dir,
        relayed,
        session,
        stop_relayed,
    } = ends;
    let opened = (|| -> Result<_> {
        let mut ipc = Ipc::new(run, n, "bridge-up")?;
        let mut samples: Vec<Option<Pub<AgentSample>>> = (0..n).map(|_| None).collect();
        let mut truths: Vec<Option<Pub<Truth>>> = (0..n).map(|_| None).collect();
        for &i in remote {
            samples[i] = Some(ipc.sample_publisher(i)?);
            truths[i] = Some(ipc.truth_publisher(i)?);
        }
        let notifier = ipc.agents_notifier()?;
        let ready = ipc.ready_notifier()?;
        Ok((ipc, samples, truths, notifier, ready))
    })();
    let (mut ipc, samples, truths, notifier, ready_notifier) = match opened {
        Ok(p) => {
            let _ = ready.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    let mut probe = Probe::new(latency_dir.as_deref(), "bridge");
    let mut dropped = Dropped::default();
    let mut bindings = Bindings::default();
    let mut unnamed_warned = false;
    // The start publishers of the remote agents that report their start.
    let mut starts: Vec<Option<Pub<AgentStart>>> = (0..n).map(|_| None).collect();
    let mut stopping_since: Option<Instant> = None;
    // The open tick: that of the last control relayed down (0 before the first).
    let open_tick = || last_control.lock().unwrap_or_else(|p| p.into_inner()).0;
    loop {
        if stop.load(Ordering::SeqCst) {
            let since = *stopping_since.get_or_insert_with(Instant::now);
            if !bindings.any_held() || since.elapsed() >= grace {
                break;
            }
        }
        let m = match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(m) => m,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        match m {
            Up::Token {
                agent,
                alive: up,
                link,
            } => {
                if !remote.contains(&agent) {
                    dropped.add("not a remote agent", &format!("the link token of agent {agent}"));
                    continue;
                }
                let Some(zid) = link else {
                    // An agent that does not name its link (older than this ground
                    // station): it can be neither bound nor told.
                    if up && !unnamed_warned {
                        unnamed_warned = true;
                        tracing::warn!(
                            "swarmloc launch: refused a claim on remote agent {agent} by a token without a link id \
                             (swarmloc/{run}/agent/{agent}/link: an agent of an older swarmloc?); a remote agent \
                             declares agent/{agent}/link/<its Zenoh session id> (docs/wire.md, \"Over Zenoh\")"
                        );
                    }
                    continue;
                };
                let tick = open_tick();
                let actions = if up {
                    let address = address_of(&session, &zid);
                    bindings.claim(agent, Claim { zid, address }, tick)
                } else {
                    bindings.leave(agent, &zid, tick)
                };
                for a in actions {
                    match a {
                        Action::Grant { .. } if stop_relayed.load(Ordering::SeqCst) => {
                            // After STOP no claim is granted: one that waited while
                            // another link held the index (its holder left at STOP)
                            // ends refused; granted now, it took STOP as a normal end.
                        }
                        Action::Grant { agent, zid, address } => {
                            tracing::info!(
                                "swarmloc launch: remote agent {agent} linked from {address} (Zenoh session {zid}) \
                                 at tick {tick}"
                            );
                            if starts[agent].is_none() && reports_start(&session, run, agent, &zid)? {
                                // Before its ready: at START the estimator sees whose
                                // start to wait for from the start services' publishers.
                                starts[agent] = Some(ipc.start_publisher(agent)?);
                            }
                            tell(&session, run, agent, &zid, &Verdict::Granted)?;
                            relayed.add(agent);
                            ready_notifier
                                .notify_with_custom_event_id(EventId::new(wire::ready_id::AGENT_BASE + agent))
                                .ix("failed to relay a remote agent's ready event")?;
                            let _ = events.send(LinkEvent::Joined(agent));
                        }
                        Action::Regrant { agent, zid } => {
                            tell(&session, run, agent, &zid, &Verdict::Granted)?;
                        }
                        Action::Refuse { refused, line } => {
                            tracing::warn!("swarmloc launch: {line}");
                            tell(&session, run, agent, &refused.zid, &Verdict::Refused(line))?;
                            let _ = events.send(LinkEvent::Refused(refused));
                        }
                        Action::Release { agent, .. } => {
                            let _ = events.send(LinkEvent::Left(agent));
                        }
                    }
                }
            }
            Up::Payload {
                agent,
                tail,
                bytes,
                link,
            } => {
                let (Some(Some(sample_pub)), Some(Some(truth_pub))) = (samples.get(agent), truths.get(agent))
                else {
                    dropped.add(
                        "not a remote agent",
                        &format!("a message on swarmloc/{run}/agent/{agent}/{tail}"),
                    );
                    continue;
                };
                let holder = bindings.holder(agent);
                if holder.is_none_or(|h| Some(&h.zid) != link.as_ref()) {
                    let from =
                        link.map_or_else(|| "no link id".to_string(), |z| format!("Zenoh session {z}"));
                    let held = holder.map_or_else(
                        || "no link holds it".to_string(),
                        |h| format!("it is linked from {}", h.address),
                    );
                    dropped.add(
                        "not from the link that holds the agent",
                        &format!("a message on swarmloc/{run}/agent/{agent}/{tail} from {from} ({held})"),
                    );
                    continue;
                }
                match tail.as_str() {
                    "sample" => match link::decode::<AgentSample>("a sample", &bytes) {
                        Ok(s) => {
                            let (tick, sent_ns) = *last_control.lock().unwrap_or_else(|p| p.into_inner());
                            if s.tick == tick && sent_ns > 0 {
                                probe.hop("remote_round_trip", sent_ns);
                            }
                            sample_pub.send_copy(s).ix("failed to relay a sample")?;
                            notifier.notify().ix("failed to notify")?;
                        }
                        Err(e) => dropped.add("wrong size", &format!("{e} from agent {agent}")),
                    },
                    "truth" => match link::decode::<Truth>("a true pose", &bytes) {
                        Ok(t) => {
                            truth_pub.send_copy(t).ix("failed to relay a true pose")?;
                        }
                        Err(e) => dropped.add("wrong size", &format!("{e} from agent {agent}")),
                    },
                    // The estimator and the recorder validate the start.
                    "start" => match (&starts[agent], link::decode::<AgentStart>("a start", &bytes)) {
                        (Some(p), Ok(s)) => {
                            p.send_copy(s).ix("failed to relay a start")?;
                        }
                        (None, _) => dropped.add(
                            "no start port",
                            &format!("a start of agent {agent}, which declared no start-port token"),
                        ),
                        (_, Err(e)) => dropped.add("wrong size", &format!("{e} from agent {agent}")),
                    },
                    _ => {}
                }
            }
        }
    }
    for (kind, n) in &dropped.counts {
        tracing::warn!("swarmloc launch: the bridge dropped {n} message(s): {kind}");
    }
    probe.write()
}

fn down_thread(
    run: &str,
    n: usize,
    session: &zenoh::Session,
    stop: &AtomicBool,
    stop_relayed: &AtomicBool,
    last_control: &LastControl,
    ready: Sender<Result<()>>,
) -> Result<()> {
    let opened = (|| -> Result<_> {
        let mut ipc = Ipc::new(run, n, "bridge-down")?;
        let control_sub = ipc.control_subscriber(CONTROL_BUFFER)?;
        let control_listener = ipc.control_listener()?;
        let life = ipc.lifecycle_listener()?;
        let control_pub = link::publisher(session, names::control(run))?;
        let life_pub = link::publisher(session, names::lifecycle(run))?;
        Ok((ipc, control_sub, control_listener, life, control_pub, life_pub))
    })();
    let (_ipc, control_sub, control_listener, life, control_pub, life_pub) = match opened {
        Ok(p) => {
            let _ = ready.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    let waitset = lifecycle::waitset()?;
    let _guards = lifecycle::attach_all(&waitset, &[&life, &control_listener])?;
    let put = |p: &zenoh::pubsub::Publisher<'static>, bytes: &[u8], what: &str| {
        p.put(bytes.to_vec())
            .wait()
            .map_err(|e| anyhow!("failed to relay {what}: {}", link::user_message(&e.to_string())))
    };
    loop {
        // The stop flag comes after STOP was notified: one more look relays it.
        let last = stop.load(Ordering::SeqCst);
        let woke = wait(&waitset, WAKE_PERIOD, false)?;
        drain(&control_listener)?;
        while let Some(s) = control_sub.receive().ix("failed to receive a control")? {
            let c = s.payload();
            *last_control.lock().unwrap_or_else(|p| p.into_inner()) = (c.tick, mono_ns());
            put(&control_pub, bytemuck::bytes_of(c), "a control")?;
        }
        for id in drain(&life)? {
            if id == wire::lifecycle::STOP {
                // Before it goes: a holder can leave on STOP only after this.
                stop_relayed.store(true, Ordering::SeqCst);
            }
            put(&life_pub, &link::event_bytes(id), "a lifecycle event")?;
        }
        if last {
            return Ok(());
        }
        if woke == Woke::Terminate {
            // SIGINT/SIGTERM: the launcher stops the swarm and then this thread; until
            // then every wait returns at once.
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}
