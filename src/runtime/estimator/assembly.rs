//! The estimator's tick assembly, as a state machine without I/O or clock of its own:
//! the role's loop feeds it the controls and samples it receives and the time, and
//! asks whether the open tick can close.
//!
//! Tick t+1 is open once tick t closed. It closes
//! - under `--pace asap`, once its control arrived and every agent not counted as
//!   lost has a sample, or at the sample deadline, `sample_timeout` after the control;
//! - under `--pace realtime`, at the tick's end (`start + period · (t+1)`), which also
//!   paces the swarm.
//!
//! An agent without a sample at the close counts as missing for that tick (its EKFs
//! only predict, with the commanded bank angle) and as lost: it is not waited for
//! again until a sample of it arrives, so a lost agent costs one deadline, not one per
//! tick, and a restarted one rejoins at the tick its next sample is for. A late sample
//! of a lost agent (one for a tick already closed) also says it is alive again, and an
//! agent whose late samples come while a tick is open (one answering every control in
//! turn) is missing at that close but not lost: it is catching up, and a swarm that
//! stopped waiting would run ahead of it again between its late samples. Invalid
//! samples, duplicates and future ticks say nothing (an agent that only sends those
//! still costs one deadline). An agent that sends nothing while it flies the ticks it
//! missed looks dead until its next sample: under asap a slow one may never rejoin
//! (docs/wire.md, "The sample deadline").

use crate::runtime::estimator::gate::SampleGate;
use std::time::{Duration, Instant};
use swarmloc_common::wire::{AgentSample, Control, Rejection};
use swarmloc_planner::ActiveAgents;

/// The shortest wait the assembly asks for (a deadline due now still yields).
const MIN_WAIT: Duration = Duration::from_micros(50);

/// How long to block when no deadline is running: the wake period of the roles.
pub const IDLE_WAIT: Duration = Duration::from_millis(100);

/// With every agent lost no sample wakes the estimator (samples bring the controls
/// with them), so it polls the controls this often.
const ALL_LOST_WAIT: Duration = Duration::from_millis(1);

/// How often a restarted estimator looks for the open tick's control until its first
/// close. The agents' resent samples can all be in before the control (the planner
/// sends it again only once it has the belief this estimator sends again), and a
/// control wakes nobody but the agents: without this the tick waited the idle wait
/// (100 ms, one restart in five measured).
const RESUMED_WAIT: Duration = Duration::from_millis(1);

/// What the open tick waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Poll {
    /// Not started, or every tick closed: nothing to wait for.
    Idle,
    /// Wait at most this long, then poll again.
    Wait(Duration),
    /// The open tick can close ([`TickAssembly::close`]).
    Ready,
}

/// What a closed tick hands the filter.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedTick<'a> {
    /// The tick that closed.
    pub tick: u32,
    /// Per agent, the bank angle the filter predicts with: the applied one where a
    /// sample came, else the commanded one (or, without a command, the last used).
    pub controls: &'a [f64],
    /// Per agent, the SNR where a sample came.
    pub samples: &'a [Option<f64>],
}

/// The assembly of one tick after another.
#[derive(Debug, Clone)]
pub struct TickAssembly {
    n_v: usize,
    last_tick: u32,
    period: Option<Duration>,
    sample_timeout: Duration,
    gate: SampleGate,
    start: Option<Instant>,
    /// The last closed tick (0: only the prior).
    tick: u32,
    /// Per agent, the (applied bank angle, SNR) of the open tick once it arrived.
    slots: Vec<Option<(f64, f64)>>,
    /// Agents not waited for: no sample at a close, and none since.
    lost: Vec<bool>,
    /// Agents a late sample (a past tick) came from while the open tick was open: alive
    /// and catching up, so missing at its close but not lost.
    catching_up: Vec<bool>,
    /// The control of the open tick, and when it arrived.
    commanded: Option<(Vec<f64>, Instant)>,
    controls: Vec<f64>,
    samples: Vec<Option<f64>>,
    active: ActiveAgents,
    /// After a restart, the tick the log was replayed to: until the next close, an
    /// agent's sample of that tick or before is a resend of what the estimator that
    /// died already used, dropped without counting.
    resumed_at: Option<u32>,
}

