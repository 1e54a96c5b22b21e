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
use crate::runtime::lifecycle::{self, AdaptiveWait, Ending, Lifecycle, WAKE_PERIOD, Woke, drain};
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
    let layout = BeliefLayout::new(scenario.filter.particles, n_v);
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
    let mut watch = BeliefWatch::default();
    let ending = loop {
        if waiter.wait(&waitset, WAKE_PERIOD)? == Woke::Terminate {
            break Ending::Terminated;
        }
        life.poll()?;
        if life.stopped() {
            break Ending::Stopped;
        }
        if drain(&belief_listener)?.contains(&wire::belief_event::COMING) {
            watch.announced(Instant::now());
        }
        watch.wait_for(|| belief_sub.has_samples().ix("failed to look for beliefs"))?;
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

/// The longest the planner watches for an announced belief before it blocks again.
pub const WATCH_MAX: Duration = Duration::from_micros(500);

/// The planner's watch for a belief the estimator announced (`belief_event::COMING`,
/// sent as its update begins): woken by the announcement while the update runs, the
/// planner looks at its subscription, yielding the core between looks, until the
/// belief is there, so that it does not pay a wake-up (an idle vCPU's, 20-30 µs on
/// the 2-vCPU VM; BENCHMARKS.md, issue 27) after the belief is out. It watches for at
/// most [`WATCH_MAX`], and not at all once the last announced belief came later than
/// that (an update that long is not worth a core's watch: it blocks as before). A
/// belief that never comes (an estimator that died mid-update) ends the watch at
/// [`WATCH_MAX`]; the planner then waits as it always does.
#[derive(Debug, Default)]
struct BeliefWatch {
    /// When the belief still to come was announced.
    since: Option<Instant>,
    /// How long the last announced belief took to come after its announcement.
    last: Option<Duration>,
}

impl BeliefWatch {
    /// A belief was announced at `now` (a second announcement before it came keeps
    /// the first).
    fn announced(&mut self, now: Instant) {
        self.since.get_or_insert(now);
    }

    /// How long to watch after an announcement.
    fn budget(&self) -> Option<Duration> {
        match self.last {
            Some(d) if d > WATCH_MAX => None,
            _ => Some(WATCH_MAX),
        }
    }

    /// Watches until `ready` says a belief is there, for at most the budget from the
    /// announcement; nothing when none is pending.
    fn wait_for(&self, mut ready: impl FnMut() -> Result<bool>) -> Result<()> {
        let (Some(since), Some(budget)) = (self.since, self.budget()) else {
            return Ok(());
        };
        while !ready()? && since.elapsed() < budget {
            std::thread::yield_now();
        }
        Ok(())
    }

    /// A belief came at `now`: learns how long after its announcement.
    fn came(&mut self, now: Instant) {
        if let Some(since) = self.since.take() {
            self.last = Some(now.saturating_duration_since(since));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_watch_runs_only_after_an_announcement_and_stops_at_the_belief() {
        let mut w = BeliefWatch::default();
        let mut looks = 0;
        w.wait_for(|| {
            looks += 1;
            Ok(false)
        })
        .unwrap();
        assert_eq!(looks, 0, "no announcement, no watch");
        w.announced(Instant::now());
        w.wait_for(|| {
            looks += 1;
            Ok(looks == 3)
        })
        .unwrap();
        assert_eq!(looks, 3, "it looks until the belief is there");
    }

    #[test]
    fn a_belief_that_never_comes_ends_the_watch_at_its_budget() {
        let mut w = BeliefWatch::default();
        let t0 = Instant::now();
        w.announced(t0);
        w.wait_for(|| Ok(false)).unwrap();
        assert!(t0.elapsed() >= WATCH_MAX);
    }

    #[test]
    fn the_watch_learns_when_an_update_is_too_long_to_watch() {
        let mut w = BeliefWatch::default();
        assert_eq!(w.budget(), Some(WATCH_MAX), "nothing learned yet: watch");
        let t0 = Instant::now();
        w.announced(t0);
        w.announced(t0 + Duration::from_micros(50));
        w.came(t0 + Duration::from_micros(90));
        assert_eq!(
            w.last,
            Some(Duration::from_micros(90)),
            "from the first announcement"
        );
        assert_eq!(w.budget(), Some(WATCH_MAX));
        w.announced(t0);
        w.came(t0 + 2 * WATCH_MAX);
        assert_eq!(w.budget(), None, "the last came after the budget: block");
        let mut looks = 0;
        w.announced(t0);
        w.wait_for(|| {
            looks += 1;
            Ok(false)
        })
        .unwrap();
        assert_eq!(looks, 0);
        w.came(t0 + Duration::from_micros(80));
        assert_eq!(w.budget(), Some(WATCH_MAX), "a short one again: watch again");
        w.came(t0 + 3 * WATCH_MAX);
        assert_eq!(
            w.budget(),
            Some(WATCH_MAX),
            "a belief without an announcement teaches nothing"
        );
    }
}
