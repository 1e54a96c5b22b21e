//! The iceoryx2 plumbing of a run: one [`Ipc`] per process, with one function per
//! service so every process opens each service with the same sizes (iceoryx2 refuses
//! an opener that asks for more than the creator set). The sizes, computed from the
//! agent count, are listed in docs/wire.md.

use anyhow::{Result, anyhow};
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::fmt::Debug;
use swarmloc_common::wire::{self, names};

/// The estimates the recorder (the launcher) may have unread before the estimator waits
/// for it: the `estimate` service has no safe overflow and its publisher retries until
/// the recorder has room (backpressure), so the swarm waits for a slow recorder
/// instead of dropping a tick. One estimate per tick, so this is in ticks.
pub const RECORDER_BUFFER: usize = 256;

/// The recorder's queues of controls and true poses (which keep safe overflow: their
/// publishers are the planner and the agents, external ones among them) are this many
/// deeper than its queue of estimates. With the estimator held at
/// [`RECORDER_BUFFER`] unread estimates, the agents and the planner are at most one
/// tick past it (tick t + 1 needs belief t, sent after estimate t), and the recorder
/// reads every control and true pose after each estimate it takes: at most
/// [`RECORDER_BUFFER`] + 1 of each can be unread, so none is ever overwritten.
pub const RECORDER_TOPIC_BUFFER: usize = RECORDER_BUFFER + 4;

/// How long the estimator waits for the recorder before it says so (once per wait).
pub const RECORDER_WAIT_WARNING: std::time::Duration = std::time::Duration::from_secs(1);

/// How often and how long the estimator's estimate publisher waited for the recorder
/// (shared with its backpressure handler).
#[derive(Debug, Default)]
pub struct RecorderWaits {
    waits: std::sync::atomic::AtomicU64,
    /// Whether the wait under way was reported.
    warned: std::sync::atomic::AtomicBool,
}

impl RecorderWaits {
    /// How many sends found the recorder's queue full so far.
    pub fn count(&self) -> u64 {
        self.waits.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// The launcher's iceoryx2 node name: processes it did not start watch for it
/// (`lifecycle::LauncherWatch`).
pub const LAUNCHER_NODE: &str = "launcher";

/// Belief-sized samples the belief publisher preallocates in `/dev/shm`
/// ([`crate::resources::SHM_BELIEFS`], which says why 5).
pub const BELIEF_SAMPLES: usize = crate::resources::SHM_BELIEFS as usize;

/// Room the run's services leave for observers (a `swarmloc monitor`, a probe, the
/// iceoryx2 command-line tool), beyond every process of the run: this many more nodes
/// on every service, subscribers on `control` and `estimate` (what a monitor reads),
/// and listeners on `lifecycle`, `control/event` and `estimate/event`. Up to this many
/// observers never take a slot a role needs; `swarmloc monitor` opens only `estimate`,
/// which no agent opens, so it never takes an agent's slot at all (docs/wire.md).
pub const OBSERVERS: usize = 8;

/// The estimator's queue per agent's samples: one per tick is all a well-behaved
/// agent sends; the rest is room for a burst of bad ones (dropped oldest first).
pub const SAMPLE_BUFFER: usize = 16;

/// The queue of an agent's start service: one start per run is all an agent sends.
pub const START_BUFFER: usize = 4;

/// The estimator's ports on the agents' start services.
pub struct StartPorts {
    services: Vec<PubSubFactory<ipc::Service, wire::AgentStart, ()>>,
    subs: Vec<Sub<wire::AgentStart>>,
}

impl StartPorts {
    /// Per agent, whether a process holds the publisher of its start service now: an
    /// agent that reports its own start opens it before it says ready, so at START
    /// this says whose start the estimator waits for.
    pub fn reporting(&self) -> Vec<bool> {
        self.services
            .iter()
            .map(|f| {
                let mut any = false;
                f.dynamic_config().list_publishers(|_| {
                    any = true;
                    CallbackProgression::Stop
                });
                any
            })
            .collect()
    }

    /// Agent i's start subscription.
    pub fn subscriber(&self, i: usize) -> &Sub<wire::AgentStart> {
        &self.subs[i]
    }
}

/// Notifiers on `control/event`: the planner's (a control is out) and the
/// estimator's (one is coming, `estimator::herald`).
pub const CONTROL_NOTIFIERS: usize = 2;

/// The `agents/event` id agent i notifies with once its sample is out: 1 + i, so the
/// estimator looks at that agent's sample queue alone. Id 0 (a plain `notify()`, what
/// the bridge and outside shims send) and any other id make it look at every queue.
pub fn sample_event_id(agent: usize) -> usize {
    1 + agent
}

/// The agent an `agents/event` id names, if it names one of `n_agents`.
pub fn agent_of_sample_event(id: usize, n_agents: usize) -> Option<usize> {
    id.checked_sub(1).filter(|&i| i < n_agents)
}

/// Turns an iceoryx2 error into an `anyhow` error that keeps it as its source, under
/// `what` failed (printed as one line, `what: the error`).
pub trait IxContext<T> {
    fn ix(self, what: &str) -> Result<T>;
}

impl<T, E: std::error::Error + Send + Sync + 'static> IxContext<T> for std::result::Result<T, E> {
    fn ix(self, what: &str) -> Result<T> {
        self.map_err(|e| anyhow::Error::new(e).context(what.to_string()))
    }
}

/// Keeps iceoryx2 quiet: only errors (no "no config file was loaded" warning).
pub fn quiet_iceoryx2() {
    set_log_level(LogLevel::Error);
}

/// The iceoryx2 defaults with every file named under `prefix`, which isolates one
/// run (or one bench) from every other, and the root path on tmpfs
/// ([`wire::ICEORYX2_ROOT`]).
pub fn prefix_config(prefix: &str) -> Result<Config> {
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).ix("invalid iceoryx2 prefix")?;
    config
        .global
        .set_root_path(&Path::new(wire::ICEORYX2_ROOT.as_bytes()).ix("invalid iceoryx2 root path")?);
    Ok(config)
}

