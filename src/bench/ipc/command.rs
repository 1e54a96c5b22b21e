//! `bench ipc`'s options and its run: the echo processes, the ping-pong over iceoryx2
//! and the socket at every size, the report and its table.

use crate::args::InputError;
use crate::bench::ipc::figure::plot_ipc;
use crate::bench::ipc::over_iceoryx2::{self, PEER_TIMEOUT, ix_ports, ix_receive, ix_send};
use crate::bench::ipc::over_socket::{Frame, read_frame, write_frame};
use crate::bench::ipc::report::{IpcReport, Latency, SizeResult};
use crate::output;
use crate::runtime::cleanup;
use crate::runtime::ipc::IxContext;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use swarmloc_common::bench_wire::{PingHeader, STOP};

/// 100 000 particles × (3 + 9 · 4 agents) f64.
pub const BELIEF_100K_BYTES: usize = 100_000 * 39 * 8;

#[derive(Debug, Clone, Args)]
pub struct IpcArgs {
    /// Payload sizes in bytes (rounded up to whole f64 values).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "64,1024,16384,262144,4194304,31200000"
    )]
    pub sizes: Vec<usize>,
    /// Timed round trips per size (a tenth of that, at least 20, above 1 MiB); a tenth
    /// as many warm-up round trips come first.
    #[arg(long, default_value_t = 1000)]
    pub iterations: usize,
    /// Busy-poll iceoryx2 subscribers instead of waiting on events.
    #[arg(long)]
    pub spin: bool,
    /// Print the JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Output directory (default: runs/bench-ipc-<UTC timestamp>/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// `zenoh`: the Zenoh column alone (the remote agents' link), a ping-pong over
    /// `--listen` (`bench::ipc::over_zenoh`); iceoryx2 and the socket are the default run.
    #[arg(long, value_enum, requires = "listen")]
    pub transport: Option<Transport>,
    /// With `--transport zenoh`: the endpoint this side listens on (e.g.
    /// `tcp/10.0.0.1:7447`).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Option<String>,
    /// With `--transport zenoh`: start the echo in this network namespace (`ip netns
    /// exec`), across a veth pair as between two hosts.
    #[arg(long, value_name = "NS", requires = "listen")]
    pub echo_netns: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    Iceoryx2,
    Socket,
    Zenoh,
}

/// `bench ipc`'s options, validated once, for either transport.
pub struct IpcConfig {
    pub(crate) sizes: Vec<usize>,
    pub(crate) iterations: usize,
    pub(crate) spin: bool,
    pub(crate) json: bool,
    pub(crate) out: Option<PathBuf>,
}

impl IpcConfig {
    /// Sizes from 1 byte to 32 MiB, at least one round trip.
    pub fn from_args(args: &IpcArgs) -> Result<Self> {
        if args.sizes.is_empty() || args.sizes.contains(&0) || args.sizes.iter().any(|&s| s > 32 << 20) {
            return Err(InputError("`--sizes` must list sizes from 1 byte to 32 MiB".into()).into());
        }
        if args.iterations == 0 {
            return Err(InputError("`--iterations` must be > 0".into()).into());
        }
        Ok(Self {
            sizes: args.sizes.clone(),
            iterations: args.iterations,
            spin: args.spin,
            json: args.json,
            out: args.out.clone(),
        })
    }
}

/// The echo process (started by `bench ipc`, not meant to be run by hand).
#[derive(Debug, Clone, Args)]
pub struct EchoArgs {
    #[arg(long, value_enum)]
    pub transport: Transport,
    /// The iceoryx2 prefix, or the socket path.
    #[arg(long)]
    pub name: String,
    /// The largest payload, in f64 values.
    #[arg(long)]
    pub max_len: usize,
    #[arg(long)]
    pub spin: bool,
}

/// The echo process: answers every ping with a payload of the same length.
pub fn echo(args: &EchoArgs) -> Result<()> {
    match args.transport {
        Transport::Zenoh => bail!("the Zenoh echo is `bench::ipc::over_zenoh::echo`"),
        Transport::Iceoryx2 => {
            let p = ix_ports(&args.name, args.max_len, false)?;
            // Say "my subscriber exists" (seq 0): a ping sent earlier would be lost.
            ix_send(&p.tx, 1, PingHeader::default(), args.spin)?;
            loop {
                let (h, len, got) = ix_receive(&p.rx, args.spin, &mut || Ok(()))?;
                if h.seq == STOP {
                    return Ok(());
                }
                let mut s = p.tx.0.loan_slice_uninit(len).ix("failed to loan")?;
                *s.user_header_mut() = h;
                let mut s = s.write_from_fn(|i| i as f64);
                s.user_header_mut().turnaround_ns = got.elapsed().as_nanos() as u64;
                s.send().ix("failed to send")?;
                if !args.spin {
                    p.tx.1.notify().ix("failed to notify")?;
                }
            }
        }
        Transport::Socket => {
            let mut stream =
                UnixStream::connect(&args.name).context("failed to connect to the benchmark's socket")?;
            let mut buf = Vec::new();
            loop {
                let mut f = read_frame(&mut stream, &mut buf)?;
                let got = Instant::now();
                if f.seq == STOP {
                    return Ok(());
                }
                f.turnaround_ns = got.elapsed().as_nanos() as u64;
                write_frame(&mut stream, &mut Vec::new(), &f)?;
            }
        }
    }
}

