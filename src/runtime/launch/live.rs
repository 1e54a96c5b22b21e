//! `launch --foxglove [ADDR]`: the running swarm over Foxglove's WebSocket protocol,
//! served by Foxglove's SDK (built with the `foxglove` feature).
//!
//! The recorder hands each finished trace row and the inputs the filter used to this
//! module's publisher thread ([`LiveSender::send`]: an unbounded channel of a few
//! hundred bytes a tick, so the recorder never waits). The publisher re-runs the
//! filter on the inputs, as `export mcap` does ([`MethodReplay`]), encodes the tick's
//! messages with [`messages::encode`] and logs them on the channels of the MCAP file:
//! same topics, schemas, log times and bytes. It runs at the lowest priority (nice 19),
//! and so does the server's one tokio worker thread: they take only what the swarm
//! leaves of the cores. When the publisher falls behind it still replays every tick
//! (the filter needs them all) but publishes only the newest: the ticks it skipped are
//! counted (`ticks_skipped` in `summary.json`). A slow or stuck client never holds up
//! the publisher either: the SDK queues at most [`CLIENT_BACKLOG_TICKS`] ticks of
//! messages per client and drops the oldest beyond that (the SDK does not report how
//! many; see the note of issue 23).

use crate::args::InputError;
use crate::record::export::{MethodReplay, TraceRow};
use crate::record::inputlog::TickInputs;
use crate::record::messages::{self, CHANNELS};
use crate::summary::LiveReport;
use anyhow::{Context as _, Result};
use foxglove::{Context, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::thread::JoinHandle;
use swarmloc_common::{Method, Scenario};

/// Ticks of messages the SDK queues for one client before it drops the oldest.
pub const CLIENT_BACKLOG_TICKS: usize = 16;

/// How long the server's shutdown may wait for its clients.
const SHUTDOWN_GRACE: std::time::Duration = std::time::Duration::from_secs(1);

/// One finished tick for the live view.
pub struct LiveTick {
    pub row: TraceRow,
    /// None for tick 0 (the prior).
    pub inputs: Option<TickInputs>,
}

/// The recorder's end: never blocks.
#[derive(Clone)]
pub struct LiveSender(Sender<LiveTick>);

impl LiveSender {
    pub fn send(&self, tick: LiveTick) {
        // A publisher that stopped (it failed and said so) just gets nothing more.
        let _ = self.0.send(tick);
    }
}

/// The running live view: the server, its channels and the publisher thread.
pub struct LiveView {
    /// Held: dropping the context would disconnect the channels from the server.
    _context: Arc<Context>,
    server: WebSocketServerHandle,
    address: String,
    publisher: Option<JoinHandle<Result<(u32, u32)>>>,
    runtime: tokio::runtime::Runtime,
    clients: Arc<Subscribers>,
}

/// The clients that subscribed to a channel.
#[derive(Default)]
struct Subscribers(std::sync::Mutex<std::collections::HashSet<foxglove::websocket::ClientId>>);

impl Subscribers {
    fn count(&self) -> usize {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

impl foxglove::websocket::ServerListener for Subscribers {
    fn on_subscribe(&self, client: foxglove::websocket::Client, _channel: foxglove::websocket::ChannelView) {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(client.id());
    }
}

fn lowest_priority() {
    // Best effort: a thread that cannot lower its priority still works.
    let _ = rustix::process::setpriority_process(Some(rustix::thread::gettid()), 19);
}

impl LiveView {
    /// Starts the server on `addr` with the channels of `method` and the publisher.
    pub fn start(addr: SocketAddr, scenario: &Scenario, method: Method) -> Result<(Self, LiveSender)> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("foxglove-live")
            .on_thread_start(lowest_priority)
            .enable_all()
            .build()
            .context("failed to start the live view's runtime")?;
        let ctx = Context::new();
        let clients = Arc::new(Subscribers::default());
        let server = WebSocketServer::new()
            .name("swarmloc")
            .bind(addr.ip().to_string(), addr.port())
            .context(&ctx)
            .tokio_runtime(runtime.handle())
            .message_backlog_size(CLIENT_BACKLOG_TICKS * CHANNELS.len())
            .listener(Arc::clone(&clients) as Arc<dyn foxglove::websocket::ServerListener>)
            .start_blocking()
            .map_err(|e| InputError(format!("`--foxglove`: cannot serve on {addr}: {e}")))?;
        let address = format!("{}:{}", addr.ip(), server.port());
        let channels = CHANNELS
            .iter()
            .map(|c| {
                let s = c.schema_spec();
                ctx.channel_builder(c.topic_of(method))
                    .message_encoding(c.message_encoding())
                    .schema(Schema::new(s.name, s.encoding, s.data))
                    .build_raw()
                    .with_context(|| format!("failed to open the live channel {}", c.topic_of(method)))
            })
            .collect::<Result<Vec<Arc<RawChannel>>>>()?;
        let (tx, rx) = std::sync::mpsc::channel();
        let (scenario, dt_s) = (scenario.clone(), scenario.motion().dt_s);
        let publisher = std::thread::Builder::new()
            .name("foxglove-publisher".into())
            .spawn(move || {
                lowest_priority();
                publish(rx, MethodReplay::new(&scenario, method), &channels, dt_s)
            })
            .context("failed to start the live view's publisher")?;
        Ok((
            Self {
                _context: ctx,
                server,
                address,
                publisher: Some(publisher),
                runtime,
                clients,
            },
            LiveSender(tx),
        ))
    }

    /// `ws://IP:PORT`, the port the server got.
    pub fn url(&self) -> String {
        format!("ws://{}", self.address)
    }

    /// Waits for the publisher to publish the last tick (every sender must be dropped
    /// first), stops the server and says what was served.
    pub fn finish(mut self) -> Result<LiveReport> {
        let (served, skipped) = match self.publisher.take().map(JoinHandle::join) {
            Some(Ok(r)) => r?,
            Some(Err(_)) => anyhow::bail!("the live view's publisher panicked"),
            None => (0, 0),
        };
        // A client gets a second to take its close; one that does not read (its socket
        // full) is then cut off with the rest of the server's tasks.
        let h = self.server.stop();
        let _ = self
            .runtime
            .block_on(async { tokio::time::timeout(SHUTDOWN_GRACE, h.wait()).await });
        self.runtime.shutdown_timeout(SHUTDOWN_GRACE);
        Ok(LiveReport {
            address: self.address,
            ticks_served: served,
            ticks_skipped: skipped,
            clients: self.clients.count(),
            client_backlog_ticks: CLIENT_BACKLOG_TICKS,
        })
    }
}

/// The publisher: every tick through the filter, the newest of those waiting onto the
/// channels. Returns the ticks published and skipped.
fn publish(
    rx: Receiver<LiveTick>,
    mut replay: MethodReplay,
    channels: &[Arc<RawChannel>],
    dt_s: f64,
) -> Result<(u32, u32)> {
    let (mut served, mut skipped) = (0, 0);
    let Ok(mut next) = rx.recv() else {
        return Ok((0, 0));
    };
    loop {
        // Whether another tick is already waiting: then this one is only replayed.
        let (later, last) = match rx.try_recv() {
            Ok(t) => (Some(t), false),
            Err(TryRecvError::Empty) => (None, false),
            Err(TryRecvError::Disconnected) => (None, true),
        };
        let frame = replay.step(next.inputs.as_ref(), &next.row)?;
        if later.is_none() {
            let t_ns = messages::log_time_ns(frame.tick, dt_s);
            let encoded = messages::encode(&frame, t_ns);
            for (channel, data) in channels.iter().zip(&encoded) {
                channel.log_with_meta(data, foxglove::PartialMetadata::with_log_time(t_ns));
            }
            served += 1;
        } else {
            skipped += 1;
        }
        next = match later {
            Some(t) => t,
            None if last => return Ok((served, skipped)),
            None => match rx.recv() {
                Ok(t) => t,
                Err(_) => return Ok((served, skipped)),
            },
        };
    }
}