/// The iceoryx2 configuration of a run: the defaults with the run's own prefix, and
/// no dead-node scan on every service open. A node's creation already cleans up the
/// run's dead nodes ([`Ipc::new`] waits for it), and a port that finds its slot held
/// by a dead node cleans up and retries ([`sole_publisher`]); the scan on open read
/// every node of the service once more for each of a process's ~15 ports, a third of
/// a restarted estimator's join (issue 26, item 9).
pub fn run_config(run_id: &str) -> Result<Config> {
    let mut config = prefix_config(&wire::iceoryx2_prefix(run_id))?;
    config.global.service.cleanup_dead_nodes_on_open = false;
    Ok(config)
}

pub type Pub<T> = Publisher<ipc::Service, T, ()>;
pub type Sub<T> = Subscriber<ipc::Service, T, ()>;
pub type BeliefPub = Publisher<ipc::Service, [f64], wire::BeliefHeader>;
pub type BeliefSub = Subscriber<ipc::Service, [f64], wire::BeliefHeader>;

/// The variable through which the launcher gives each process it starts its own pid.
pub const LAUNCHER_PID_VAR: &str = "SWARMLOC_LAUNCHER_PID";

/// The pid of the launcher that started this process ([`LAUNCHER_PID_VAR`]), if one did.
pub fn starting_launcher() -> Option<u32> {
    std::env::var(LAUNCHER_PID_VAR).ok()?.parse().ok()
}

/// An error if a launcher started this process and is no longer its parent. That
/// launcher died while this process was starting (killed, say), and its run id may
/// already belong to a new launch: a process that joined it would take a slot of that
/// run, one it was never started for. Checked before the process creates its node.
pub fn check_starting_launcher(run_id: &str) -> Result<()> {
    match starting_launcher() {
        Some(p) if std::os::unix::process::parent_id() != p => Err(anyhow::anyhow!(
            "the launcher (pid {p}) that started this process is gone; not joining run {run_id}"
        )),
        _ => Ok(()),
    }
}

/// One process's connection to a run: its node and the service sizes of the run.
/// (A port keeps its service open, so the service factories are not kept.)
pub struct Ipc {
    pub node: Node<ipc::Service>,
    pub run_id: String,
    pub n_agents: usize,
}

