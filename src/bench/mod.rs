//! `swarmloc bench`: the transport alone ([`ipc`]: ping-pong over iceoryx2 against a
//! Unix socket) and a whole swarm's latency ([`latency`]), each with its figure.

pub mod ipc;
pub mod latency;
