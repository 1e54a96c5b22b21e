//! The loop of every agent process, simulated or a shim: per control of tick t, fly
//! the tick with the [`Vehicle`], then publish its true pose and its sample {t, I,
//! applied bank angle, SNR} and notify. A control that skips ticks (a planner behind
//! under `--pace realtime`, a remote agent whose link was down) is preceded by steps
//! that hold the last command, so the true world still moves one step per tick; those
//! steps publish their true poses but no samples (the estimator has closed them).

use crate::args::InputError;
use crate::runtime::agent::mavlink::{MavlinkArgs, MavlinkConfig};
use crate::runtime::config::RoleConfig;
use crate::runtime::ipc::{Ipc, IxContext, Pub, Sub};
use crate::runtime::latency::{Probe, mono_ns};
use crate::runtime::lifecycle::{self, AdaptiveWait, Ending, Lifecycle, WAKE_PERIOD, Watch, Woke, drain};
use crate::runtime::options::RoleArgs;
use crate::runtime::remote::options::RemoteAgentArgs;
use crate::runtime::role::Role;
use anyhow::{Result, bail};
use clap::Args;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::ipc;
use std::time::{Duration, Instant};
use swarmloc_common::Scenario;
use swarmloc_common::wire::{self, AgentSample, AgentStart, Control, Truth};

#[derive(Debug, Clone, Args)]
pub struct AgentArgs {
    /// This agent's index (0-based).
    #[arg(long)]
    pub id: usize,
    /// Speak for the agent through a driver instead of simulating it (see
    /// `runtime::agent::stdio`).
    #[arg(long, value_enum)]
    pub shim: Option<ShimKind>,
    #[command(flatten)]
    pub role: RoleArgs,
    /// With `--connect`: fly from another host, over Zenoh to the ground station.
    #[command(flatten)]
    pub link: RemoteAgentArgs,
    /// With `--shim mavlink`: the autopilot's link.
    #[command(flatten)]
    pub mavlink: MavlinkArgs,
}

/// How a remote agent reaches its ground station, checked.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    endpoint: String,
    zenoh_config: Option<std::path::PathBuf>,
    timeout: std::time::Duration,
}

impl LinkConfig {
    /// The ground station's endpoint (`--connect`).
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }
    pub fn zenoh_config(&self) -> Option<&std::path::Path> {
        self.zenoh_config.as_deref()
    }
    /// How long the agent waits for its ground station (`--link-timeout-s`).
    pub fn timeout(&self) -> std::time::Duration {
        self.timeout
    }
}

/// An agent process's configuration, checked: its role's, its index, and what flies
/// it over which link.
#[derive(Debug, Clone)]
pub struct AgentConfig {
    role: RoleConfig,
    id: usize,
    shim: Option<ShimKind>,
    link: Option<LinkConfig>,
    mavlink: Option<MavlinkConfig>,
}

impl AgentConfig {
    /// `swarmloc agent`'s command line, checked.
    pub fn from_args(args: &AgentArgs) -> Result<Self> {
        let link = match &args.link.connect {
            None => None,
            Some(endpoint) => {
                crate::features::require(
                    crate::features::remote(),
                    "remote",
                    "`agent --connect` (a remote agent over Zenoh)",
                )?;
                let s = args.link.link_timeout_s;
                if !(s.is_finite() && s > 0.0) {
                    return Err(InputError(format!(
                        "`--link-timeout-s` must be a finite number > 0, got {s}"
                    ))
                    .into());
                }
                Some(LinkConfig {
                    endpoint: endpoint.clone(),
                    zenoh_config: args.link.zenoh_config.clone(),
                    timeout: std::time::Duration::from_secs_f64(s),
                })
            }
        };
        let role = RoleConfig::from_args(&args.role)?;
        let n_v = role.scenario().n_agents();
        let i = args.id;
        if i >= n_v {
            return Err(InputError(format!("`--id` must be < {n_v} agents, got {i}")).into());
        }
        // Over `--connect` too, a vehicle's fix goes to the estimator as its start
        // (the Zenoh link carries it, `runtime::agent::remote`).
        let mavlink = MavlinkConfig::from_args(&args.mavlink)?;
        match (args.shim, &mavlink) {
            (Some(ShimKind::Mavlink), None) => {
                return Err(InputError(
                    "`--shim mavlink` needs `--mavlink ADDR` (the vehicle's address)".into(),
                )
                .into());
            }
            (Some(ShimKind::Mavlink), Some(_)) => crate::features::require(
                crate::features::mavlink(),
                "mavlink",
                "`agent --shim mavlink` (a vehicle over MAVLink)",
            )?,
            (_, Some(_)) => {
                return Err(InputError(
                    "`--mavlink` is the address of `--shim mavlink`: add `--shim mavlink`".into(),
                )
                .into());
            }
            (_, None) => {}
        }
        Ok(Self {
            role,
            id: i,
            shim: args.shim,
            link,
            mavlink,
        })
    }

