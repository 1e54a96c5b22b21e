//! `swarmloc agent --id I --connect ENDPOINT`: agent I on another host, linked to the
//! ground station over Zenoh instead of the run's iceoryx2 ports. It flies the same
//! loop ([`fly_over`]) with the same vehicle (simulated, or `--shim stdio`); only the
//! link differs. Nothing here touches shared memory.
//!
//! It subscribes to the run's `control` and `lifecycle` keys and publishes its
//! `agent/<i>/sample` and `agent/<i>/truth` (the wire bytes, `runtime::remote::link`,
//! each with its link id attached); its liveliness token `agent/<i>/link/<zid>` claims
//! index i for its link, and once the ground station grants the claim (on
//! `agent/<i>/link/<zid>/verdict`) it is its ready event. A claim on an index that
//! another live link holds is refused: the agent says the ground station's one line at
//! once, flies nothing (it ignores START and the controls), and ends with that line
//! (exit 1) after `--link-timeout-s`, or at STOP, unless the holder's link closes
//! first and the ground station grants the index to it. An agent that reports its own
//! start (a MAVLink vehicle's fix) declares `agent/<i>/start-port/<zid>` before its
//! link token and, granted, puts its start on `agent/<i>/start` with its link id
//! attached. It waits for the ground
//! station's token at most `--link-timeout-s`, at the start and after a lost link
//! (Zenoh reconnects by itself and the agent claims again; the ground station then
//! counts the agent as rejoined), and ends on STOP like every agent.

use crate::runtime::agent::flight::{AgentConfig, AgentLink, LinkConfig, Vehicle, fly_over};
use crate::runtime::lifecycle::{WAKE_PERIOD, Woke};
use crate::runtime::remote::link::{self, End, Verdict};
use anyhow::{Result, anyhow, bail};
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::Instant;
use swarmloc_common::wire::{AgentSample, AgentStart, Control, Truth, lifecycle, names};
use zenoh::Wait;
use zenoh::sample::SampleKind;

/// How often an agent without its ground station probes the endpoint.
const PROBE_PERIOD: std::time::Duration = std::time::Duration::from_millis(500);

/// The swarm's messages that came before the ground station answered this link's
/// claim: START, RESEND, and the newest control (an older one is of a tick the
/// estimator has closed, the control of t meaning t − 1 is closed: answered, it could
/// only be a `past_tick`).
#[derive(Default)]
struct Pending {
    start: bool,
    resend: bool,
    control: Option<Box<Control>>,
}

/// What the ground station sent, in arrival order.
enum Down {
    Control(Box<Control>),
    Event(usize),
    /// The ground station's token appeared (true) or went (false).
    Ground(bool),
    /// What the ground station said about this link's claim (or what was wrong with it).
    Verdict(Result<Verdict, String>),
}

