//! `swarmloc estimator`: the filter process. After the start it publishes the prior
//! (belief and estimate of tick 0); then, per tick, it feeds the controls and samples
//! it receives to the [`assembly::TickAssembly`], and when the open tick closes it
//! updates the filter with the applied bank angles and SNRs and publishes the belief
//! of the tick (before the last tick) and the estimate summary (with the inputs it
//! used and the rejection counts).
//!
//! Samples pass the [`gate::SampleGate`] inside the assembly: each agent's sample of
//! each tick is used at most once; what is rejected is counted by reason and logged
//! once per reason.

pub mod assembly;
pub mod gate;
pub mod herald;
pub mod resume;
pub mod shared;
pub mod starts;

use crate::runtime::config::RoleConfig;
use crate::runtime::ipc::{Ipc, IxContext, Pub, RecorderWaits, SAMPLE_BUFFER, agent_of_sample_event};
use crate::runtime::latency::{Probe, mono_ns};
use crate::runtime::lifecycle::{self, AdaptiveWait, Ending, Lifecycle, WAKE_PERIOD, Woke, drain};
use crate::runtime::role::Role;
use anyhow::Result;
use assembly::{Poll, TickAssembly};
use herald::Herald;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::EventId;
use iceoryx2::prelude::ipc;
use shared::SharedBelief;
use std::time::{Duration, Instant};
use swarmloc_common::wire::{self, BeliefHeader, EstimateSummary, MAX_AGENTS, PROTOCOL_VERSION};
use swarmloc_common::{BeliefLayout, Method};
use swarmloc_estimator::{Filter, UpdateReport};

/// What the filter used at a tick, for the estimate summary.
struct Used<'a> {
    active: u64,
    bank: &'a [f64],
    snr: &'a [Option<f64>],
    update_ns: u64,
    rejected: [u32; wire::REJECTION_KINDS],
}

/// How long the parts of publishing took.
struct PublishTimes {
    /// The belief's send (it is written in place: no copy), up to its notify.
    belief: Duration,
    /// The summary statistics (off the planner's path).
    estimates: Duration,
    /// Whether a belief went out.
    sent: bool,
    /// The prediction ahead from it, when one was made (after the planner's wake-up).
    predict: Option<Duration>,
    /// When the belief went out (its notify), if it did.
    sent_at: Option<Instant>,
}

/// The estimator's publishers: the belief to the planner, the summary to the recorder;
/// and the filter, whose belief lives in the belief service's shared memory.
struct Outputs {
    n_v: usize,
    method: Method,
    belief: SharedBelief,
    belief_notifier: Notifier<ipc::Service>,
    estimate_pub: Pub<EstimateSummary>,
    estimate_notifier: Notifier<ipc::Service>,
    /// The recorder is woken every this many ticks (and at the last).
    estimate_every: u32,
    /// How often the estimate's send found the recorder's queue full (backpressure),
    /// and how long those sends took in all.
    recorder_waits: std::sync::Arc<RecorderWaits>,
    waited: Duration,
}

/// Under `--pace asap` the recorder (the launcher) is woken for every this many
/// estimates and the last, not for each: it is off the tick's path and reads what
/// waits in its queue of [`crate::runtime::ipc::RECORDER_BUFFER`] (256) at each wake
/// (and at its wake period), so on a machine with fewer cores than processes a tick
/// no longer shares a core with a recorder's wake-up. Under `--pace realtime` every
/// estimate wakes it.
pub const ESTIMATES_PER_RECORDER_WAKE: u32 = 16;

