//! The multi-process runtime: the process roles (`swarmloc agent|estimator|planner`),
//! each a thin loop around the libraries, and the iceoryx2 plumbing they share. The
//! filter, planner and agent crates never see any of this.
//!
//! Every process opens each service it uses with the same sizes (computed here from
//! the agent count), since iceoryx2 refuses an opener that asks for more than the
//! creator set. The sizes are listed in ARCHITECTURE.md.

pub mod agent;
pub mod estimator;
pub mod planner;
pub mod shim;

use crate::cli::{InputError, ScenarioArgs};
use anyhow::{Result, anyhow};
use clap::{Args, ValueEnum};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::fmt::Debug;
use std::time::Duration;
use swarmloc_common::wire::{self, names};
use swarmloc_common::{Method, Scenario};

/// How a waiting process wakes up at the latest, to notice a dead launcher.
pub const WAKE_PERIOD: Duration = Duration::from_millis(100);

/// What the recorder may fall behind by, in ticks, before the oldest message of a topic
/// it reads is dropped (and the run fails loudly).
pub const RECORDER_BUFFER: usize = 256;

/// The estimator's queue per agent's samples: one per tick is all a well-behaved
/// agent sends; the rest is room for a burst of bad ones (dropped oldest first).
pub const SAMPLE_BUFFER: usize = 16;

/// Whether ticks run as fast as the processes allow or one per dt of wall time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Pace {
    Asap,
    Realtime,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    Proposed,
    PfOnly,
}

impl MethodArg {
    pub fn method(self) -> Method {
        match self {
            MethodArg::Proposed => Method::Proposed,
            MethodArg::PfOnly => Method::PfOnly,
        }
    }
    pub fn name(self) -> &'static str {
        self.method().name()
    }
}

/// How the swarm runs: options `launch` takes and passes on to every process.
#[derive(Debug, Clone, Args)]
pub struct SwarmOptions {
    /// Which filter and planner the swarm runs.
    #[arg(long, value_enum, default_value_t = MethodArg::Proposed)]
    pub method: MethodArg,
    /// `asap`: each tick as soon as the last finished; `realtime`: one tick per dt.
    #[arg(long, value_enum, default_value_t = Pace::Asap)]
    pub pace: Pace,
    /// With `--pace realtime`: wall-clock speed-up (2 = two ticks per dt).
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Poll instead of blocking (burns the cores; for latency experiments).
    #[arg(long)]
    pub spin: bool,
    /// Under `--pace asap`, how long the estimator waits for a tick's samples after
    /// its control (ms); an agent silent that long counts as missing and is not
    /// waited for until it sends again (a lost UAV). Under `--pace realtime` the
    /// deadline is the tick's end.
    #[arg(long, value_name = "MS", default_value_t = 1000.0)]
    pub sample_timeout_ms: f64,
}

impl SwarmOptions {
    /// The same options as command-line arguments, for a child process.
    pub fn to_args(&self) -> Vec<String> {
        let pace = match self.pace {
            Pace::Asap => "asap",
            Pace::Realtime => "realtime",
        };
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
        a
    }
}

/// The options every process role takes (the launcher passes its own through).
#[derive(Debug, Clone, Args)]
pub struct RoleArgs {
    /// The run this process belongs to (letters, digits, `-`).
    #[arg(long)]
    pub run_id: String,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    #[command(flatten)]
    pub swarm: SwarmOptions,
    /// Pin this process to CPU N (latency experiments: processes that take turns in
    /// lockstep hand over faster on one core than by waking an idle one).
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Where to write this process's latency histograms at its end (the launcher's
    /// run directory `latency/`).
    #[arg(long, value_name = "DIR")]
    pub latency_dir: Option<std::path::PathBuf>,
}

