//! `swarmloc launch`: starts a swarm (estimator, planner, one process per agent) from
//! this binary, waits until every process has joined, starts the ticks, records the
//! trial from the wire (the recorder is this process), stops everything and removes
//! every iceoryx2 file of the run.

pub mod command;
pub mod external;
#[cfg(feature = "foxglove")]
pub mod live;
pub mod plan;
pub mod recorder;
pub mod supervise;
pub mod swarm;

pub use command::run;
pub use plan::{LaunchArgs, LaunchPlan};
