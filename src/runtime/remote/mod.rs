//! A swarm across hosts: agents that fly on other machines and join over Zenoh. The
//! ground station (the launcher) runs the [`bridge`] between Zenoh and the run's
//! iceoryx2 services; the remote agent's end is `runtime::agent::remote`. What both
//! share (the session's configuration, key expressions and payloads) is [`link`]; the
//! command-line [`options`] are parsed in every build, the rest needs the `remote`
//! feature. The estimator and the planner do not know any of this.

pub mod binding;
#[cfg(feature = "remote")]
pub mod bridge;
#[cfg(feature = "remote")]
pub mod link;
pub mod options;
#[cfg(feature = "remote")]
pub mod refusal;