impl RoleArgs {
    /// The scenario, checked against what the wire can carry.
    pub fn load(&self) -> Result<Scenario> {
        if !wire::valid_run_id(&self.run_id) {
            return Err(InputError(format!(
                "`--run-id` must be 1 to 40 letters, digits or `-`, got {:?}",
                self.run_id
            ))
            .into());
        }
        let o = &self.swarm;
        if !(o.time_scale.is_finite() && o.time_scale > 0.0) {
            return Err(InputError(format!(
                "`--time-scale` must be a finite number > 0, got {}",
                o.time_scale
            ))
            .into());
        }
        if !(o.sample_timeout_ms.is_finite() && o.sample_timeout_ms > 0.0) {
            return Err(InputError(format!(
                "`--sample-timeout-ms` must be a finite number > 0, got {}",
                o.sample_timeout_ms
            ))
            .into());
        }
        let s = self.scenario.load()?;
        if s.n_agents() > wire::MAX_AGENTS {
            return Err(InputError(format!(
                "the runtime carries at most {} agents, got {}",
                wire::MAX_AGENTS,
                s.n_agents()
            ))
            .into());
        }
        Ok(s)
    }

    /// Whether `--cpu` names a CPU this process may run on (an input error if not).
    pub fn check_cpu(&self) -> Result<()> {
        let Some(cpu) = self.cpu else { return Ok(()) };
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

    /// Applies `--cpu`, if given.
    pub fn pin(&self) -> Result<()> {
        let Some(cpu) = self.cpu else { return Ok(()) };
        self.check_cpu()?;
        let mut set = rustix::thread::CpuSet::new();
        set.set(cpu);
        rustix::thread::sched_setaffinity(None, &set).map_err(|e| anyhow!("failed to pin to CPU {cpu}: {e}"))
    }

    /// The asap sample deadline after a tick's control.
    pub fn sample_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.swarm.sample_timeout_ms / 1e3)
    }

    /// The wall time of one tick under `--pace realtime`.
    pub fn tick_period(&self, scenario: &Scenario) -> Option<Duration> {
        match self.swarm.pace {
            Pace::Asap => None,
            Pace::Realtime => Some(Duration::from_secs_f64(
                scenario.motion.dt_s / self.swarm.time_scale,
            )),
        }
    }
}

/// Turns an iceoryx2 error (any `Debug`) into an `anyhow` error with context.
pub trait IxContext<T> {
    fn ix(self, what: &str) -> Result<T>;
}

impl<T, E: Debug> IxContext<T> for std::result::Result<T, E> {
    fn ix(self, what: &str) -> Result<T> {
        self.map_err(|e| anyhow!("{what}: {e:?}"))
    }
}

/// Nanoseconds of CLOCK_MONOTONIC: the stamp every message carries.
pub fn now_ns() -> u64 {
    crate::latency::mono_ns()
}

/// Keeps iceoryx2 quiet: only errors (no "no config file was loaded" warning).
pub fn quiet_iceoryx2() {
    set_log_level(LogLevel::Error);
}

/// The iceoryx2 configuration of a run: the defaults with the run's own prefix.
pub fn run_config(run_id: &str) -> Result<Config> {
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(wire::iceoryx2_prefix(run_id).as_bytes()).ix("invalid iceoryx2 prefix")?;
    Ok(config)
}

pub type Pub<T> = Publisher<ipc::Service, T, ()>;
pub type Sub<T> = Subscriber<ipc::Service, T, ()>;
pub type BeliefPub = Publisher<ipc::Service, [f64], wire::BeliefHeader>;
pub type BeliefSub = Subscriber<ipc::Service, [f64], wire::BeliefHeader>;

/// One process's connection to a run: its node and the service sizes of the run.
/// (A port keeps its service open, so the service factories are not kept.)
pub struct Ipc {
    pub node: Node<ipc::Service>,
    pub run_id: String,
    pub n_agents: usize,
}

