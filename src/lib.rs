//! The `swarmloc` binary's library. The filter, the planner and the models live in the
//! member crates; this crate wires them together and does the I/O, in wings:
//!
//! - [`sim`]: the in-process trial and the Monte Carlo study;
//! - [`runtime`]: the multi-process swarm over iceoryx2;
//! - [`record`]: the input log and its replay;
//! - [`bench`]: the benchmarks;
//!
//! over what they share: [`args`] (command-line options), [`trace`] (a trace row),
//! [`summary`] (`summary.json`), [`output`] (files), [`figure`] (plot styles) and
//! [`resources`] (whether a scenario fits the machine), and [`features`] (which cargo
//! features are built in).
//! [`cli`] only parses and dispatches.

pub mod args;
pub mod bench;
pub mod cli;
pub mod features;
pub mod figure;
pub mod log;
pub mod output;
pub mod progress;
pub mod record;
pub mod resources;
pub mod runtime;
pub mod sim;
pub mod summary;
pub mod trace;
