//! The wire protocol of the multi-process runtime: the payload types every process
//! exchanges over iceoryx2, and the names of the services they travel on.
//!
//! Every payload is `#[repr(C)]`, fixed-size, free of pointers and padding (reserved
//! fields fill what alignment would leave), and names its type explicitly, so a peer
//! built from another crate or language opens the same service. Every payload starts
//! with `version`, which a receiver checks ([`PROTOCOL_VERSION`]) before it reads
//! anything else; `validate` methods check the rest (tick, agent index, finiteness) and
//! say what is wrong. Nothing here panics on what arrives.
//!
//! Stamps (`stamp_ns`) are nanoseconds of CLOCK_MONOTONIC taken just before sending;
//! the clock is system-wide on Linux, so a receiver on the same host can measure a hop.
//!
//! The belief travels as one `[f64]` slice in the layout documented in
//! [`crate::belief`] (structure of arrays, `n_p · (3 + 9 n_v)` values) behind a
//! [`BeliefHeader`]; the estimator fills the loaned slice and the planner reads it in
//! place through [`crate::BeliefView::new`].

use crate::Method;
use iceoryx2::prelude::ZeroCopySend;

mod services;
pub use services::*;

/// Bumped on any change of a payload's layout or meaning.
pub const PROTOCOL_VERSION: u32 = 2;

/// The most agents a message can carry: the scenario's limit, the one definition;
/// every per-agent array of a payload is this long, and every agent mask has a bit
/// for each.
pub use crate::scenario::MAX_AGENTS;

/// A set of agents as one bit per agent index (`EstimateSummary::sampled`,
/// `BeliefHeader::active`).
pub type AgentMask = u64;

const _: () = assert!(
    MAX_AGENTS <= AgentMask::BITS as usize,
    "an agent mask must have a bit for every agent"
);

/// Why a received message was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// Occurs when the sender speaks another protocol version.
    #[error("protocol version {got}, expected {PROTOCOL_VERSION}")]
    Version { got: u32 },
    /// Occurs when a message belongs to another tick than the one being assembled.
    #[error("tick {got}, expected {expected}")]
    Tick { got: u32, expected: u32 },
    /// Occurs when a message is older than the oldest tick still wanted.
    #[error("tick {got} is stale (wanted {min} or later)")]
    Stale { got: u32, min: u32 },
    /// Occurs when an agent index or agent count does not fit the scenario.
    #[error("{what} {got} does not fit {n_agents} agents")]
    Agent {
        what: &'static str,
        got: u64,
        n_agents: usize,
    },
    /// Occurs when a field that must be a finite number is not.
    #[error("`{field}` is not finite")]
    NotFinite { field: &'static str },
    /// Occurs when a position is farther from the origin than a message may carry
    /// ([`MAX_START_M`]).
    #[error("`{field}` has |x| or |y| beyond {limit_m:e} m")]
    OutOfRange { field: &'static str, limit_m: f64 },
    /// Occurs when a field that holds a flag is neither 0 nor 1.
    #[error("`{field}` must be 0 or 1, got {got}")]
    Flag { field: &'static str, got: u32 },
    /// Occurs when a belief header or slice does not match the expected layout.
    #[error("belief layout: {0}")]
    Layout(String),
}

fn check_version(version: u32) -> Result<(), WireError> {
    if version == PROTOCOL_VERSION {
        Ok(())
    } else {
        Err(WireError::Version { got: version })
    }
}

fn check_tick(got: u32, expected: u32) -> Result<(), WireError> {
    if got == expected {
        Ok(())
    } else {
        Err(WireError::Tick { got, expected })
    }
}

fn check_tick_from(got: u32, min: u32) -> Result<(), WireError> {
    if got >= min {
        Ok(())
    } else {
        Err(WireError::Stale { got, min })
    }
}

fn check_finite(field: &'static str, values: &[f64]) -> Result<(), WireError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(WireError::NotFinite { field })
    }
}

fn check_agent(what: &'static str, got: u32, n_agents: usize) -> Result<usize, WireError> {
    let i = got as usize;
    if i < n_agents {
        Ok(i)
    } else {
        Err(WireError::Agent {
            what,
            got: u64::from(got),
            n_agents,
        })
    }
}

/// Agent → estimator: what agent `agent_idx` applied and measured at `tick`. The
/// recorder never reads samples: what it logs comes from the [`EstimateSummary`], so a
/// sample the estimator rejected cannot reach the record.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("swarmloc::AgentSample")]
pub struct AgentSample {
    pub version: u32,
    pub tick: u32,
    pub agent_idx: u32,
    pub reserved: u32,
    /// The bank angle the agent applied during this tick (rad).
    pub bank_rad: f64,
    /// The SNR measured at the pose reached at the end of the tick.
    pub snr: f64,
    pub stamp_ns: u64,
}

impl AgentSample {
    pub fn new(tick: u32, agent_idx: usize, bank_rad: f64, snr: f64, stamp_ns: u64) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            tick,
            agent_idx: agent_idx as u32,
            reserved: 0,
            bank_rad,
            snr,
            stamp_ns,
        }
    }

    /// Checks a sample expected from agent `agent_idx` for `tick`.
    pub fn validate(&self, tick: u32, agent_idx: usize, n_agents: usize) -> Result<(), WireError> {
        check_version(self.version)?;
        check_tick(self.tick, tick)?;
        let i = check_agent("agent index", self.agent_idx, n_agents)?;
        if i != agent_idx {
            return Err(WireError::Agent {
                what: "agent index (on another agent's service)",
                got: u64::from(self.agent_idx),
                n_agents,
            });
        }
        check_finite("bank_rad", &[self.bank_rad])?;
        check_finite("snr", &[self.snr])
    }
}

