//! `swarmloc bench ipc`: what zero-copy buys. A ping-pong between this process and an
//! echo process (`swarmloc bench ipc-echo`, started from `current_exe()`) over
//! iceoryx2 and over a Unix domain socket carrying the same payload encoded and
//! decoded by bincode, for payloads from 64 B to a 100 000-particle belief.
//!
//! Method, after iceoryx2's `benchmarks/publish-subscribe`: warm-up round trips first,
//! then timed round trips, latency = round trip / 2. Where this differs from it:
//! - two processes instead of two threads, because that is how swarmloc uses it;
//! - a `[f64]` slice payload (the belief's type) that both sides write in place before
//!   each send; that write is the producer's own work, not the transport's, so the
//!   echo reports its turnaround (receive → send) and the round trip excludes it. The
//!   socket's turnaround is just as excluded, but its encode, write, read and decode
//!   are the transport and are timed;
//! - wake-ups through iceoryx2 events by default (`--spin`: busy polling of the
//!   subscriber); the socket always blocks in `read`;
//! - sizes are interleaved (iceoryx2 then socket, per size) in one run, so the
//!   machine's drift cancels in the ratio.

mod command;
mod figure;
mod over_iceoryx2;
mod over_socket;
#[cfg(feature = "remote")]
pub mod over_zenoh;
mod report;

pub use command::{BELIEF_100K_BYTES, EchoArgs, IpcArgs, IpcConfig, Transport, echo, run};
pub use report::{IpcReport, Latency, SizeResult};