impl Ipc {
    pub fn new(run_id: &str, n_agents: usize, node_name: &str) -> Result<Self> {
        quiet_iceoryx2();
        let config = run_config(run_id)?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(node_name).ix("invalid node name")?)
            .config(&config)
            .create::<ipc::Service>()
            .ix("failed to create the iceoryx2 node")?;
        Ok(Self {
            node,
            run_id: run_id.to_string(),
            n_agents,
        })
    }

    /// Every process of a run: launcher, estimator, planner, agents.
    fn max_nodes(&self) -> usize {
        self.n_agents + 3
    }

    fn service_name(name: &str) -> Result<ServiceName> {
        ServiceName::new(name).ix("invalid service name")
    }

    fn pubsub<T: Debug + ZeroCopySend + 'static>(
        &mut self,
        name: &str,
        max_publishers: usize,
        max_subscribers: usize,
        max_buffer: usize,
    ) -> Result<PubSubFactory<ipc::Service, T, ()>> {
        let f = self
            .node
            .service_builder(&Self::service_name(name)?)
            .publish_subscribe::<T>()
            .max_publishers(max_publishers)
            .max_subscribers(max_subscribers)
            .max_nodes(self.max_nodes())
            .history_size(0)
            .subscriber_max_buffer_size(max_buffer)
            .subscriber_max_borrowed_samples(2)
            .open_or_create()
            .ix(&format!("failed to open the service {name}"))?;
        Ok(f)
    }

    fn event(
        &mut self,
        name: &str,
        max_notifiers: usize,
        max_listeners: usize,
    ) -> Result<EventFactory<ipc::Service>> {
        let f = self
            .node
            .service_builder(&Self::service_name(name)?)
            .event()
            .max_notifiers(max_notifiers)
            .max_listeners(max_listeners)
            .max_nodes(self.max_nodes())
            .event_id_max_value(self.n_agents + wire::ready_id::AGENT_BASE)
            .open_or_create()
            .ix(&format!("failed to open the event service {name}"))?;
        Ok(f)
    }

    fn notifier(
        &mut self,
        name: &str,
        max_notifiers: usize,
        max_listeners: usize,
    ) -> Result<Notifier<ipc::Service>> {
        self.event(name, max_notifiers, max_listeners)?
            .notifier_builder()
            .create()
            .ix(&format!("failed to create a notifier on {name}"))
    }

    fn listener(
        &mut self,
        name: &str,
        max_notifiers: usize,
        max_listeners: usize,
    ) -> Result<Listener<ipc::Service>> {
        self.event(name, max_notifiers, max_listeners)?
            .listener_builder()
            .create()
            .ix(&format!("failed to create a listener on {name}"))
    }

    // One function per service, so every process opens it with the same sizes.

    /// Launcher → every process: start and stop.
    pub fn lifecycle_listener(&mut self) -> Result<Listener<ipc::Service>> {
        let n = self.n_agents + 2;
        self.listener(&names::lifecycle(&self.run_id.clone()), 1, n)
    }
    pub fn lifecycle_notifier(&mut self) -> Result<Notifier<ipc::Service>> {
        let n = self.n_agents + 2;
        self.notifier(&names::lifecycle(&self.run_id.clone()), 1, n)
    }
    /// Every process → launcher: "my ports exist".
    pub fn ready_listener(&mut self) -> Result<Listener<ipc::Service>> {
        let n = self.n_agents + 2;
        self.listener(&names::ready(&self.run_id.clone()), n, 1)
    }
    pub fn ready_notifier(&mut self) -> Result<Notifier<ipc::Service>> {
        let n = self.n_agents + 2;
        self.notifier(&names::ready(&self.run_id.clone()), n, 1)
    }

    /// Subscribers: every agent, the estimator and the recorder (which may fall
    /// [`RECORDER_BUFFER`] ticks behind).
    fn control_service(&mut self) -> Result<PubSubFactory<ipc::Service, wire::Control, ()>> {
        let subs = self.n_agents + 2;
        self.pubsub(&names::control(&self.run_id.clone()), 1, subs, RECORDER_BUFFER)
    }
    pub fn control_publisher(&mut self) -> Result<(Pub<wire::Control>, Notifier<ipc::Service>)> {
        let p = self
            .control_service()?
            .publisher_builder()
            .create()
            .ix("failed to create the control publisher")?;
        let n = self.n_agents + 2;
        Ok((
            p,
            self.notifier(&names::control_event(&self.run_id.clone()), 1, n)?,
        ))
    }
    /// A subscriber to the controls. Only the agents also listen to the control
    /// event ([`Self::control_listener`]): the estimator and the recorder read the
    /// controls when something else wakes them, so a control wakes n processes, not
    /// n + 2, on a machine with fewer cores than processes.
    pub fn control_subscriber(&mut self, buffer: usize) -> Result<Sub<wire::Control>> {
        self.control_service()?
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .ix("failed to create the control subscriber")
    }
    pub fn control_listener(&mut self) -> Result<Listener<ipc::Service>> {
        let n = self.n_agents + 2;
        self.listener(&names::control_event(&self.run_id.clone()), 1, n)
    }

    /// Agent i's samples: subscribed by the estimator only (what the recorder logs
    /// comes from the estimate). Two publishers: the agent, and room for a restarted
    /// agent whose dead predecessor iceoryx2 has not cleaned up yet (or a test's).
    fn sample_service(&mut self, i: usize) -> Result<PubSubFactory<ipc::Service, wire::AgentSample, ()>> {
        self.pubsub(&names::sample(&self.run_id.clone(), i), 2, 1, SAMPLE_BUFFER)
    }
    /// Agent i's true pose: subscribed by the recorder only; publishers as for samples.
    fn truth_service(&mut self, i: usize) -> Result<PubSubFactory<ipc::Service, wire::Truth, ()>> {
        self.pubsub(&names::truth(&self.run_id.clone(), i), 2, 1, RECORDER_BUFFER)
    }
    pub fn sample_publisher(&mut self, i: usize) -> Result<Pub<wire::AgentSample>> {
        self.sample_service(i)?
            .publisher_builder()
            .create()
            .ix("failed to create a sample publisher")
    }
    pub fn sample_subscriber(&mut self, i: usize, buffer: usize) -> Result<Sub<wire::AgentSample>> {
        self.sample_service(i)?
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .ix("failed to create a sample subscriber")
    }
    pub fn truth_publisher(&mut self, i: usize) -> Result<Pub<wire::Truth>> {
        self.truth_service(i)?
            .publisher_builder()
            .create()
            .ix("failed to create a truth publisher")
    }
    pub fn truth_subscriber(&mut self, i: usize) -> Result<Sub<wire::Truth>> {
        self.truth_service(i)?
            .subscriber_builder()
            .create()
            .ix("failed to create a truth subscriber")
    }
    /// The event paired with every agent's sample and truth: agents notify (with
    /// room for as many restarted or test notifiers), the estimator listens.
    pub fn agents_notifier(&mut self) -> Result<Notifier<ipc::Service>> {
        let n = 2 * self.n_agents;
        self.notifier(&names::agents_event(&self.run_id.clone()), n, 1)
    }
    pub fn agents_listener(&mut self) -> Result<Listener<ipc::Service>> {
        let n = 2 * self.n_agents;
        self.listener(&names::agents_event(&self.run_id.clone()), n, 1)
    }

    /// Opens (creating them if need be) every agent's sample service and the agents
    /// event, and keeps them open while the result lives. The launcher does this
    /// before it prints what an external agent must open, so an opener that only
    /// opens (the Python shim) finds them even before the estimator has started.
    pub fn hold_agent_services(&mut self) -> Result<HeldServices> {
        let samples = (0..self.n_agents)
            .map(|i| self.sample_service(i))
            .collect::<Result<_>>()?;
        let n = 2 * self.n_agents;
        let agents_event = self.event(&names::agents_event(&self.run_id.clone()), n, 1)?;
        Ok(HeldServices {
            _samples: samples,
            _agents_event: agents_event,
        })
    }

    /// Estimator → recorder.
    fn estimate_service(&mut self) -> Result<PubSubFactory<ipc::Service, wire::EstimateSummary, ()>> {
        self.pubsub(&names::estimate(&self.run_id.clone()), 1, 1, RECORDER_BUFFER)
    }
    pub fn estimate_publisher(&mut self) -> Result<(Pub<wire::EstimateSummary>, Notifier<ipc::Service>)> {
        let p = self
            .estimate_service()?
            .publisher_builder()
            .create()
            .ix("failed to create the estimate publisher")?;
        Ok((
            p,
            self.notifier(&names::estimate_event(&self.run_id.clone()), 1, 1)?,
        ))
    }
    pub fn estimate_subscriber(&mut self) -> Result<(Sub<wire::EstimateSummary>, Listener<ipc::Service>)> {
        let s = self
            .estimate_service()?
            .subscriber_builder()
            .create()
            .ix("failed to create the estimate subscriber")?;
        Ok((
            s,
            self.listener(&names::estimate_event(&self.run_id.clone()), 1, 1)?,
        ))
    }

    /// Estimator → planner. Sized for its one subscriber: a buffer of 2 (belief t and,
    /// in realtime mode, t+1 while t is still being planned), one borrowed, no history,
    /// one loan: a handful of belief-sized samples in shared memory, not the ~34 the
    /// defaults would allocate.
    fn belief_service(
        &mut self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<
            ipc::Service,
            [f64],
            wire::BeliefHeader,
        >,
    > {
        let name = names::belief(&self.run_id.clone());
        let f = self
            .node
            .service_builder(&Self::service_name(&name)?)
            .publish_subscribe::<[f64]>()
            .user_header::<wire::BeliefHeader>()
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(self.max_nodes())
            .history_size(0)
            .subscriber_max_buffer_size(2)
            .subscriber_max_borrowed_samples(1)
            .open_or_create()
            .ix("failed to open the belief service")?;
        Ok(f)
    }
    pub fn belief_publisher(&mut self, len: usize) -> Result<(BeliefPub, Notifier<ipc::Service>)> {
        let p = self
            .belief_service()?
            .publisher_builder()
            .initial_max_slice_len(len)
            .max_loaned_samples(1)
            .create()
            .ix("failed to create the belief publisher")?;
        Ok((
            p,
            self.notifier(&names::belief_event(&self.run_id.clone()), 1, 1)?,
        ))
    }
    pub fn belief_subscriber(&mut self) -> Result<(BeliefSub, Listener<ipc::Service>)> {
        let s = self
            .belief_service()?
            .subscriber_builder()
            .create()
            .ix("failed to create the belief subscriber")?;
        Ok((
            s,
            self.listener(&names::belief_event(&self.run_id.clone()), 1, 1)?,
        ))
    }
}

