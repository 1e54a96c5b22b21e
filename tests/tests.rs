//! Integration tests of the `swarmloc` binary.

mod util;

mod bad_input;
mod bench;
mod faults;
mod field;
mod launch;
mod layout;
mod mcap;
mod montecarlo;
mod pyshim;
mod remote;
mod replay;
mod restart;
mod run;
mod score;
mod shim;