/// What a restarted estimator rebuilt from the run's input log: the tick it reached
/// and, per tick replayed in order, what the filter used.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Replayed {
    /// The last tick in the log.
    pub tick: u32,
    /// Per agent, the last tick whose sample the filter used (0: none).
    pub last_sampled: Vec<u32>,
    /// Whether each agent had a sample at the last tick (those without are lost).
    pub sampled_at_last: Vec<bool>,
    /// The bank angles the filter used at the last tick.
    pub controls: Vec<f64>,
    /// Whom the planner plans for after the last tick.
    pub active: Option<ActiveAgents>,
}

impl Replayed {
    /// Before the first tick, for `n_v` agents.
    pub fn start(n_v: usize) -> Self {
        Self {
            tick: 0,
            last_sampled: vec![0; n_v],
            sampled_at_last: vec![true; n_v],
            controls: vec![0.0; n_v],
            active: Some(ActiveAgents::new(n_v)),
        }
    }

    /// After tick `tick`, at which the filter used `controls` and `samples`: the one
    /// step both a replay of the input log and the running estimator take (its
    /// checkpoints hold this state), so both reach the same state.
    pub fn advance(&mut self, tick: u32, controls: &[f64], samples: &[Option<f64>]) {
        self.tick = tick;
        for (i, z) in samples.iter().enumerate() {
            self.sampled_at_last[i] = z.is_some();
            if z.is_some() {
                self.last_sampled[i] = tick;
            }
        }
        if let Some(a) = &mut self.active {
            a.update(samples.iter().map(Option::is_some));
        }
        self.controls.clear();
        self.controls.extend_from_slice(controls);
    }
}

/// What a tick assembly is for: the swarm's size, its ticks and its deadlines.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssemblyConfig {
    pub n_v: usize,
    /// Ticks 1..=`last_tick` are assembled.
    pub last_tick: u32,
    /// Bank angles beyond ±this are rejected.
    pub u_max_rad: f64,
    /// The realtime tick (`None`: asap, with the `sample_timeout` after the control).
    pub period: Option<Duration>,
    pub sample_timeout: Duration,
}

impl TickAssembly {
    pub fn new(config: AssemblyConfig) -> Self {
        let n_v = config.n_v;
        Self {
            n_v,
            last_tick: config.last_tick,
            period: config.period,
            sample_timeout: config.sample_timeout,
            gate: SampleGate::new(n_v, config.u_max_rad),
            start: None,
            tick: 0,
            slots: vec![None; n_v],
            lost: vec![false; n_v],
            catching_up: vec![false; n_v],
            commanded: None,
            controls: vec![0.0; n_v],
            samples: vec![None; n_v],
            active: ActiveAgents::new(n_v),
            resumed_at: None,
        }
    }

    /// The assembly of a restarted estimator, as the one that died left it after the
    /// last logged tick ([`Replayed`]), with its rejection counts; `start` is the run's
    /// start (realtime deadlines keep counting from it).
    pub fn resumed(
        config: AssemblyConfig,
        replayed: Replayed,
        rejected: [u32; swarmloc_common::wire::REJECTION_KINDS],
        start: Instant,
    ) -> Self {
        let mut a = Self::new(config);
        a.gate = SampleGate::resumed(config.u_max_rad, replayed.last_sampled, rejected);
        a.tick = replayed.tick;
        if replayed.tick > 0 {
            a.lost = replayed.sampled_at_last.iter().map(|s| !s).collect();
            a.controls = replayed.controls;
        }
        if let Some(active) = replayed.active {
            a.active = active;
        }
        a.start = Some(start);
        a.resumed_at = Some(replayed.tick);
        a
    }

    /// The launcher said start at `now`: tick 1 opens (realtime ticks count from here).
    pub fn start(&mut self, now: Instant) {
        self.start.get_or_insert(now);
    }

    pub fn started(&self) -> bool {
        self.start.is_some()
    }

    /// The last closed tick.
    pub fn tick(&self) -> u32 {
        self.tick
    }

    /// The rejection counts so far, by [`Rejection`] index.
    pub fn rejected(&self) -> [u32; swarmloc_common::wire::REJECTION_KINDS] {
        self.gate.rejected
    }

