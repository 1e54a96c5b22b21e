//! `swarmloc bench`: the transport alone ([`ipc`]: ping-pong over iceoryx2 against a
//! Unix socket), a whole swarm's latency ([`latency`]), each with its figure, and the
//! planner's scalable searches against exhaustive search ([`planner`]).

pub mod ipc;
pub mod latency;
pub mod planner;
