//! The control's herald: the estimator, idle while the planner plans on the belief it
//! sent, tells the agents a little before the control is due (`control_event::COMING`),
//! so that their wake-ups run beside the end of the planning instead of after it
//! (each agent then watches for its control, `lifecycle::Watch`). When it is due comes
//! from the planner's own figure: the planning time of the last control
//! (`Control::plan_us`), counted from the belief's send, less [`LEAD`].
//!
//! Only for a swarm of at most [`HERALD_MAX_AGENTS`] agents: on the 2-vCPU VM, 16 or
//! 64 agents that watch at once take the core the planner is finishing on, and the
//! tick got longer (BENCHMARKS.md, issue 27). Not under `--pin-roles` either, where
//! every role shares one CPU and a watcher only delays the process it waits for.
//! The timing is all this changes: no message, no tick and no failure rule depends
//! on the announcement.

use std::time::{Duration, Instant};

/// How long before the control is due the agents are told: about one wake-up of an
/// idle vCPU on the 2-vCPU VM (20-40 µs), with a margin.
pub const LEAD: Duration = Duration::from_micros(50);

/// The largest swarm whose agents are told (see the module's text).
pub const HERALD_MAX_AGENTS: usize = 4;

/// When the next control is due to be announced.
#[derive(Debug)]
pub struct Herald {
    on: bool,
    /// The planning time of the last control seen.
    plan: Option<Duration>,
    /// When to announce the control of the belief last sent.
    due: Option<Instant>,
}

impl Herald {
    /// A herald for `n_agents` agents (one that never announces above
    /// [`HERALD_MAX_AGENTS`], nor when the roles share a CPU: `pinned`).
    pub fn new(n_agents: usize, pinned: bool) -> Self {
        Self {
            on: Self::announces(n_agents, pinned),
            plan: None,
            due: None,
        }
    }

    /// Whether a herald for `n_agents` agents ever announces (the estimator then opens
    /// its notifier).
    pub fn announces(n_agents: usize, pinned: bool) -> bool {
        n_agents <= HERALD_MAX_AGENTS && !pinned
    }

    /// Whether this herald ever announces.
    pub fn is_on(&self) -> bool {
        self.on
    }

    /// A control came, planned in `plan_us` µs.
    pub fn planned(&mut self, plan_us: u32) {
        self.plan = Some(Duration::from_micros(u64::from(plan_us)));
    }

    /// A belief went out at `sent`: its control is due at `sent` + the last planning
    /// time; the announcement, [`LEAD`] before. Nothing before the first control (no
    /// planning time known yet).
    pub fn belief_sent(&mut self, sent: Instant) {
        self.due = match (self.on, self.plan) {
            (true, Some(plan)) => Some(sent + plan.saturating_sub(LEAD)),
            _ => None,
        };
    }

    /// How long the estimator may block from `now`: at most until the announcement.
    pub fn wait(&self, timeout: Duration, now: Instant) -> Duration {
        match self.due {
            Some(due) => timeout.min(due.saturating_duration_since(now)),
            None => timeout,
        }
    }

    /// Whether the announcement is due at `now` (once per belief: it is then taken).
    pub fn take_due(&mut self, now: Instant) -> bool {
        match self.due {
            Some(due) if now >= due => {
                self.due = None;
                true
            }
            _ => false,
        }
    }

    /// The tick closed before the announcement was due (a control sooner than its
    /// planning time said, or a lost agent's deadline): nothing to announce.
    pub fn cancel(&mut self) {
        self.due = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_announcement_is_due_the_last_planning_time_less_the_lead_after_the_send() {
        let mut h = Herald::new(4, false);
        let t0 = Instant::now();
        h.belief_sent(t0);
        assert!(
            !h.take_due(t0 + Duration::from_secs(1)),
            "no planning time known yet: nothing"
        );
        h.planned(120);
        h.belief_sent(t0);
        let due = t0 + Duration::from_micros(120) - LEAD;
        assert_eq!(h.wait(Duration::from_millis(100), t0), due - t0);
        assert_eq!(h.wait(Duration::from_micros(10), t0), Duration::from_micros(10));
        assert!(!h.take_due(due - Duration::from_nanos(1)));
        assert!(h.take_due(due));
        assert!(!h.take_due(due + Duration::from_micros(1)), "once per belief");
        assert_eq!(
            h.wait(Duration::from_millis(100), due),
            Duration::from_millis(100)
        );
    }

    #[test]
    fn a_planning_time_shorter_than_the_lead_announces_at_the_send_and_cancel_drops_it() {
        let mut h = Herald::new(1, false);
        let t0 = Instant::now();
        h.planned(10);
        h.belief_sent(t0);
        assert_eq!(h.wait(Duration::from_millis(100), t0), Duration::ZERO);
        h.cancel();
        assert!(!h.take_due(t0 + Duration::from_secs(1)));
    }

    #[test]
    fn a_swarm_above_the_limit_or_on_one_cpu_is_never_told() {
        let mut h = Herald::new(HERALD_MAX_AGENTS + 1, false);
        assert!(!h.is_on());
        let t0 = Instant::now();
        h.planned(100);
        h.belief_sent(t0);
        assert!(!h.take_due(t0 + Duration::from_secs(1)));
        assert_eq!(h.wait(Duration::from_millis(100), t0), Duration::from_millis(100));
        assert!(Herald::new(HERALD_MAX_AGENTS, false).is_on());
        assert!(!Herald::new(1, true).is_on(), "the roles share a CPU: never told");
    }
}
