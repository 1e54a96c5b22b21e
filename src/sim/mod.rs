//! The in-process simulation: one closed-loop [`trial`] (plan, fly, measure, update),
//! the paper's Monte Carlo [`study`] across trials, its Table 1 and curves
//! ([`report`]) and figures ([`plot`]), what a finished study writes
//! ([`study_files`]), a study's [`shard`]s and their [`merge`], and the commands on top
//! of them: `run`, `montecarlo`, `plot`, `score`.

pub mod merge;
pub mod montecarlo;
pub mod plot;
pub mod report;
pub mod run;
pub mod score;
pub mod shard;
pub mod study;
pub mod study_files;
pub mod trial;