impl Outputs {
    /// Publishes the estimate summary of `tick` and then, unless it is the `last`
    /// (nobody plans on it), its belief. The summary goes first so that a crash between
    /// the two can never leave the planner acting on a tick the record lacks: a
    /// restarted estimator rebuilds to the last recorded tick and sends its belief
    /// again ([`Self::send_belief`]).
    fn publish(&mut self, tick: u32, rep: UpdateReport, last: bool, used: Used) -> Result<PublishTimes> {
        let (mut bank_rad, mut snr, mut sampled) = ([0.0; MAX_AGENTS], [0.0; MAX_AGENTS], 0u64);
        bank_rad[..used.bank.len()].copy_from_slice(used.bank);
        for (i, z) in used.snr.iter().enumerate() {
            if let Some(z) = z {
                snr[i] = *z;
                sampled |= 1 << i;
            }
        }
        let t_estimates = Instant::now();
        let b = self.belief.view();
        let (target_est, agent_est) = b.position_estimates();
        let cov = b.target_cov();
        let mut agent_mean = [0.0; 2 * MAX_AGENTS];
        for (i, e) in agent_est.iter().enumerate() {
            agent_mean[2 * i] = e.x;
            agent_mean[2 * i + 1] = e.y;
        }
        let estimates = t_estimates.elapsed();
        let summary = EstimateSummary {
            version: PROTOCOL_VERSION,
            tick,
            n_agents: self.n_v as u32,
            resampled: u32::from(rep.resampled),
            // The tick's end: the belief goes out right after; the tick period runs
            // from one tick's end to the next.
            stamp_ns: mono_ns(),
            sampled,
            update_ns: used.update_ns,
            rejected: used.rejected,
            n_eff: rep.n_eff,
            target_mean: [target_est.x, target_est.y],
            target_cov: [cov[(0, 0)], cov[(0, 1)], cov[(1, 0)], cov[(1, 1)]],
            agent_mean,
            bank_rad,
            snr,
        };
        // Waits while the recorder has a full queue (`Ipc::estimate_publisher`).
        let (waits, t_send) = (self.recorder_waits.count(), Instant::now());
        self.estimate_pub
            .send_copy(summary)
            .ix("failed to publish the estimate")?;
        if self.recorder_waits.count() != waits {
            self.waited += t_send.elapsed();
        }
        if last || tick.is_multiple_of(self.estimate_every) {
            self.estimate_notifier.notify().ix("failed to notify")?;
        }
        let (belief, predict, sent_at) = if last {
            self.belief.discard();
            (Duration::ZERO, None, None)
        } else {
            let (belief, predict, at) = self.send_belief(tick, used.active)?;
            (belief, predict, Some(at))
        };
        Ok(PublishTimes {
            belief,
            estimates,
            sent: !last,
            predict,
            sent_at,
        })
    }

    /// Sends belief `tick` (the update's, or the last one again) to the planner,
    /// planning for the agents in `active`; returns how long the send took and, when
    /// it made one, how long the prediction ahead from it took, and when it went out.
    fn send_belief(&mut self, tick: u32, active: u64) -> Result<(Duration, Option<Duration>, Instant)> {
        // Stamped when the sample is ready, just before its send: the belief hop is the
        // transport and the wake-up.
        let send = self.belief.send(BeliefHeader {
            version: PROTOCOL_VERSION,
            tick,
            n_agents: self.n_v as u32,
            method: wire::method_code(self.method),
            n_particles: self.belief.view().layout.n_particles as u64,
            stamp_ns: 0,
            active,
        })?;
        self.belief_notifier.notify().ix("failed to notify")?;
        let sent_at = Instant::now();
        self.belief.take_back()?;
        // While the planner plans on it and the agents fly: the part of the next
        // update that does not depend on the bank angles (`SharedBelief::predict`).
        let t_predict = Instant::now();
        let predict = self.belief.predict().then(|| t_predict.elapsed());
        Ok((send, predict, sent_at))
    }
}

