//! How a process of the runtime waits and lives: its waitset, the launcher's start and
//! stop events, the watch on its parent, and the line it ends with.

use crate::runtime::ipc::{Ipc, IxContext, LAUNCHER_NODE};
use crate::runtime::latency::Probe;
use anyhow::{Result, anyhow};
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use std::time::{Duration, Instant};
use swarmloc_common::wire;

/// How a waiting process wakes up at the latest, to notice a dead launcher.
pub const WAKE_PERIOD: Duration = Duration::from_millis(100);

/// What a wait ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woke {
    /// Something may have arrived (or the wake period passed): drain and look.
    Look,
    /// SIGINT or SIGTERM: stop.
    Terminate,
}

/// A waitset for this process's listeners (see [`attach_all`]).
pub fn waitset() -> Result<WaitSet<ipc::Service>> {
    WaitSetBuilder::new()
        .create::<ipc::Service>()
        .ix("failed to create a waitset")
}

/// Attaches every listener to `waitset`; the guards keep them attached.
pub fn attach_all<'ws, 'l>(
    waitset: &'ws WaitSet<ipc::Service>,
    listeners: &[&'l Listener<ipc::Service>],
) -> Result<Vec<iceoryx2::waitset::WaitSetGuard<'ws, 'l, ipc::Service>>> {
    listeners
        .iter()
        .map(|l| waitset.attach_notification(*l).ix("failed to attach"))
        .collect()
}

/// Blocks on `waitset` for at most `timeout` (not at all with `spin`).
pub fn wait(waitset: &WaitSet<ipc::Service>, timeout: Duration, spin: bool) -> Result<Woke> {
    let t = if spin {
        Duration::ZERO
    } else {
        timeout.min(WAKE_PERIOD)
    };
    let r = waitset
        .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, t)
        .ix("waiting failed")?;
    Ok(match r {
        WaitSetRunResult::TerminationRequest => Woke::Terminate,
        _ => Woke::Look,
    })
}

/// The longest an [`AdaptiveWait`] spins before it blocks.
pub const MAX_SPIN: Duration = Duration::from_micros(200);

/// How many recent waits an [`AdaptiveWait`] learns its spin from.
const RECENT_WAITS: usize = 16;

/// `--adaptive-wait`: a wait that first polls the waitset for a bounded time learned
/// from recent waits, then blocks. The bound is the 75th percentile of the last 16
/// waits that an event ended (so three waits in four end while spinning), with a
/// quarter more for margin; when that is beyond [`MAX_SPIN`] it does not spin at all
/// (a long wait is cheaper blocked). Without the option it only blocks, as [`wait`].
pub struct AdaptiveWait {
    on: bool,
    spin: bool,
    recent: [Duration; RECENT_WAITS],
    next: usize,
    seen: usize,
}

impl AdaptiveWait {
    /// A wait as the options say: `spin` polls always, `adaptive` learns.
    pub fn new(adaptive: bool, spin: bool) -> Self {
        Self {
            on: adaptive && !spin,
            spin,
            recent: [Duration::ZERO; RECENT_WAITS],
            next: 0,
            seen: 0,
        }
    }

    /// How long the next wait spins before it blocks.
    pub fn budget(&self) -> Duration {
        if !self.on || self.seen < RECENT_WAITS {
            return Duration::ZERO;
        }
        let mut r = self.recent;
        r.sort_unstable();
        let q = r[RECENT_WAITS * 3 / 4 - 1] * 5 / 4;
        if q > MAX_SPIN { Duration::ZERO } else { q }
    }