/// Planner → agents (and the estimator): the bank angle of every agent for `tick`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("swarmloc::Control")]
pub struct Control {
    pub version: u32,
    pub tick: u32,
    pub n_agents: u32,
    /// How long the planning step that chose these controls took (µs, saturating):
    /// with the estimate's `update_ns` the recorder splits each tick's period.
    pub plan_us: u32,
    pub stamp_ns: u64,
    /// Entries `0..n_agents` are used (rad); the rest are 0.
    pub bank_rad: [f64; MAX_AGENTS],
}

impl Control {
    /// `None` when there are more controls than [`MAX_AGENTS`].
    pub fn new(tick: u32, controls: &[f64], stamp_ns: u64) -> Option<Self> {
        if controls.len() > MAX_AGENTS {
            return None;
        }
        let mut bank_rad = [0.0; MAX_AGENTS];
        bank_rad[..controls.len()].copy_from_slice(controls);
        Some(Self {
            version: PROTOCOL_VERSION,
            tick,
            n_agents: controls.len() as u32,
            plan_us: 0,
            stamp_ns,
            bank_rad,
        })
    }

    /// The used entries (at most [`MAX_AGENTS`], whatever `n_agents` claims).
    pub fn controls(&self) -> &[f64] {
        &self.bank_rad[..(self.n_agents as usize).min(MAX_AGENTS)]
    }

    /// Checks a control of tick `tick` or later (under `--pace realtime` a planner
    /// that fell behind skips ticks).
    pub fn validate(&self, min_tick: u32, n_agents: usize) -> Result<(), WireError> {
        check_version(self.version)?;
        check_tick_from(self.tick, min_tick)?;
        if self.n_agents as usize != n_agents {
            return Err(WireError::Agent {
                what: "agent count",
                got: u64::from(self.n_agents),
                n_agents,
            });
        }
        check_finite("bank_rad", self.controls())
    }
}

/// Agent → recorder: the true pose of agent `agent_idx` at the end of `tick`. Read only
/// by the recorder and metrics, never by the estimator.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("swarmloc::Truth")]
pub struct Truth {
    pub version: u32,
    pub tick: u32,
    pub agent_idx: u32,
    pub reserved: u32,
    pub stamp_ns: u64,
    /// x (m), y (m), ψ (rad).
    pub pose: [f64; 3],
}

