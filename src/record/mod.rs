//! Recording and replay: the input log every run writes ([`inputlog`], binary through
//! the one [`codec`] module that names bincode, and CSV), and `swarmloc replay`, which
//! feeds a log back to the estimator and planner and checks them bit for bit
//! ([`replay`]); a run directory as an MCAP file for Foxglove ([`export`], written by
//! [`mcapfile`]).

pub mod codec;
pub mod export;
pub mod inputlog;
pub mod mcapfile;
pub mod messages;
pub mod replay;
