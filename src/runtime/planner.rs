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
use swarmloc_common::wire::{self, BeliefHeader, Control};
use swarmloc_common::{BeliefLayout, BeliefView, Method};
use swarmloc_planner::{Planner, PlannerConfig};

/// The planner process (`swarmloc planner`), until STOP or a signal.
pub fn run(cfg: &RoleConfig) -> Result<()> {
    let scenario = cfg.scenario();
    cfg.pin()?;
    let n_v = scenario.n_agents();
    let mut ipc = Ipc::new(cfg.run_id().as_str(), n_v, &Role::Planner.to_string())?;
    let life = Lifecycle::new(&mut ipc)?;
    let (belief_sub, belief_listener) = ipc.belief_subscriber()?;
    let (control_pub, control_notifier) = ipc.control_publisher()?;
    let mut planning = Planning::new(cfg);

    let waitset = lifecycle::waitset()?;
    let _guards = lifecycle::attach_all(&waitset, &[&life.listener, &belief_listener])?;
    life.announce(Role::Planner.ready_id())?;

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
            let header = *sample.user_header();
            // The belief planned last may come again (sent again for a restarted
            // estimator or planner): it is planned again, to the same control.
            if let Err(e) = planning.check(&header, sample.payload().len()) {
                tracing::warn!("planner: rejected a belief: {e}");
                continue;
            }
            planning.probe.hop("belief", header.stamp_ns);
            watch.came(Instant::now());
            if belief_sub.has_samples().ix("failed to look for beliefs")? {
                // Behind (only under `--pace realtime`): plan on the newest belief.
                tracing::info!(
                    "planner: skipped the belief of tick {}: a newer one is waiting",
                    header.tick
                );
                continue;
            }
            let Some(control) = planning.plan(&header, sample.payload())? else {
                continue;
            };
            drop(sample);
            let control = planning.control(control)?;
            control_pub
                .send_copy(control)
                .ix("failed to publish the controls")?;
            control_notifier.notify().ix("failed to notify")?;
        }
    };
    planning.finish(ending)
}

/// The planner between its ports: the planning, whom it plans for, and its timing.
struct Planning {
    layout: BeliefLayout,
    method: Method,
    planner: Planner,
    /// The oldest tick of a belief still to plan on.
    tick: u32,
    /// The agents to plan for, from each belief's header.
    active: Vec<bool>,
    plan_time: Duration,
    planned: u32,
    probe: Probe,
}

impl Planning {
    fn new(cfg: &RoleConfig) -> Self {
        let (scenario, method) = (cfg.scenario(), cfg.swarm().method());
        let n_v = scenario.n_agents();
        Self {
            layout: BeliefLayout::new(scenario.filter().particles, n_v),
            method,
            planner: Planner::new(PlannerConfig::new(scenario, method)),
            tick: 0,
            active: vec![true; n_v],
            plan_time: Duration::ZERO,
            planned: 0,
            probe: Probe::new(cfg.latency_dir(), "planner"),
        }
    }

    /// Checks a belief's header and length: the last belief planned on, or a newer one.
    fn check(&self, header: &BeliefHeader, len: usize) -> Result<(), wire::WireError> {
        header.validate(self.tick.saturating_sub(1), self.layout, self.method, len)
    }

    /// Plans on the belief `data` of `header` (checked): the bank angles of the next
    /// tick and how long planning took, or `None` when the belief was rejected (a
    /// non-finite value).
    fn plan(&mut self, header: &BeliefHeader, data: &[f64]) -> Result<Option<(Vec<f64>, Duration)>> {
        let view =
            BeliefView::new(self.layout, data).ok_or_else(|| anyhow!("belief length checked above"))?;
        let t_plan = Instant::now();
        for (agent_idx, a) in self.active.iter_mut().enumerate() {
            *a = header.is_active(agent_idx);
        }
        // The finiteness check runs inside planning, in its first pass over the belief.
        let plan = match self.planner.try_plan_for(&view, &self.active) {
            Ok(plan) => plan,
            Err(e) => {
                tracing::warn!("planner: rejected the belief of tick {}: {e}", header.tick);
                return Ok(None);
            }
        };
        self.tick = header.tick;
        let plan_time = t_plan.elapsed();
        self.plan_time += plan_time;
        self.probe.compute("planning_step", plan_time);
        self.planned += 1;
        Ok(Some((plan.controls, plan_time)))
    }

    /// The control of the next tick: `controls`, planned in `plan_time`, stamped now.
    fn control(&mut self, (controls, plan_time): (Vec<f64>, Duration)) -> Result<Control> {
        let mut control = Control::new(self.tick + 1, &controls, mono_ns())
            .ok_or_else(|| anyhow!("more controls than the wire carries"))?;
        control.plan_us = u32::try_from(plan_time.as_micros()).unwrap_or(u32::MAX);
        self.tick += 1;
        Ok(control)
    }

    fn finish(self, ending: Ending) -> Result<()> {
        lifecycle::finish(
            "planner",
            ending,
            self.tick,
            &self.probe,
            ("plan", self.planned),
            &[("planning (with the belief's check)", self.plan_time)],
        )
    }
}
