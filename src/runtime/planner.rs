//! `swarmloc planner`: per tick, receive belief t, plan on it in place (the iceoryx2
//! sample's read-only mapping is wrapped as a `BeliefView`, no copy; a belief with a
//! non-finite value is rejected by the planning's first pass over it), release it, and
//! publish the controls of tick t+1. It plans for the agents the header marks active
//! (those the estimator heard from at tick t); a lost agent is left out of the
//! objective and commanded straight flight. Under `--pace realtime` a planner that
//! fell behind skips to the newest belief.

use crate::runtime::config::RoleConfig;
use crate::runtime::ipc::{Ipc, IxContext};
use crate::runtime::latency::{Probe, mono_ns};
use crate::runtime::lifecycle::{self, AdaptiveWait, Ending, Lifecycle, WAKE_PERIOD, Watch, Woke, drain};
use crate::runtime::role::Role;
use anyhow::{Result, anyhow};
use std::time::{Duration, Instant};
use swarmloc_common::wire::{self, Control};
use swarmloc_common::{BeliefLayout, BeliefView};
use swarmloc_planner::{Planner, PlannerConfig};

pub fn run(cfg: &RoleConfig) -> Result<()> {
    let scenario = cfg.scenario();
    cfg.pin()?;
    let method = cfg.swarm().method();
    let n_v = scenario.n_agents();
    let layout = BeliefLayout::new(scenario.filter().particles, n_v);
    let mut ipc = Ipc::new(cfg.run_id().as_str(), n_v, &Role::Planner.to_string())?;
    let life = Lifecycle::new(&mut ipc)?;
    let (belief_sub, belief_listener) = ipc.belief_subscriber()?;
    let (control_pub, control_notifier) = ipc.control_publisher()?;
    let mut planner = Planner::new(PlannerConfig::new(scenario, method));

    let waitset = lifecycle::waitset()?;
    let _guards = lifecycle::attach_all(&waitset, &[&life.listener, &belief_listener])?;
    life.announce(Role::Planner.ready_id())?;

    // The oldest tick of a belief still to plan on.
    let mut tick = 0u32;
    // The agents to plan for, from each belief's header.
    let mut active = vec![true; n_v];
    let (mut plan_time, mut planned) = (Duration::ZERO, 0u32);
    let mut probe = Probe::new(cfg.latency_dir(), "planner");
    let mut waiter = AdaptiveWait::new(cfg.swarm().adaptive_wait(), cfg.swarm().spin());
    let mut watch = Watch::default();
    let ending = loop {
        if waiter.wait(&waitset, WAKE_PERIOD)? == Woke::Terminate {
            break Ending::Terminated;
        }
        life.poll()?;
        if life.stopped() {
            break Ending::Stopped;
        }
        watch.after_wake(&drain(&belief_listener)?, wire::belief_event::COMING, || {
            belief_sub.has_samples().ix("failed to look for beliefs")
        })?;
        while let Some(sample) = belief_sub.receive().ix("failed to receive a belief")? {
            let data = sample.payload();
            let header = sample.user_header();
            // The belief planned last may come again (sent again for a restarted
            // estimator or planner): it is planned again, to the same control.
            if let Err(e) = header.validate(tick.saturating_sub(1), layout, method, data.len()) {
                tracing::warn!("planner: rejected a belief: {e}");
                continue;
            }
            probe.hop("belief", header.stamp_ns);
            watch.came(Instant::now());
            if belief_sub.has_samples().ix("failed to look for beliefs")? {
                // Behind (only under `--pace realtime`): plan on the newest belief.
                tracing::info!(
                    "planner: skipped the belief of tick {}: a newer one is waiting",
                    header.tick
                );
                continue;
            }
            let view = BeliefView::new(layout, data).ok_or_else(|| anyhow!("belief length checked above"))?;
            let t_plan = Instant::now();
            for (i, a) in active.iter_mut().enumerate() {
                *a = header.is_active(i);
            }
            // The finiteness check runs inside planning, in its first pass over the belief.
            let plan = match planner.try_plan_for(&view, &active) {
                Ok(plan) => plan,
                Err(e) => {
                    tracing::warn!("planner: rejected the belief of tick {}: {e}", header.tick);
                    continue;
                }
            };
            tick = header.tick;
            let d_plan = t_plan.elapsed();
            plan_time += d_plan;
            probe.compute("planning_step", d_plan);
            planned += 1;
            drop(sample);
            let mut control = Control::new(tick + 1, &plan.controls, mono_ns())
                .ok_or_else(|| anyhow!("more controls than the wire carries"))?;
            control.plan_us = u32::try_from(d_plan.as_micros()).unwrap_or(u32::MAX);
            control_pub
                .send_copy(control)
                .ix("failed to publish the controls")?;
            control_notifier.notify().ix("failed to notify")?;
            tick += 1;
        }
    };
    lifecycle::finish(
        "planner",
        ending,
        tick,
        &probe,
        ("plan", planned),
        &[("planning (with the belief's check)", plan_time)],
    )
}