struct EchoChild(Child);

impl EchoChild {
    fn spawn(transport: Transport, name: &str, max_len: usize, spin: bool) -> Result<Self> {
        let exe = std::env::current_exe().context("cannot find the swarmloc executable")?;
        let mut cmd = Command::new(exe);
        cmd.args([
            "bench",
            "ipc-echo",
            "--name",
            name,
            "--max-len",
            &max_len.to_string(),
        ]);
        cmd.args([
            "--transport",
            if transport == Transport::Iceoryx2 {
                "iceoryx2"
            } else {
                "socket"
            },
        ]);
        if spin {
            cmd.arg("--spin");
        }
        Ok(Self(
            cmd.stdin(Stdio::null())
                .spawn()
                .context("failed to start the echo process")?,
        ))
    }

    fn alive(&mut self) -> Result<()> {
        match self.0.try_wait()? {
            Some(status) => bail!("the echo process exited early ({status})"),
            None => Ok(()),
        }
    }
}

impl Drop for EchoChild {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

/// How many warm-up and timed round trips a payload of `bytes` gets: `iterations`
/// timed (a tenth, at least 20, above 1 MiB) after a tenth as many (at least 5) warm-up.
pub(super) fn iterations_for(bytes: usize, iterations: usize) -> (usize, usize) {
    let n = if bytes > 1 << 20 {
        (iterations / 10).max(20)
    } else {
        iterations
    };
    ((n / 10).max(5), n)
}

/// The iceoryx2 and socket columns (`--transport zenoh` is `bench::ipc::over_zenoh`).
pub fn run(args: &IpcConfig) -> Result<()> {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let id = format!("swarmloc-ipcbench-{}-{nanos}", std::process::id());
    let prefix = format!("{id}-");
    let socket_path = std::env::temp_dir().join(format!("{id}.sock"));
    let result = measure(args, &prefix, &socket_path);
    let _ = std::fs::remove_file(&socket_path);
    cleanup::remove_prefix(&prefix);
    let report = result?;

    let out = args
        .out
        .clone()
        .unwrap_or_else(|| output::fresh_run_dir(std::path::Path::new("runs"), "bench-ipc-"));
    let json = serde_json::to_string_pretty(&report)?;
    output::write_file(&out, "ipc.json", &json)?;
    plot_ipc(&out, &report)?;
    if args.json {
        println!("{json}");
    } else {
        print_table(&report);
        println!("output: {}", out.display());
    }
    Ok(())
}

/// The report as a table on stdout.
fn print_table(report: &IpcReport) {
    println!(
        "one-way latency (round trip / 2), {}; socket = Unix domain socket + bincode",
        report.wakeup
    );
    println!(
        "{:>12} {:>14} {:>14} {:>14} {:>14} {:>10}",
        "bytes", "iceoryx2 p50", "iceoryx2 p99", "socket p50", "socket p99", "socket/ix"
    );
    for s in &report.sizes {
        println!(
            "{:>12} {:>11.1} µs {:>11.1} µs {:>11.1} µs {:>11.1} µs {:>9.1}x",
            s.bytes, s.iceoryx2.p50_us, s.iceoryx2.p99_us, s.socket.p50_us, s.socket.p99_us, s.ratio_p50
        );
    }
}

/// Both echo processes and the ports to them: iceoryx2 under `prefix`, the socket at
/// `socket_path`; every size in turn over each, then the echoes are stopped.
fn measure(args: &IpcConfig, prefix: &str, socket_path: &Path) -> Result<IpcReport> {
    let lens: Vec<usize> = args.sizes.iter().map(|b| b.div_ceil(8)).collect();
    let max_len = *lens.iter().max().expect("sizes are not empty");
    let ports = ix_ports(prefix, max_len, true)?;
    let mut ix_child = EchoChild::spawn(Transport::Iceoryx2, prefix, max_len, args.spin)?;
    let (ready, _, _) = ix_receive(&ports.rx, args.spin, &mut || ix_child.alive())?;
    if ready.seq != 0 {
        bail!("the iceoryx2 echo started with seq {}, expected 0", ready.seq);
    }
    let listener = UnixListener::bind(socket_path).context("failed to bind the benchmark's socket")?;
    let sock_child = EchoChild::spawn(
        Transport::Socket,
        &socket_path.display().to_string(),
        max_len,
        false,
    )?;
    let (stream, _) = listener.accept().context("the socket echo did not connect")?;
    stream.set_read_timeout(Some(PEER_TIMEOUT))?;
    let mut peers = Peers {
        ports,
        ix_child,
        stream,
        sock_child,
        buf: Vec::new(),
        seq: 0,
        spin: args.spin,
    };
    let mut sizes = Vec::new();
    for (&bytes, &len) in args.sizes.iter().zip(&lens) {
        let (warm, timed) = iterations_for(bytes, args.iterations);
        let iceoryx2 = Latency::of(peers.over_iceoryx2(len, warm, timed)?);
        let socket = Latency::of(peers.over_socket(len, warm, timed)?);
        let ratio_p50 = socket.p50_us / iceoryx2.p50_us;
        sizes.push(SizeResult {
            bytes: len * 8,
            iceoryx2,
            socket,
            ratio_p50,
        });
    }
    peers.stop()?;
    Ok(IpcReport {
        wakeup: if args.spin {
            "busy polling".into()
        } else {
            "iceoryx2 events".into()
        },
        iterations: args.iterations,
        sizes,
    })
}

/// The two echo processes and this side's ports to them.
struct Peers {
    ports: over_iceoryx2::IxPorts,
    ix_child: EchoChild,
    stream: UnixStream,
    sock_child: EchoChild,
    /// The socket's encode and decode buffer.
    buf: Vec<u8>,
    /// The last ping's sequence number, over both transports.
    seq: u64,
    spin: bool,
}

impl Peers {
    /// `warm` then `timed` round trips of `len` values over iceoryx2: the timed ones'
    /// one-way latencies (µs).
    fn over_iceoryx2(&mut self, len: usize, warm: usize, timed: usize) -> Result<Vec<f64>> {
        let mut one_way_us = Vec::with_capacity(timed);
        for k in 0..warm + timed {
            self.seq += 1;
            let seq = self.seq;
            let header = PingHeader {
                seq,
                turnaround_ns: 0,
            };
            let t0 = ix_send(&self.ports.tx, len, header, self.spin)?;
            let child = &mut self.ix_child;
            let (h, got_len, t1) = ix_receive(&self.ports.rx, self.spin, &mut || child.alive())?;
            if h.seq != seq || got_len != len {
                bail!(
                    "iceoryx2 echo answered seq {} with {got_len} values, expected {seq} with {len}",
                    h.seq
                );
            }
            if k >= warm {
                let rtt = (t1 - t0).as_nanos() as f64 - h.turnaround_ns as f64;
                one_way_us.push(rtt / 2.0 / 1e3);
            }
        }
        Ok(one_way_us)
    }

