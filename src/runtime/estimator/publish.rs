//! What the estimator sends after each tick: the estimate summary to the recorder and
//! the belief to the planner, and the prediction ahead it makes from the belief sent.

use crate::runtime::estimator::assembly::TickAssembly;
use crate::runtime::estimator::shared::SharedBelief;
use crate::runtime::ipc::{IxContext, Pub, RecorderWaits};
use crate::runtime::latency::mono_ns;
use anyhow::Result;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::{EventId, ipc};
use std::sync::Arc;
use std::time::{Duration, Instant};
use swarmloc_common::Method;
use swarmloc_common::wire::{self, BeliefHeader, EstimateSummary, MAX_AGENTS, PROTOCOL_VERSION};
use swarmloc_estimator::UpdateReport;

/// Under `--pace asap` the recorder (the launcher) is woken for every this many
/// estimates and the last, not for each: it is off the tick's path and reads what
/// waits in its queue of [`crate::runtime::ipc::RECORDER_BUFFER`] (256) at each wake
/// (and at its wake period), so on a machine with fewer cores than processes a tick
/// no longer shares a core with a recorder's wake-up. Under `--pace realtime` every
/// estimate wakes it.
pub const ESTIMATES_PER_RECORDER_WAKE: u32 = 16;

/// What the filter used at a tick, for the estimate summary.
pub struct Used<'a> {
    /// Whom the planner plans for next, as the belief header's mask.
    pub active: u64,
    pub bank_rad: &'a [f64],
    pub snr: &'a [Option<f64>],
    pub update_ns: u64,
    pub rejected: [u32; wire::REJECTION_KINDS],
}

impl<'a> Used<'a> {
    /// The bank angles and SNRs the filter used, with what `assembly` says of whom to
    /// plan for and of the rejections so far.
    pub fn of(assembly: &TickAssembly, bank_rad: &'a [f64], snr: &'a [Option<f64>], update_ns: u64) -> Self {
        Self {
            active: assembly.active_mask(),
            bank_rad,
            snr,
            update_ns,
            rejected: assembly.rejected(),
        }
    }
}

/// How long the parts of publishing took.
pub struct PublishTimes {
    /// The belief's send (it is written in place: no copy), up to its notify; zero
    /// when no belief went out.
    pub belief: Duration,
    /// The summary statistics (off the planner's path).
    pub estimates: Duration,
    /// The prediction ahead from it, when one was made (after the planner's wake-up).
    pub predict: Option<Duration>,
    /// When the belief went out (its notify), if it did.
    pub sent_at: Option<Instant>,
}

/// A belief sent: how long the send took, the prediction ahead from it (if made) and
/// when it went out.
pub struct BeliefSent {
    pub send: Duration,
    pub predict: Option<Duration>,
    pub at: Instant,
}

/// The estimator's publishers: the belief to the planner, the summary to the recorder;
/// and the filter, whose belief lives in the belief service's shared memory.
pub struct Outputs {
    pub n_v: usize,
    pub method: Method,
    pub belief: SharedBelief,
    pub belief_notifier: Notifier<ipc::Service>,
    /// The notifier of `control/event`, while the herald is on
    /// ([`crate::runtime::estimator::herald::Herald::announces`]).
    pub control_herald: Option<Notifier<ipc::Service>>,
    pub estimate_pub: Pub<EstimateSummary>,
    pub estimate_notifier: Notifier<ipc::Service>,
    /// The recorder is woken every this many ticks (and at the last).
    pub estimate_every: u32,
    /// How often the estimate's send found the recorder's queue full (backpressure),
    /// and how long those sends took in all.
    pub recorder_waits: Arc<RecorderWaits>,
    pub waited: Duration,
}

