//! A swarm across hosts: agents that fly on other machines and join over Zenoh. The
//! ground station (the launcher) runs the [`bridge`] between Zenoh and the run's
//! iceoryx2 services; the remote agent's end is `runtime::agent::remote`. What both
//! share (options, the session's configuration, key expressions and payloads) is
//! [`link`]. The estimator and the planner do not know any of this.

pub mod bridge;
pub mod link;
