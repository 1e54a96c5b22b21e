//! What the runtime's processes find each other by: the payloads' type names, the
//! lifecycle and ready event ids, run ids and the iceoryx2 prefix of a run, and the
//! service names.

#[cfg(doc)]
use super::{AgentSample, AgentStart, BeliefHeader, Control, EstimateSummary, Truth};

/// The type names iceoryx2 checks when a process opens a service: the
/// `#[type_name]` of each payload above (kept equal by hand; a peer in another
/// language declares the same name).
pub mod type_names {
    pub const AGENT_SAMPLE: &str = "swarmloc::AgentSample";
    pub const CONTROL: &str = "swarmloc::Control";
    pub const TRUTH: &str = "swarmloc::Truth";
    pub const AGENT_START: &str = "swarmloc::AgentStart";
    pub const ESTIMATE_SUMMARY: &str = "swarmloc::EstimateSummary";
    pub const BELIEF_HEADER: &str = "swarmloc::BeliefHeader";
}

/// Lifecycle event ids the launcher sends on [`names::lifecycle`].
pub mod lifecycle {
    /// Every process has joined: begin tick 0 (sent again after a restarted process
    /// joined; a running process ignores it).
    pub const START: usize = 1;
    /// Stop now and exit.
    pub const STOP: usize = 2;
    /// A restarted estimator joined: every agent sends its last sample again (the
    /// estimator that died may have taken it with it).
    pub const RESEND: usize = 3;
    /// A restarted planner joined: the estimator sends its last belief again.
    pub const REPUBLISH: usize = 4;
    /// The largest lifecycle id.
    pub const MAX_ID: usize = 4;
}

/// Event ids the estimator sends on [`names::belief_event`].
pub mod belief_event {
    /// A belief is out (a plain `notify()`).
    pub const BELIEF: usize = 0;
    /// A tick closed and its update began: belief t follows in about one update's time.
    /// The planner wakes now, off the tick's path, and then watches for the belief
    /// instead of paying its wake-up after it (docs/runtime.md, "Tick sequence").
    pub const COMING: usize = 1;
}

/// Event ids on [`names::control_event`].
pub mod control_event {
    /// A control is out (the planner's plain `notify()`).
    pub const CONTROL: usize = 0;
    /// The control is due soon (the estimator's, a little before the planner is due to
    /// finish planning; only for a swarm of at most
    /// `HERALD_MAX_AGENTS` agents): an agent wakes now and watches for it. An agent
    /// that ignores ids, as outside ones may, just finds no control and waits again.
    pub const COMING: usize = 1;
}

/// The event id a process sends on [`names::ready`] once its ports exist.
pub mod ready_id {
    pub const ESTIMATOR: usize = 0;
    pub const PLANNER: usize = 1;
    /// Agent i sends `AGENT_BASE + i`.
    pub const AGENT_BASE: usize = 2;
}

/// Run ids: 1 to 40 ASCII letters, digits or `-`, so they fit service and file names.
pub fn valid_run_id(run_id: &str) -> bool {
    !run_id.is_empty() && run_id.len() <= 40 && run_id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
}

/// The iceoryx2 `global.prefix` of a run: every shared-memory and management file of
/// the run starts with it, so runs are isolated and their files can be found.
pub fn iceoryx2_prefix(run_id: &str) -> String {
    format!("swl_{run_id}_")
}

/// The iceoryx2 `global.root-path` of every run (its nodes, service configs and event
/// sockets): on `/dev/shm`, a tmpfs, instead of the library's default `/tmp/iceoryx2/`.
/// Where `/tmp` is a disk file system, creating a node's files there stalled on its
/// journal now and then (a node's creation took up to 141 ms against 1.2 ms on tmpfs,
/// BENCHMARKS.md, issue 26), and a restart creates one.
pub const ICEORYX2_ROOT: &str = "/dev/shm/iceoryx2/";

/// The service names of a run, all under `swarmloc/<run-id>/`.
pub mod names {
    fn n(run_id: &str, tail: &str) -> String {
        format!("swarmloc/{run_id}/{tail}")
    }
    /// Event: launcher → every process ([`super::lifecycle`] ids).
    pub fn lifecycle(run_id: &str) -> String {
        n(run_id, "lifecycle")
    }
    /// Event: every process → launcher ([`super::ready_id`] ids).
    pub fn ready(run_id: &str) -> String {
        n(run_id, "ready")
    }
    /// Pub-sub [`super::Control`]: planner → agents, estimator.
    pub fn control(run_id: &str) -> String {
        n(run_id, "control")
    }
    /// Event paired with [`control`].
    pub fn control_event(run_id: &str) -> String {
        n(run_id, "control/event")
    }
    /// Pub-sub [`super::AgentSample`] of agent `i`: agent i → estimator.
    pub fn sample(run_id: &str, i: usize) -> String {
        n(run_id, &format!("agent/{i}/sample"))
    }
    /// Pub-sub [`super::Truth`] of agent `i`: agent i → recorder.
    pub fn truth(run_id: &str, i: usize) -> String {
        n(run_id, &format!("agent/{i}/truth"))
    }
    /// Pub-sub [`super::AgentStart`] of agent `i`: agent i → estimator and recorder,
    /// once, at the start (only from an agent that reports its own start).
    pub fn start(run_id: &str, i: usize) -> String {
        n(run_id, &format!("agent/{i}/start"))
    }
    /// Event paired with every agent's [`sample`] and [`truth`]: agents → estimator.
    pub fn agents_event(run_id: &str) -> String {
        n(run_id, "agents/event")
    }
    /// Pub-sub `[f64]` with a [`super::BeliefHeader`]: estimator → planner.
    pub fn belief(run_id: &str) -> String {
        n(run_id, "belief")
    }
    /// Event paired with [`belief`].
    pub fn belief_event(run_id: &str) -> String {
        n(run_id, "belief/event")
    }
    /// Pub-sub [`super::EstimateSummary`]: estimator → recorder.
    pub fn estimate(run_id: &str) -> String {
        n(run_id, "estimate")
    }
    /// Event paired with [`estimate`].
    pub fn estimate_event(run_id: &str) -> String {
        n(run_id, "estimate/event")
    }
}
