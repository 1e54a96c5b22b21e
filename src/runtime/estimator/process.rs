//! The estimator process: [`run`] opens its ports, builds the prior (or, restarted,
//! rebuilds the state of the one that died) and hands them to an [`Estimator`], whose
//! methods are the phases of a tick: wait, start, gather the controls and samples,
//! update the filter, publish, checkpoint.

use crate::runtime::config::RoleConfig;
use crate::runtime::estimator::assembly::{AssemblyConfig, Poll, Replayed, TickAssembly};
use crate::runtime::estimator::checkpoints::Checkpoints;
use crate::runtime::estimator::herald::Herald;
use crate::runtime::estimator::publish::{ESTIMATES_PER_RECORDER_WAKE, Outputs, PublishTimes, Used};
use crate::runtime::estimator::resume::{self, Checkpoint};
use crate::runtime::estimator::shared::SharedBelief;
use crate::runtime::estimator::starts::{self, StartWait};
use crate::runtime::ipc::{
    BeliefPub, BeliefSub, Ipc, IxContext, Pub, RECORDER_BUFFER, RecorderWaits, StartPorts, Sub,
    agent_of_sample_event,
};
use crate::runtime::latency::{Probe, mono_ns};
use crate::runtime::lifecycle::{self, AdaptiveWait, Ending, Lifecycle, WAKE_PERIOD, Woke, drain};
use crate::runtime::role::Role;
use anyhow::{Result, anyhow, bail};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::ipc;
use iceoryx2::waitset::WaitSet;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use swarmloc_common::rng::StreamRng;
use swarmloc_common::wire::{AgentSample, Control, EstimateSummary};
use swarmloc_common::{BeliefLayout, Method, Pose, Scenario};
use swarmloc_estimator::{Filter, UpdateReport};

/// The estimator process (`swarmloc estimator`), until STOP or a signal.
pub fn run(cfg: &RoleConfig) -> Result<()> {
    cfg.pin()?;
    // A restarted estimator rebuilds its state on a thread of its own while this one
    // joins the run's services and opens every port: the two take about as long.
    let rebuild = Rebuild::start(cfg);
    let n_v = cfg.scenario().n_agents();
    let mut ipc = Ipc::new(cfg.run_id().as_str(), n_v, &Role::Estimator.to_string())?;
    let ports = Ports::open(&mut ipc, cfg)?;
    let (filter, rng, replayed) = rebuild.finish(cfg)?;
    let (inputs, outputs) = ports.with_filter(filter, cfg)?;
    let waitset = lifecycle::waitset()?;
    let _guards = lifecycle::attach_all(&waitset, &[&inputs.life.listener, &inputs.agents_listener])?;
    inputs.life.announce(Role::Estimator.ready_id())?;
    let mut estimator = Estimator::new(cfg, &inputs, outputs, rng, replayed);
    let ending = estimator.run_until_stopped(&waitset)?;
    estimator.finish(ending)
}

/// What a restarted estimator is given back: the filter, its stream and, when it was
/// rebuilt from the input log, the assembly's state after the last logged tick.
type Rebuilt = (Filter, StreamRng, Option<Replayed>);

/// The rebuilt filter, stream and assembly state, and how long the rebuild took.
type RebuiltIn = ((Filter, StreamRng, Replayed), Duration);

/// The rebuild of a restarted estimator's state, under way beside the opening of its
/// ports (no thread for a first start).
struct Rebuild {
    began: Instant,
    thread: Option<JoinHandle<Result<RebuiltIn>>>,
}

impl Rebuild {
    fn start(cfg: &RoleConfig) -> Self {
        let began = Instant::now();
        let method = cfg.swarm().method();
        let thread = cfg.resume().map(|resume| {
            let (scenario, from) = (cfg.scenario().clone(), resume.from.clone());
            std::thread::spawn(move || {
                let began = Instant::now();
                resume::rebuild(&scenario, method, &from).map(|r| (r, began.elapsed()))
            })
        });
        Self { began, thread }
    }

