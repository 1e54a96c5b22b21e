//! Shared pieces of swarmloc: the motion and sensor models with their Jacobians, the
//! scenario, the seeded random streams and the belief layout; with the `wire` feature,
//! also the wire types of the multi-process runtime (the only part that needs
//! iceoryx2). No I/O happens here.

pub mod belief;
#[cfg(feature = "wire")]
pub mod bench_wire;
pub mod models;
pub mod rng;
pub mod scenario;
#[cfg(feature = "wire")]
pub mod wire;

pub use belief::{Belief, BeliefLayout, BeliefView};
pub use models::{MotionModel, Pose, SensorModel};
pub use scenario::{Emitter, PlannerSearch, Scenario, ScenarioDraft};

/// Which filter a trial runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The factored filter with P = level · P0 inside the filter (the paper's method).
    Proposed,
    /// Hoffmann & Tomlin: the same filter with P = 0, i.e. trusting dead reckoning.
    PfOnly,
    /// Beyond the paper: `proposed` plus a resample-move step for the target after
    /// resampling (set in the scenario's optional `[lookahead]` table, see
    /// [`scenario::Lookahead`]).
    Lookahead,
}

impl Method {
    /// Every method.
    pub const ALL: [Method; 3] = [Method::Proposed, Method::PfOnly, Method::Lookahead];
    /// The paper's two methods (`run --method both`).
    pub const PAPER: [Method; 2] = [Method::Proposed, Method::PfOnly];

    pub fn name(self) -> &'static str {
        match self {
            Method::Proposed => "proposed",
            Method::PfOnly => "pf-only",
            Method::Lookahead => "lookahead",
        }
    }

    /// The motion noise covariance the filter and the planner assume.
    pub fn filter_process_noise(self, scenario: &Scenario) -> nalgebra::Matrix3<f64> {
        match self {
            Method::Proposed | Method::Lookahead => scenario.motion_noise_cov(),
            Method::PfOnly => nalgebra::Matrix3::zeros(),
        }
    }

    /// The parts beyond the paper this method runs: the scenario's `[lookahead]` table
    /// (its defaults when absent) for `lookahead`, nothing for the paper's methods.
    pub fn lookahead(self, scenario: &Scenario) -> Option<scenario::Lookahead> {
        match self {
            Method::Lookahead => Some(scenario.lookahead().cloned().unwrap_or_default()),
            Method::Proposed | Method::PfOnly => None,
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "proposed" => Ok(Method::Proposed),
            "pf-only" => Ok(Method::PfOnly),
            "lookahead" => Ok(Method::Lookahead),
            _ => Err(format!(
                "unknown method {s:?} (expected proposed, pf-only or lookahead)"
            )),
        }
    }
}
