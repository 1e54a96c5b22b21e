//! Integration tests of the `swarmloc` binary.

mod util;

mod bad_input;
mod bench;
mod emitters;
mod faults;
mod field;
mod function_size;
mod launch;
mod layout;
#[cfg(feature = "foxglove")]
mod live;
mod liveness;
mod long_missions;
#[cfg(feature = "mavlink")]
mod mavlink;
mod mcap;
mod montecarlo;
mod observers;
mod pyshim;
mod recorder;
#[cfg(feature = "remote")]
mod remote;
mod replay;
mod restart;
mod run;
mod score;
mod shard;
mod shim;
mod slurm;