    /// Whom the planner plans for, as the belief header's mask.
    pub fn active_mask(&self) -> u64 {
        self.active.mask()
    }

    /// The bank angles of the last close (zeros before the first).
    pub fn controls(&self) -> &[f64] {
        &self.controls
    }

    /// A control arrived at `now`; `log` gets what is worth saying about it.
    pub fn control(&mut self, c: &Control, now: Instant, log: &mut dyn FnMut(String)) {
        let open = self.tick + 1;
        match c.validate(open, self.n_v) {
            Ok(()) if c.tick == open => self.commanded = Some((c.controls().to_vec(), now)),
            Ok(()) => log(format!("ignored a control for tick {}", c.tick)),
            Err(e) => log(format!("rejected a control: {e}")),
        }
    }

    /// Whether `s` is for the open tick while its control is not in: the estimator
    /// then reads the controls once more before it judges `s` (an honest agent sent it
    /// after the control, so the control is in its queue by then).
    pub fn awaits_control(&self, s: &AgentSample) -> bool {
        self.started() && s.tick == self.tick + 1 && !self.commanded_open()
    }

    /// Whether the open tick's control is in. A restarted estimator, until its first
    /// close, takes the open tick's samples without it: they answer its RESEND, and the
    /// control may have reached only the estimator that died.
    fn commanded_open(&self) -> bool {
        self.commanded.is_some() || self.resumed_at.is_some()
    }

    /// A sample arrived on agent `channel`'s service; true if it was admitted for the
    /// open tick. A sample for the open tick before its control is in is a future tick
    /// (the control of t is the only sign that t is open). `log` gets the first
    /// rejection of each reason and the rejoins.
    pub fn sample(&mut self, channel: usize, s: &AgentSample, log: &mut dyn FnMut(String)) -> bool {
        let open = self.tick + 1;
        if self.resumed_at.is_some_and(|k| s.tick <= k) && s.agent_idx as usize == channel {
            return false;
        }
        let commanded = self.commanded_open();
        match self.gate.admit(channel, s, open, commanded) {
            Ok(()) => {
                self.slots[channel] = Some((s.bank_rad, s.snr));
                if self.lost[channel] {
                    log(format!("agent {channel} is back with its sample of tick {open}"));
                    self.lost[channel] = false;
                }
                true
            }
            Err((why, first)) => {
                if let Some(m) = first {
                    log(m);
                }
                // A late sample of a lost agent says it is alive again: wait for its
                // next one (a restarted agent answers the newest control, which may
                // already be closed when not waited for).
                if why == Rejection::PastTick && self.lost.get(channel) == Some(&true) {
                    log(format!(
                        "agent {channel} is back (a late sample of tick {})",
                        s.tick
                    ));
                    self.lost[channel] = false;
                }
                // An agent working through the controls it fell behind on sends one
                // late sample after another: not lost at this close either, or the
                // swarm would run ahead of it again (under asap faster than it can
                // follow) each time it missed a deadline.
                if why == Rejection::PastTick
                    && s.agent_idx as usize == channel
                    && let Some(c) = self.catching_up.get_mut(channel)
                {
                    *c = true;
                }
                false
            }
        }
    }

    /// Whether the open tick can close at `now`, or how long to wait.
    pub fn poll(&self, now: Instant) -> Poll {
        let Some(t0) = self.start else {
            return Poll::Idle;
        };
        if self.tick >= self.last_tick {
            return Poll::Idle;
        }
        let deadline = match self.period {
            Some(p) => Some(t0 + p * (self.tick + 1)),
            None => self.commanded.as_ref().map(|(_, at)| *at + self.sample_timeout),
        };
        let past_deadline = deadline.is_some_and(|d| now >= d);
        let ready = match self.period {
            Some(_) => past_deadline,
            // A tick's samples follow its control, so asap waits for the control.
            None => {
                self.commanded.is_some()
                    && (past_deadline || (0..self.n_v).all(|i| self.slots[i].is_some() || self.lost[i]))
            }
        };
        if ready {
            Poll::Ready
        } else {
            Poll::Wait(deadline.map_or(self.idle_wait(), |d| {
                d.saturating_duration_since(now).max(MIN_WAIT)
            }))
        }
    }

