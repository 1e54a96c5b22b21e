//! Which agents a plan is for. An agent whose samples stop reaching the filter (a lost
//! UAV, a dead link) leaves the objective after [`INACTIVE_AFTER_MISSES`] ticks, so the
//! plan is the one of the swarm without it ([`crate::Planner::plan_for`]), and comes
//! back with its next used sample.

/// A plan leaves out an agent after this many consecutive ticks without its sample:
/// one late sample (a realtime hiccup) does not drop an agent, a lost one is dropped
/// from the second tick on.
pub const INACTIVE_AFTER_MISSES: u32 = 2;

/// Which agents the planner plans for, from which samples each update used: the rule
/// the estimator applies for the belief header's `active` mask and a replay applies to
/// the log, so both hand the planner the same agents.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActiveAgents {
    /// Per agent, consecutive ticks without a used sample.
    missed: Vec<u32>,
}

impl ActiveAgents {
    /// Every agent active (the prior).
    pub fn new(n_agents: usize) -> Self {
        Self {
            missed: vec![0; n_agents],
        }
    }

    /// The state [`Self::missed`] gave (a checkpoint's).
    pub fn from_missed(missed: Vec<u32>) -> Self {
        Self { missed }
    }

    /// Per agent, consecutive ticks without a used sample: the whole state.
    pub fn missed(&self) -> &[u32] {
        &self.missed
    }

    /// One update: `sampled[i]` whether agent i's sample was used.
    pub fn update(&mut self, sampled: impl IntoIterator<Item = bool>) {
        for (m, s) in self.missed.iter_mut().zip(sampled) {
            *m = if s { 0 } else { m.saturating_add(1) };
        }
    }

    pub fn is_active(&self, i: usize) -> bool {
        self.missed.get(i).is_some_and(|&m| m < INACTIVE_AFTER_MISSES)
    }

    /// As a bit mask (bit i: agent i is active), for the first 64 agents.
    pub fn mask(&self) -> u64 {
        (0..self.missed.len().min(64))
            .filter(|&i| self.is_active(i))
            .fold(0, |m, i| m | 1 << i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_agent_leaves_the_plan_after_two_missed_ticks_and_returns_with_a_sample() {
        let mut a = ActiveAgents::new(3);
        assert_eq!(a.mask(), 0b111);
        a.update([true, false, true]);
        assert_eq!(a.mask(), 0b111, "one miss is not enough");
        a.update([true, false, false]);
        assert_eq!(a.mask(), 0b101);
        a.update([true, false, true]);
        assert_eq!(a.mask(), 0b101);
        a.update([true, true, true]);
        assert_eq!(a.mask(), 0b111);
        assert!(!a.is_active(7));
    }
}