impl Ipc {
    pub fn new(run_id: &str, n_agents: usize, node_name: &str) -> Result<Self> {
        check_starting_launcher(run_id)?;
        quiet_iceoryx2();
        let config = run_config(run_id)?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(node_name).ix("invalid node name")?)
            .config(&config)
            .create::<ipc::Service>()
            .ix("failed to create the iceoryx2 node")?;
        // Creating the node cleans up dead nodes of the run, but skips one another
        // process is cleaning at that moment: a restarted role waits for that cleanup,
        // so the ports its dead predecessor held (one publisher, one subscriber) are
        // free before it opens its own.
        node.blocking_cleanup_dead_nodes(std::time::Duration::from_millis(500));
        Ok(Self {
            node,
            run_id: run_id.to_string(),
            n_agents,
        })
    }

    /// How many processes other than this one have a live node in the run (an
    /// external agent that has not yet released its ports, say); observers
    /// ([`MONITOR_NODE`]) do not count.
    pub fn other_live_nodes(&self) -> Result<usize> {
        let me = *self.node.id();
        let mut n = 0;
        Node::<ipc::Service>::list(self.node.config(), |state| {
            if let NodeState::Alive(v) = &state
                && *v.id() != me
                && v.details()
                    .as_ref()
                    .is_none_or(|d| d.name().as_str() != MONITOR_NODE)
            {
                n += 1;
            }
            CallbackProgression::Continue
        })
        .ix("failed to list the run's nodes")?;
        Ok(n)
    }

    /// How `node` is named in messages: `pid P ("node name")`.
    pub fn describe(&self, node: &UniqueNodeId) -> String {
        describe_node_id(self.node.config(), node)
    }

    /// Every process of a run (launcher, estimator, planner, agents) and
    /// [`OBSERVERS`] more.
    fn max_nodes(&self) -> usize {
        self.n_agents + 3 + OBSERVERS
    }

    /// Listeners of `lifecycle` and `control/event`, subscribers of `control`: the
    /// estimator, the planner, every agent (the launcher's recorder takes the
    /// estimator's place on `control/event`'s count), and [`OBSERVERS`].
    fn fan_out(&self) -> usize {
        self.n_agents + 2 + OBSERVERS
    }

    /// An open that failed: when the service has no node slot left, the message names
    /// the limit and the processes that hold the slots.
    fn open_error<E: std::error::Error + Send + Sync + 'static>(
        &self,
        name: &str,
        pattern: MessagingPattern,
        e: E,
    ) -> anyhow::Error {
        let full = format!("{e:?}");
        let kind = match pattern {
            MessagingPattern::Event => "event service",
            _ => "service",
        };
        if !full.contains("ExceedsMaxNumberOfNodes") {
            return anyhow::Error::new(e).context(format!("failed to open the {kind} {name}"));
        }
        let (limit, holders) = match Self::service_name(name).ok().and_then(|n| {
            ipc::Service::details(&n, self.node.config(), pattern)
                .ok()
                .flatten()
        }) {
            Some(d) => {
                let limit = match pattern {
                    MessagingPattern::Event => d.static_details.event().max_nodes(),
                    _ => d.static_details.publish_subscribe().max_nodes(),
                };
                let holders: Vec<String> = d
                    .dynamic_details
                    .map(|dd| dd.nodes.iter().map(describe_state).collect())
                    .unwrap_or_default();
                (limit, holders.join(", "))
            }
            None => (self.max_nodes(), "(not visible)".to_string()),
        };
        anyhow!(
            "failed to open the {kind} {name}: its limit of {limit} nodes (max_nodes: the run's \
             processes and {OBSERVERS} observers) is reached; held by {holders} ({full})"
        )
    }

    /// A subscriber on `f` (service `name`) with a queue of `buffer`; when the
    /// service's subscribers are all taken, the error names the limit and the holders.
    fn subscriber<T: Debug + ZeroCopySend + 'static>(
        &self,
        f: &PubSubFactory<ipc::Service, T, ()>,
        name: &str,
        buffer: usize,
    ) -> Result<Sub<T>> {
        f.subscriber_builder().buffer_size(buffer).create().map_err(|e| {
            let mut holders = Vec::new();
            f.dynamic_config().list_subscribers(|d| {
                holders.push(self.describe(&d.node_id));
                CallbackProgression::Continue
            });
            port_error(
                name,
                "subscribers",
                f.static_config().max_subscribers(),
                &holders,
                e,
            )
        })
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
        self.pubsub_with(
            name,
            max_publishers,
            max_subscribers,
            max_buffer,
            Overflow::DropOldest,
        )
    }

    fn pubsub_with<T: Debug + ZeroCopySend + 'static>(
        &mut self,
        name: &str,
        max_publishers: usize,
        max_subscribers: usize,
        max_buffer: usize,
        overflow: Overflow,
    ) -> Result<PubSubFactory<ipc::Service, T, ()>> {
        let mut b = self
            .node
            .service_builder(&Self::service_name(name)?)
            .publish_subscribe::<T>()
            .max_publishers(max_publishers)
            .max_subscribers(max_subscribers)
            .max_nodes(self.max_nodes())
            .history_size(0)
            .subscriber_max_buffer_size(max_buffer)
            .subscriber_max_borrowed_samples(2);
        if overflow == Overflow::Wait {
            b = b.enable_safe_overflow(false);
        }
        let f = b
            .open_or_create()
            .map_err(|e| self.open_error(name, MessagingPattern::PublishSubscribe, e))?;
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
            .event_id_max_value((self.n_agents + wire::ready_id::AGENT_BASE).max(wire::lifecycle::MAX_ID))
            .open_or_create()
            .map_err(|e| self.open_error(name, MessagingPattern::Event, e))?;
        Ok(f)
    }

    fn notifier(
        &mut self,
        name: &str,
        max_notifiers: usize,
        max_listeners: usize,
    ) -> Result<Notifier<ipc::Service>> {
        let f = self.event(name, max_notifiers, max_listeners)?;
        f.notifier_builder().create().map_err(|e| {
            let mut holders = Vec::new();
            f.dynamic_config().list_notifiers(|d| {
                holders.push(self.describe(&d.node_id));
                CallbackProgression::Continue
            });
            port_error(name, "notifiers", f.static_config().max_notifiers(), &holders, e)
        })
    }

    fn listener(
        &mut self,
        name: &str,
        max_notifiers: usize,
        max_listeners: usize,
    ) -> Result<Listener<ipc::Service>> {
        let f = self.event(name, max_notifiers, max_listeners)?;
        f.listener_builder().create().map_err(|e| {
            let mut holders = Vec::new();
            f.dynamic_config().list_listeners(|d| {
                holders.push(self.describe(&d.node_id));
                CallbackProgression::Continue
            });
            port_error(name, "listeners", f.static_config().max_listeners(), &holders, e)
        })
    }

    // One function per service, so every process opens it with the same sizes.

    /// Launcher → every process: start and stop.
    pub fn lifecycle_listener(&mut self) -> Result<Listener<ipc::Service>> {
        let n = self.fan_out();
        self.listener(&names::lifecycle(&self.run_id.clone()), 1, n)
    }
    pub fn lifecycle_notifier(&mut self) -> Result<Notifier<ipc::Service>> {
        let n = self.fan_out();
        self.notifier(&names::lifecycle(&self.run_id.clone()), 1, n)
    }
    /// Every process → launcher: "my ports exist". Notifiers: the run's processes and
    /// [`OBSERVERS`] more, so that a process with no business sending readies (a
    /// probe, a script, the iceoryx2 tool) cannot take a role's slot; the launcher
    /// believes a ready only from the process that holds that role's ports.
    pub fn ready_listener(&mut self) -> Result<Listener<ipc::Service>> {
        let n = self.ready_notifiers();
        self.listener(&names::ready(&self.run_id.clone()), n, 1)
    }
    pub fn ready_notifier(&mut self) -> Result<Notifier<ipc::Service>> {
        let n = self.ready_notifiers();
        self.notifier(&names::ready(&self.run_id.clone()), n, 1)
    }
    fn ready_notifiers(&self) -> usize {
        self.n_agents + 2 + OBSERVERS
    }

    /// Subscribers: every agent, the estimator and the recorder (which may fall
    /// [`RECORDER_BUFFER`] ticks behind, and reads from a queue of
    /// [`RECORDER_TOPIC_BUFFER`]), and [`OBSERVERS`].
    fn control_service(&mut self) -> Result<PubSubFactory<ipc::Service, wire::Control, ()>> {
        let subs = self.fan_out();
        self.pubsub(
            &names::control(&self.run_id.clone()),
            1,
            subs,
            RECORDER_TOPIC_BUFFER,
        )
    }
    pub fn control_publisher(&mut self) -> Result<(Pub<wire::Control>, Notifier<ipc::Service>)> {
        let p = self
            .control_service()?
            .publisher_builder()
            .create()
            .ix("failed to create the control publisher")?;
        let n = self.fan_out();
        Ok((
            p,
            self.notifier(&names::control_event(&self.run_id.clone()), CONTROL_NOTIFIERS, n)?,
        ))
    }
    /// A subscriber to the controls. Only the agents also listen to the control
    /// event ([`Self::control_listener`]): the estimator and the recorder read the
    /// controls when something else wakes them, so a control wakes n processes, not
    /// n + 2, on a machine with fewer cores than processes.
    pub fn control_subscriber(&mut self, buffer: usize) -> Result<Sub<wire::Control>> {
        let f = self.control_service()?;
        self.subscriber(&f, &names::control(&self.run_id), buffer)
    }
    /// The estimator's notifier on the control event: it announces the control to come
    /// (`control_event::COMING`, `estimator::herald`).
    pub fn control_herald(&mut self) -> Result<Notifier<ipc::Service>> {
        let n = self.fan_out();
        self.notifier(&names::control_event(&self.run_id.clone()), CONTROL_NOTIFIERS, n)
    }
    pub fn control_listener(&mut self) -> Result<Listener<ipc::Service>> {
        let n = self.fan_out();
        self.listener(&names::control_event(&self.run_id.clone()), CONTROL_NOTIFIERS, n)
    }

    /// Agent i's samples: subscribed by the estimator only (what the recorder logs
    /// comes from the estimate). One publisher: agent i's process. A second live
    /// process that tries to publish as agent i is refused by iceoryx2; a restarted
    /// agent gets the slot once its dead predecessor is cleaned up ([`sole_publisher`]).
    fn sample_service(&mut self, i: usize) -> Result<PubSubFactory<ipc::Service, wire::AgentSample, ()>> {
        self.pubsub(&names::sample(&self.run_id.clone(), i), 1, 1, SAMPLE_BUFFER)
    }
    /// Agent i's true pose: subscribed by the recorder only; one publisher, as for samples.
    fn truth_service(&mut self, i: usize) -> Result<PubSubFactory<ipc::Service, wire::Truth, ()>> {
        self.pubsub(
            &names::truth(&self.run_id.clone(), i),
            1,
            1,
            RECORDER_TOPIC_BUFFER,
        )
    }
    pub fn sample_publisher(&mut self, i: usize) -> Result<Pub<wire::AgentSample>> {
        let f = self.sample_service(i)?;
        sole_publisher(&self.node, &f, &names::sample(&self.run_id, i))
    }
    /// The estimator's subscription to agent i's samples: a queue of [`SAMPLE_BUFFER`],
    /// the service's whole room.
    pub fn sample_subscriber(&mut self, i: usize) -> Result<Sub<wire::AgentSample>> {
        let f = self.sample_service(i)?;
        self.subscriber(&f, &names::sample(&self.run_id, i), SAMPLE_BUFFER)
    }
    pub fn truth_publisher(&mut self, i: usize) -> Result<Pub<wire::Truth>> {
        let f = self.truth_service(i)?;
        sole_publisher(&self.node, &f, &names::truth(&self.run_id, i))
    }
    pub fn truth_subscriber(&mut self, i: usize) -> Result<Sub<wire::Truth>> {
        let f = self.truth_service(i)?;
        self.subscriber(&f, &names::truth(&self.run_id, i), RECORDER_TOPIC_BUFFER)
    }
    /// Agent i's start (docs/wire.md, "The start message"): one publisher, agent i's
    /// process when it reports its own start; subscribed by the estimator (with room
    /// for a restarted one before its dead predecessor is cleaned up) and the
    /// recorder. One message per run: a queue of [`START_BUFFER`].
    fn start_service(&mut self, i: usize) -> Result<PubSubFactory<ipc::Service, wire::AgentStart, ()>> {
        self.pubsub(&names::start(&self.run_id.clone(), i), 1, 3, START_BUFFER)
    }
    pub fn start_publisher(&mut self, i: usize) -> Result<Pub<wire::AgentStart>> {
        let f = self.start_service(i)?;
        sole_publisher(&self.node, &f, &names::start(&self.run_id, i))
    }
    pub fn start_subscriber(&mut self, i: usize) -> Result<Sub<wire::AgentStart>> {
        let f = self.start_service(i)?;
        self.subscriber(&f, &names::start(&self.run_id, i), START_BUFFER)
    }
    /// The estimator's subscriptions to every agent's start, with the services, whose
    /// publishers say which agents report a start ([`StartPorts::reporting`]).
    pub fn start_ports(&mut self) -> Result<StartPorts> {
        let mut services = Vec::new();
        let mut subs = Vec::new();
        for i in 0..self.n_agents {
            let f = self.start_service(i)?;
            subs.push(self.subscriber(&f, &names::start(&self.run_id, i), START_BUFFER)?);
            services.push(f);
        }
        Ok(StartPorts { services, subs })
    }
    /// The event paired with every agent's sample and truth: agents notify (with
    /// room for as many restarted notifiers), the estimator listens.
    pub fn agents_notifier(&mut self) -> Result<Notifier<ipc::Service>> {
        let n = 2 * self.n_agents;
        self.notifier(&names::agents_event(&self.run_id.clone()), n, 1)
    }
    pub fn agents_listener(&mut self) -> Result<Listener<ipc::Service>> {
        let n = 2 * self.n_agents;
        self.listener(&names::agents_event(&self.run_id.clone()), n, 1)
    }

    /// Opens (creating them if need be) every agent's sample service, the agents
    /// event and the control event, and keeps them open while the result lives. The
    /// launcher does this (after the lifecycle, ready, truth, estimate and control
    /// services it uses itself) before it prints what an external agent must open, so
    /// every service an agent opens exists once the banner is out: an opener that only
    /// opens (the Python shim) needs no retry.
    /// The launcher also keeps the services whose publishers prove who joined
    /// ([`HeldServices::publishers`]).
    pub fn hold_agent_services(&mut self) -> Result<HeldServices> {
        let samples = (0..self.n_agents)
            .map(|i| self.sample_service(i))
            .collect::<Result<_>>()?;
        let truths = (0..self.n_agents)
            .map(|i| self.truth_service(i))
            .collect::<Result<_>>()?;
        let n = self.n_agents;
        let agents_event = self.event(&names::agents_event(&self.run_id.clone()), 2 * n, 1)?;
        let fan_out = self.fan_out();
        let control_event = self.event(
            &names::control_event(&self.run_id.clone()),
            CONTROL_NOTIFIERS,
            fan_out,
        )?;
        Ok(HeldServices {
            samples,
            truths,
            control: self.control_service()?,
            estimate: self.estimate_service()?,
            _events: [agents_event, control_event],
        })
    }

    /// Estimator → recorder, and up to [`OBSERVERS`] monitors, without safe overflow:
    /// the recorder's full queue makes the estimator wait
    /// ([`Self::estimate_publisher`]), it never drops an estimate; a monitor's full
    /// queue loses that estimate for that monitor alone.
    fn estimate_service(&mut self) -> Result<PubSubFactory<ipc::Service, wire::EstimateSummary, ()>> {
        self.pubsub_with(
            &names::estimate(&self.run_id.clone()),
            1,
            1 + OBSERVERS,
            RECORDER_BUFFER,
            Overflow::Wait,
        )
    }
    /// The estimator's publisher of estimates: when the recorder has
    /// [`RECORDER_BUFFER`] of them unread, a send waits (iceoryx2's backoff: spins,
    /// then sleeps) until the recorder takes one, saying so after
    /// [`RECORDER_WAIT_WARNING`]; the swarm waits with it, since the next belief goes
    /// out after the estimate. A send fails instead if this process's parent (the
    /// launcher, whose recorder it waits for) is gone. The waits are counted in the
    /// returned [`RecorderWaits`].
    pub fn estimate_publisher(
        &mut self,
    ) -> Result<(
        Pub<wire::EstimateSummary>,
        Notifier<ipc::Service>,
        std::sync::Arc<RecorderWaits>,
    )> {
        let waits = std::sync::Arc::new(RecorderWaits::default());
        let w = std::sync::Arc::clone(&waits);
        let parent = std::os::unix::process::parent_id();
        let service = self.estimate_service()?;
        // The recorder's subscriptions: those of the launcher, this process's parent,
        // which subscribes before it starts any role. Only they are waited for; a
        // monitor that falls behind loses the estimate instead of stopping the swarm.
        let mut recorder = Vec::new();
        service.dynamic_config().list_subscribers(|d| {
            if d.node_id
                .pid::<ipc::Service>()
                .is_ok_and(|p| p.value() as u32 == parent)
            {
                recorder.push(d.subscriber_id.value());
            }
            CallbackProgression::Continue
        });
        let p = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                use std::sync::atomic::Ordering::Relaxed;
                if !recorder.is_empty() && !recorder.contains(&info.receiver_port_id) {
                    return BackpressureAction::DiscardData;
                }
                if info.retries == 0 {
                    w.waits.fetch_add(1, Relaxed);
                    w.warned.store(false, Relaxed);
                }
                if std::os::unix::process::parent_id() != parent {
                    tracing::error!("the launcher (pid {parent}) is gone: not waiting for its recorder");
                    return BackpressureAction::DiscardDataAndFail;
                }
                if info.elapsed_time >= RECORDER_WAIT_WARNING && !w.warned.swap(true, Relaxed) {
                    tracing::warn!(
                        "waiting for the recorder: it has {RECORDER_BUFFER} estimates unread (the launcher is \
                         busy or stopped); the swarm waits rather than drop a tick"
                    );
                }
                BackpressureAction::Retry
            })
            .create()
            .ix("failed to create the estimate publisher")?;
        Ok((
            p,
            self.notifier(&names::estimate_event(&self.run_id.clone()), 1, 1 + OBSERVERS)?,
            waits,
        ))
    }
    pub fn estimate_subscriber(&mut self) -> Result<(Sub<wire::EstimateSummary>, Listener<ipc::Service>)> {
        let f = self.estimate_service()?;
        let s = self.subscriber(&f, &names::estimate(&self.run_id), RECORDER_BUFFER)?;
        Ok((
            s,
            self.listener(&names::estimate_event(&self.run_id.clone()), 1, 1 + OBSERVERS)?,
        ))
    }

    /// Estimator → planner, and estimator → itself: the estimator reads belief t − 1
    /// where it sent it (a subscription of its own) and writes belief t into a fresh
    /// loan, so the belief is never copied (src/runtime/estimator/shared.rs). Two
    /// subscribers with a buffer of 1 each (a newer belief replaces an unread one: a
    /// planner behind plans on the newest), one borrowed each, no history, two loans
    /// (belief t and, on a resampling tick, the belief gathered from it). The samples
    /// are preallocated to [`BELIEF_SAMPLES`], what can be in use at once, not the ~34
    /// the defaults (or the 6 the formula of these limits) would allocate.
    fn belief_service(&mut self) -> Result<PubSubFactory<ipc::Service, [f64], wire::BeliefHeader>> {
        let name = names::belief(&self.run_id.clone());
        let f = self
            .node
            .service_builder(&Self::service_name(&name)?)
            .publish_subscribe::<[f64]>()
            .user_header::<wire::BeliefHeader>()
            .max_publishers(1)
            .max_subscribers(2)
            .max_nodes(self.max_nodes())
            .history_size(0)
            .subscriber_max_buffer_size(1)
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
            .max_loaned_samples(2)
            .override_sample_preallocation(|_| BELIEF_SAMPLES)
            .create()
            .ix("failed to create the belief publisher")?;
        Ok((
            p,
            self.notifier(&names::belief_event(&self.run_id.clone()), 1, 1)?,
        ))
    }
    /// The estimator's subscription to its own beliefs (no event: it reads right
    /// after it sends).
    pub fn belief_self_subscriber(&mut self) -> Result<BeliefSub> {
        self.belief_service()?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .ix("failed to create the estimator's own belief subscriber")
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

/// What a publish-subscribe service does when a subscriber's queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Overflow {
    /// The oldest unread sample is replaced (iceoryx2's safe overflow, its default).
    DropOldest,
    /// The publisher waits until the subscriber has room (no safe overflow).
    Wait,
}