    /// Closes the open tick and returns it; [`Self::closed`] then says what the filter
    /// is to update with. `log` hears of every agent that this close counts as lost.
    pub fn close(&mut self, log: &mut dyn FnMut(String)) -> u32 {
        let open = self.tick + 1;
        for i in 0..self.n_v {
            match self.slots[i] {
                Some((bank, snr)) => {
                    self.controls[i] = bank;
                    self.samples[i] = Some(snr);
                }
                None => {
                    // Missing: predict with the commanded control (or, when none came
                    // either, the one used last, which the agent holds), and no
                    // measurement update.
                    if let Some((c, _)) = &self.commanded {
                        self.controls[i] = c[i];
                    }
                    self.samples[i] = None;
                    if !self.lost[i] && !self.catching_up[i] {
                        log(format!(
                            "tick {open}: no sample from agent {i} by the deadline; \
                             not waiting for it until it sends one"
                        ));
                        self.lost[i] = true;
                    }
                }
            }
        }
        self.tick = open;
        self.resumed_at = None;
        self.slots.fill(None);
        self.catching_up.fill(false);
        self.commanded = None;
        self.active.update(self.samples.iter().map(Option::is_some));
        open
    }

    /// The inputs of the last closed tick.
    pub fn closed(&self) -> ClosedTick<'_> {
        ClosedTick {
            tick: self.tick,
            controls: &self.controls,
            samples: &self.samples,
        }
    }

    /// How long to wait after a close: to the next realtime tick's end, or idle.
    pub fn wait_after_close(&self, now: Instant) -> Duration {
        match (self.period, self.start) {
            (Some(p), Some(t0)) => (t0 + p * (self.tick + 1))
                .saturating_duration_since(now)
                .max(MIN_WAIT),
            _ => self.idle_wait(),
        }
    }

    fn idle_wait(&self) -> Duration {
        if self.lost.iter().all(|&l| l) {
            ALL_LOST_WAIT
        } else if self.resumed_at.is_some() {
            RESUMED_WAIT
        } else {
            IDLE_WAIT
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TIMEOUT: Duration = Duration::from_millis(300);

    /// `n_v` agents, `last_tick` ticks, u_max 0.5 rad, [`TIMEOUT`].
    fn config(n_v: usize, last_tick: u32, period: Option<Duration>) -> AssemblyConfig {
        AssemblyConfig {
            n_v,
            last_tick,
            u_max_rad: 0.5,
            period,
            sample_timeout: TIMEOUT,
        }
    }

    fn asap(n_v: usize) -> (TickAssembly, Instant) {
        let mut a = TickAssembly::new(config(n_v, 10, None));
        let t0 = Instant::now();
        a.start(t0);
        (a, t0)
    }

    fn control(tick: u32, n_v: usize, u: f64) -> Control {
        Control::new(tick, &vec![u; n_v], 0).unwrap()
    }

    fn sample(tick: u32, i: usize, u: f64, z: f64) -> AgentSample {
        AgentSample::new(tick, i, u, z, 0)
    }

    fn quiet() -> impl FnMut(String) {
        |_| {}
    }

    /// A restarted estimator that has every resent sample but not yet the control
    /// looks for it again within a millisecond, not after the idle wait; after its first
    /// close it waits as any estimator does.
    #[test]
    fn a_resumed_assembly_with_its_samples_in_looks_for_the_control_soon() {
        let t0 = Instant::now();
        let mut rep = Replayed::start(2);
        rep.tick = 7;
        rep.last_sampled = vec![7, 7];
        let mut a = TickAssembly::resumed(
            config(2, 100, None),
            rep,
            [0; swarmloc_common::wire::REJECTION_KINDS],
            t0,
        );
        assert!(a.sample(0, &sample(8, 0, 0.1, 5.0), &mut quiet()));
        assert!(a.sample(1, &sample(8, 1, 0.1, 5.0), &mut quiet()));
        assert_eq!(
            a.poll(t0),
            Poll::Wait(RESUMED_WAIT),
            "the control is looked for soon"
        );
        a.control(&control(8, 2, 0.1), t0, &mut quiet());
        assert_eq!(a.poll(t0), Poll::Ready);
        a.close(&mut quiet());
        assert_eq!(a.poll(t0), Poll::Wait(IDLE_WAIT), "resumed no more");
    }

    #[test]
    fn a_tick_closes_once_its_control_and_every_sample_are_in() {
        let (mut a, t0) = asap(2);
        assert_eq!(a.poll(t0), Poll::Wait(IDLE_WAIT), "no control yet");
        a.control(&control(1, 2, 0.2), t0, &mut quiet());
        assert!(a.sample(0, &sample(1, 0, 0.1, 5.0), &mut quiet()));
        assert_eq!(
            a.poll(t0),
            Poll::Wait(TIMEOUT),
            "agent 1 is awaited until the deadline"
        );
        assert!(a.sample(1, &sample(1, 1, -0.1, 6.0), &mut quiet()));
        assert_eq!(a.poll(t0), Poll::Ready);
        a.close(&mut quiet());
        let c = a.closed();
        assert_eq!(
            (c.tick, c.controls, c.samples),
            (1, &[0.1, -0.1][..], &[Some(5.0), Some(6.0)][..])
        );
        assert_eq!(a.tick(), 1);
        assert_eq!(a.active_mask(), 0b11);
    }

    #[test]
    fn a_missing_sample_closes_the_tick_at_the_deadline_with_the_commanded_control() {
        let (mut a, t0) = asap(2);
        a.control(&control(1, 2, 0.2), t0, &mut quiet());
        a.sample(0, &sample(1, 0, 0.1, 5.0), &mut quiet());
        assert!(matches!(a.poll(t0 + TIMEOUT / 2), Poll::Wait(_)));
        assert_eq!(a.poll(t0 + TIMEOUT), Poll::Ready);
        let mut said = Vec::new();
        a.close(&mut |m| said.push(m));
        let c = a.closed();
        assert_eq!(c.controls, &[0.1, 0.2]);
        assert_eq!(c.samples, &[Some(5.0), None]);
        assert_eq!(said.len(), 1);
        assert!(said[0].contains("no sample from agent 1"), "{said:?}");
    }

    #[test]
    fn a_lost_agent_is_no_longer_waited_for_and_leaves_the_plan_after_two_misses() {
        let (mut a, t0) = asap(2);
        a.control(&control(1, 2, 0.2), t0, &mut quiet());
        a.sample(0, &sample(1, 0, 0.1, 5.0), &mut quiet());
        a.close(&mut quiet());
        assert_eq!(a.active_mask(), 0b11, "one miss is not enough");
        // Tick 2: agent 1 is lost, so agent 0's sample closes the tick at once.
        a.control(&control(2, 2, 0.3), t0, &mut quiet());
        a.sample(0, &sample(2, 0, 0.3, 5.5), &mut quiet());
        assert_eq!(a.poll(t0), Poll::Ready);
        let mut said = Vec::new();
        a.close(&mut |m| said.push(m));
        assert!(said.is_empty(), "a lost agent is reported once: {said:?}");
        assert_eq!(a.active_mask(), 0b01);
    }

    /// Issue 26 (noticed): an agent behind on its controls (a slow driver after one
    /// missed deadline) sends late sample after late sample. Each says it is alive, so
    /// the tick it arrives in still waits for it at its close, and the next one too:
    /// it is missing but not lost, and the swarm no longer runs ahead of it between
    /// its late samples (under asap faster than it could ever follow). On main it was
    /// lost again at each such close and the next tick closed without waiting.
    #[test]
    fn an_agent_catching_up_with_late_samples_is_missing_but_still_waited_for() {
        let (mut a, t0) = asap(2);
        a.control(&control(1, 2, 0.2), t0, &mut quiet());
        a.sample(0, &sample(1, 0, 0.1, 5.0), &mut quiet());
        a.close(&mut quiet());
        // Tick 2 closes at once: agent 1 is lost.
        a.control(&control(2, 2, 0.2), t0, &mut quiet());
        a.sample(0, &sample(2, 0, 0.1, 5.0), &mut quiet());
        assert_eq!(a.poll(t0), Poll::Ready);
        a.close(&mut quiet());
        // Tick 3: agent 1's late sample of tick 1 comes (it is back), then tick 2's;
        // tick 3 closes at its deadline without it.
        a.control(&control(3, 2, 0.2), t0, &mut quiet());
        assert!(!a.sample(1, &sample(1, 1, 0.2, 4.0), &mut quiet()));
        a.sample(0, &sample(3, 0, 0.1, 5.0), &mut quiet());
        assert_eq!(a.poll(t0), Poll::Wait(TIMEOUT), "waited for once it is back");
        assert!(!a.sample(1, &sample(2, 1, 0.2, 4.0), &mut quiet()));
        assert_eq!(a.poll(t0 + TIMEOUT), Poll::Ready);
        let mut said = Vec::new();
        a.close(&mut |m| said.push(m));
        assert_eq!(a.closed().samples, &[Some(5.0), None], "missing at tick 3");
        assert!(said.is_empty(), "not lost again: {said:?}");
        // Tick 4 still waits for it, and its sample of tick 4 is used.
        let t1 = t0 + TIMEOUT;
        a.control(&control(4, 2, 0.2), t1, &mut quiet());
        a.sample(0, &sample(4, 0, 0.1, 5.0), &mut quiet());
        assert_eq!(a.poll(t1), Poll::Wait(TIMEOUT), "still waited for");
        assert!(!a.sample(1, &sample(3, 1, 0.2, 4.0), &mut quiet()));
        assert!(a.sample(1, &sample(4, 1, 0.2, 4.5), &mut quiet()));
        assert_eq!(a.poll(t1), Poll::Ready);
        a.close(&mut quiet());
        assert_eq!(a.closed().samples, &[Some(5.0), Some(4.5)]);
        // An agent that sends only invalid samples is lost all the same: one deadline.
        a.control(&control(5, 2, 0.2), t1, &mut quiet());
        a.sample(0, &sample(5, 0, 0.1, 5.0), &mut quiet());
        assert!(
            !a.sample(1, &sample(5, 1, 9.0, 4.0), &mut quiet()),
            "over the bank limit"
        );
        assert_eq!(a.poll(t1 + TIMEOUT), Poll::Ready);
        let mut said = Vec::new();
        a.close(&mut |m| said.push(m));
        assert!(
            said.iter().any(|m| m.contains("no sample from agent 1")),
            "{said:?}"
        );
        a.control(&control(6, 2, 0.2), t1, &mut quiet());
        a.sample(0, &sample(6, 0, 0.1, 5.0), &mut quiet());
        assert_eq!(a.poll(t1), Poll::Ready, "lost: not waited for");
    }

    #[test]
    fn a_lost_agent_rejoins_with_its_next_sample_or_a_late_one() {
        let (mut a, t0) = asap(2);
        a.control(&control(1, 2, 0.2), t0, &mut quiet());
        a.sample(0, &sample(1, 0, 0.1, 5.0), &mut quiet());
        a.close(&mut quiet());
        // A late sample of tick 1 (closed): rejected, but the agent is back.
        let mut said = Vec::new();
        assert!(!a.sample(1, &sample(1, 1, 0.2, 4.0), &mut |m| said.push(m)));
        assert!(
            said.iter()
                .any(|m| m.contains("agent 1 is back (a late sample of tick 1)")),
            "{said:?}"
        );
        a.control(&control(2, 2, 0.3), t0, &mut quiet());
        a.sample(0, &sample(2, 0, 0.3, 5.5), &mut quiet());
        assert_eq!(a.poll(t0), Poll::Wait(TIMEOUT), "agent 1 is waited for again");
        assert!(a.sample(1, &sample(2, 1, 0.3, 4.5), &mut quiet()));
        assert_eq!(a.poll(t0), Poll::Ready);
        a.close(&mut quiet());
        assert_eq!(a.closed().samples, &[Some(5.5), Some(4.5)]);
        // Lost again at tick 3, back with its sample of tick 4.
        a.control(&control(3, 2, 0.0), t0, &mut quiet());
        a.sample(0, &sample(3, 0, 0.0, 5.0), &mut quiet());
        assert_eq!(a.poll(t0 + TIMEOUT), Poll::Ready);
        a.close(&mut quiet());
        let mut said = Vec::new();
        a.control(&control(4, 2, 0.0), t0, &mut quiet());
        assert!(a.sample(1, &sample(4, 1, 0.0, 4.0), &mut |m| said.push(m)));
        assert_eq!(said, ["agent 1 is back with its sample of tick 4"]);
    }

    #[test]
    fn duplicates_and_future_ticks_never_fill_a_slot() {
        let (mut a, t0) = asap(2);
        a.control(&control(1, 2, 0.2), t0, &mut quiet());
        assert!(a.sample(0, &sample(1, 0, 0.1, 5.0), &mut quiet()));
        assert!(
            !a.sample(0, &sample(1, 0, 0.1, 99.0), &mut quiet()),
            "a duplicate"
        );
        assert!(
            !a.sample(1, &sample(2, 1, 0.1, 5.0), &mut quiet()),
            "a future tick"
        );
        assert!(
            matches!(a.poll(t0), Poll::Wait(_)),
            "agent 1's slot is still empty"
        );
        let r = a.rejected();
        assert_eq!(
            (
                r[Rejection::Duplicate as usize],
                r[Rejection::FutureTick as usize]
            ),
            (1, 1)
        );
        assert!(a.sample(1, &sample(1, 1, 0.1, 6.0), &mut quiet()));
        a.close(&mut quiet());
        assert_eq!(
            a.closed().samples,
            &[Some(5.0), Some(6.0)],
            "the first sample won"
        );
    }

    /// The flood: samples for tick 2 right after tick 1 closed, before control 2. They
    /// are future ticks; the real sample, after control 2, is the one used.
    #[test]
    fn a_sample_before_its_ticks_control_is_rejected_and_the_real_one_is_used() {
        let (mut a, t0) = asap(1);
        assert!(
            !a.sample(0, &sample(1, 0, 0.1, 5.0), &mut quiet()),
            "before control 1"
        );
        a.control(&control(1, 1, 0.1), t0, &mut quiet());
        assert!(a.sample(0, &sample(1, 0, 0.1, 5.0), &mut quiet()));
        a.close(&mut quiet());
        let flood = sample(2, 0, 0.3, 99.0);
        assert!(a.awaits_control(&flood));
        for _ in 0..3 {
            assert!(!a.sample(0, &flood, &mut quiet()), "tick 2 is not open");
        }
        a.control(&control(2, 1, 0.2), t0, &mut quiet());
        assert!(!a.awaits_control(&flood));
        assert!(a.sample(0, &sample(2, 0, 0.2, 6.0), &mut quiet()));
        a.close(&mut quiet());
        assert_eq!(a.closed().samples, &[Some(6.0)]);
        let r = a.rejected();
        assert_eq!(r[Rejection::FutureTick as usize], 4);
        assert_eq!(r[Rejection::Duplicate as usize], 0);
    }

    #[test]
    fn controls_for_other_ticks_are_ignored() {
        let (mut a, t0) = asap(1);
        let mut said = Vec::new();
        a.control(&control(3, 1, 0.2), t0, &mut |m| said.push(m));
        a.control(&control(1, 2, 0.2), t0, &mut |m| said.push(m));
        assert_eq!(said.len(), 2, "{said:?}");
        assert!(said[0].contains("ignored a control for tick 3"));
        assert!(matches!(a.poll(t0), Poll::Wait(_)), "still no control for tick 1");
    }

    #[test]
    fn realtime_ticks_close_at_their_end_with_or_without_samples() {
        let p = Duration::from_millis(100);
        let mut a = TickAssembly::new(config(1, 2, Some(p)));
        let t0 = Instant::now();
        assert_eq!(a.poll(t0), Poll::Idle, "not started");
        a.start(t0);
        a.control(&control(1, 1, 0.1), t0, &mut quiet());
        assert!(a.sample(0, &sample(1, 0, 0.1, 5.0), &mut quiet()));
        assert_eq!(
            a.poll(t0 + p / 2),
            Poll::Wait(p / 2),
            "a full slot waits for the tick's end"
        );
        assert_eq!(a.poll(t0 + p), Poll::Ready);
        a.close(&mut quiet());
        assert_eq!(a.wait_after_close(t0 + p), p);
        assert_eq!(a.poll(t0 + 2 * p), Poll::Ready, "no sample: closed all the same");
        a.close(&mut quiet());
        assert_eq!(a.closed().samples, &[None]);
        assert_eq!(a.poll(t0 + 3 * p), Poll::Idle, "every tick closed");
    }
}