/// Services kept open by [`Ipc::hold_agent_services`].
pub struct HeldServices {
    _samples: Vec<PubSubFactory<ipc::Service, wire::AgentSample, ()>>,
    _agents_event: EventFactory<ipc::Service>,
}

/// What a wait ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woke {
    /// Something may have arrived (or the wake period passed): drain and look.
    Look,
    /// SIGINT or SIGTERM: stop.
    Terminate,
}

/// A waitset for this process's listeners (see [`attach_all`]).
pub fn waitset() -> Result<WaitSet<ipc::Service>> {
    WaitSetBuilder::new()
        .create::<ipc::Service>()
        .ix("failed to create a waitset")
}

/// Attaches every listener to `waitset`; the guards keep them attached.
pub fn attach_all<'ws, 'l>(
    waitset: &'ws WaitSet<ipc::Service>,
    listeners: &[&'l Listener<ipc::Service>],
) -> Result<Vec<iceoryx2::waitset::WaitSetGuard<'ws, 'l, ipc::Service>>> {
    listeners
        .iter()
        .map(|l| waitset.attach_notification(*l).ix("failed to attach"))
        .collect()
}

/// Blocks on `waitset` for at most `timeout` (not at all with `spin`).
pub fn wait(waitset: &WaitSet<ipc::Service>, timeout: Duration, spin: bool) -> Result<Woke> {
    let t = if spin {
        Duration::ZERO
    } else {
        timeout.min(WAKE_PERIOD)
    };
    let r = waitset
        .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, t)
        .ix("waiting failed")?;
    Ok(match r {
        WaitSetRunResult::TerminationRequest => Woke::Terminate,
        _ => Woke::Look,
    })
}

