//! `swarmloc agent --id I --shim mavlink --mavlink ADDR`: agent I flown by an
//! autopilot that speaks MAVLink 2 as ArduPlane does in GUIDED (docs/mavlink.md).
//! The options are parsed in every build ([`options`]); the link itself needs the
//! `mavlink` feature ([`shim`]). The frame conversions ([`frames`]) are pure and
//! always built.

pub mod frames;
pub mod options;
#[cfg(feature = "mavlink")]
pub mod shim;
#[cfg(feature = "mavlink")]
mod tlog;

pub use options::{MavlinkArgs, MavlinkConfig, StartFrom};
