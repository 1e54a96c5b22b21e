//! `swarmloc agent --id I --shim mavlink --mavlink ADDR`: agent I flown by an
//! autopilot over MAVLink 2, ArduPlane in GUIDED or PX4 in OFFBOARD, whichever its
//! HEARTBEAT names (docs/mavlink.md). The options are parsed in every build
//! ([`options`]); the link itself needs the `mavlink` feature ([`shim`]). What differs
//! between the autopilots ([`autopilot`]), the frame and GPS conversions ([`frames`])
//! and PX4's height and speed hold ([`hold`]) are pure and always built.

pub mod autopilot;
pub mod frames;
pub mod hold;
pub mod options;
#[cfg(feature = "mavlink")]
pub mod shim;
#[cfg(feature = "mavlink")]
mod tlog;

pub use options::{AutopilotChoice, MavlinkArgs, MavlinkConfig, StartFrom};