/// Drains a listener; returns the event ids it saw.
pub fn drain(listener: &Listener<ipc::Service>) -> Result<Vec<usize>> {
    let mut ids = Vec::new();
    listener
        .try_wait(|a| ids.push(a.id.as_value()))
        .ix("reading events failed")?;
    Ok(ids)
}

pub use iceoryx2::waitset::WaitSetRunResult;

/// Notices when the launcher that started this process is gone: the process was then
/// re-parented, so its parent id changed.
pub struct ParentWatch {
    ppid: u32,
}

impl ParentWatch {
    pub fn new() -> Self {
        Self {
            ppid: std::os::unix::process::parent_id(),
        }
    }
    pub fn check(&self) -> Result<()> {
        if std::os::unix::process::parent_id() == self.ppid {
            Ok(())
        } else {
            Err(anyhow!("the launcher (pid {}) is gone", self.ppid))
        }
    }
}

impl Default for ParentWatch {
    fn default() -> Self {
        Self::new()
    }
}

/// The common frame of every role: lifecycle listener, ready notifier, parent watch.
pub struct Lifecycle {
    pub listener: Listener<ipc::Service>,
    ready: Notifier<ipc::Service>,
    parent: ParentWatch,
    started: std::cell::Cell<bool>,
    stop: std::cell::Cell<bool>,
}

