//! The iceoryx2 column of `bench ipc`: the ports both sides open, and one send and
//! one receive of a ping.

use crate::runtime::ipc::{IxContext, prefix_config, quiet_iceoryx2};
use anyhow::{Result, bail};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};
use swarmloc_common::bench_wire::PingHeader;

/// How long the peer may take to answer before the benchmark gives up.
pub(super) const PEER_TIMEOUT: Duration = Duration::from_secs(20);

/// How long a wait blocks before it looks again (a dead peer is then noticed).
pub(super) const WAKE: Duration = Duration::from_millis(100);

pub(super) type Ping = (Publisher<ipc::Service, [f64], PingHeader>, Notifier<ipc::Service>);
pub(super) type Pong = (
    Subscriber<ipc::Service, [f64], PingHeader>,
    Listener<ipc::Service>,
);

/// The two pub-sub services and their events, opened with the same sizes by both
/// sides: one publisher, one subscriber, a buffer of one, no history.
pub(super) struct IxPorts {
    pub(super) _node: Node<ipc::Service>,
    pub(super) tx: Ping,
    pub(super) rx: Pong,
}

pub(super) fn ix_ports(prefix: &str, max_len: usize, parent: bool) -> Result<IxPorts> {
    quiet_iceoryx2();
    let config = prefix_config(prefix)?;
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .ix("failed to create a node")?;
    let (out_name, in_name) = if parent {
        ("ping", "pong")
    } else {
        ("pong", "ping")
    };
    let pubsub = |name: &str| {
        node.service_builder(&ServiceName::new(name).ix("service name")?)
            .publish_subscribe::<[f64]>()
            .user_header::<PingHeader>()
            .max_publishers(1)
            .max_subscribers(1)
            .history_size(0)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .open_or_create()
            .ix(&format!("failed to open the service {name}"))
    };
    let event = |name: &str| {
        node.service_builder(&ServiceName::new(&format!("{name}-event")).ix("service name")?)
            .event()
            .open_or_create()
            .ix(&format!("failed to open the event service {name}"))
    };
    let publisher = pubsub(out_name)?
        .publisher_builder()
        .initial_max_slice_len(max_len)
        .max_loaned_samples(1)
        .create()
        .ix("failed to create a publisher")?;
    let notifier = event(out_name)?
        .notifier_builder()
        .create()
        .ix("failed to create a notifier")?;
    let subscriber = pubsub(in_name)?
        .subscriber_builder()
        .create()
        .ix("failed to create a subscriber")?;
    let listener = event(in_name)?
        .listener_builder()
        .create()
        .ix("failed to create a listener")?;
    Ok(IxPorts {
        _node: node,
        tx: (publisher, notifier),
        rx: (subscriber, listener),
    })
}

/// Sends `len` values with `header`, written in place; returns the instant just
/// before `send`, after the write.
pub(super) fn ix_send(tx: &Ping, len: usize, header: PingHeader, spin: bool) -> Result<Instant> {
    let mut s = tx.0.loan_slice_uninit(len).ix("failed to loan")?;
    *s.user_header_mut() = header;
    let s = s.write_from_fn(|i| i as f64);
    let t = Instant::now();
    s.send().ix("failed to send")?;
    if !spin {
        tx.1.notify().ix("failed to notify")?;
    }
    Ok(t)
}

/// Waits for the next message; returns its header and length and the instant it was
/// in hand.
pub(super) fn ix_receive(
    rx: &Pong,
    spin: bool,
    alive: &mut dyn FnMut() -> Result<()>,
) -> Result<(PingHeader, usize, Instant)> {
    let start = Instant::now();
    loop {
        if let Some(s) = rx.0.receive().ix("failed to receive")? {
            let t = Instant::now();
            return Ok((*s.user_header(), s.payload().len(), t));
        }
        if !spin {
            rx.1.timed_wait(|_| {}, WAKE).ix("waiting failed")?;
        }
        if start.elapsed() > PEER_TIMEOUT {
            bail!("the echo process did not answer within {PEER_TIMEOUT:?}");
        }
        alive()?;
    }
}