    /// The same prior and estimator stream as `swarmloc run`; for a restarted
    /// estimator, the run's input log replayed through them to where the one that died
    /// was.
    fn finish(self, cfg: &RoleConfig) -> Result<Rebuilt> {
        let Some(thread) = self.thread else {
            let (filter, rng) = Filter::prior(cfg.scenario(), cfg.swarm().method());
            return Ok((filter, rng, None));
        };
        let joined = self.began.elapsed();
        let ((filter, rng, replayed), took) = thread
            .join()
            .map_err(|_| anyhow!("the estimator's rebuild panicked"))??;
        tracing::info!(
            "estimator: restarted; rebuilt the filter to tick {} from the input log in {:.1} ms (joining \
             the run's services and opening its ports took {:.1} ms beside it)",
            replayed.tick,
            took.as_secs_f64() * 1e3,
            joined.as_secs_f64() * 1e3
        );
        Ok((filter, rng, Some(replayed)))
    }
}

/// The ports the estimator reads, and whose listeners wake it.
struct Inputs {
    life: Lifecycle,
    agents_listener: Listener<ipc::Service>,
    sample_subs: Vec<Sub<AgentSample>>,
    /// Read whenever a sample or the wake period wakes the estimator: a tick's samples
    /// follow its control, so it is in by then.
    control_sub: Sub<Control>,
    /// The starts that agents report: read once, at START, before the prior goes out.
    start_ports: StartPorts,
}

/// Every port of the estimator, opened before the rebuild is awaited (the belief's
/// size is the scenario's), with the publishers that wait for the filter.
struct Ports {
    inputs: Inputs,
    belief_pub: BeliefPub,
    own_belief_sub: BeliefSub,
    belief_notifier: Notifier<ipc::Service>,
    /// The notifier of `control/event`, while the herald is on ([`Herald::announces`]).
    control_herald: Option<Notifier<ipc::Service>>,
    estimate_pub: Pub<EstimateSummary>,
    estimate_notifier: Notifier<ipc::Service>,
    recorder_waits: Arc<RecorderWaits>,
    layout: BeliefLayout,
}

impl Ports {
    fn open(ipc: &mut Ipc, cfg: &RoleConfig) -> Result<Self> {
        let n_v = cfg.scenario().n_agents();
        let life = Lifecycle::new(ipc)?;
        let layout = BeliefLayout::new(cfg.scenario().filter().particles, n_v);
        let (belief_pub, belief_notifier) = ipc.belief_publisher(layout.len())?;
        let own_belief_sub = ipc.belief_self_subscriber()?;
        let (estimate_pub, estimate_notifier, recorder_waits) = ipc.estimate_publisher()?;
        let sample_subs = (0..n_v)
            .map(|agent_idx| ipc.sample_subscriber(agent_idx))
            .collect::<Result<Vec<_>>>()?;
        let agents_listener = ipc.agents_listener()?;
        let control_herald = if Herald::announces(n_v, cfg.is_pinned()) {
            Some(ipc.control_herald()?)
        } else {
            None
        };
        let start_ports = ipc.start_ports()?;
        let control_sub = ipc.control_subscriber(4)?;
        // First-touch page faults of a large belief cost tens of ms: take them now.
        let warm = belief_pub
            .loan_slice_uninit(layout.len())
            .ix("failed to loan a belief")?;
        drop(warm.write_from_fn(|_| 0.0));
        Ok(Self {
            inputs: Inputs {
                life,
                agents_listener,
                sample_subs,
                control_sub,
                start_ports,
            },
            belief_pub,
            own_belief_sub,
            belief_notifier,
            control_herald,
            estimate_pub,
            estimate_notifier,
            recorder_waits,
            layout,
        })
    }

    /// The inputs, and the outputs with `filter`'s belief in the belief service.
    fn with_filter(self, filter: Filter, cfg: &RoleConfig) -> Result<(Inputs, Outputs)> {
        if filter.layout() != self.layout {
            bail!(
                "the estimator's filter has {} values, its belief service {}",
                filter.layout().len(),
                self.layout.len()
            );
        }
        let outputs = Outputs {
            n_v: cfg.scenario().n_agents(),
            method: cfg.swarm().method(),
            belief: SharedBelief::new(filter, self.belief_pub, self.own_belief_sub),
            belief_notifier: self.belief_notifier,
            control_herald: self.control_herald,
            estimate_pub: self.estimate_pub,
            estimate_notifier: self.estimate_notifier,
            estimate_every: if cfg.swarm().pace().is_asap() {
                ESTIMATES_PER_RECORDER_WAKE
            } else {
                1
            },
            recorder_waits: self.recorder_waits,
            waited: Duration::ZERO,
        };
        Ok((self.inputs, outputs))
    }
}