impl Lifecycle {
    pub fn new(ipc: &mut Ipc) -> Result<Self> {
        Ok(Self {
            listener: ipc.lifecycle_listener()?,
            ready: ipc.ready_notifier()?,
            parent: ParentWatch::new(),
            started: std::cell::Cell::new(false),
            stop: std::cell::Cell::new(false),
        })
    }

    /// Whether the launcher said start.
    pub fn started(&self) -> bool {
        self.started.get()
    }

    /// Whether the launcher said stop.
    pub fn stopped(&self) -> bool {
        self.stop.get()
    }

    /// Says "my ports exist" to the launcher.
    pub fn announce(&self, ready_id: usize) -> Result<()> {
        self.ready
            .notify_with_custom_event_id(EventId::new(ready_id))
            .ix("failed to notify the launcher")?;
        Ok(())
    }

    /// Reads start/stop events and checks the launcher is still there.
    pub fn poll(&self) -> Result<()> {
        self.parent.check()?;
        for id in drain(&self.listener)? {
            match id {
                wire::lifecycle::START => self.started.set(true),
                wire::lifecycle::STOP => self.stop.set(true),
                other => eprintln!("ignoring unknown lifecycle event {other}"),
            }
        }
        Ok(())
    }
}

/// What a role's loop ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// The launcher said stop (after the last tick, or early).
    Stopped,
    /// SIGINT/SIGTERM reached this process.
    Terminated,
}

/// Logs a role's ending on stderr (which the launcher collects).
pub fn report(role: &str, ending: Ending, last_tick: u32) {
    match ending {
        Ending::Stopped => eprintln!("{role}: stopped after tick {last_tick}"),
        Ending::Terminated => eprintln!("{role}: terminated by a signal after tick {last_tick}"),
    }
}