impl Truth {
    pub fn new(tick: u32, agent_idx: usize, pose: [f64; 3], stamp_ns: u64) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            tick,
            agent_idx: agent_idx as u32,
            reserved: 0,
            stamp_ns,
            pose,
        }
    }

    /// The pose of an agent whose true pose nobody knows (an external agent whose
    /// driver does not report one): all NaN.
    pub fn unknown(tick: u32, agent_idx: usize, stamp_ns: u64) -> Self {
        Self::new(tick, agent_idx, [f64::NAN; 3], stamp_ns)
    }

    /// Whether this is [`Truth::unknown`].
    pub fn is_unknown(&self) -> bool {
        self.pose.iter().all(|v| v.is_nan())
    }

    /// Checks the version, the agent index and the pose (all finite, or all NaN for
    /// unknown); returns the agent index. The tick is checked by the caller, which may
    /// buffer several.
    pub fn validate(&self, n_agents: usize) -> Result<usize, WireError> {
        check_version(self.version)?;
        let i = check_agent("agent index", self.agent_idx, n_agents)?;
        if !self.is_unknown() {
            check_finite("pose", &self.pose)?;
        }
        Ok(i)
    }
}

/// Agent → estimator (and the recorder): where agent `agent_idx` is at tick 0, from
/// its own last position fix before the swarm goes GPS-denied (a real aircraft that
/// is already flying when the swarm starts). The estimator reads it once, before
/// tick 0, as that agent's prior mean in place of the scenario's `[[agents.start]]`
/// (with the scenario's start covariance); the recorder logs it in the input log, so
/// a replay and a restarted estimator start from the same prior. Only an agent that
/// holds a publisher on its start service before it says ready sends one, and the
/// estimator waits only for those (docs/wire.md, "The start message").
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("swarmloc::AgentStart")]
pub struct AgentStart {
    pub version: u32,
    /// Always 0: the tick whose prior this is.
    pub tick: u32,
    pub agent_idx: u32,
    pub reserved: u32,
    pub stamp_ns: u64,
    /// x (m), y (m), ψ (rad), all finite.
    pub pose: [f64; 3],
}

/// The largest |x| or |y| a start may have (m): far beyond any field, short of what
/// makes the filter's arithmetic lose metres.
pub const MAX_START_M: f64 = 1.0e7;

impl AgentStart {
    pub fn new(agent_idx: usize, pose: [f64; 3], stamp_ns: u64) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            tick: 0,
            agent_idx: agent_idx as u32,
            reserved: 0,
            stamp_ns,
            pose,
        }
    }

    /// Checks a start expected from agent `agent_idx`: the version, tick 0, the agent
    /// index, and a finite pose within [`MAX_START_M`] of the origin.
    pub fn validate(&self, agent_idx: usize, n_agents: usize) -> Result<(), WireError> {
        check_version(self.version)?;
        check_tick(self.tick, 0)?;
        let i = check_agent("agent index", self.agent_idx, n_agents)?;
        if i != agent_idx {
            return Err(WireError::Agent {
                what: "agent index (on another agent's service)",
                got: u64::from(self.agent_idx),
                n_agents,
            });
        }
        check_finite("pose", &self.pose)?;
        if self.pose[..2].iter().any(|v| v.abs() > MAX_START_M) {
            return Err(WireError::OutOfRange {
                field: "pose",
                limit_m: MAX_START_M,
            });
        }
        Ok(())
    }
}

/// Estimator → recorder: what the belief after `tick` says, enough to rebuild a trace
/// row without shipping the particles, and what the filter used to get there (the
/// recorder logs those inputs, so a replay feeds the filter exactly what it had).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("swarmloc::EstimateSummary")]
pub struct EstimateSummary {
    pub version: u32,
    pub tick: u32,
    pub n_agents: u32,
    /// 1 when this tick resampled, else 0.
    pub resampled: u32,
    pub stamp_ns: u64,
    /// Bit i set: agent i's sample of this tick was used (tick 0: no bit).
    pub sampled: AgentMask,
    /// The filter update's compute time (ns); 0 at tick 0.
    pub update_ns: u64,
    /// Samples rejected since the start, by reason ([`Rejection`] as index).
    pub rejected: [u32; REJECTION_KINDS],
    /// N_eff after the weight update, before resampling.
    pub n_eff: f64,
    /// θ̂ = Σ w θ (m).
    pub target_mean: [f64; 2],
    /// The weighted covariance of θ, row-major 2×2 (m²).
    pub target_cov: [f64; 4],
    /// Agent i's mixture-mean position at `2i`, `2i + 1` (m), for `i < n_agents`.
    pub agent_mean: [f64; 2 * MAX_AGENTS],
    /// The bank angle the filter propagated agent i with over this tick (rad): the one
    /// it reported as applied, or without a sample the commanded one; 0 at tick 0.
    pub bank_rad: [f64; MAX_AGENTS],
    /// Agent i's SNR where `sampled` has bit i, else 0.
    pub snr: [f64; MAX_AGENTS],
}