/// The agent's end of the Zenoh link.
struct ZenohLink {
    name: String,
    agent: usize,
    endpoint: String,
    session: zenoh::Session,
    /// This link's id (its session's ZID), attached to every message.
    link_id: Vec<u8>,
    token_key: String,
    token: Option<zenoh::liveliness::LivelinessToken>,
    /// With a start to report: its token's key, the token, and the publisher.
    start_port: Option<(String, zenoh::pubsub::Publisher<'static>)>,
    start_token: Option<zenoh::liveliness::LivelinessToken>,
    rx: Receiver<Down>,
    controls: VecDeque<Control>,
    sample_pub: zenoh::pubsub::Publisher<'static>,
    truth_pub: zenoh::pubsub::Publisher<'static>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    started: bool,
    stopped: bool,
    resend: bool,
    /// Whether the ground station granted this link the agent's index (and it has not
    /// been lost since): only then does the agent fly and publish.
    granted: bool,
    /// The ground station's line refusing the claim, and when it first came.
    refused: Option<(String, Instant)>,
    /// Since when the ground station is there without having answered the claim.
    unanswered_since: Option<Instant>,
    /// The swarm's messages that came before the answer.
    pending: Pending,
    /// Whether the ground station's token is there, and since when it is not.
    ground: bool,
    ground_gone_since: Instant,
    /// Whether the ground station's token was ever there: once it was, a ground
    /// station that nothing listens for any more is gone, not late.
    linked_once: bool,
    /// While the token is not there: when the endpoint is probed next, and what the
    /// last probe found (`link::reach`).
    next_probe: Instant,
    reach: Option<link::Reach>,
    timeout: std::time::Duration,
    terminate: Arc<AtomicBool>,
}

impl ZenohLink {
    fn open(cfg: &AgentConfig, lc: &LinkConfig) -> Result<Self> {
        let run = cfg.role().run_id().as_str();
        let i = cfg.id();
        let name = &cfg.name();
        let endpoint = lc.endpoint();
        let timeout = lc.timeout();
        let config = link::config(lc.zenoh_config(), End::Connect(endpoint))?;
        let session = link::open(config, End::Connect(endpoint))?;
        let (tx, rx) = mpsc::channel();
        let zerr = |what: &str| {
            let what = what.to_string();
            move |e: zenoh::Error| anyhow!("{what}: {}", link::user_message(&e.to_string()))
        };
        let who = name.to_string();
        let t = tx.clone();
        let control = session
            .declare_subscriber(names::control(run))
            .callback(
                move |s| match link::decode::<Control>("a control", &s.payload().to_bytes()) {
                    Ok(c) => {
                        let _ = t.send(Down::Control(Box::new(c)));
                    }
                    Err(e) => tracing::warn!("{who}: rejected {e}"),
                },
            )
            .wait()
            .map_err(zerr("failed to subscribe to the controls"))?;
        let who = name.to_string();
        let t = tx.clone();
        let life = session
            .declare_subscriber(names::lifecycle(run))
            .callback(move |s| match link::event_id(&s.payload().to_bytes()) {
                Some(id) => {
                    let _ = t.send(Down::Event(id));
                }
                None => tracing::warn!("{who}: rejected a lifecycle event that is not 8 bytes"),
            })
            .wait()
            .map_err(zerr("failed to subscribe to the lifecycle"))?;
        let link_id = link::link_id(&session);
        // Before the token: the verdict's subscription reaches the ground station first.
        let t = tx.clone();
        let verdict = session
            .declare_subscriber(link::verdict_key(run, i, &link_id))
            .callback(move |s| {
                let _ = t.send(Down::Verdict(Verdict::parse(&s.payload().to_bytes())));
            })
            .wait()
            .map_err(zerr("failed to subscribe to the ground station's verdict"))?;
        let t = tx;
        let ground = session
            .liveliness()
            .declare_subscriber(link::ground_token(run))
            .history(true)
            .callback(move |s| {
                let _ = t.send(Down::Ground(s.kind() == SampleKind::Put));
            })
            .wait()
            .map_err(zerr("failed to watch the ground station"))?;
        let sample_pub = link::publisher(&session, names::sample(run, i))?;
        let truth_pub = link::publisher(&session, names::truth(run, i))?;
        let start_port = if cfg.reports_start() {
            Some((
                link::start_port_token(run, i, &link_id),
                link::publisher(&session, names::start(run, i))?,
            ))
        } else {
            None
        };
        let terminate = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&terminate);
        // SIGINT (and SIGTERM where ctrlc handles it) end the loop cleanly.
        let _ = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst));
        tracing::info!("{name}: linking to the ground station at {endpoint}");
        Ok(Self {
            name: name.to_string(),
            agent: i,
            endpoint: endpoint.to_string(),
            token_key: link::agent_token(run, i, &link_id),
            link_id: link::attachment(&link_id),
            token: None,
            start_port,
            start_token: None,
            rx,
            controls: VecDeque::new(),
            sample_pub,
            truth_pub,
            _subs: vec![control, life, verdict, ground],
            session,
            started: false,
            stopped: false,
            resend: false,
            granted: false,
            refused: None,
            unanswered_since: None,
            pending: Pending::default(),
            ground: false,
            ground_gone_since: Instant::now(),
            linked_once: false,
            next_probe: Instant::now(),
            reach: None,
            timeout,
            terminate,
        })
    }

    fn take(&mut self, m: Down) {
        match m {
            // Until the ground station grants this link the index, the swarm's
            // messages are not for it: refused, it flies nothing (granted later, it
            // joins the running swarm as a restarted agent does). Before any answer
            // they are kept ([`Pending`]) and taken once granted: the answer and the
            // first messages come on different keys, and a binding that runs each
            // subscription's callbacks in a thread of its own (Python's) can hand them
            // over in another order than they came.
            Down::Control(_) | Down::Event(lifecycle::START | lifecycle::RESEND) if !self.granted => {
                if self.refused.is_none() {
                    match m {
                        Down::Control(c) => self.pending.control = Some(c),
                        Down::Event(lifecycle::START) => self.pending.start = true,
                        _ => self.pending.resend = true,
                    }
                }
            }
            Down::Control(c) => self.controls.push_back(*c),
            Down::Event(lifecycle::START) => self.started = true,
            Down::Event(lifecycle::STOP) => self.stopped = true,
            Down::Event(lifecycle::RESEND) => self.resend = true,
            Down::Event(lifecycle::REPUBLISH) => {}
            Down::Event(other) => tracing::warn!("{}: ignoring unknown lifecycle event {other}", self.name),
            Down::Verdict(Ok(Verdict::Granted)) => {
                if !self.granted && self.refused.take().is_some() {
                    tracing::info!(
                        "{}: the ground station now takes this link for agent {} (the link holding it closed)",
                        self.name,
                        self.agent
                    );
                }
                self.granted = true;
                self.unanswered_since = None;
                let p = std::mem::take(&mut self.pending);
                self.started |= p.start;
                self.resend |= p.resend;
                self.controls.extend(p.control.map(|c| *c));
            }
            Down::Verdict(Ok(Verdict::Refused(line))) => {
                self.granted = false;
                self.unanswered_since = None;
                self.pending = Pending::default();
                if self.refused.is_none() {
                    tracing::warn!("{}: {line}", self.name);
                    self.refused = Some((line, Instant::now()));
                }
            }
            Down::Verdict(Err(e)) => tracing::warn!("{}: rejected {e}", self.name),
            Down::Ground(up) => {
                if up != self.ground {
                    if up {
                        self.linked_once = true;
                        self.reach = None;
                        tracing::info!("{}: linked to the ground station at {}", self.name, self.endpoint);
                    } else {
                        tracing::warn!("{}: lost the ground station at {}", self.name, self.endpoint);
                        self.ground_gone_since = Instant::now();
                        // The ground station releases the index after the lease; back,
                        // this link claims it again and waits for the answer.
                        self.granted = false;
                    }
                }
                if up && !self.granted && self.refused.is_none() {
                    self.unanswered_since.get_or_insert_with(Instant::now);
                }
                self.ground = up;
            }
        }
    }
}

