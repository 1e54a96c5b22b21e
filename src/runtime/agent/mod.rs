//! The agent processes: one per UAV. [`flight`] is the loop every agent process runs
//! and the ports it opens; the [`flight::Vehicle`] it flies is the simulation
//! ([`simulated`]) or a driver behind a pipe ([`stdio`], `--shim stdio`). On the wire
//! they are indistinguishable. The link is the run's iceoryx2 ports on this host, or
//! with `--connect` a Zenoh link to the ground station on another ([`remote`]).

pub mod flight;
pub mod remote;
pub mod simulated;
pub mod stdio;

pub use flight::AgentArgs;

use anyhow::Result;
use flight::Vehicle;

/// `swarmloc agent --id I [--shim stdio] [--connect ENDPOINT]`.
pub fn run(args: &AgentArgs) -> Result<()> {
    let (scenario, name) = flight::identity(args)?;
    let mut vehicle: Box<dyn Vehicle> = match args.shim {
        None => Box::new(simulated::vehicle(&scenario, args.id)),
        Some(flight::ShimKind::Stdio) => Box::new(stdio::vehicle(&name)),
    };
    if args.link.connect.is_some() {
        remote::fly(args, &scenario, &name, vehicle.as_mut())
    } else {
        flight::fly(args, flight::AgentPorts::open(args)?, vehicle.as_mut())
    }
}
