//! The agent processes: one per UAV. [`flight`] is the loop every agent process runs
//! and the ports it opens; the [`flight::Vehicle`] it flies is the simulation
//! ([`simulated`]), a driver behind a pipe ([`stdio`], `--shim stdio`) or an autopilot
//! over MAVLink ([`mavlink`], `--shim mavlink`). On the wire
//! they are indistinguishable. The link is the run's iceoryx2 ports on this host, or
//! with `--connect` a Zenoh link to the ground station on another ([`remote`]).

pub mod flight;
pub mod mavlink;
#[cfg(feature = "remote")]
pub mod remote;
pub mod simulated;
pub mod stdio;

pub use flight::{AgentArgs, AgentConfig};

use anyhow::Result;
use flight::Vehicle;

/// `swarmloc agent --id I [--shim stdio] [--connect ENDPOINT]`.
pub fn run(cfg: &AgentConfig) -> Result<()> {
    let mut vehicle: Box<dyn Vehicle> = match cfg.shim() {
        None => Box::new(simulated::vehicle(cfg.scenario(), cfg.id())),
        Some(flight::ShimKind::Stdio) => Box::new(stdio::vehicle(&cfg.name())),
        Some(flight::ShimKind::Mavlink) => mavlink_vehicle(cfg)?,
    };
    #[cfg(feature = "remote")]
    if let Some(link) = cfg.link() {
        return remote::fly(cfg, link, vehicle.as_mut());
    }
    flight::fly(cfg, flight::AgentPorts::open(cfg)?, vehicle.as_mut())
}

/// The vehicle behind `--mavlink`: connected, heard and in GUIDED or OFFBOARD before this process
/// opens its ports.
#[cfg(feature = "mavlink")]
fn mavlink_vehicle(cfg: &AgentConfig) -> Result<Box<dyn Vehicle>> {
    let m = cfg.mavlink().expect("`--shim mavlink` has `--mavlink` (checked)");
    Ok(Box::new(mavlink::shim::MavlinkVehicle::connect(
        &cfg.name(),
        m,
        cfg.scenario(),
    )?))
}

#[cfg(not(feature = "mavlink"))]
fn mavlink_vehicle(_: &AgentConfig) -> Result<Box<dyn Vehicle>> {
    Err(crate::features::missing("mavlink", "`agent --shim mavlink`").into())
}
