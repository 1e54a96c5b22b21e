//! The `swarmloc` binary's library: command-line handling, the in-process trial loop
//! and what runs write. The filter, the planner and the models live in the member
//! crates; this crate only wires them together and does the I/O.

pub mod bench_ipc;
pub mod bench_latency;
pub mod bench_planner;
pub mod cli;
pub mod cmd_launch;
pub mod cmd_montecarlo;
pub mod cmd_plot;
pub mod cmd_replay;
pub mod cmd_run;
pub mod cmd_score;
pub mod codec;
pub mod external;
pub mod inputlog;
pub mod latency;
pub mod output;
pub mod plot;
pub mod recorder;
pub mod report;
pub mod roles;
pub mod study;
pub mod trial;