    /// Waits on `waitset` for at most `timeout`, spinning first for [`Self::budget`].
    pub fn wait(&mut self, waitset: &WaitSet<ipc::Service>, timeout: Duration) -> Result<Woke> {
        if !self.on {
            return wait(waitset, timeout, self.spin);
        }
        let start = std::time::Instant::now();
        let budget = self.budget().min(timeout);
        let mut fired = false;
        let poll = |t: Duration, fired: &mut bool| -> Result<Woke> {
            let r = waitset
                .wait_and_process_once_with_timeout(
                    |_| {
                        *fired = true;
                        CallbackProgression::Continue
                    },
                    t,
                )
                .ix("waiting failed")?;
            Ok(match r {
                WaitSetRunResult::TerminationRequest => Woke::Terminate,
                _ => Woke::Look,
            })
        };
        loop {
            if poll(Duration::ZERO, &mut fired)? == Woke::Terminate {
                return Ok(Woke::Terminate);
            }
            if fired || start.elapsed() >= budget {
                break;
            }
            std::hint::spin_loop();
        }
        if !fired {
            let rest = timeout.min(WAKE_PERIOD).saturating_sub(start.elapsed());
            if poll(rest, &mut fired)? == Woke::Terminate {
                return Ok(Woke::Terminate);
            }
        }
        if fired {
            self.learn(start.elapsed());
        }
        Ok(Woke::Look)
    }

    /// A wait that an event ended after `d`.
    fn learn(&mut self, d: Duration) {
        self.recent[self.next] = d;
        self.next = (self.next + 1) % RECENT_WAITS;
        self.seen += 1;
    }
}

/// Drains a listener; returns the event ids it saw. It reads until a read finds no
/// event, because one read can leave the listener deaf.
///
/// In iceoryx2 0.10 (`iceoryx2-cal`, `event/common.rs`; the same upstream on
/// 2026-12-24) a notifier sets its id, then sends a datagram only if the shared
/// notification state is idle (idle → pending, send, pending → notified), and a read
/// sets the state idle *before* it empties the socket. A notifier that runs whole
/// inside that window has its datagram swallowed by the read and leaves the state
/// "notified" with an empty socket: every later notifier then skips its datagram, and
/// the listener sleeps with their ids set until its timeout (the 100 ms wake period
/// here). In the swarm the agents notify the estimator's one listener at nearly the
/// same moment, and about one run of 5 000 ticks in four had a tick stalled 100 ms
/// (BENCHMARKS.md, issue 27). A notifier that races a read has set its id before its
/// datagram, which is before the read empties the socket and collects the ids, so
/// that read finds its id: a read that finds none was not raced, and leaves the
/// state such that the next notification sends a datagram.
pub fn drain(listener: &Listener<ipc::Service>) -> Result<Vec<usize>> {
    let mut ids = Vec::new();
    while listener
        .try_wait(|a| ids.push(a.id.as_value()))
        .ix("reading events failed")?
        > 0
    {}
    Ok(ids)
}

/// Notices when the launcher that started this process is gone: the process was then
/// re-parented, so its parent id changed.
pub struct ParentWatch {
    ppid: u32,
}

impl ParentWatch {
    pub fn new() -> Self {
        Self {
            ppid: std::os::unix::process::parent_id(),
        }
    }
    pub fn check(&self) -> Result<()> {
        if std::os::unix::process::parent_id() == self.ppid {
            Ok(())
        } else {
            Err(anyhow!("the launcher (pid {}) is gone", self.ppid))
        }
    }
}

impl Default for ParentWatch {
    fn default() -> Self {
        Self::new()
    }
}

/// How often a process that the launcher did not start looks for the launcher's node.
pub const LAUNCHER_CHECK_PERIOD: Duration = Duration::from_millis(250);

/// The pid of the run's live launcher (its iceoryx2 node, [`LAUNCHER_NODE`], alive in
/// the run's node list), if there is one.
pub fn live_launcher(config: &Config) -> Result<Option<u32>> {
    let mut pid = None;
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(v) = &state
            && v.details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == LAUNCHER_NODE)
            && let Ok(p) = v.id().pid::<ipc::Service>()
        {
            pid = Some(p.value() as u32);
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    })
    .ix("failed to list the run's nodes")?;
    Ok(pid)
}

