//! `swarmloc bench ipc --transport zenoh --listen ENDPOINT`: the Zenoh column of the
//! transport benchmark, the link a remote agent uses (README, "Two machines"). A
//! ping-pong with an echo process (`swarmloc bench ipc-echo --transport zenoh`),
//! started here, or with `--echo-netns NS` inside network namespace NS (`ip netns
//! exec`), so the round trip crosses a veth pair as between two hosts. Same method
//! as the iceoryx2 and socket columns: warm-up round trips first, then timed ones,
//! one-way latency = round trip / 2; the payload is the given number of bytes, the
//! first 8 the sequence number. The session configuration is the remote link's
//! (`runtime::remote::link::config`: peer, one endpoint, no scouting).

use crate::bench::ipc::command::{IpcConfig, iterations_for};
use crate::bench::ipc::report::Latency;
use crate::output;
use crate::runtime::remote::link::{self, End};
use anyhow::{Context, Result, anyhow, bail};
use serde::Serialize;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

/// How long the echo may take to answer before the benchmark gives up.
const PEER_TIMEOUT: Duration = Duration::from_secs(20);
const PING: &str = "swarmloc-bench/ping";
const PONG: &str = "swarmloc-bench/pong";
/// The sequence number that ends the echo.
const STOP: u64 = u64::MAX;

#[derive(Debug, Clone, Serialize)]
pub struct ZenohSize {
    pub bytes: usize,
    pub zenoh: Latency,
}

#[derive(Debug, Clone, Serialize)]
pub struct ZenohReport {
    pub endpoint: String,
    pub echo_netns: Option<String>,
    pub iterations: usize,
    pub sizes: Vec<ZenohSize>,
}

fn session(end: End) -> Result<zenoh::Session> {
    link::open(link::config(None, end)?, end)
}

fn publisher(s: &zenoh::Session, key: &'static str) -> Result<zenoh::pubsub::Publisher<'static>> {
    s.declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("failed to declare a publisher: {e}"))
}

fn seq_of(bytes: &[u8]) -> Option<u64> {
    Some(u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?))
}

fn payload(seq: u64, bytes: usize) -> Vec<u8> {
    let mut v = vec![0u8; bytes.max(8)];
    v[..8].copy_from_slice(&seq.to_le_bytes());
    v
}

/// The echo: answers every ping with the same bytes until STOP.
pub fn echo(endpoint: &str) -> Result<()> {
    let s = session(End::Connect(endpoint))?;
    let pongs = publisher(&s, PONG)?;
    let pings = s
        .declare_subscriber(PING)
        .wait()
        .map_err(|e| anyhow!("failed to subscribe: {e}"))?;
    // Say "my subscriber exists" until the first ping comes.
    let start = Instant::now();
    loop {
        match pings.recv_timeout(Duration::from_millis(50)) {
            Ok(Some(p)) => {
                let bytes = p.payload().to_bytes();
                if seq_of(&bytes) == Some(STOP) {
                    return Ok(());
                }
                pongs
                    .put(bytes.into_owned())
                    .wait()
                    .map_err(|e| anyhow!("failed to answer: {e}"))?;
            }
            Ok(None) => {
                pongs
                    .put(payload(0, 8))
                    .wait()
                    .map_err(|e| anyhow!("failed to answer: {e}"))?;
                if start.elapsed() > PEER_TIMEOUT * 3 {
                    bail!("the benchmark did not ping within {:?}", PEER_TIMEOUT * 3);
                }
            }
            Err(e) => bail!("the echo's subscriber failed: {e}"),
        }
    }
}

struct EchoChild(Child);

impl Drop for EchoChild {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

/// The echo process, started over `listen`'s endpoint (inside network namespace
/// `echo_netns`, if given).
fn spawn_echo(listen: &str, echo_netns: Option<&str>) -> Result<EchoChild> {
    let exe = std::env::current_exe().context("cannot find the swarmloc executable")?;
    let mut cmd = match echo_netns {
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns]).arg(&exe);
            c
        }
        None => Command::new(&exe),
    };
    cmd.args([
        "bench",
        "ipc-echo",
        "--transport",
        "zenoh",
        "--max-len",
        "0",
        "--name",
        listen,
    ]);
    Ok(EchoChild(
        cmd.stdin(Stdio::null())
            .spawn()
            .context("failed to start the echo process")?,
    ))
}