/// Where the estimator's time goes, for its latency histograms and its closing line.
struct Timing {
    probe: Probe,
    update: Duration,
    /// The estimates and the sends, the prediction ahead left out.
    publish: Duration,
    predict: Duration,
}

impl Timing {
    /// What a publish took: the belief's send, if one went out, and the prediction
    /// ahead made after it.
    fn published(&mut self, times: &PublishTimes) {
        if times.sent_at.is_some() {
            self.probe.compute("belief_publish", times.belief);
        }
        if let Some(d) = times.predict {
            self.probe.compute("filter_predict", d);
            self.predict += d;
        }
    }
}

/// What the tick assembly says about controls and samples, logged as the estimator's.
fn warn(message: String) {
    tracing::warn!("estimator: {message}");
}

/// The estimator between its ports and its filter: the tick assembly, the filter's
/// stream, the herald of the control, the checkpoints and the timing.
struct Estimator<'a> {
    scenario: &'a Scenario,
    method: Method,
    inputs: &'a Inputs,
    outputs: Outputs,
    assembly: TickAssembly,
    /// What the assembly derives from the ticks so far, for the checkpoints: the same
    /// steps a replay of the log takes ([`Replayed::advance`]).
    replayed: Replayed,
    rng: StreamRng,
    herald: Herald,
    /// Whether the planner is told a belief is coming as each update begins:
    /// announcements let a waiter wake on the other CPU while the sender works, not
    /// when the roles share one (`--pin-roles`).
    announce: bool,
    start_wait: StartWait,
    /// A restarted estimator sends its belief again once started: the planner may
    /// never have received it from the one that died.
    resend_belief: bool,
    /// How long the next wait may block.
    timeout: Duration,
    waiter: AdaptiveWait,
    /// The agents whose sample queues to read after a wake.
    queues_to_read: Vec<bool>,
    timing: Timing,
    checkpoints: Checkpoints,
}

impl<'a> Estimator<'a> {
    fn new(
        cfg: &'a RoleConfig,
        inputs: &'a Inputs,
        outputs: Outputs,
        rng: StreamRng,
        replayed: Option<Replayed>,
    ) -> Self {
        let (scenario, swarm) = (cfg.scenario(), cfg.swarm());
        let n_v = scenario.n_agents();
        let config = AssemblyConfig {
            n_v,
            last_tick: scenario.ticks(),
            u_max_rad: scenario.max_bank_rad(),
            period: swarm.pace().tick_period(),
            sample_timeout: swarm.sample_timeout(),
        };
        let progress = replayed.clone().unwrap_or_else(|| Replayed::start(n_v));
        let assembly = match (replayed, cfg.resume()) {
            (Some(replayed), Some(resume)) => {
                // Realtime deadlines count from the run's start, not this process's.
                let now = Instant::now();
                let start = resume.start_ns.map_or(now, |ns| {
                    now.checked_sub(Duration::from_nanos(mono_ns().saturating_sub(ns)))
                        .unwrap_or(now)
                });
                TickAssembly::resumed(config, replayed, resume.rejected, start)
            }
            _ => TickAssembly::new(config),
        };
        let herald = Herald::new(n_v, cfg.is_pinned());
        Self {
            scenario,
            method: swarm.method(),
            inputs,
            outputs,
            resend_belief: assembly.started(),
            assembly,
            replayed: progress,
            rng,
            herald,
            announce: !cfg.is_pinned(),
            start_wait: StartWait::default(),
            timeout: WAKE_PERIOD,
            waiter: AdaptiveWait::new(swarm.adaptive_wait(), swarm.spin()),
            queues_to_read: vec![true; n_v],
            timing: Timing {
                probe: Probe::new(cfg.latency_dir(), "estimator"),
                update: Duration::ZERO,
                publish: Duration::ZERO,
                predict: Duration::ZERO,
            },
            checkpoints: Checkpoints::new(cfg.checkpoint_dir().map(Into::into), scenario, swarm.method()),
        }
    }