pub fn run(cfg: &RoleConfig) -> Result<()> {
    let scenario = cfg.scenario();
    cfg.pin()?;
    let method = cfg.swarm().method();
    let pace = cfg.swarm().pace();
    let n_v = scenario.n_agents();
    // A restarted estimator rebuilds its state (`resume`) on a thread of its own while
    // this one joins the run's services and opens every port: the two take about as
    // long.
    let t_start = Instant::now();
    let rebuilding = cfg.resume().map(|resume| {
        let (scenario, from) = (scenario.clone(), resume.from.clone());
        std::thread::spawn(move || {
            let t = Instant::now();
            resume::rebuild(&scenario, method, &from).map(|r| (r, t.elapsed()))
        })
    });
    let mut ipc = Ipc::new(cfg.run_id().as_str(), n_v, &Role::Estimator.to_string())?;
    let life = Lifecycle::new(&mut ipc)?;
    // Every port before the rebuild is awaited: the belief's size is the scenario's.
    let layout = BeliefLayout::new(scenario.filter().particles, n_v);
    let (belief_pub, belief_notifier) = ipc.belief_publisher(layout.len())?;
    let own_belief_sub = ipc.belief_self_subscriber()?;
    let (estimate_pub, estimate_notifier, recorder_waits) = ipc.estimate_publisher()?;
    let sample_subs = (0..n_v)
        .map(|i| ipc.sample_subscriber(i, SAMPLE_BUFFER))
        .collect::<Result<Vec<_>>>()?;
    let agents_listener = ipc.agents_listener()?;
    // Announcements (the belief's to the planner, the control's to the agents) let a
    // waiter wake on the other CPU while the sender works: not when the roles share one.
    let announce = !cfg.is_pinned();
    let mut herald = Herald::new(n_v, !announce);
    let control_herald = if herald.is_on() {
        Some(ipc.control_herald()?)
    } else {
        None
    };
    // The starts that agents report: read once, at START, before the prior goes out.
    let start_ports = ipc.start_ports()?;
    let mut start_wait = starts::StartWait::default();
    // Controls are read whenever a sample or the wake period wakes this process: a
    // tick's samples follow its control, so it is in by then.
    let control_sub = ipc.control_subscriber(4)?;

    // First-touch page faults of a large belief cost tens of ms: take them now.
    let warm = belief_pub
        .loan_slice_uninit(layout.len())
        .ix("failed to loan a belief")?;
    drop(warm.write_from_fn(|_| 0.0));

    // The same prior and estimator stream as `swarmloc run`; a restarted estimator
    // replays the run's input log through them to where the one that died was.
    let (filter, mut est_rng, replayed) = match rebuilding {
        None => {
            let (f, r) = Filter::prior(scenario, method);
            (f, r, None)
        }
        Some(h) => {
            let joined = t_start.elapsed();
            let ((f, r, rep), took) = h
                .join()
                .map_err(|_| anyhow::anyhow!("the estimator's rebuild panicked"))??;
            tracing::info!(
                "estimator: restarted; rebuilt the filter to tick {} from the input log in {:.1} ms (joining \
                 the run's services and opening its ports took {:.1} ms beside it)",
                rep.tick,
                took.as_secs_f64() * 1e3,
                joined.as_secs_f64() * 1e3
            );
            (f, r, Some(rep))
        }
    };
    if filter.layout() != layout {
        anyhow::bail!(
            "the estimator's filter has {} values, its belief service {}",
            filter.layout().len(),
            layout.len()
        );
    }

    let mut out = Outputs {
        n_v,
        method,
        belief: SharedBelief::new(filter, belief_pub, own_belief_sub),
        belief_notifier,
        estimate_pub,
        estimate_notifier,
        estimate_every: if pace.is_asap() {
            ESTIMATES_PER_RECORDER_WAKE
        } else {
            1
        },
        recorder_waits,
        waited: Duration::ZERO,
    };

    let waitset = lifecycle::waitset()?;
    let _guards = lifecycle::attach_all(&waitset, &[&life.listener, &agents_listener])?;
    life.announce(Role::Estimator.ready_id())?;

    // What the assembly derives from the ticks so far, for the checkpoints: the same
    // steps a replay of the log takes (`assembly::Replayed::advance`).
    let mut derived = replayed.clone().unwrap_or_else(|| assembly::Replayed::start(n_v));
    let mut asm = match (replayed, cfg.resume()) {
        (Some(rep), Some(resume)) => {
            let rejected = resume.rejected;
            // Realtime deadlines count from the run's start, not this process's.
            let now = Instant::now();
            let start = resume.start_ns.map_or(now, |ns| {
                now.checked_sub(Duration::from_nanos(mono_ns().saturating_sub(ns)))
                    .unwrap_or(now)
            });
            TickAssembly::resumed(
                n_v,
                scenario.ticks(),
                scenario.max_bank_rad(),
                pace.tick_period(),
                cfg.swarm().sample_timeout(),
                rep,
                rejected,
                start,
            )
        }
        _ => TickAssembly::new(
            n_v,
            scenario.ticks(),
            scenario.max_bank_rad(),
            pace.tick_period(),
            cfg.swarm().sample_timeout(),
        ),
    };
    // A restarted estimator sends its belief again once started: the planner may never
    // have received it from the one that died.
    let mut resend_belief = asm.started();
    let mut say = |m: String| tracing::warn!("estimator: {m}");
    let mut timeout = WAKE_PERIOD;
    let (mut update_time, mut publish_time, mut predict_time) =
        (Duration::ZERO, Duration::ZERO, Duration::ZERO);
    let mut probe = Probe::new(cfg.latency_dir(), "estimator");
    let mut waiter = AdaptiveWait::new(cfg.swarm().adaptive_wait(), cfg.swarm().spin());
    // The sample queues to look at after a wake.
    let mut look = vec![true; n_v];
    // Checkpoints (`resume`): the belief, the stream, the assembly and, for
    // `lookahead`, the move step's history.
    let checkpoint_dir = cfg.checkpoint_dir();
    let mut checkpointing: Option<std::thread::JoinHandle<Result<()>>> = None;
    // What the checkpoints cost the ticks that took them (the copy of the belief and
    // the writer's start; the write is the writer's).
    let (mut checkpoints, mut checkpoints_skipped, mut checkpoint_time) = (0u32, 0u32, Duration::ZERO);
    let ending = loop {
        if waiter.wait(&waitset, herald.wait(timeout, Instant::now()))? == Woke::Terminate {
            break Ending::Terminated;
        }
        if herald.take_due(Instant::now())
            && let Some(n) = &control_herald
            && !control_sub.has_samples().ix("failed to look for controls")?
        {
            // The control is not out yet: the agents wake now and watch for it.
            n.notify_with_custom_event_id(EventId::new(wire::control_event::COMING))
                .ix("failed to notify")?;
        }
        life.poll()?;
        if life.stopped() {
            break Ending::Stopped;
        }
        if life.started() && !asm.started() {
            let Some(reported) = start_wait.poll(&start_ports, n_v, Instant::now())? else {
                // An agent's start wakes this loop through `agents/event`.
                drain(&agents_listener)?;
                timeout = starts::START_POLL;
                continue;
            };
            if !reported.is_empty() {
                let mut with_starts = scenario.clone();
                for (i, pose) in &reported {
                    with_starts = with_starts.with_start(*i, &swarmloc_common::Pose::from(*pose));
                }
                // The same draws from the same stream: only those agents' EKF means move.
                let (prior, rng) = Filter::prior(&with_starts, method);
                out.belief.replace_prior(prior)?;
                est_rng = rng;
                timeout = WAKE_PERIOD;
            }
            asm.start(Instant::now());
            let none = vec![None; n_v];
            let used = Used {
                active: asm.active_mask(),
                bank: asm.controls(),
                snr: &none,
                update_ns: 0,
                rejected: asm.rejected(),
            };
            let prior = UpdateReport::prior(scenario.filter().particles);
            let t = out.publish(0, prior, scenario.ticks() == 0, used)?;
            if t.sent {
                probe.compute("belief_publish", t.belief);
            }
            if let Some(d) = t.predict {
                probe.compute("filter_predict", d);
                predict_time += d;
            }
        }
        // A restarted planner (or this restarted estimator) needs the newest belief.
        if life.take_republish() || (resend_belief && life.started()) {
            resend_belief = false;
            if asm.tick() < scenario.ticks() {
                out.send_belief(asm.tick(), asm.active_mask())?;
            }
        }
        while let Some(c) = control_sub.receive().ix("failed to receive a control")? {
            herald.planned(c.payload().plan_us);
            asm.control(c.payload(), Instant::now(), &mut say);
        }
        // An agent's event names it (`ipc::sample_event_id`): only the queues of the
        // agents that notified need a look. A wake without such an event (the wake
        // period, a deadline, a plain `notify()` from the bridge or a shim) looks at
        // all. A sample sent after the drain comes with an event of its own.
        let notified = drain(&agents_listener)?;
        look.fill(notified.is_empty());
        for id in notified {
            match agent_of_sample_event(id, n_v) {
                Some(i) => look[i] = true,
                None => look.fill(true),
            }
        }
        for (i, sub) in sample_subs.iter().enumerate() {
            if !look[i] {
                continue;
            }
            while let Some(s) = sub.receive().ix("failed to receive a sample")? {
                // A sample for the open tick before its control: an honest agent sent it
                // after the control, which is then in the queue; a sample sent before
                // (a tick opened early) finds none and is a future tick.
                if asm.awaits_control(s.payload()) {
                    while let Some(c) = control_sub.receive().ix("failed to receive a control")? {
                        herald.planned(c.payload().plan_us);
                        asm.control(c.payload(), Instant::now(), &mut say);
                    }
                }
                if asm.sample(i, s.payload(), &mut say) {
                    probe.hop("sample", s.payload().stamp_ns);
                }
            }
        }
        match asm.poll(Instant::now()) {
            Poll::Idle => continue,
            Poll::Wait(d) => {
                timeout = d;
                continue;
            }
            Poll::Ready => {}
        }
        asm.close(&mut say);
        herald.cancel();
        let closed = asm.closed();
        if announce && closed.tick < scenario.ticks() {
            // The planner wakes while this update runs (its wake-up off the tick's path)
            // and watches for the belief (`lifecycle::Watch`).
            out.belief_notifier
                .notify_with_custom_event_id(EventId::new(wire::belief_event::COMING))
                .ix("failed to notify")?;
        }
        let t_update = Instant::now();
        let rep = out.belief.update(closed.controls, closed.samples, &mut est_rng)?;
        let t_publish = Instant::now();
        let (tick, d_update) = (closed.tick, t_publish - t_update);
        derived.advance(tick, closed.controls, closed.samples);
        update_time += d_update;
        probe.compute("filter_update", d_update);
        let used = Used {
            active: asm.active_mask(),
            bank: closed.controls,
            snr: closed.samples,
            update_ns: d_update.as_nanos() as u64,
            rejected: asm.rejected(),
        };
        let t = out.publish(tick, rep, tick == scenario.ticks(), used)?;
        if t.sent {
            probe.compute("belief_publish", t.belief);
        }
        probe.compute("estimates", t.estimates);
        // The prediction ahead ran inside the send, after the planner was woken.
        if let Some(d) = t.predict {
            probe.compute("filter_predict", d);
            predict_time += d;
        }
        publish_time += t_publish.elapsed().saturating_sub(t.predict.unwrap_or_default());
        if let Some(dir) = checkpoint_dir
            && tick.is_multiple_of(resume::CHECKPOINT_EVERY)
            && tick < scenario.ticks()
        {
            // The belief just sent and the stream after the tick; written off the
            // tick's path, one write at a time: while the last one is still being
            // written (a loaded machine), this tick's is skipped rather than waited
            // for (a restart then starts from an older one).
            if checkpointing.as_ref().is_some_and(|w| !w.is_finished()) {
                checkpoints_skipped += 1;
            } else {
                let t_cp = Instant::now();
                if let Some(w) = checkpointing.take()
                    && let Ok(Err(e)) = w.join()
                {
                    tracing::warn!("estimator: {e:#}");
                }
                let cp = resume::Checkpoint {
                    tick,
                    word_pos: est_rng.get_word_pos(),
                    data: out.belief.view().data.to_vec(),
                    moves: out.belief.move_state(),
                    replayed: derived.clone(),
                };
                let (dir, scen) = (dir.to_path_buf(), scenario.clone());
                checkpointing = Some(std::thread::spawn(move || {
                    resume::write_checkpoint(&dir, &scen, method, &cp)
                }));
                checkpoint_time += t_cp.elapsed();
                checkpoints += 1;
            }
        }
        timeout = asm.wait_after_close(Instant::now());
        if let Some(at) = t.sent_at {
            herald.belief_sent(at);
        }
    };
    if let Some(w) = checkpointing.take()
        && let Ok(Err(e)) = w.join()
    {
        tracing::warn!("estimator: {e:#}");
    }
    if checkpoints > 0 {
        tracing::info!(
            "estimator: wrote {checkpoints} checkpoint(s), {:.1} µs of the tick each on average; skipped \
             {checkpoints_skipped} (the last still being written)",
            checkpoint_time.as_secs_f64() * 1e6 / f64::from(checkpoints)
        );
    }
    if out.recorder_waits.count() > 0 {
        tracing::info!(
            "estimator: waited for the recorder {} time(s), {:.1} ms in all (it had {} estimates unread)",
            out.recorder_waits.count(),
            out.waited.as_secs_f64() * 1e3,
            crate::runtime::ipc::RECORDER_BUFFER
        );
    }
    lifecycle::finish(
        "estimator",
        ending,
        asm.tick(),
        &probe,
        ("tick", asm.tick()),
        &[
            ("filter update", update_time),
            ("estimates and publishing", publish_time),
            ("filter prediction ahead", predict_time),
        ],
    )
}