/// Which of the agent's publishers.
#[derive(Clone, Copy)]
enum Pub {
    Sample,
    Truth,
    Start,
}

impl ZenohLink {
    /// Publishes `bytes` with this link's id attached, once the ground station granted
    /// the link the agent's index (before, or after a lost link until it grants it
    /// again, nothing goes out).
    fn put(&self, which: Pub, bytes: &[u8]) -> Result<()> {
        if !self.granted {
            return Ok(());
        }
        let (p, what) = match which {
            Pub::Sample => (&self.sample_pub, "the sample"),
            Pub::Truth => (&self.truth_pub, "the true pose"),
            Pub::Start => match &self.start_port {
                Some((_, p)) => (p, "the start"),
                None => bail!("this agent declared no start port"),
            },
        };
        p.put(bytes)
            .attachment(self.link_id.clone())
            .wait()
            .map_err(|e| anyhow!("failed to publish {what}: {}", link::user_message(&e.to_string())))
    }
}

impl AgentLink for ZenohLink {
    fn announce(&mut self) -> Result<()> {
        if let Some((key, _)) = &self.start_port {
            // First: the bridge looks for it when it grants this link the agent.
            let token = self
                .session
                .liveliness()
                .declare_token(key.clone())
                .wait()
                .map_err(|e| {
                    anyhow!(
                        "failed to declare the agent's start-port token: {}",
                        link::user_message(&e.to_string())
                    )
                })?;
            self.start_token = Some(token);
        }
        let token = self
            .session
            .liveliness()
            .declare_token(self.token_key.clone())
            .wait()
            .map_err(|e| {
                anyhow!(
                    "failed to declare the agent's liveliness token: {}",
                    link::user_message(&e.to_string())
                )
            })?;
        self.token = Some(token);
        Ok(())
    }