impl EstimateSummary {
    pub fn validate(&self, n_agents: usize) -> Result<(), WireError> {
        check_version(self.version)?;
        if self.n_agents as usize != n_agents {
            return Err(WireError::Agent {
                what: "agent count",
                got: u64::from(self.n_agents),
                n_agents,
            });
        }
        if self.resampled > 1 {
            return Err(WireError::Flag {
                field: "resampled",
                got: self.resampled,
            });
        }
        if self.sampled & !all_agents(n_agents) != 0 {
            return Err(WireError::Agent {
                what: "sampled mask",
                got: self.sampled,
                n_agents,
            });
        }
        check_finite("n_eff", &[self.n_eff])?;
        check_finite("target_mean", &self.target_mean)?;
        check_finite("target_cov", &self.target_cov)?;
        check_finite("agent_mean", &self.agent_mean[..2 * n_agents])?;
        check_finite("bank_rad", &self.bank_rad[..n_agents])?;
        check_finite("snr", &self.snr[..n_agents])
    }

    /// Whether agent i's sample of this tick was used.
    pub fn was_sampled(&self, i: usize) -> bool {
        i < MAX_AGENTS && self.sampled >> i & 1 == 1
    }
}

/// Defines [`Rejection`], its [`Rejection::ALL`] and its names from one list, so the
/// three cannot drift apart.
macro_rules! rejections {
    ($($(#[doc = $doc:literal])* $kind:ident = $index:literal, $name:literal;)+) => {
        /// Why a sample was rejected before it could reach the filter. The discriminant
        /// is the index into [`EstimateSummary::rejected`].
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
        pub enum Rejection {
            $($(#[doc = $doc])* $kind = $index,)+
        }

        impl Rejection {
            /// Every kind, in index order.
            pub const ALL: [Rejection; [$($index),+].len()] = [$(Rejection::$kind),+];

            /// The key in `summary.json`.
            pub fn name(self) -> &'static str {
                match self {
                    $(Rejection::$kind => $name,)+
                }
            }
        }
    };
}

rejections! {
    /// Another protocol version.
    Version = 0, "version";
    /// An agent index out of range, or another agent's on this agent's service.
    AgentIndex = 1, "agent_index";
    /// A NaN or infinite SNR or bank angle.
    NotFinite = 2, "not_finite";
    /// A bank angle beyond ±u_max.
    BankLimit = 3, "bank_limit";
    /// A tick already closed.
    PastTick = 4, "past_tick";
    /// A tick not yet open.
    FutureTick = 5, "future_tick";
    /// A second sample of a tick this agent already sent.
    Duplicate = 6, "duplicate";
}

/// The length of [`EstimateSummary::rejected`]: every [`Rejection`] and one spare
/// slot (the wire's layout; docs/wire.md).
pub const REJECTION_KINDS: usize = 8;

const _: () = {
    assert!(
        Rejection::ALL.len() <= REJECTION_KINDS,
        "every rejection kind needs a slot in `EstimateSummary::rejected`"
    );
    let mut i = 0;
    while i < Rejection::ALL.len() {
        assert!(
            Rejection::ALL[i] as usize == i,
            "rejection kinds are numbered 0, 1, … in order"
        );
        i += 1;
    }
};

/// Method codes on the wire.
pub fn method_code(m: Method) -> u32 {
    match m {
        Method::Proposed => 0,
        Method::PfOnly => 1,
        Method::Lookahead => 2,
    }
}

/// The user header of the belief slice service.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("swarmloc::BeliefHeader")]
pub struct BeliefHeader {
    pub version: u32,
    pub tick: u32,
    pub n_agents: u32,
    /// [`method_code`] of the filter that wrote it.
    pub method: u32,
    pub n_particles: u64,
    pub stamp_ns: u64,
    /// Bit i set: plan for agent i (the planner crate's `ActiveAgents` rule: all but
    /// the agents without a used sample for the last two ticks); the planner leaves
    /// the others out of the objective and commands them straight flight.
    pub active: AgentMask,
}

impl BeliefHeader {
    /// Checks a header and its slice against the expected layout and method, and its
    /// tick against the oldest one still wanted.
    pub fn validate(
        &self,
        min_tick: u32,
        layout: crate::BeliefLayout,
        method: Method,
        slice_len: usize,
    ) -> Result<(), WireError> {
        check_version(self.version)?;
        check_tick_from(self.tick, min_tick)?;
        if self.n_particles != layout.n_particles as u64 || self.n_agents as usize != layout.n_agents {
            return Err(WireError::Layout(format!(
                "{} particles and {} agents, expected {} and {}",
                self.n_particles, self.n_agents, layout.n_particles, layout.n_agents
            )));
        }
        if self.method != method_code(method) {
            return Err(WireError::Layout(format!(
                "method code {}, expected {}",
                self.method,
                method_code(method)
            )));
        }
        if slice_len != layout.len() {
            return Err(WireError::Layout(format!(
                "slice of {slice_len} values, expected {}",
                layout.len()
            )));
        }
        if self.active & !all_agents(layout.n_agents) != 0 {
            return Err(WireError::Agent {
                what: "active mask",
                got: self.active,
                n_agents: layout.n_agents,
            });
        }
        Ok(())
    }

    /// Whether agent i is to be planned for.
    pub fn is_active(&self, i: usize) -> bool {
        i < MAX_AGENTS && self.active >> i & 1 == 1
    }
}

/// The mask with bits 0..n set.
pub fn all_agents(n: usize) -> AgentMask {
    if n >= AgentMask::BITS as usize {
        AgentMask::MAX
    } else {
        (1 << n) - 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_sizes_are_fixed() {
        // A failure here means a protocol change: bump PROTOCOL_VERSION.
        assert_eq!(std::mem::size_of::<AgentSample>(), 40);
        assert_eq!(std::mem::size_of::<Control>(), 24 + 8 * MAX_AGENTS);
        assert_eq!(std::mem::size_of::<Truth>(), 48);
        assert_eq!(
            std::mem::size_of::<EstimateSummary>(),
            40 + 4 * REJECTION_KINDS + 8 * (1 + 2 + 4 + 4 * MAX_AGENTS)
        );
        assert_eq!(std::mem::size_of::<EstimateSummary>(), 2176);
        assert_eq!(std::mem::size_of::<BeliefHeader>(), 40);
        assert_eq!(std::mem::size_of::<AgentStart>(), 48);
    }

    #[test]
    fn field_offsets_are_the_documented_layout() {
        // A failure here means a protocol change: bump PROTOCOL_VERSION and update
        // docs/wire.md (its tables of offsets), do not just update the numbers.
        use std::mem::offset_of;
        assert_eq!(
            [
                offset_of!(AgentSample, tick),
                offset_of!(AgentSample, agent_idx),
                offset_of!(AgentSample, bank_rad),
                offset_of!(AgentSample, snr),
                offset_of!(AgentSample, stamp_ns)
            ],
            [4, 8, 16, 24, 32]
        );
        assert_eq!(
            [
                offset_of!(Control, n_agents),
                offset_of!(Control, stamp_ns),
                offset_of!(Control, bank_rad)
            ],
            [8, 16, 24]
        );
        assert_eq!([offset_of!(Truth, stamp_ns), offset_of!(Truth, pose)], [16, 24]);
        assert_eq!(
            [
                offset_of!(EstimateSummary, resampled),
                offset_of!(EstimateSummary, stamp_ns),
                offset_of!(EstimateSummary, sampled),
                offset_of!(EstimateSummary, update_ns),
                offset_of!(EstimateSummary, rejected),
                offset_of!(EstimateSummary, n_eff),
                offset_of!(EstimateSummary, target_mean),
                offset_of!(EstimateSummary, target_cov),
                offset_of!(EstimateSummary, agent_mean),
                offset_of!(EstimateSummary, bank_rad),
                offset_of!(EstimateSummary, snr)
            ],
            [12, 16, 24, 32, 40, 72, 80, 96, 128, 1152, 1664]
        );
        assert_eq!(
            [
                offset_of!(BeliefHeader, n_agents),
                offset_of!(BeliefHeader, method),
                offset_of!(BeliefHeader, n_particles),
                offset_of!(BeliefHeader, stamp_ns),
                offset_of!(BeliefHeader, active)
            ],
            [8, 12, 16, 24, 32]
        );
        assert_eq!(offset_of!(AgentSample, version), 0);
        assert_eq!(offset_of!(BeliefHeader, version), 0);
    }

    /// An agent-index error for `got` against `n_agents`.
    fn agent(what: &'static str, got: u64, n_agents: usize) -> WireError {
        WireError::Agent { what, got, n_agents }
    }

    #[test]
    fn validation_rejects_what_it_should() {
        let s = AgentSample::new(3, 1, 0.1, 2.0, 0);
        assert!(s.validate(3, 1, 4).is_ok());
        assert_eq!(s.validate(4, 1, 4), Err(WireError::Tick { got: 3, expected: 4 }));
        assert_eq!(
            s.validate(3, 2, 4),
            Err(agent("agent index (on another agent's service)", 1, 4))
        );
        assert_eq!(s.validate(3, 1, 1), Err(agent("agent index", 1, 1)));
        let bad = AgentSample { version: 9, ..s };
        assert_eq!(bad.validate(3, 1, 4), Err(WireError::Version { got: 9 }));
        let nan = AgentSample { snr: f64::NAN, ..s };
        assert_eq!(nan.validate(3, 1, 4), Err(WireError::NotFinite { field: "snr" }));
        let c = Control::new(2, &[0.1, -0.1], 0).unwrap();
        assert_eq!(c.controls(), &[0.1, -0.1]);
        assert!(c.validate(2, 2).is_ok());
        assert!(c.validate(1, 2).is_ok());
        assert_eq!(c.validate(3, 2), Err(WireError::Stale { got: 2, min: 3 }));
        assert_eq!(c.validate(2, 3), Err(agent("agent count", 2, 3)));
        assert!(Control::new(0, &[0.0; MAX_AGENTS + 1], 0).is_none());
        let lying = Control { n_agents: 1000, ..c };
        assert_eq!(lying.controls().len(), MAX_AGENTS);
        let t = Truth::new(0, 5, [0.0, 1.0, f64::INFINITY], 0);
        assert_eq!(t.validate(8), Err(WireError::NotFinite { field: "pose" }));
        assert!(Truth { pose: [0.0; 3], ..t }.validate(8).is_ok());
        assert_eq!(
            Truth { pose: [0.0; 3], ..t }.validate(5),
            Err(agent("agent index", 5, 5))
        );
        assert_eq!(Truth::unknown(0, 5, 0).validate(8), Ok(5));
        assert_eq!(
            Truth {
                pose: [f64::NAN, 0.0, 0.0],
                ..t
            }
            .validate(8),
            Err(WireError::NotFinite { field: "pose" })
        );
    }

    #[test]
    fn an_estimates_sampled_mask_may_name_only_its_agents() {
        let e = EstimateSummary {
            version: PROTOCOL_VERSION,
            tick: 1,
            n_agents: 3,
            resampled: 0,
            stamp_ns: 0,
            sampled: 0b101,
            update_ns: 0,
            rejected: [0; REJECTION_KINDS],
            n_eff: 1.0,
            target_mean: [0.0; 2],
            target_cov: [0.0; 4],
            agent_mean: [0.0; 2 * MAX_AGENTS],
            bank_rad: [0.0; MAX_AGENTS],
            snr: [0.0; MAX_AGENTS],
        };
        assert!(e.validate(3).is_ok());
        let stray = EstimateSummary { sampled: 0b1001, ..e };
        assert_eq!(stray.validate(3), Err(agent("sampled mask", 0b1001, 3)));
        assert_eq!(
            stray.validate(3).unwrap_err().to_string(),
            "sampled mask 9 does not fit 3 agents"
        );
        let full = EstimateSummary {
            n_agents: MAX_AGENTS as u32,
            sampled: all_agents(MAX_AGENTS),
            ..e
        };
        assert!(
            full.validate(MAX_AGENTS).is_ok(),
            "every agent's bit is in the mask"
        );
        let flag = EstimateSummary { resampled: 2, ..e };
        assert_eq!(
            flag.validate(3),
            Err(WireError::Flag {
                field: "resampled",
                got: 2
            })
        );
    }

    #[test]
    fn every_rejection_kind_has_its_slot_and_its_own_name() {
        let names: std::collections::BTreeSet<&str> = Rejection::ALL.iter().map(|r| r.name()).collect();
        assert_eq!(names.len(), Rejection::ALL.len());
        assert!(Rejection::ALL.iter().all(|&r| (r as usize) < REJECTION_KINDS));
        assert_eq!(
            Rejection::ALL.last().map(|&r| r as usize),
            Some(Rejection::ALL.len() - 1)
        );
    }

    #[test]
    fn a_belief_header_is_checked_against_the_layout_and_its_mask() {
        let layout = crate::BeliefLayout::new(10, 3);
        let h = BeliefHeader {
            version: PROTOCOL_VERSION,
            tick: 4,
            n_agents: 3,
            method: method_code(Method::Proposed),
            n_particles: 10,
            stamp_ns: 0,
            active: all_agents(3),
        };
        assert!(h.validate(4, layout, Method::Proposed, layout.len()).is_ok());
        assert!((0..3).all(|i| h.is_active(i)) && !h.is_active(3) && !h.is_active(99));
        let stray = BeliefHeader { active: 0b1001, ..h };
        assert_eq!(
            stray.validate(4, layout, Method::Proposed, layout.len()),
            Err(agent("active mask", 0b1001, 3))
        );
        assert_eq!(
            h.validate(5, layout, Method::Proposed, layout.len()),
            Err(WireError::Stale { got: 4, min: 5 })
        );
        assert_eq!(
            h.validate(4, layout, Method::PfOnly, layout.len()),
            Err(WireError::Layout("method code 0, expected 1".into()))
        );
        assert_eq!(
            h.validate(4, layout, Method::Proposed, layout.len() - 1),
            Err(WireError::Layout(format!(
                "slice of {} values, expected {}",
                layout.len() - 1,
                layout.len()
            )))
        );
        assert_eq!((all_agents(0), all_agents(64)), (0, u64::MAX));
    }

    /// The bytes of a payload: `head` (hex) and then zeros up to `size`.
    fn assert_golden(bytes: &[u8], size: usize, head: &str) {
        // A failure here is a protocol change: bump PROTOCOL_VERSION and update
        // docs/wire.md (and scripts/shim), do not just update the literal.
        assert_eq!(bytes.len(), size);
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(&hex[..head.len()], head);
        assert!(bytes[head.len() / 2..].iter().all(|&b| b == 0), "{hex}");
    }

    const STAMP: u64 = 0x0102_0304_0506_0708;

    #[test]
    fn agent_sample_golden_bytes() {
        let v = AgentSample::new(7, 2, 0.25, -1.5, STAMP);
        assert_golden(
            bytemuck::bytes_of(&v),
            40,
            "02000000070000000200000000000000000000000000d03f000000000000f8bf0807060504030201",
        );
    }

    #[test]
    fn truth_golden_bytes() {
        let v = Truth::new(7, 2, [1.0, -2.0, 0.5], STAMP);
        assert_golden(
            bytemuck::bytes_of(&v),
            48,
            "020000000700000002000000000000000807060504030201000000000000f03f00000000000000c0000000000000e03f",
        );
    }

    #[test]
    fn agent_start_golden_bytes() {
        let v = AgentStart::new(2, [1.0, -2.0, 0.5], STAMP);
        assert_golden(
            bytemuck::bytes_of(&v),
            48,
            "020000000000000002000000000000000807060504030201000000000000f03f00000000000000c0000000000000e03f",
        );
        assert_eq!(std::mem::offset_of!(AgentStart, pose), 24);
    }

    #[test]
    fn a_start_is_checked_for_its_agent_tick_and_pose() {
        let s = AgentStart::new(1, [300.0, -1200.0, 1.2], 0);
        assert!(s.validate(1, 4).is_ok());
        assert_eq!(
            s.validate(2, 4),
            Err(agent("agent index (on another agent's service)", 1, 4))
        );
        assert_eq!(s.validate(1, 1), Err(agent("agent index", 1, 1)));
        assert_eq!(
            AgentStart { tick: 1, ..s }.validate(1, 4),
            Err(WireError::Tick { got: 1, expected: 0 })
        );
        assert_eq!(
            AgentStart { version: 1, ..s }.validate(1, 4),
            Err(WireError::Version { got: 1 })
        );
        assert_eq!(
            AgentStart {
                pose: [f64::NAN, 0.0, 0.0],
                ..s
            }
            .validate(1, 4),
            Err(WireError::NotFinite { field: "pose" })
        );
        let far = AgentStart {
            pose: [0.0, 2e7, 0.0],
            ..s
        }
        .validate(1, 4)
        .unwrap_err();
        assert_eq!(
            far,
            WireError::OutOfRange {
                field: "pose",
                limit_m: MAX_START_M
            }
        );
        assert_eq!(far.to_string(), "`pose` has |x| or |y| beyond 1e7 m");
    }

    #[test]
    fn belief_header_golden_bytes() {
        let v = BeliefHeader {
            version: PROTOCOL_VERSION,
            tick: 7,
            n_agents: 4,
            method: method_code(Method::PfOnly),
            n_particles: 1000,
            stamp_ns: STAMP,
            active: 0b1011,
        };
        assert_golden(
            bytemuck::bytes_of(&v),
            40,
            "02000000070000000400000001000000e80300000000000008070605040302010b00000000000000",
        );
    }

    #[test]
    fn control_golden_bytes() {
        let v = Control::new(7, &[0.25, -0.125], STAMP).unwrap();
        assert_golden(
            bytemuck::bytes_of(&v),
            536,
            "020000000700000002000000000000000807060504030201000000000000d03f000000000000c0bf",
        );
    }

    #[test]
    fn estimate_summary_golden_bytes() {
        let mut agent_mean = [0.0; 2 * MAX_AGENTS];
        agent_mean[..4].copy_from_slice(&[1.0, 2.0, 3.0, 4.0]);
        let mut rejected = [0; REJECTION_KINDS];
        rejected[Rejection::Duplicate as usize] = 3;
        let v = EstimateSummary {
            version: PROTOCOL_VERSION,
            tick: 7,
            n_agents: 2,
            resampled: 1,
            stamp_ns: STAMP,
            sampled: 0b10,
            update_ns: 0x1234,
            rejected,
            n_eff: 123.5,
            target_mean: [10.0, -20.0],
            target_cov: [4.0, 0.5, 0.5, 9.0],
            agent_mean,
            bank_rad: [0.0; MAX_AGENTS],
            snr: [0.0; MAX_AGENTS],
        };
        let bytes = bytemuck::bytes_of(&v);
        assert_golden(
            &bytes[..1152],
            1152,
            "0200000007000000020000000100000008070605040302010200000000000000\
             3412000000000000000000000000000000000000000000000000000000000000\
             0300000000000000\
             0000000000e05e40000000000000244000000000000034c0\
             0000000000001040000000000000e03f000000000000e03f0000000000002240000000000000f03f0000000000000040\
             00000000000008400000000000001040",
        );
        // bank_rad[1] = 0.25 and snr[1] = -1.5 land at 1152 + 8 and 1664 + 8.
        let v = EstimateSummary {
            bank_rad: {
                let mut b = [0.0; MAX_AGENTS];
                b[1] = 0.25;
                b
            },
            snr: {
                let mut z = [0.0; MAX_AGENTS];
                z[1] = -1.5;
                z
            },
            ..v
        };
        let bytes = bytemuck::bytes_of(&v);
        assert_eq!(bytes.len(), 2176);
        assert_eq!(bytes[1160..1168], 0.25f64.to_le_bytes());
        assert_eq!(bytes[1672..1680], (-1.5f64).to_le_bytes());
    }

    #[test]
    fn run_ids_and_names() {
        assert!(valid_run_id("p123-abc"));
        assert!(!valid_run_id(""));
        assert!(!valid_run_id("a/b"));
        assert!(!valid_run_id(&"x".repeat(41)));
        assert_eq!(names::sample("r1", 3), "swarmloc/r1/agent/3/sample");
        assert_eq!(iceoryx2_prefix("r1"), "swl_r1_");
    }
}