/// Notices a launcher that is gone without STOP (killed, crashed). A process the
/// launcher started watches its parent id ([`ParentWatch`], at every poll); any other
/// (an external agent, `agent --shim stdio`) looks every [`LAUNCHER_CHECK_PERIOD`] for
/// the launcher's node in the run's iceoryx2 node list: iceoryx2 sees a node as dead
/// as soon as its process is (the node's lock is the kernel's), so either way the
/// process ends within a few hundred milliseconds with an error naming the launcher.
pub enum LauncherWatch {
    Parent(ParentWatch),
    Node {
        /// Boxed: the run's iceoryx2 configuration is some 5 kB.
        config: Box<Config>,
        pid: u32,
        next: std::cell::Cell<std::time::Instant>,
    },
}

impl LauncherWatch {
    /// The watch of a process of run `run_id` on `ipc`; an error if the run has no
    /// live launcher (a process started before it, or after it ended).
    pub fn new(ipc: &Ipc) -> Result<Self> {
        let config = ipc.node.config().clone();
        let Some(pid) = live_launcher(&config)? else {
            return Err(anyhow!(
                "no launcher runs the run {} (start this process after `swarmloc launch` has printed what to open)",
                ipc.run_id
            ));
        };
        if let Some(p) = crate::runtime::ipc::starting_launcher()
            && p != pid
        {
            return Err(anyhow!(
                "the run {}'s launcher (pid {pid}) is not the one that started this process (pid {p}, gone)",
                ipc.run_id
            ));
        }
        if pid == std::os::unix::process::parent_id() {
            return Ok(Self::Parent(ParentWatch::new()));
        }
        Ok(Self::Node {
            config: Box::new(config),
            pid,
            next: std::cell::Cell::new(std::time::Instant::now() + LAUNCHER_CHECK_PERIOD),
        })
    }

    pub fn check(&self) -> Result<()> {
        match self {
            Self::Parent(p) => p.check(),
            Self::Node { config, pid, next } => {
                let now = std::time::Instant::now();
                if now < next.get() {
                    return Ok(());
                }
                next.set(now + LAUNCHER_CHECK_PERIOD);
                if live_launcher(config)? == Some(*pid) {
                    Ok(())
                } else {
                    Err(anyhow!(
                        "the launcher (pid {pid}) is gone: it ended without STOP (its iceoryx2 node is no \
                         longer alive)"
                    ))
                }
            }
        }
    }
}

/// The common frame of every role: lifecycle listener, ready notifier, parent watch.
pub struct Lifecycle {
    pub listener: Listener<ipc::Service>,
    ready: Notifier<ipc::Service>,
    launcher: LauncherWatch,
    started: std::cell::Cell<bool>,
    stop: std::cell::Cell<bool>,
    resend: std::cell::Cell<bool>,
    republish: std::cell::Cell<bool>,
}

impl Lifecycle {
    pub fn new(ipc: &mut Ipc) -> Result<Self> {
        Ok(Self {
            listener: ipc.lifecycle_listener()?,
            ready: ipc.ready_notifier()?,
            launcher: LauncherWatch::new(ipc)?,
            started: std::cell::Cell::new(false),
            stop: std::cell::Cell::new(false),
            resend: std::cell::Cell::new(false),
            republish: std::cell::Cell::new(false),
        })
    }

    /// Whether the launcher said start.
    pub fn started(&self) -> bool {
        self.started.get()
    }

    /// Whether the launcher said stop.
    pub fn stopped(&self) -> bool {
        self.stop.get()
    }

    /// Whether the launcher asked, since the last call, for the last sample again (a
    /// restarted estimator joined).
    pub fn take_resend(&self) -> bool {
        self.resend.replace(false)
    }

    /// Whether the launcher asked, since the last call, for the last belief again (a
    /// restarted planner joined).
    pub fn take_republish(&self) -> bool {
        self.republish.replace(false)
    }

    /// Says "my ports exist" to the launcher.
    pub fn announce(&self, ready_id: usize) -> Result<()> {
        self.ready
            .notify_with_custom_event_id(EventId::new(ready_id))
            .ix("failed to notify the launcher")?;
        Ok(())
    }