    /// As [`Self::over_iceoryx2`], over the socket.
    fn over_socket(&mut self, len: usize, warm: usize, timed: usize) -> Result<Vec<f64>> {
        let mut one_way_us = Vec::with_capacity(timed);
        let mut frame = Frame {
            seq: 0,
            turnaround_ns: 0,
            payload: (0..len).map(|i| i as f64).collect(),
        };
        for k in 0..warm + timed {
            self.seq += 1;
            frame.seq = self.seq;
            let t0 = Instant::now();
            write_frame(&mut self.stream, &mut self.buf, &frame)?;
            let back =
                read_frame(&mut self.stream, &mut self.buf).context("the socket echo did not answer")?;
            let t1 = Instant::now();
            self.sock_child.alive()?;
            if back.seq != self.seq || back.payload.len() != len {
                bail!(
                    "socket echo answered seq {} with {} values",
                    back.seq,
                    back.payload.len()
                );
            }
            if k >= warm {
                let rtt = (t1 - t0).as_nanos() as f64 - back.turnaround_ns as f64;
                one_way_us.push(rtt / 2.0 / 1e3);
            }
        }
        Ok(one_way_us)
    }

    /// Tells both echoes to stop and gives them 5 s each to exit.
    fn stop(mut self) -> Result<()> {
        let header = PingHeader {
            seq: STOP,
            turnaround_ns: 0,
        };
        ix_send(&self.ports.tx, 1, header, self.spin)?;
        let frame = Frame {
            seq: STOP,
            turnaround_ns: 0,
            payload: vec![],
        };
        write_frame(&mut self.stream, &mut self.buf, &frame)?;
        for c in [&mut self.ix_child, &mut self.sock_child] {
            let deadline = Instant::now() + Duration::from_secs(5);
            while c.0.try_wait()?.is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        Ok(())
    }
}
