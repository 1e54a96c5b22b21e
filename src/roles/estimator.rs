//! `swarmloc estimator`: the filter process. After the start it publishes the prior
//! (belief and estimate of tick 0); then, per tick, it waits for every agent's sample
//! of tick t until the sample deadline, updates the filter with the applied bank
//! angles and SNRs, and publishes the estimate summary (with the inputs it used and
//! the rejection counts) and, before the last tick, the belief of tick t.
//!
//! Samples pass a [`SampleGate`]: each agent's sample of each tick is used at most
//! once; what is rejected is counted by reason and logged once per reason. The sample
//! deadline is `--sample-timeout-ms` after the tick's control arrived (`--pace asap`)
//! or the tick's end (`--pace realtime`). An agent with no sample by the deadline counts as missing for that tick
//! (its EKFs only predict, with the commanded bank angle) and is not waited for again
//! until it sends a sample: a lost agent costs one deadline, not one per tick, and a
//! restarted one rejoins at the tick its next sample is for.

use super::{Ending, Ipc, IxContext, Lifecycle, RoleArgs, Woke, drain, now_ns, report, wait};
use anyhow::Result;
use std::time::{Duration, Instant};
use swarmloc_common::wire::{
    self, BeliefHeader, EstimateSummary, MAX_AGENTS, PROTOCOL_VERSION, Rejection, SampleGate,
};
use swarmloc_estimator::{Filter, UpdateReport};