/// This side of the ping-pong: the pings out, the pongs back, the echo process.
struct Pinger {
    pings: zenoh::pubsub::Publisher<'static>,
    pongs: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    child: EchoChild,
    /// The last ping's sequence number.
    seq: u64,
}

impl Pinger {
    /// When the pong `want` came (`None`: any pong).
    fn receive(&mut self, want: Option<u64>) -> Result<Instant> {
        let start = Instant::now();
        loop {
            if let Some(p) = self
                .pongs
                .recv_timeout(Duration::from_millis(100))
                .map_err(|e| anyhow!("the subscriber failed: {e}"))?
            {
                let t = Instant::now();
                let seq = seq_of(&p.payload().to_bytes());
                if want.is_none_or(|w| seq == Some(w)) {
                    return Ok(t);
                }
                continue;
            }
            if let Some(st) = self.child.0.try_wait()? {
                bail!("the echo process exited early ({st})");
            }
            if start.elapsed() > PEER_TIMEOUT {
                bail!("the echo process did not answer within {PEER_TIMEOUT:?}");
            }
        }
    }

    /// `warm` then `timed` round trips of `bytes` bytes: the timed ones' one-way
    /// latencies (µs).
    fn round_trips(&mut self, bytes: usize, warm: usize, timed: usize) -> Result<Vec<f64>> {
        let mut one_way_us = Vec::with_capacity(timed);
        for k in 0..warm + timed {
            self.seq += 1;
            let msg = payload(self.seq, bytes);
            let t0 = Instant::now();
            self.pings
                .put(msg)
                .wait()
                .map_err(|e| anyhow!("failed to ping: {e}"))?;
            let t1 = self.receive(Some(self.seq))?;
            if k >= warm {
                one_way_us.push((t1 - t0).as_nanos() as f64 / 2.0 / 1e3);
            }
        }
        Ok(one_way_us)
    }

    /// Tells the echo to stop and gives it 5 s to exit.
    fn stop(&mut self) -> Result<()> {
        self.pings
            .put(payload(STOP, 8))
            .wait()
            .map_err(|e| anyhow!("failed to stop the echo: {e}"))?;
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.child.0.try_wait()?.is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }
}

/// The Zenoh ping-pong at every size; writes `ipc-zenoh.json` into `out`.
pub fn run(cfg: &IpcConfig, listen: &str, echo_netns: Option<&str>) -> Result<()> {
    let s = session(End::Listen(listen))?;
    let pings = publisher(&s, PING)?;
    let pongs = s
        .declare_subscriber(PONG)
        .wait()
        .map_err(|e| anyhow!("failed to subscribe: {e}"))?;
    let child = spawn_echo(listen, echo_netns)?;
    let mut pinger = Pinger {
        pings,
        pongs,
        child,
        seq: 0,
    };
    pinger.receive(None)?;
    let mut results = Vec::new();
    for &bytes in &cfg.sizes {
        let (warm, timed) = iterations_for(bytes, cfg.iterations);
        results.push(ZenohSize {
            bytes: bytes.max(8),
            zenoh: Latency::of(pinger.round_trips(bytes, warm, timed)?),
        });
    }
    pinger.stop()?;
    let report = ZenohReport {
        endpoint: listen.to_string(),
        echo_netns: echo_netns.map(str::to_string),
        iterations: cfg.iterations,
        sizes: results,
    };
    let out = cfg
        .out
        .clone()
        .unwrap_or_else(|| output::fresh_run_dir(std::path::Path::new("runs"), "bench-ipc-"));
    let text = serde_json::to_string_pretty(&report)?;
    output::write_file(&out, "ipc-zenoh.json", &text)?;
    if cfg.json {
        println!("{text}");
    } else {
        print_table(&report);
        println!("output: {}", out.display());
    }
    let _ = s.close().wait();
    Ok(())
}

/// The report as a table on stdout.
fn print_table(report: &ZenohReport) {
    let place = report
        .echo_netns
        .as_ref()
        .map_or("this host".to_string(), |ns| format!("network namespace {ns}"));
    println!(
        "one-way latency (round trip / 2) over Zenoh, {}, echo in {place}",
        report.endpoint
    );
    println!(
        "{:>12} {:>14} {:>14} {:>14}",
        "bytes", "zenoh min", "zenoh p50", "zenoh p99"
    );
    for r in &report.sizes {
        println!(
            "{:>12} {:>11.1} µs {:>11.1} µs {:>11.1} µs",
            r.bytes, r.zenoh.min_us, r.zenoh.p50_us, r.zenoh.p99_us
        );
    }
}