    fn wait(&mut self, spin: bool) -> Result<Woke> {
        if self.terminate.load(Ordering::SeqCst) {
            return Ok(Woke::Terminate);
        }
        let t = if spin {
            std::time::Duration::ZERO
        } else {
            WAKE_PERIOD
        };
        match self.rx.recv_timeout(t) {
            Ok(m) => self.take(m),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => bail!("the Zenoh session closed"),
        }
        while let Ok(m) = self.rx.try_recv() {
            self.take(m);
        }
        Ok(Woke::Look)
    }

    /// Without the ground station's token: probes its endpoint every
    /// [`PROBE_PERIOD`]. A ground station this agent was linked to and that nothing
    /// listens for any more (connection refused) is gone: its launcher ended without
    /// STOP, and the agent ends at once, with an error. Anything else (no route, no
    /// answer: a link outage) is waited for up to `--link-timeout-s`, and the error
    /// then says what the last probe found.
    fn poll(&mut self) -> Result<()> {
        if !self.granted
            && let Some((line, since)) = &self.refused
        {
            if self.stopped {
                bail!("{line} (the run ended with this link refused)");
            }
            if since.elapsed() > self.timeout {
                bail!(
                    "{line} (that link was still there after {} s, `--link-timeout-s`)",
                    self.timeout.as_secs_f64()
                );
            }
        }
        if let Some(since) = self.unanswered_since
            && !self.granted
            && since.elapsed() > self.timeout
        {
            bail!(
                "the ground station at {} did not answer this link's claim on agent {} within {} s \
                 (`--link-timeout-s`; a ground station of an older swarmloc?)",
                self.endpoint,
                self.agent,
                self.timeout.as_secs_f64()
            );
        }
        if self.ground || self.stopped {
            return Ok(());
        }
        if Instant::now() >= self.next_probe {
            let r = link::reach(&self.endpoint);
            self.next_probe = Instant::now() + PROBE_PERIOD;
            if self.linked_once && r == link::Reach::Refused {
                bail!(
                    "the ground station at {} is gone: its link closed and nothing listens there any more \
                     (connection refused); its launcher ended without STOP",
                    self.endpoint
                );
            }
            self.reach = Some(r);
        }
        if self.ground_gone_since.elapsed() > self.timeout {
            // What this end's Zenoh said about its attempts (authentication, TLS) says
            // more than the probe: a listener is there, and why it refused.
            let zenoh_said = (self.reach == Some(link::Reach::Listening))
                .then(|| crate::runtime::remote::refusal::summary(false))
                .flatten();
            let why = match zenoh_said {
                Some(z) => format!(
                    ": a process listens at {} but no Zenoh session opened: {z} (README, \"Troubleshooting a link\")",
                    self.endpoint
                ),
                None => self
                    .reach
                    .as_ref()
                    .map_or_else(String::new, |r| format!(": {}", r.explain(&self.endpoint))),
            };
            bail!(
                "no ground station at {} for {} s (`--link-timeout-s`){why}",
                self.endpoint,
                self.timeout.as_secs_f64()
            );
        }
        Ok(())
    }

    fn started(&self) -> bool {
        self.started
    }

    fn stopped(&self) -> bool {
        self.stopped
    }

    fn take_resend(&mut self) -> bool {
        std::mem::take(&mut self.resend)
    }

    fn receive_control(&mut self) -> Result<Option<Control>> {
        Ok(self.controls.pop_front())
    }

    fn publish_truth(&mut self, t: Truth) -> Result<()> {
        self.put(Pub::Truth, bytemuck::bytes_of(&t))
    }

    fn publish_sample(&mut self, s: AgentSample) -> Result<()> {
        self.put(Pub::Sample, bytemuck::bytes_of(&s))
    }

    fn publish_start(&mut self, s: AgentStart) -> Result<()> {
        self.put(Pub::Start, bytemuck::bytes_of(&s))
    }

    /// The ground station's bridge notifies the estimator for each sample it relays.
    fn notify(&mut self) -> Result<()> {
        Ok(())
    }
}

/// Flies agent `--id` with `vehicle` over the Zenoh link `lc` (`--connect`).
pub fn fly(cfg: &AgentConfig, lc: &LinkConfig, vehicle: &mut dyn Vehicle) -> Result<()> {
    let mut link = ZenohLink::open(cfg, lc)?;
    let r = fly_over(cfg, &mut link, vehicle);
    // Withdraw the token first: the ground station sees the agent leave at once.
    drop(link.token.take());
    drop(link.start_token.take());
    let _ = link.session.close().wait();
    r
}
