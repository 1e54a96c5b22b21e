//! The estimator's admission of agent samples: each sample is checked against the tick
//! being assembled and what its agent already sent, so each sample of each tick reaches
//! the filter at most once; what is rejected is counted by [`Rejection`] reason (the
//! counts travel in every `EstimateSummary`).
//!
//! The checks run in a fixed order and the first that fails names the reason: version,
//! agent index (and the service it came on), finiteness, the bank-angle limit, a
//! duplicate of the last admitted tick, then the tick itself (past or future). A tick
//! is open only once its control is in (docs/wire.md: the control of t is the only sign
//! that t is open): before, a sample for it is a future tick.

use swarmloc_common::wire::{AgentSample, PROTOCOL_VERSION, REJECTION_KINDS, Rejection};

/// The estimator's admission of agent samples: it checks each against the tick being
/// assembled and what each agent already sent, so each sample of each tick is used at
/// most once, and counts what it rejects by reason.
#[derive(Debug, Clone)]
pub struct SampleGate {
    n_agents: usize,
    u_max: f64,
    /// Per agent, the tick of the last sample admitted (0: none yet).
    last: Vec<u32>,
    pub rejected: [u32; REJECTION_KINDS],
}

impl SampleGate {
    pub fn new(n_agents: usize, u_max_rad: f64) -> Self {
        Self {
            n_agents,
            // Rounding slack for a driver that reports its applied angle.
            u_max: u_max_rad * (1.0 + 1e-9),
            last: vec![0; n_agents],
            rejected: [0; REJECTION_KINDS],
        }
    }

    /// A gate that already admitted, per agent, the sample of tick `last[i]` (0: none)
    /// and rejected `rejected` (a restarted estimator's, rebuilt from the run's log).
    pub fn resumed(u_max_rad: f64, last: Vec<u32>, rejected: [u32; REJECTION_KINDS]) -> Self {
        let mut g = Self::new(last.len(), u_max_rad);
        g.last = last;
        g.rejected = rejected;
        g
    }

    /// Checks `s`, received on agent `channel`'s service while tick `open` is being
    /// assembled, `commanded` once its control is in (before, `open` is not yet open
    /// and a sample for it is a future tick); a rejection is counted. `Err` carries
    /// the reason and, the first time that reason is seen, a message to log (later
    /// ones are only counted).
    pub fn admit(
        &mut self,
        channel: usize,
        s: &AgentSample,
        open: u32,
        commanded: bool,
    ) -> Result<(), (Rejection, Option<String>)> {
        let r = self.check(channel, s, open, commanded);
        match r {
            Ok(()) => {
                self.last[channel] = s.tick;
                Ok(())
            }
            Err(why) => {
                let k = why as usize;
                self.rejected[k] = self.rejected[k].saturating_add(1);
                let first = (self.rejected[k] == 1).then(|| {
                    format!(
                        "rejected a sample on agent {channel}'s service ({}): tick {}, agent_idx {}, \
                         version {}, bank_rad {}, snr {} (further {} rejections are only counted)",
                        why.name(),
                        s.tick,
                        s.agent_idx,
                        s.version,
                        s.bank_rad,
                        s.snr,
                        why.name()
                    )
                });
                Err((why, first))
            }
        }
    }

    fn check(&self, channel: usize, s: &AgentSample, open: u32, commanded: bool) -> Result<(), Rejection> {
        if s.version != PROTOCOL_VERSION {
            return Err(Rejection::Version);
        }
        if channel >= self.n_agents || s.agent_idx as usize != channel {
            return Err(Rejection::AgentIndex);
        }
        if !(s.bank_rad.is_finite() && s.snr.is_finite()) {
            return Err(Rejection::NotFinite);
        }
        if s.bank_rad.abs() > self.u_max {
            return Err(Rejection::BankLimit);
        }
        if s.tick != 0 && s.tick == self.last[channel] {
            return Err(Rejection::Duplicate);
        }
        match s.tick.cmp(&open) {
            std::cmp::Ordering::Less => Err(Rejection::PastTick),
            std::cmp::Ordering::Greater => Err(Rejection::FutureTick),
            std::cmp::Ordering::Equal if !commanded => Err(Rejection::FutureTick),
            std::cmp::Ordering::Equal => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gate_admits_each_tick_once_and_counts_rejections_by_reason() {
        let u_max = 0.5;
        let mut g = SampleGate::new(3, u_max);
        let ok = AgentSample::new(4, 1, 0.25, 2.0, 0);
        let cases = [
            (AgentSample { version: 1, ..ok }, Rejection::Version),
            (AgentSample { agent_idx: 2, ..ok }, Rejection::AgentIndex),
            (AgentSample { agent_idx: 9, ..ok }, Rejection::AgentIndex),
            (AgentSample { snr: f64::NAN, ..ok }, Rejection::NotFinite),
            (
                AgentSample {
                    bank_rad: f64::NEG_INFINITY,
                    ..ok
                },
                Rejection::NotFinite,
            ),
            (AgentSample { bank_rad: 0.51, ..ok }, Rejection::BankLimit),
            (AgentSample { tick: 3, ..ok }, Rejection::PastTick),
            (AgentSample { tick: 5, ..ok }, Rejection::FutureTick),
        ];
        for (s, why) in cases {
            assert_eq!(g.admit(1, &s, 4, true).unwrap_err().0, why, "{s:?}");
        }
        // A second of the same reason is counted, not worded again.
        let (why, msg) = g.admit(1, &AgentSample { tick: 9, ..ok }, 4, true).unwrap_err();
        assert_eq!((why, msg), (Rejection::FutureTick, None));
        assert!(g.admit(1, &AgentSample { bank_rad: -0.5, ..ok }, 4, true).is_ok());
        // Sent again, even after the tick closed: a duplicate.
        assert_eq!(g.admit(1, &ok, 4, true).unwrap_err().0, Rejection::Duplicate);
        assert_eq!(g.admit(1, &ok, 5, true).unwrap_err().0, Rejection::Duplicate);
        assert_eq!(
            g.admit(5, &AgentSample { agent_idx: 5, ..ok }, 4, true)
                .unwrap_err()
                .0,
            Rejection::AgentIndex
        );
        assert_eq!(g.rejected, [1, 3, 2, 1, 1, 2, 2, 0]);
        let (_, first) = g
            .admit(0, &AgentSample { version: 7, ..ok }, 4, true)
            .unwrap_err();
        assert!(first.is_none());
    }

    #[test]
    fn a_sample_for_a_tick_whose_control_is_not_in_is_a_future_tick() {
        let mut g = SampleGate::new(1, 0.5);
        let s = AgentSample::new(4, 0, 0.1, 2.0, 0);
        // Tick 3 closed, control 4 not yet published: 4 is not open.
        assert_eq!(g.admit(0, &s, 4, false).unwrap_err().0, Rejection::FutureTick);
        // Control 4 in: the next sample of tick 4 is the first, not a duplicate.
        assert!(g.admit(0, &AgentSample { snr: 3.0, ..s }, 4, true).is_ok());
        assert_eq!(g.rejected[Rejection::FutureTick as usize], 1);
        assert_eq!(g.rejected[Rejection::Duplicate as usize], 0);
    }
}