    pub fn role(&self) -> &RoleConfig {
        &self.role
    }
    pub fn scenario(&self) -> &Scenario {
        self.role.scenario()
    }
    /// This agent's index.
    pub fn id(&self) -> usize {
        self.id
    }
    /// `agent-<i>`: its node name and how its messages name it.
    pub fn name(&self) -> String {
        Role::Agent(self.id).to_string()
    }
    pub fn shim(&self) -> Option<ShimKind> {
        self.shim
    }
    /// The Zenoh link of a remote agent (`--connect`).
    pub fn link(&self) -> Option<&LinkConfig> {
        self.link.as_ref()
    }
    /// The autopilot's link (`--shim mavlink`).
    pub fn mavlink(&self) -> Option<&MavlinkConfig> {
        self.mavlink.as_ref()
    }
    /// Whether this agent reports its own start (a MAVLink vehicle's fix at tick 0,
    /// docs/wire.md "The start message") instead of flying from the scenario's.
    pub fn reports_start(&self) -> bool {
        self.mavlink.as_ref().is_some_and(MavlinkConfig::reports_start)
    }
}

/// What every agent process opens, simulated or a shim: the same ports with the same
/// sizes, so the estimator cannot tell them apart.
pub struct AgentPorts {
    pub scenario: Scenario,
    pub i: usize,
    pub name: String,
    /// Keeps the node alive as long as its ports.
    pub _ipc: Ipc,
    pub life: Lifecycle,
    pub control_sub: Sub<Control>,
    pub control_listener: Listener<ipc::Service>,
    pub sample_pub: Pub<AgentSample>,
    pub truth_pub: Pub<Truth>,
    /// With [`AgentConfig::reports_start`]: its start's publisher, open before the
    /// ready, so the estimator knows at START to wait for it.
    pub start_pub: Option<Pub<AgentStart>>,
    pub notifier: Notifier<ipc::Service>,
}

impl AgentPorts {
    pub fn open(cfg: &AgentConfig) -> Result<Self> {
        cfg.role().pin()?;
        let scenario = cfg.scenario().clone();
        let name = cfg.name();
        let n_v = scenario.n_agents();
        let i = cfg.id();
        let mut ipc = Ipc::new(cfg.role().run_id().as_str(), n_v, &name)?;
        let life = Lifecycle::new(&mut ipc)?;
        let control_sub = ipc.control_subscriber(4)?;
        let control_listener = ipc.control_listener()?;
        let sample_pub = ipc.sample_publisher(i)?;
        let truth_pub = ipc.truth_publisher(i)?;
        let start_pub = if cfg.reports_start() {
            Some(ipc.start_publisher(i)?)
        } else {
            None
        };
        let notifier = ipc.agents_notifier()?;
        Ok(Self {
            scenario,
            i,
            name,
            _ipc: ipc,
            life,
            control_sub,
            control_listener,
            sample_pub,
            truth_pub,
            start_pub,
            notifier,
        })
    }
}

/// Which driver speaks for an agent instead of the simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ShimKind {
    /// JSON lines on stdin/stdout.
    Stdio,
    /// An autopilot over MAVLink (`--mavlink ADDR`; the `mavlink` feature).
    Mavlink,
}