    /// Reads start/stop events and, unless STOP came, checks the launcher is still
    /// there (a launcher that sent STOP and then ended is not an error).
    pub fn poll(&self) -> Result<()> {
        let ids = drain(&self.listener)?;
        if !self.stop.get() && !ids.contains(&wire::lifecycle::STOP) {
            self.launcher.check()?;
        }
        for id in ids {
            match id {
                wire::lifecycle::START => self.started.set(true),
                wire::lifecycle::STOP => self.stop.set(true),
                wire::lifecycle::RESEND => self.resend.set(true),
                wire::lifecycle::REPUBLISH => self.republish.set(true),
                other => tracing::warn!("ignoring unknown lifecycle event {other}"),
            }
        }
        Ok(())
    }
}

/// What a role's loop ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// The launcher said stop (after the last tick, or early).
    Stopped,
    /// SIGINT/SIGTERM reached this process.
    Terminated,
}

/// The end of a role's loop: logs how it ended and, per `unit` (tick or plan, `count`
/// of them), the mean time of each of its `stages` on stderr (which the launcher
/// collects), and writes its latency histograms.
pub fn finish(
    role: &str,
    ending: Ending,
    last_tick: u32,
    probe: &Probe,
    (unit, count): (&str, u32),
    stages: &[(&str, Duration)],
) -> Result<()> {
    match ending {
        Ending::Stopped => tracing::info!("{role}: stopped after tick {last_tick}"),
        Ending::Terminated => tracing::info!("{role}: terminated by a signal after tick {last_tick}"),
    }
    probe.write()?;
    if !stages.is_empty() {
        let mean_ms = |d: &Duration| d.as_secs_f64() * 1e3 / f64::from(count.max(1));
        let parts: Vec<String> = stages
            .iter()
            .map(|(name, d)| format!("{:.3} ms {name}", mean_ms(d)))
            .collect();
        tracing::info!("{role}: per {unit} {}", parts.join(", "));
    }
    Ok(())
}

/// Per agent, the ready events the bridge relayed and the launcher has not yet taken:
/// the bridge adds one (before it notifies) when remote agent i's liveliness token
/// comes over its Zenoh session, which only a session that passed the ground station's
/// authentication can declare. Memory of this process: no other process can add one.
#[derive(Debug)]
pub struct RelayedReadies(Vec<std::sync::atomic::AtomicU32>);

impl RelayedReadies {
    pub fn new(n_agents: usize) -> Self {
        Self(
            (0..n_agents)
                .map(|_| std::sync::atomic::AtomicU32::new(0))
                .collect(),
        )
    }

