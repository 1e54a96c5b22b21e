//! The agent processes: one per UAV. [`flight`] is the loop every agent process runs
//! and the ports it opens; the [`flight::Vehicle`] it flies is the simulation
//! ([`simulated`]) or a driver behind a pipe ([`stdio`], `--shim stdio`). On the wire
//! they are indistinguishable.

pub mod flight;
pub mod simulated;
pub mod stdio;

pub use flight::AgentArgs;

use anyhow::Result;

/// `swarmloc agent --id I [--shim stdio]`.
pub fn run(args: &AgentArgs) -> Result<()> {
    match args.shim {
        None => simulated::run(args),
        Some(flight::ShimKind::Stdio) => stdio::run(args),
    }
}