/// What a vehicle did in one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The bank angle applied during the tick (rad).
    pub applied_bank_rad: f64,
    /// The SNR measured at the pose reached at the end of the tick.
    pub snr: f64,
    /// The true pose then (x, y, ψ), or `None` when unknown.
    pub true_pose: Option<[f64; 3]>,
}

/// What flies agent i: the simulation, or a driver speaking for a vehicle.
pub trait Vehicle {
    /// The true pose before any command (x, y, ψ), or `None` when unknown.
    fn start(&mut self) -> Result<Option<[f64; 3]>>;
    /// Flies `tick` with the commanded `bank`.
    fn step(&mut self, tick: u32, bank: f64) -> Result<Step>;
    /// Whether a process started into a running swarm joins at the first control it
    /// sees (a restarted driver), rather than flying from tick 0.
    fn joins_running_swarms(&self) -> bool;
}

/// What carries an agent's messages: the run's iceoryx2 ports on this host
/// ([`LocalLink`]), or a Zenoh link to a ground station on another
/// (`runtime::agent::remote`). The loop in [`fly_over`] is the same for both.
pub trait AgentLink {
    /// Says "my ports exist" (ready id 2 + i).
    fn announce(&mut self) -> Result<()>;
    /// Blocks until something may have arrived, at most [`WAKE_PERIOD`] (not at all
    /// with `spin`).
    fn wait(&mut self, spin: bool) -> Result<Woke>;
    /// Reads the lifecycle events that came, and checks that the swarm is still there.
    fn poll(&mut self) -> Result<()>;
    /// Whether START came.
    fn started(&self) -> bool;
    /// Whether STOP came.
    fn stopped(&self) -> bool;
    /// Whether RESEND came since the last call.
    fn take_resend(&mut self) -> bool;
    /// The next control that came, if any.
    fn receive_control(&mut self) -> Result<Option<Control>>;
    fn publish_truth(&mut self, t: Truth) -> Result<()>;
    fn publish_sample(&mut self, s: AgentSample) -> Result<()>;
    /// Sends this agent's start (before its tick-0 true pose), once.
    fn publish_start(&mut self, _s: AgentStart) -> Result<()> {
        bail!("this link carries no start message")
    }
    /// Wakes the estimator after samples or a true pose went out.
    fn notify(&mut self) -> Result<()>;
}

/// The run's iceoryx2 ports on this host, with the waitset over their listeners.
pub struct LocalLink<'a> {
    ports: &'a AgentPorts,
    waitset: &'a iceoryx2::waitset::WaitSet<ipc::Service>,
    /// Blocks, spins or first spins then blocks (`--adaptive-wait`), as the options say.
    waiter: AdaptiveWait,
    /// The watch for a control the estimator announced (`estimator::herald`).
    watch: Watch,
}

/// The longest an agent watches for an announced control: the announcement comes
/// `herald::LEAD` (50 µs) before the control is due.
pub const CONTROL_WATCH_MAX: Duration = Duration::from_micros(200);