    /// Runs the ticks until the launcher says stop or a signal comes.
    fn run_until_stopped(&mut self, waitset: &WaitSet<ipc::Service>) -> Result<Ending> {
        loop {
            if let Some(ending) = self.wait(waitset)? {
                return Ok(ending);
            }
            if self.inputs.life.started() && !self.assembly.started() && !self.start()? {
                continue;
            }
            // A restarted planner (or this restarted estimator) needs the newest belief.
            if self.inputs.life.take_republish() || (self.resend_belief && self.inputs.life.started()) {
                self.resend_belief = false;
                if self.assembly.tick() < self.scenario.ticks() {
                    self.outputs
                        .send_belief(self.assembly.tick(), self.assembly.active_mask())?;
                }
            }
            self.gather()?;
            match self.assembly.poll(Instant::now()) {
                Poll::Idle => continue,
                Poll::Wait(d) => {
                    self.timeout = d;
                    continue;
                }
                Poll::Ready => {}
            }
            self.close_tick()?;
        }
    }

    /// Blocks until something wakes the estimator (at most until the herald's
    /// announcement is due), announces the control if it is, and reads the
    /// lifecycle; how the loop ends, once it does.
    fn wait(&mut self, waitset: &WaitSet<ipc::Service>) -> Result<Option<Ending>> {
        let timeout = self.herald.wait(self.timeout, Instant::now());
        if self.waiter.wait(waitset, timeout)? == Woke::Terminate {
            return Ok(Some(Ending::Terminated));
        }
        if self.herald.take_due(Instant::now())
            && self.outputs.control_herald.is_some()
            && !self
                .inputs
                .control_sub
                .has_samples()
                .ix("failed to look for controls")?
        {
            // The control is not out yet: the agents wake now and watch for it.
            self.outputs.announce_control()?;
        }
        self.inputs.life.poll()?;
        Ok(self.inputs.life.stopped().then_some(Ending::Stopped))
    }

    /// At START: waits for the starts agents report, builds the prior from them and
    /// publishes it (tick 0). False while a reported start is still awaited.
    fn start(&mut self) -> Result<bool> {
        let n_v = self.scenario.n_agents();
        let Some(reported) = self
            .start_wait
            .poll(&self.inputs.start_ports, n_v, Instant::now())?
        else {
            // An agent's start wakes this loop through `agents/event`.
            drain(&self.inputs.agents_listener)?;
            self.timeout = starts::START_POLL;
            return Ok(false);
        };
        if !reported.is_empty() {
            let mut with_starts = self.scenario.clone();
            for (agent_idx, pose) in &reported {
                with_starts = with_starts.with_start(*agent_idx, &Pose::from(*pose));
            }
            // The same draws from the same stream: only those agents' EKF means move.
            let (prior, rng) = Filter::prior(&with_starts, self.method);
            self.outputs.belief.replace_prior(prior)?;
            self.rng = rng;
            self.timeout = WAKE_PERIOD;
        }
        self.assembly.start(Instant::now());
        let no_samples = vec![None; n_v];
        let used = Used::of(&self.assembly, self.assembly.controls(), &no_samples, 0);
        let prior = UpdateReport::prior(self.scenario.filter().particles);
        let times = self.outputs.publish(0, prior, self.scenario.ticks() == 0, used)?;
        self.timing.published(&times);
        Ok(true)
    }

    /// Reads the controls that came and feeds them to the assembly (and their planning
    /// time to the herald).
    fn read_controls(&mut self) -> Result<()> {
        while let Some(c) = self
            .inputs
            .control_sub
            .receive()
            .ix("failed to receive a control")?
        {
            self.herald.planned(c.payload().plan_us);
            self.assembly.control(c.payload(), Instant::now(), &mut warn);
        }
        Ok(())
    }