    /// The bridge is about to relay remote agent `i`'s ready event.
    pub fn add(&self, i: usize) {
        if let Some(c) = self.0.get(i) {
            c.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
    }

    /// Whether the bridge relayed a ready event for agent `i` since the last call
    /// (iceoryx2 may fold several events of one id into one: all are taken).
    pub fn take(&self, i: usize) -> bool {
        self.0
            .get(i)
            .is_some_and(|c| c.swap(0, std::sync::atomic::Ordering::SeqCst) > 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_adaptive_spin_is_three_waits_in_four_plus_a_quarter_and_never_a_long_one() {
        let us = Duration::from_micros;
        let mut w = AdaptiveWait::new(true, false);
        for k in 0..RECENT_WAITS as u64 {
            assert_eq!(w.budget(), Duration::ZERO, "nothing learned yet");
            // 4, 8, …, 64 µs: the 12th is 48 µs.
            w.learn(us(4 * (k + 1)));
        }
        assert_eq!(w.budget(), us(60));
        // Waits beyond the cap: blocking is cheaper.
        for _ in 0..RECENT_WAITS {
            w.learn(us(180));
        }
        assert_eq!(w.budget(), Duration::ZERO);
        // Off, or polling anyway: never a learned spin.
        for (adaptive, spin) in [(false, false), (true, true)] {
            let mut w = AdaptiveWait::new(adaptive, spin);
            for _ in 0..RECENT_WAITS {
                w.learn(us(10));
            }
            assert_eq!(w.budget(), Duration::ZERO);
        }
    }
}

/// The longest a [`Watch`] looks for an announced message before it blocks again.
pub const WATCH_MAX: Duration = Duration::from_micros(500);

/// A watch for a message announced shortly before it is sent: the planner's for the
/// belief (`belief_event::COMING`, sent as the estimator's update begins) and an
/// agent's for its control (`control_event::COMING`, sent by the estimator a little
/// before the planner is due to finish, `estimator::herald`; the agent's watch is at
/// most `flight::CONTROL_WATCH_MAX`). Woken by the announcement, the process looks
/// at its subscription, yielding the core between looks, until the message is there,
/// so that it does not pay a wake-up (an idle vCPU's costs 20-40 µs on the 2-vCPU VM;
/// BENCHMARKS.md, issue 27) after the message is out: the wake-up runs beside the
/// sender's work instead. It watches for at most its `max` ([`WATCH_MAX`] by
/// default), and not at all once the last announced message came later than that
/// after its announcement (a gap that long is not worth a core's watch: it blocks as
/// before). A message that never
/// comes (a sender that died) ends the watch at its `max`; the process then waits
/// as it always does.
#[derive(Debug)]
pub struct Watch {
    /// The longest it watches.
    max: Duration,
    /// When the message still to come was announced.
    since: Option<Instant>,
    /// How long the last announced message took to come after its announcement.
    last: Option<Duration>,
}

impl Default for Watch {
    fn default() -> Self {
        Self::new(WATCH_MAX)
    }
}

impl Watch {
    /// A watch of at most `max` (the planner's is [`WATCH_MAX`]).
    pub fn new(max: Duration) -> Self {
        Self {
            max,
            since: None,
            last: None,
        }
    }

    /// A message was announced at `now` (a second announcement before it came keeps
    /// the first).
    pub fn announced(&mut self, now: Instant) {
        self.since.get_or_insert(now);
    }

    /// How long to watch after an announcement.
    fn budget(&self) -> Option<Duration> {
        match self.last {
            Some(d) if d > self.max => None,
            _ => Some(self.max),
        }
    }

    /// After a wake whose drained event ids are `ids`: an announcement among them
    /// (`coming`) starts the watch, then [`Self::wait_for`].
    pub fn after_wake(
        &mut self,
        ids: &[usize],
        coming: usize,
        ready: impl FnMut() -> Result<bool>,
    ) -> Result<()> {
        if ids.contains(&coming) {
            self.announced(Instant::now());
        }
        self.wait_for(ready)
    }

    /// Watches until `ready` says the message is there, for at most the budget from
    /// the announcement; nothing when none is pending.
    pub fn wait_for(&self, mut ready: impl FnMut() -> Result<bool>) -> Result<()> {
        let (Some(since), Some(budget)) = (self.since, self.budget()) else {
            return Ok(());
        };
        while !ready()? && since.elapsed() < budget {
            std::thread::yield_now();
        }
        Ok(())
    }

    /// A message came at `now`: learns how long after its announcement.
    pub fn came(&mut self, now: Instant) {
        if let Some(since) = self.since.take() {
            self.last = Some(now.saturating_duration_since(since));
        }
    }
}

#[cfg(test)]
mod watch_tests {
    use super::*;

    #[test]
    fn the_watch_runs_only_after_an_announcement_and_stops_at_the_message() {
        let mut w = Watch::default();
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
        assert_eq!(looks, 3, "it looks until the message is there");
    }

    #[test]
    fn a_message_that_never_comes_ends_the_watch_at_its_budget() {
        let mut w = Watch::default();
        let t0 = Instant::now();
        w.announced(t0);
        w.wait_for(|| Ok(false)).unwrap();
        assert!(t0.elapsed() >= WATCH_MAX);
    }

    #[test]
    fn the_watch_learns_when_an_update_is_too_long_to_watch() {
        let mut w = Watch::default();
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
            "a message without an announcement teaches nothing"
        );
    }
}
