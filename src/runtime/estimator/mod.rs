//! `swarmloc estimator`: the filter process. After the start it publishes the prior
//! (belief and estimate of tick 0); then, per tick, it feeds the controls and samples
//! it receives to the [`assembly::TickAssembly`], and when the open tick closes it
//! updates the filter with the applied bank angles and SNRs and publishes the belief
//! of the tick (before the last tick) and the estimate summary (with the inputs it
//! used and the rejection counts).
//!
//! Samples pass the [`gate::SampleGate`] inside the assembly: each agent's sample of
//! each tick is used at most once; what is rejected is counted by reason and logged
//! once per reason.

pub mod assembly;
pub mod checkpoints;
pub mod gate;
pub mod herald;
pub mod process;
pub mod publish;
pub mod resume;
pub mod shared;
pub mod starts;

pub use process::run;