/// Services kept open by [`Ipc::hold_agent_services`].
pub struct HeldServices {
    samples: Vec<PubSubFactory<ipc::Service, wire::AgentSample, ()>>,
    truths: Vec<PubSubFactory<ipc::Service, wire::Truth, ()>>,
    control: PubSubFactory<ipc::Service, wire::Control, ()>,
    estimate: PubSubFactory<ipc::Service, wire::EstimateSummary, ()>,
    _events: [EventFactory<ipc::Service>; 2],
}

/// A port whose holder says which process speaks for a role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RolePort {
    /// Agent i's sample publisher.
    Sample(usize),
    /// Agent i's true-pose publisher.
    Truth(usize),
    /// The planner's control publisher.
    Control,
    /// The estimator's estimate publisher.
    Estimate,
    /// A control subscriber (every agent, the estimator, the recorder).
    ControlSubscriber,
}

impl HeldServices {
    /// The nodes that hold `port` now (dead ones included until they are cleaned up).
    pub fn holders(&self, port: RolePort) -> Vec<UniqueNodeId> {
        let mut v = Vec::new();
        let mut push = |id: UniqueNodeId| {
            v.push(id);
            CallbackProgression::Continue
        };
        match port {
            RolePort::Sample(i) => self.samples[i]
                .dynamic_config()
                .list_publishers(|d| push(d.node_id)),
            RolePort::Truth(i) => self.truths[i]
                .dynamic_config()
                .list_publishers(|d| push(d.node_id)),
            RolePort::Control => self.control.dynamic_config().list_publishers(|d| push(d.node_id)),
            RolePort::Estimate => self
                .estimate
                .dynamic_config()
                .list_publishers(|d| push(d.node_id)),
            RolePort::ControlSubscriber => self
                .control
                .dynamic_config()
                .list_subscribers(|d| push(d.node_id)),
        }
        v
    }
}