impl Outputs {
    /// Publishes the estimate summary of `tick` and then, unless it is the `last`
    /// (nobody plans on it), its belief. The summary goes first so that a crash between
    /// the two can never leave the planner acting on a tick the record lacks: a
    /// restarted estimator rebuilds to the last recorded tick and sends its belief
    /// again ([`Self::send_belief`]).
    pub fn publish(
        &mut self,
        tick: u32,
        report: UpdateReport,
        last: bool,
        used: Used,
    ) -> Result<PublishTimes> {
        let t_estimates = Instant::now();
        let summary = self.summary(tick, report, &used);
        let estimates = t_estimates.elapsed();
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
        if last {
            self.belief.discard();
            return Ok(PublishTimes {
                belief: Duration::ZERO,
                estimates,
                predict: None,
                sent_at: None,
            });
        }
        let sent = self.send_belief(tick, used.active)?;
        Ok(PublishTimes {
            belief: sent.send,
            estimates,
            predict: sent.predict,
            sent_at: Some(sent.at),
        })
    }

    /// The estimate summary of `tick`: the belief's estimates (belief t, once updated)
    /// and what the filter used.
    fn summary(&self, tick: u32, report: UpdateReport, used: &Used) -> EstimateSummary {
        let (mut bank_rad, mut snr, mut sampled) = ([0.0; MAX_AGENTS], [0.0; MAX_AGENTS], 0u64);
        bank_rad[..used.bank_rad.len()].copy_from_slice(used.bank_rad);
        for (agent_idx, z) in used.snr.iter().enumerate() {
            if let Some(z) = z {
                snr[agent_idx] = *z;
                sampled |= 1 << agent_idx;
            }
        }
        let belief = self.belief.view();
        let (target_est, agent_est) = belief.position_estimates();
        let cov = belief.target_cov();
        let mut agent_mean = [0.0; 2 * MAX_AGENTS];
        for (agent_idx, e) in agent_est.iter().enumerate() {
            agent_mean[2 * agent_idx] = e.x;
            agent_mean[2 * agent_idx + 1] = e.y;
        }
        EstimateSummary {
            version: PROTOCOL_VERSION,
            tick,
            n_agents: self.n_v as u32,
            resampled: u32::from(report.resampled),
            // The tick's end: the belief goes out right after; the tick period runs
            // from one tick's end to the next.
            stamp_ns: mono_ns(),
            sampled,
            update_ns: used.update_ns,
            rejected: used.rejected,
            n_eff: report.n_eff,
            target_mean: [target_est.x, target_est.y],
            target_cov: [cov[(0, 0)], cov[(0, 1)], cov[(1, 0)], cov[(1, 1)]],
            agent_mean,
            bank_rad,
            snr,
        }
    }

    /// Sends belief `tick` (the update's, or the last one again) to the planner,
    /// planning for the agents in `active`, and makes the prediction ahead from it.
    pub fn send_belief(&mut self, tick: u32, active: u64) -> Result<BeliefSent> {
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
        let at = Instant::now();
        self.belief.take_back()?;
        // While the planner plans on it and the agents fly: the part of the next
        // update that does not depend on the bank angles (`SharedBelief::predict`).
        let t_predict = Instant::now();
        let predict = self.belief.predict().then(|| t_predict.elapsed());
        Ok(BeliefSent { send, predict, at })
    }

    /// Tells the planner a belief is coming (`wire::belief_event::COMING`): it wakes
    /// while the update runs and watches for it (`lifecycle::Watch`).
    pub fn announce_belief(&self) -> Result<()> {
        self.belief_notifier
            .notify_with_custom_event_id(EventId::new(wire::belief_event::COMING))
            .ix("failed to notify")?;
        Ok(())
    }

    /// Tells the agents their control is coming (`wire::control_event::COMING`): they
    /// wake now and watch for it. Nothing while the herald is off.
    pub fn announce_control(&self) -> Result<()> {
        if let Some(n) = &self.control_herald {
            n.notify_with_custom_event_id(EventId::new(wire::control_event::COMING))
                .ix("failed to notify")?;
        }
        Ok(())
    }
}