impl AgentLink for LocalLink<'_> {
    fn announce(&mut self) -> Result<()> {
        self.ports.life.announce(Role::Agent(self.ports.i).ready_id())
    }
    fn wait(&mut self, _spin: bool) -> Result<Woke> {
        // The waiter was made with the options' spin.
        self.waiter.wait(self.waitset, WAKE_PERIOD)
    }
    fn poll(&mut self) -> Result<()> {
        self.ports.life.poll()
    }
    fn started(&self) -> bool {
        self.ports.life.started()
    }
    fn stopped(&self) -> bool {
        self.ports.life.stopped()
    }
    fn take_resend(&mut self) -> bool {
        self.ports.life.take_resend()
    }
    fn receive_control(&mut self) -> Result<Option<Control>> {
        // Woken by the control event: drain it, then read what came; after an
        // announcement, watch for the control first.
        let sub = &self.ports.control_sub;
        self.watch.after_wake(
            &drain(&self.ports.control_listener)?,
            wire::control_event::COMING,
            || sub.has_samples().ix("failed to look for controls"),
        )?;
        let c = sub
            .receive()
            .ix("failed to receive a control")?
            .map(|s| *s.payload());
        if c.is_some() {
            self.watch.came(Instant::now());
        }
        Ok(c)
    }
    fn publish_truth(&mut self, t: Truth) -> Result<()> {
        self.ports
            .truth_pub
            .send_copy(t)
            .ix("failed to publish the true pose")?;
        Ok(())
    }
    fn publish_sample(&mut self, s: AgentSample) -> Result<()> {
        self.ports
            .sample_pub
            .send_copy(s)
            .ix("failed to publish the sample")?;
        Ok(())
    }
    fn publish_start(&mut self, s: AgentStart) -> Result<()> {
        let Some(p) = &self.ports.start_pub else {
            bail!("this agent opened no start port")
        };
        p.send_copy(s).ix("failed to publish the start")?;
        Ok(())
    }
    fn notify(&mut self) -> Result<()> {
        let id = iceoryx2::prelude::EventId::new(crate::runtime::ipc::sample_event_id(self.ports.i));
        self.ports
            .notifier
            .notify_with_custom_event_id(id)
            .ix("failed to notify")?;
        Ok(())
    }
}

/// The agent's loop over the run's iceoryx2 ports on this host.
pub fn fly(cfg: &AgentConfig, ports: AgentPorts, vehicle: &mut dyn Vehicle) -> Result<()> {
    let waitset = lifecycle::waitset()?;
    let _guards = lifecycle::attach_all(&waitset, &[&ports.life.listener, &ports.control_listener])?;
    let mut link = LocalLink {
        ports: &ports,
        waitset: &waitset,
        waiter: AdaptiveWait::new(cfg.role().swarm().adaptive_wait(), cfg.role().swarm().spin()),
        watch: Watch::new(CONTROL_WATCH_MAX),
    };
    fly_over(cfg, &mut link, vehicle)
}

/// The agent's loop, the same for every vehicle and every link: per control of tick
/// t, fly it and publish the true pose and the sample of t, then notify.
pub fn fly_over(cfg: &AgentConfig, link: &mut dyn AgentLink, vehicle: &mut dyn Vehicle) -> Result<()> {
    let spin = cfg.role().swarm().spin();
    let name = cfg.name();
    link.announce()?;
    let mut flight = Flight {
        cfg,
        probe: Probe::new(cfg.role().latency_dir(), &name),
        name,
        link,
        vehicle,
        tick: 0,
        held: 0.0,
        last_sample: None,
        prior_sent: false,
    };
    let ending = loop {
        if flight.link.wait(spin)? == Woke::Terminate {
            break Ending::Terminated;
        }
        flight.link.poll()?;
        if flight.link.stopped() {
            break Ending::Stopped;
        }
        if flight.link.started() && !flight.prior_sent {
            flight.start()?;
        }
        if flight.link.take_resend()
            && let Some(s) = flight.last_sample
        {
            flight.link.publish_sample(AgentSample {
                stamp_ns: mono_ns(),
                ..s
            })?;
            flight.link.notify()?;
        }
        while let Some(c) = flight.link.receive_control()? {
            flight.control(&c)?;
        }
    };
    let tick = flight.tick;
    lifecycle::finish(&flight.name, ending, tick, &flight.probe, ("tick", tick), &[])
}

/// One agent's flight: the vehicle, the link it reports over, and where it is.
struct Flight<'a> {
    cfg: &'a AgentConfig,
    /// `agent-<i>`, as its messages name it.
    name: String,
    link: &'a mut dyn AgentLink,
    vehicle: &'a mut dyn Vehicle,
    /// The last tick flown.
    tick: u32,
    /// The bank angle commanded last (0 before the first control).
    held: f64,
    /// The sample of the last tick flown: sent again when a restarted estimator joins.
    last_sample: Option<AgentSample>,
    /// Whether the true pose of tick 0 is out.
    prior_sent: bool,
    probe: Probe,
}