/// The node name of `swarmloc monitor`: an observer, not a member of the run.
pub const MONITOR_NODE: &str = "monitor";

/// The process id of the node `id`, if iceoryx2 can tell.
pub fn pid_of(id: &UniqueNodeId) -> Option<u32> {
    id.pid::<ipc::Service>().ok().map(|p| p.value() as u32)
}

/// How a node (from [`Node::list`] or a service's node list) is named in messages.
pub fn describe_state(state: &NodeState<ipc::Service>) -> String {
    let named = |id: &UniqueNodeId, details: &Option<iceoryx2::node::NodeDetails>, dead: bool| {
        let pid = details
            .as_ref()
            .map(|d| d.process_id().value() as u32)
            .or_else(|| pid_of(id));
        let mut s = match pid {
            Some(p) => format!("pid {p}"),
            None => format!("node {}", id.value()),
        };
        if let Some(d) = details {
            s.push_str(&format!(" (node {:?})", d.name().as_str()));
        }
        if dead {
            s.push_str(", dead");
        }
        s
    };
    match state {
        NodeState::Alive(v) => named(v.id(), v.details(), false),
        NodeState::Dead(v) => named(v.id(), v.details(), true),
        NodeState::Inaccessible(id) | NodeState::Undefined(id) => named(id, &None, false),
    }
}

