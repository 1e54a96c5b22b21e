//! The multi-process runtime: every process of a swarm is this binary in one role,
//! and they talk over iceoryx2 shared memory, one tick in lockstep. The data path,
//! top to bottom:
//!
//! - [`agent`]: one process per UAV flies its control and publishes its sample;
//! - [`estimator`]: assembles each tick's samples and updates the filter;
//! - [`planner`]: plans on the belief in place and publishes the controls;
//! - [`launch`]: starts them, supervises them and records the trial from the wire;
//! - [`remote`]: agents on other hosts, over Zenoh, relayed by the launcher;
//! - [`monitor`]: a read-only observer of a running swarm.
//!
//! Beneath them: the options every process takes ([`options`], read once into the
//! validated [`config`]), the process roles ([`role`]), the services and
//! their sizes ([`ipc`]), waiting and the lifecycle ([`lifecycle`]), the run's files
//! ([`cleanup`]) and the self-measurement of latency ([`latency`]). The filter,
//! planner and agent crates never see any of this.

pub mod agent;
pub mod cleanup;
pub mod config;
pub mod estimator;
pub mod ipc;
pub mod latency;
pub mod launch;
pub mod lifecycle;
pub mod monitor;
pub mod options;
pub mod planner;
pub mod remote;
pub mod role;