    /// Reads the controls, then the samples of the agents that notified, into the
    /// assembly.
    fn gather(&mut self) -> Result<()> {
        self.read_controls()?;
        // An agent's event names it (`ipc::sample_event_id`): only the queues of the
        // agents that notified need a look. A wake without such an event (the wake
        // period, a deadline, a plain `notify()` from the bridge or a shim) looks at
        // all. A sample sent after the drain comes with an event of its own.
        let inputs = self.inputs;
        let notified = drain(&inputs.agents_listener)?;
        self.queues_to_read.fill(notified.is_empty());
        for id in notified {
            match agent_of_sample_event(id, inputs.sample_subs.len()) {
                Some(agent_idx) => self.queues_to_read[agent_idx] = true,
                None => self.queues_to_read.fill(true),
            }
        }
        for (agent_idx, sub) in inputs.sample_subs.iter().enumerate() {
            if !self.queues_to_read[agent_idx] {
                continue;
            }
            while let Some(s) = sub.receive().ix("failed to receive a sample")? {
                // A sample for the open tick before its control: an honest agent sent it
                // after the control, which is then in the queue; a sample sent before
                // (a tick opened early) finds none and is a future tick.
                if self.assembly.awaits_control(s.payload()) {
                    self.read_controls()?;
                }
                if self.assembly.sample(agent_idx, s.payload(), &mut warn) {
                    self.timing.probe.hop("sample", s.payload().stamp_ns);
                }
            }
        }
        Ok(())
    }

    /// Closes the open tick: the filter's update, the publish, the checkpoint.
    fn close_tick(&mut self) -> Result<()> {
        self.assembly.close(&mut warn);
        self.herald.cancel();
        let tick = self.assembly.closed().tick;
        if self.announce && tick < self.scenario.ticks() {
            // The planner wakes while this update runs (its wake-up off the tick's path).
            self.outputs.announce_belief()?;
        }
        let (report, update_time) = self.update()?;
        let times = self.publish(report, update_time)?;
        if self.checkpoints.due(tick) {
            // The belief just sent and the stream after the tick.
            let (outputs, rng, replayed) = (&self.outputs, &self.rng, &self.replayed);
            self.checkpoints.write(|| Checkpoint {
                tick,
                word_pos: rng.get_word_pos(),
                data: outputs.belief.view().data.to_vec(),
                moves: outputs.belief.move_state(),
                replayed: replayed.clone(),
            });
        }
        self.timeout = self.assembly.wait_after_close(Instant::now());
        if let Some(at) = times.sent_at {
            self.herald.belief_sent(at);
        }
        Ok(())
    }

    /// The filter's update with the closed tick's inputs; how long it took.
    fn update(&mut self) -> Result<(UpdateReport, Duration)> {
        let closed = self.assembly.closed();
        let t_update = Instant::now();
        let report = self
            .outputs
            .belief
            .update(closed.controls, closed.samples, &mut self.rng)?;
        let update_time = t_update.elapsed();
        self.replayed
            .advance(closed.tick, closed.controls, closed.samples);
        self.timing.update += update_time;
        self.timing.probe.compute("filter_update", update_time);
        Ok((report, update_time))
    }

    /// Publishes the closed tick's estimate and (before the last tick) its belief.
    fn publish(&mut self, report: UpdateReport, update_time: Duration) -> Result<PublishTimes> {
        let t_publish = Instant::now();
        let closed = self.assembly.closed();
        let used = Used::of(
            &self.assembly,
            closed.controls,
            closed.samples,
            update_time.as_nanos() as u64,
        );
        let last = closed.tick == self.scenario.ticks();
        let times = self.outputs.publish(closed.tick, report, last, used)?;
        self.timing.published(&times);
        self.timing.probe.compute("estimates", times.estimates);
        // The prediction ahead ran inside the send, after the planner was woken.
        self.timing.publish += t_publish
            .elapsed()
            .saturating_sub(times.predict.unwrap_or_default());
        Ok(times)
    }

    /// Logs what the run cost and writes the latency histograms.
    fn finish(self, ending: Ending) -> Result<()> {
        self.checkpoints.finish();
        let waits = self.outputs.recorder_waits.count();
        if waits > 0 {
            tracing::info!(
                "estimator: waited for the recorder {waits} time(s), {:.1} ms in all (it had {RECORDER_BUFFER} \
                 estimates unread)",
                self.outputs.waited.as_secs_f64() * 1e3,
            );
        }
        let tick = self.assembly.tick();
        lifecycle::finish(
            "estimator",
            ending,
            tick,
            &self.timing.probe,
            ("tick", tick),
            &[
                ("filter update", self.timing.update),
                ("estimates and publishing", self.timing.publish),
                ("filter prediction ahead", self.timing.predict),
            ],
        )
    }
}
