//! The payload header of `swarmloc bench ipc`'s ping-pong. The payload itself is a
//! `[f64]` slice (the belief's element type), of the size being measured.

use iceoryx2::prelude::ZeroCopySend;

/// Sequence number `STOP` ends the echo process.
pub const STOP: u64 = u64::MAX;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("swarmloc::PingHeader")]
pub struct PingHeader {
    /// The message's sequence number; the echo copies it into its reply.
    pub seq: u64,
    /// In a reply: the time the echo spent between receiving the ping and sending the
    /// reply (its own payload write), which the round trip excludes.
    pub turnaround_ns: u64,
}