impl Flight<'_> {
    /// The true pose of `tick`, if the vehicle knows it.
    fn truth(&self, tick: u32, pose: Option<[f64; 3]>) -> Truth {
        match pose {
            Some(p) => Truth::new(tick, self.cfg.id(), p, mono_ns()),
            None => Truth::unknown(tick, self.cfg.id(), mono_ns()),
        }
    }

    /// At START: the start (for an agent that reports its own) and the true pose of
    /// tick 0.
    fn start(&mut self) -> Result<()> {
        let pose = self.vehicle.start()?;
        if self.cfg.reports_start() {
            // The last fix before the swarm goes GPS-denied: this agent's prior (the
            // estimator waits for it before tick 0).
            let Some(p) = pose else {
                bail!(
                    "{}: the vehicle gave no position fix at the start, so there is no start to report \
                     (`--mavlink-start scenario` flies from the scenario's start)",
                    self.name
                );
            };
            self.link
                .publish_start(AgentStart::new(self.cfg.id(), p, mono_ns()))?;
        }
        let truth = self.truth(0, pose);
        self.link.publish_truth(truth)?;
        self.link.notify()?;
        self.prior_sent = true;
        Ok(())
    }

    /// A control came: checked, then flown.
    fn control(&mut self, c: &Control) -> Result<()> {
        let (name, scenario) = (&self.name, self.cfg.scenario());
        self.probe.hop("control", c.stamp_ns);
        if self.tick > 0 && c.tick == self.tick {
            // The control just flown, again: a restarted planner replanned the belief
            // it was given. Nothing to do.
            return Ok(());
        }
        if let Err(e) = c.validate(self.tick + 1, scenario.n_agents()) {
            tracing::warn!("{name}: rejected a control: {e}");
            return Ok(());
        }
        if c.tick > scenario.ticks() {
            tracing::warn!(
                "{name}: rejected a control for tick {} (the last is {})",
                c.tick,
                scenario.ticks()
            );
            return Ok(());
        }
        let i = self.cfg.id();
        if !self.prior_sent && !self.link.started() && c.tick > 1 && self.vehicle.joins_running_swarms() {
            // No start seen and a control past tick 1: this process was (re)started
            // into a running swarm. It joins at this tick; the ticks before are the
            // estimator's missing samples, not this vehicle's.
            tracing::info!("{name}: joining the running swarm at tick {}", c.tick);
            self.tick = c.tick - 1;
            self.held = c.bank_rad[i];
            self.prior_sent = true;
        }
        if !self.prior_sent {
            // The launcher notifies one process after another: the start can reach
            // this agent after the first control, which implies it. (Not for an agent
            // that reports its start: the estimator waits for that start before its
            // prior, so no control comes before START.)
            let pose = self.vehicle.start()?;
            let truth = self.truth(0, pose);
            self.link.publish_truth(truth)?;
            self.prior_sent = true;
        }
        self.fly_to(c)?;
        self.link.notify()
    }

    /// Flies up to the tick of control `c`. Ticks the planner skipped (it fell behind
    /// under `--pace realtime`), or that this agent missed (a link that was down, a
    /// restart), are flown with the command held from before, one step per tick, each
    /// with its true pose. Only the control's own tick gets a sample: the control of t
    /// means the estimator closed t − 1, so a sample of an earlier tick could only be
    /// rejected (`past_tick`). The agent starts again at the current tick.
    fn fly_to(&mut self, c: &Control) -> Result<()> {
        let i = self.cfg.id();
        while self.tick < c.tick {
            let bank = if self.tick + 1 == c.tick {
                c.bank_rad[i]
            } else {
                self.held
            };
            let step = self.vehicle.step(self.tick + 1, bank)?;
            self.tick += 1;
            self.held = bank;
            let truth = self.truth(self.tick, step.true_pose);
            self.link.publish_truth(truth)?;
            if self.tick == c.tick {
                let s = AgentSample::new(self.tick, i, step.applied_bank_rad, step.snr, mono_ns());
                self.link.publish_sample(s)?;
                self.last_sample = Some(s);
            }
        }
        Ok(())
    }
}
