//! `swarmloc planner`: per tick, receive belief t, plan on it in place (the iceoryx2
//! sample's read-only mapping is wrapped as a `BeliefView`, no copy), release it, and
//! publish the controls of tick t+1. Under `--pace realtime` a planner that fell
//! behind skips to the newest belief.

use super::{Ending, Ipc, IxContext, Lifecycle, RoleArgs, Woke, drain, now_ns, report, wait};
use anyhow::{Result, anyhow};
use iceoryx2::prelude::*;
use swarmloc_common::wire::{self, Control};
use swarmloc_common::{BeliefLayout, BeliefView};
use swarmloc_planner::{Planner, PlannerConfig};

pub fn run(args: &RoleArgs) -> Result<()> {
    let scenario = args.load()?;
    let method = args.method.method();
    let n_v = scenario.n_agents();
    let layout = BeliefLayout::new(scenario.filter.particles, n_v);
    let mut ipc = Ipc::new(&args.run_id, n_v, "planner")?;
    let life = Lifecycle::new(&mut ipc)?;
    let (belief_sub, belief_listener) = ipc.belief_subscriber()?;
    let (control_pub, control_notifier) = ipc.control_publisher()?;
    let mut planner = Planner::new(PlannerConfig::new(&scenario, method));

    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .ix("failed to create a waitset")?;
    let _g1 = waitset
        .attach_notification(&life.listener)
        .ix("failed to attach")?;
    let _g2 = waitset
        .attach_notification(&belief_listener)
        .ix("failed to attach")?;
    life.announce(wire::ready_id::PLANNER)?;

    // The oldest tick of a belief still to plan on.
    let mut tick = 0u32;
    let ending = loop {
        if wait(&waitset, super::WAKE_PERIOD, args.spin)? == Woke::Terminate {
            break Ending::Terminated;
        }
        life.poll()?;
        if life.stopped() {
            break Ending::Stopped;
        }
        drain(&belief_listener)?;
        while let Some(sample) = belief_sub.receive().ix("failed to receive a belief")? {
            let data = sample.payload();
            let header = sample.user_header();
            if let Err(e) = header.validate(tick, layout, method, data.len()) {
                eprintln!("planner: rejected a belief: {e}");
                continue;
            }
            if belief_sub.has_samples().ix("failed to look for beliefs")? {
                // Behind (only under `--pace realtime`): plan on the newest belief.
                eprintln!(
                    "planner: skipped the belief of tick {}: a newer one is waiting",
                    header.tick
                );
                continue;
            }
            if !data.iter().all(|v| v.is_finite()) {
                eprintln!(
                    "planner: rejected the belief of tick {}: a value is not finite",
                    header.tick
                );
                continue;
            }
            tick = header.tick;
            let view = BeliefView::new(layout, data).ok_or_else(|| anyhow!("belief length checked above"))?;
            let plan = planner.plan(&view);
            drop(sample);
            let control = Control::new(tick + 1, &plan.controls, now_ns())
                .ok_or_else(|| anyhow!("more controls than the wire carries"))?;
            control_pub
                .send_copy(control)
                .ix("failed to publish the controls")?;
            control_notifier.notify().ix("failed to notify")?;
            tick += 1;
        }
    };
    report("planner", ending, tick);
    Ok(())
}