/// How node `id` of the run with `config` is named in messages: `pid P (node "name")`.
pub fn describe_node_id(config: &Config, id: &UniqueNodeId) -> String {
    let mut found = None;
    let _ = Node::<ipc::Service>::list(config, |state| {
        if state.node_id() == id {
            found = Some(describe_state(&state));
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    found.unwrap_or_else(|| match pid_of(id) {
        Some(p) => format!("pid {p}"),
        None => format!("node {}", id.value()),
    })
}

/// The live processes in run `run_id` (nodes alive, or of another user), as
/// `pid P (node "name")`; dead nodes are not listed.
pub fn live_nodes(run_id: &str) -> Result<Vec<String>> {
    quiet_iceoryx2();
    let config = run_config(run_id)?;
    let mut live = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        match &state {
            // A process killed a moment ago can still look alive: its pid says.
            NodeState::Alive(v) => {
                let pid = v
                    .details()
                    .as_ref()
                    .map(|d| d.process_id().value() as u32)
                    .or_else(|| pid_of(v.id()));
                if pid.is_none_or(|p| std::path::Path::new(&format!("/proc/{p}")).exists()) {
                    live.push(describe_state(&state));
                }
            }
            NodeState::Inaccessible(_) => live.push(format!("{} (another user's)", describe_state(&state))),
            NodeState::Dead(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .ix("failed to list the run's nodes")?;
    Ok(live)
}

/// A port that could not be created: when the service's `limit` of `what` (publishers,
/// subscribers, listeners, notifiers) is reached, the message names it and the holders.
fn port_error<E: std::error::Error + Send + Sync + 'static>(
    name: &str,
    what: &str,
    limit: usize,
    holders: &[String],
    e: E,
) -> anyhow::Error {
    let full = format!("{e:?}");
    if full.contains("ExceedsMaxSupported") {
        anyhow!(
            "failed to join {name}: its limit of {limit} {what} is reached; held by {} ({full})",
            holders.join(", ")
        )
    } else {
        anyhow::Error::new(e).context(format!("failed to create a port on {name}"))
    }
}

/// The one publisher of an agent's service (`name`): iceoryx2 refuses a second while
/// the first lives. A killed predecessor's slot is freed by the dead-node cleanup
/// that creating a node runs; if another process is in the middle of that cleanup,
/// wait for it (up to 500 ms) and try once more. Still taken: an error naming the
/// process that holds it.
fn sole_publisher<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    f: &PubSubFactory<ipc::Service, T, ()>,
    name: &str,
) -> Result<Pub<T>> {
    match f.publisher_builder().create() {
        Ok(p) => Ok(p),
        Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
            node.blocking_cleanup_dead_nodes(std::time::Duration::from_millis(500));
            f.publisher_builder().create().map_err(|e| {
                let mut holders = Vec::new();
                f.dynamic_config().list_publishers(|d| {
                    holders.push(match d.node_id.pid::<ipc::Service>() {
                        Ok(pid) => format!("pid {}", pid.value()),
                        Err(_) => format!("node {:?}", d.node_id),
                    });
                    CallbackProgression::Continue
                });
                anyhow!(
                    "{name} already has its one publisher, alive ({}): refusing a second ({e:?})",
                    holders.join(", ")
                )
            })
        }
        Err(e) => Err(anyhow!("failed to create a publisher on {name}: {e:?}")),
    }
}
