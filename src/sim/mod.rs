//! The in-process simulation: one closed-loop [`trial`] (plan, fly, measure, update),
//! the paper's Monte Carlo [`study`] across trials, its Table 1 and curves
//! ([`report`]) and figures ([`plot`]), and the commands on top of them: `run`,
//! `montecarlo`, `plot`, `score`.

pub mod montecarlo;
pub mod plot;
pub mod report;
pub mod run;
pub mod score;
pub mod study;
pub mod trial;
