//! `swarmloc estimator`: the filter process. After the start it publishes the prior
//! (belief and estimate of tick 0); then, per tick, it waits for every agent's sample
//! of tick t (under `--pace realtime`, until the tick's deadline: a late sample counts
//! as missing), updates the filter with the applied bank angles and SNRs, and publishes
//! the estimate summary and (before the last tick) the belief of tick t.

use super::{Ending, Ipc, IxContext, Lifecycle, RoleArgs, Woke, drain, now_ns, report, wait};
use anyhow::Result;
use std::time::{Duration, Instant};
use swarmloc_common::wire::{self, BeliefHeader, EstimateSummary, MAX_AGENTS, PROTOCOL_VERSION};
use swarmloc_estimator::{Filter, UpdateReport};

pub fn run(args: &RoleArgs) -> Result<()> {
    let scenario = args.load()?;
    let method = args.method.method();
    let n_v = scenario.n_agents();
    let mut ipc = Ipc::new(&args.run_id, n_v, "estimator")?;
    let life = Lifecycle::new(&mut ipc)?;
    // The same prior and estimator stream as `swarmloc run`.
    let (mut filter, mut est_rng) = crate::trial::new_filter(&scenario, method);
    let layout = filter.layout();
    let (belief_pub, belief_notifier) = ipc.belief_publisher(layout.len())?;
    let (estimate_pub, estimate_notifier) = ipc.estimate_publisher()?;
    let sample_subs = (0..n_v)
        .map(|i| ipc.sample_subscriber(i, 8))
        .collect::<Result<Vec<_>>>()?;
    let agents_listener = ipc.agents_listener()?;
    let (control_sub, control_listener) = ipc.control_subscriber(4)?;

    // First-touch page faults of a large belief cost tens of ms: take them now.
    let warm = belief_pub
        .loan_slice_uninit(layout.len())
        .ix("failed to loan a belief")?;
    drop(warm.write_from_fn(|_| 0.0));

    let publish = |tick: u32, filter: &Filter, rep: UpdateReport, last: bool| -> Result<()> {
        let b = filter.belief();
        let (target_est, agent_est) = crate::trial::belief_estimates(&b);
        let cov = b.target_cov();
        let mut agent_mean = [0.0; 2 * MAX_AGENTS];
        for (i, e) in agent_est.iter().enumerate() {
            agent_mean[2 * i] = e.x;
            agent_mean[2 * i + 1] = e.y;
        }
        let summary = EstimateSummary {
            version: PROTOCOL_VERSION,
            tick,
            n_agents: n_v as u32,
            resampled: u32::from(rep.resampled),
            stamp_ns: now_ns(),
            n_eff: rep.n_eff,
            target_mean: [target_est.x, target_est.y],
            target_cov: [cov[(0, 0)], cov[(0, 1)], cov[(1, 0)], cov[(1, 1)]],
            agent_mean,
        };
        if !last {
            let mut s = belief_pub
                .loan_slice_uninit(layout.len())
                .ix("failed to loan a belief")?;
            *s.user_header_mut() = BeliefHeader {
                version: PROTOCOL_VERSION,
                tick,
                n_agents: n_v as u32,
                method: wire::method_code(method),
                n_particles: layout.n_particles as u64,
                stamp_ns: now_ns(),
            };
            s.write_from_slice(b.data)
                .send()
                .ix("failed to publish the belief")?;
            belief_notifier.notify().ix("failed to notify")?;
        }
        estimate_pub
            .send_copy(summary)
            .ix("failed to publish the estimate")?;
        estimate_notifier.notify().ix("failed to notify")?;
        Ok(())
    };

    let waitset = super::waitset()?;
    let _guards = super::attach_all(&waitset, &[&life.listener, &agents_listener, &control_listener])?;
    life.announce(wire::ready_id::ESTIMATOR)?;

    let period = args.tick_period(&scenario);
    let mut start: Option<Instant> = None;
    let mut tick = 0u32;
    // Per agent, the (applied bank angle, SNR) of tick + 1 once it arrived.
    let mut slots: Vec<Option<(f64, f64)>> = vec![None; n_v];
    let mut commanded: Option<Vec<f64>> = None;
    let mut controls = vec![0.0; n_v];
    let mut samples = vec![None; n_v];
    let mut timeout = super::WAKE_PERIOD;
    let (mut update_time, mut publish_time) = (Duration::ZERO, Duration::ZERO);
    let mut probe = crate::latency::Probe::new(args.latency_dir.as_deref(), "estimator");
    let ending = loop {
        if wait(&waitset, timeout, args.spin)? == Woke::Terminate {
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
            publish(0, &filter, prior, scenario.ticks == 0)?;
        }
        drain(&control_listener)?;
        while let Some(c) = control_sub.receive().ix("failed to receive a control")? {
            match c.payload().validate(tick + 1, n_v) {
                Ok(()) if c.payload().tick == tick + 1 => {
                    commanded = Some(c.payload().controls().to_vec());
                }
                Ok(()) => eprintln!("estimator: ignored a control for tick {}", c.payload().tick),
                Err(e) => eprintln!("estimator: rejected a control: {e}"),
            }
        }
        drain(&agents_listener)?;
        for (i, sub) in sample_subs.iter().enumerate() {
            while let Some(s) = sub.receive().ix("failed to receive a sample")? {
                probe.hop("sample", s.payload().stamp_ns);
                match s.payload().validate(tick + 1, i, n_v) {
                    Ok(()) => slots[i] = Some((s.payload().bank_rad, s.payload().snr)),
                    Err(e) => eprintln!("estimator: rejected a sample of agent {i}: {e}"),
                }
            }
        }
        let Some(t0) = start else { continue };
        if tick >= scenario.ticks {
            continue;
        }
        let ready = match period {
            None => slots.iter().all(Option::is_some),
            Some(p) => {
                let deadline = t0 + p * (tick + 1);
                let now = Instant::now();
                timeout = deadline
                    .saturating_duration_since(now)
                    .max(Duration::from_micros(50));
                now >= deadline
            }
        };
        if !ready {
            continue;
        }
        for i in 0..n_v {
            match slots[i] {
                Some((bank, snr)) => {
                    controls[i] = bank;
                    samples[i] = Some(snr);
                }
                None => {
                    // A missed deadline: predict with the commanded control (or, when
                    // none came either, the one used last, which the agent holds),
                    // and no measurement update.
                    controls[i] = commanded.as_ref().map_or(controls[i], |c| c[i]);
                    samples[i] = None;
                    eprintln!(
                        "estimator: tick {}: no sample from agent {i} by the deadline",
                        tick + 1
                    );
                }
            }
        }
        let t_update = Instant::now();
        let rep = filter.update(&controls, &samples, &mut est_rng);
        let t_publish = Instant::now();
        update_time += t_publish - t_update;
        tick += 1;
        probe.compute("filter_update", tick, t_publish - t_update);
        slots.fill(None);
        commanded = None;
        publish(tick, &filter, rep, tick == scenario.ticks)?;
        publish_time += t_publish.elapsed();
        timeout = super::WAKE_PERIOD;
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