pub fn run(args: &RoleArgs) -> Result<()> {
    let scenario = args.load()?;
    args.pin()?;
    let method = args.swarm.method.method();
    let n_v = scenario.n_agents();
    let mut ipc = Ipc::new(&args.run_id, n_v, "estimator")?;
    let life = Lifecycle::new(&mut ipc)?;
    // The same prior and estimator stream as `swarmloc run`.
    let (mut filter, mut est_rng) = crate::trial::new_filter(&scenario, method);
    let layout = filter.layout();
    let (belief_pub, belief_notifier) = ipc.belief_publisher(layout.len())?;
    let (estimate_pub, estimate_notifier) = ipc.estimate_publisher()?;
    let sample_subs = (0..n_v)
        .map(|i| ipc.sample_subscriber(i, super::SAMPLE_BUFFER))
        .collect::<Result<Vec<_>>>()?;
    let agents_listener = ipc.agents_listener()?;
    // Controls are read whenever a sample or the wake period wakes this process: a
    // tick's samples follow its control, so it is in by then.
    let control_sub = ipc.control_subscriber(4)?;

    // First-touch page faults of a large belief cost tens of ms: take them now.
    let warm = belief_pub
        .loan_slice_uninit(layout.len())
        .ix("failed to loan a belief")?;
    drop(warm.write_from_fn(|_| 0.0));

    // What the filter used at a tick: the bank angle per agent and, where sampled, the SNR.
    struct Used<'a> {
        active: u64,
        bank: &'a [f64],
        snr: &'a [Option<f64>],
        update_ns: u64,
        rejected: [u32; wire::REJECTION_KINDS],
    }
    // The belief goes out first: the planner needs it, and the summary statistics
    // (only the recorder reads them) are then computed while it plans. Returns the
    // time of the belief's copy-and-send and of the statistics.
    let publish = |tick: u32,
                   filter: &Filter,
                   rep: UpdateReport,
                   last: bool,
                   used: Used|
     -> Result<(Duration, Duration)> {
        let b = filter.belief();
        let (mut bank_rad, mut snr, mut sampled) = ([0.0; MAX_AGENTS], [0.0; MAX_AGENTS], 0u64);
        bank_rad[..used.bank.len()].copy_from_slice(used.bank);
        for (i, z) in used.snr.iter().enumerate() {
            if let Some(z) = z {
                snr[i] = *z;
                sampled |= 1 << i;
            }
        }
        let t_belief = Instant::now();
        // The tick's end: from here the planner can work on it.
        let tick_end_ns = now_ns();
        if !last {
            let mut s = belief_pub
                .loan_slice_uninit(layout.len())
                .ix("failed to loan a belief")?
                .write_from_slice(b.data);
            // Stamped after the copy: the belief hop is the transport and the wake-up;
            // the copy is the `belief_publish` stage.
            *s.user_header_mut() = BeliefHeader {
                version: PROTOCOL_VERSION,
                tick,
                n_agents: n_v as u32,
                method: wire::method_code(method),
                n_particles: layout.n_particles as u64,
                stamp_ns: now_ns(),
                active: used.active,
            };
            s.send().ix("failed to publish the belief")?;
            belief_notifier.notify().ix("failed to notify")?;
        }
        let t_estimates = Instant::now();
        let (target_est, agent_est) = crate::trial::belief_estimates(&b);
        let cov = b.target_cov();
        let mut agent_mean = [0.0; 2 * MAX_AGENTS];
        for (i, e) in agent_est.iter().enumerate() {
            agent_mean[2 * i] = e.x;
            agent_mean[2 * i + 1] = e.y;
        }
        let estimates_time = t_estimates.elapsed();
        let summary = EstimateSummary {
            version: PROTOCOL_VERSION,
            tick,
            n_agents: n_v as u32,
            resampled: u32::from(rep.resampled),
            // When the belief of this tick went out, not when this summary did: the
            // tick period runs from belief to belief (the summary is off that path).
            stamp_ns: tick_end_ns,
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
        estimate_pub
            .send_copy(summary)
            .ix("failed to publish the estimate")?;
        estimate_notifier.notify().ix("failed to notify")?;
        Ok((t_estimates - t_belief, estimates_time))
    };

    let waitset = super::waitset()?;
    let _guards = super::attach_all(&waitset, &[&life.listener, &agents_listener])?;
    life.announce(wire::ready_id::ESTIMATOR)?;

    let period = args.tick_period(&scenario);
    let sample_timeout = args.sample_timeout();
    let mut gate = SampleGate::new(n_v, scenario.max_bank_rad());
    let mut start: Option<Instant> = None;
    let mut tick = 0u32;
    // Per agent, the (applied bank angle, SNR) of tick + 1 once it arrived.
    let mut slots: Vec<Option<(f64, f64)>> = vec![None; n_v];
    // Agents not waited for: no sample by a deadline, and none since.
    let mut lost = vec![false; n_v];
    // Whom the planner plans for (all but agents silent for the last ticks).
    let mut active = wire::ActiveAgents::new(n_v);
    // The control of tick + 1, and when it arrived (the asap deadline runs from then).
    let mut commanded: Option<(Vec<f64>, Instant)> = None;
    let mut controls = vec![0.0; n_v];
    let mut samples = vec![None; n_v];
    let mut timeout = super::WAKE_PERIOD;
    let (mut update_time, mut publish_time) = (Duration::ZERO, Duration::ZERO);
    let mut probe = crate::latency::Probe::new(args.latency_dir.as_deref(), "estimator");
    let ending = loop {
        if wait(&waitset, timeout, args.swarm.spin)? == Woke::Terminate {
            break Ending::Terminated;
        }
        life.poll()?;
        if life.stopped() {
            break Ending::Stopped;
        }
        if life.started() && start.is_none() {
            start = Some(Instant::now());
            let prior = UpdateReport {
                n_eff: scenario.filter.particles as f64,
                resampled: false,
                non_finite_samples: 0,
            };
            let none = vec![None; n_v];
            let used = Used {
                active: active.mask(),
                bank: &controls,
                snr: &none,
                update_ns: 0,
                rejected: gate.rejected,
            };
            let (belief_time, _) = publish(0, &filter, prior, scenario.ticks == 0, used)?;
            probe.compute("belief_publish", belief_time);
        }
        while let Some(c) = control_sub.receive().ix("failed to receive a control")? {
            match c.payload().validate(tick + 1, n_v) {
                Ok(()) if c.payload().tick == tick + 1 => {
                    commanded = Some((c.payload().controls().to_vec(), Instant::now()));
                }
                Ok(()) => eprintln!("estimator: ignored a control for tick {}", c.payload().tick),
                Err(e) => eprintln!("estimator: rejected a control: {e}"),
            }
        }
        drain(&agents_listener)?;
        for (i, sub) in sample_subs.iter().enumerate() {
            while let Some(s) = sub.receive().ix("failed to receive a sample")? {
                match gate.admit(i, s.payload(), tick + 1) {
                    Ok(()) => {
                        probe.hop("sample", s.payload().stamp_ns);
                        slots[i] = Some((s.payload().bank_rad, s.payload().snr));
                        if lost[i] {
                            eprintln!(
                                "estimator: agent {i} is back with its sample of tick {}",
                                tick + 1
                            );
                            lost[i] = false;
                        }
                    }
                    Err((why, first)) => {
                        if let Some(m) = first {
                            eprintln!("estimator: {m}");
                        }
                        // A late sample of a lost agent says it is alive again: wait
                        // for its next one (a restarted agent answers the newest
                        // control, which may already be closed when not waited for).
                        if why == Rejection::PastTick && lost[i] {
                            eprintln!(
                                "estimator: agent {i} is back (a late sample of tick {})",
                                s.payload().tick
                            );
                            lost[i] = false;
                        }
                    }
                }
            }
        }
        let Some(t0) = start else { continue };
        if tick >= scenario.ticks {
            continue;
        }
        let now = Instant::now();
        // The deadline: the realtime tick's end (which also paces the swarm), or the
        // asap timeout after the tick's control arrived.
        let deadline = match period {
            Some(p) => Some(t0 + p * (tick + 1)),
            None => commanded.as_ref().map(|(_, at)| *at + sample_timeout),
        };
        let past_deadline = deadline.is_some_and(|d| now >= d);
        let ready = match period {
            Some(_) => past_deadline,
            // A tick's samples follow its control, so asap waits for the control.
            None => commanded.is_some() && (past_deadline || (0..n_v).all(|i| slots[i].is_some() || lost[i])),
        };
        if !ready {
            timeout = deadline.map_or(idle_wait(&lost), |d| {
                d.saturating_duration_since(now).max(Duration::from_micros(50))
            });
            continue;
        }
        for i in 0..n_v {
            match slots[i] {
                Some((bank, snr)) => {
                    controls[i] = bank;
                    samples[i] = Some(snr);
                }
                None => {
                    // Missing: predict with the commanded control (or, when none
                    // came either, the one used last, which the agent holds), and no
                    // measurement update.
                    controls[i] = commanded.as_ref().map_or(controls[i], |c| c.0[i]);
                    samples[i] = None;
                    if !lost[i] {
                        eprintln!(
                            "estimator: tick {}: no sample from agent {i} by the deadline; \
                             not waiting for it until it sends one",
                            tick + 1
                        );
                        lost[i] = true;
                    }
                }
            }
        }
        let t_update = Instant::now();
        let rep = filter.update(&controls, &samples, &mut est_rng);
        let t_publish = Instant::now();
        update_time += t_publish - t_update;
        tick += 1;
        probe.compute("filter_update", t_publish - t_update);
        slots.fill(None);
        commanded = None;
        active.update(samples.iter().map(Option::is_some));
        let used = Used {
            active: active.mask(),
            bank: &controls,
            snr: &samples,
            update_ns: (t_publish - t_update).as_nanos() as u64,
            rejected: gate.rejected,
        };
        let (belief_time, estimates_time) = publish(tick, &filter, rep, tick == scenario.ticks, used)?;
        if tick < scenario.ticks {
            probe.compute("belief_publish", belief_time);
        }
        probe.compute("estimates", estimates_time);
        publish_time += t_publish.elapsed();
        // Realtime: wake for the next tick's end even if no sample comes.
        timeout = match period {
            Some(p) => (t0 + p * (tick + 1))
                .saturating_duration_since(Instant::now())
                .max(Duration::from_micros(50)),
            None => idle_wait(&lost),
        };
    };
    report("estimator", ending, tick);
    probe.write()?;
    let per_tick = |d: Duration| d.as_secs_f64() * 1e3 / f64::from(tick.max(1));
    eprintln!(
        "estimator: per tick {:.3} ms filter update, {:.3} ms estimates and publishing",
        per_tick(update_time),
        per_tick(publish_time)
    );
    Ok(())
}

/// How long to block when no deadline is running. Samples wake the estimator and bring
/// the controls with them; with every agent lost nothing would, so it polls the
/// controls every millisecond instead of every wake period.
fn idle_wait(lost: &[bool]) -> Duration {
    if lost.iter().all(|&l| l) {
        Duration::from_millis(1)
    } else {
        super::WAKE_PERIOD
    }
}
