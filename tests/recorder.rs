//! Issue 26, item 7: the recorder never loses a tick. The estimator waits for a
//! recorder whose queue of estimates is full (backpressure on the `estimate` service),
//! so a launcher that is stopped, or starved beside a CPU hog, slows the swarm down
//! instead of failing the run with a hole in its record.

use crate::launch::{iceoryx2_files, run_id_of, run_trace, signal, spawn_launch, wait_for_rows};
use crate::util::*;
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

/// Busy loops that keep every core loaded; killed when dropped.
struct CpuHog(Vec<Child>);

impl CpuHog {
    fn new(loops: usize) -> Self {
        CpuHog(
            (0..loops)
                .map(|_| {
                    Command::new("sh")
                        .args(["-c", "while :; do :; done"])
                        .stdin(Stdio::null())
                        .spawn()
                        .expect("sh starts")
                })
                .collect(),
        )
    }
}

impl Drop for CpuHog {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The 1-minute load average, for the failure message.
fn load() -> String {
    std::fs::read_to_string("/proc/loadavg").unwrap_or_default()
}

/// The launch in `dir` ended well, wrote `want` byte for byte and left nothing behind.
fn assert_complete(out: &Output, dir: &std::path::Path, want: &str) {
    assert!(out.status.success(), "launch failed: {}", stderr(out));
    let got = read(&dir.join("trace.csv"));
    assert_eq!(got.lines().count(), want.lines().count(), "rows: {}", stderr(out));
    assert!(got == want, "the launched trace differs from run's");
    assert_eq!(iceoryx2_files(&run_id_of(dir)), Vec::<PathBuf>::new());
}

/// A launcher stopped (SIGSTOP) for 4 s in the middle of an asap run: the swarm would
/// run hundreds of ticks past its recorder; instead the estimator waits once the
/// recorder has 256 estimates unread, and the run completes with `run`'s trace.
#[test]
fn a_stopped_recorder_makes_the_swarm_wait_and_loses_no_tick() {
    let args = [
        "--particles",
        "100",
        "--ticks",
        "2000",
        "--seed",
        "3",
        "--method",
        "proposed",
    ];
    let (l, r) = (tempdir(), tempdir());
    let ran = run_trace(&args, r.path());
    let mut launcher = spawn_launch(&args, l.path());
    wait_for_rows(l.path(), 10, &mut launcher);
    signal(launcher.id(), "-STOP");
    std::thread::sleep(Duration::from_secs(4));
    signal(launcher.id(), "-CONT");
    let out = wait_at_most(launcher, Duration::from_secs(300), "the launch");
    assert_complete(&out, l.path(), &ran);
    let log = read(&l.path().join("logs/estimator.log"));
    assert!(log.contains("waited for the recorder"), "{log}");
    assert!(log.contains("waiting for the recorder"), "{log}");
}

/// The test: a 5 000-tick launch beside a CPU hog (four busy loops per core on
/// this 2-core machine: load 8 and more) finishes with a complete `trace.csv`
/// identical to `run`'s.
#[test]
#[ignore = "run alone: its CPU hog (every core, about 20 s) makes the realtime tests beside it miss deadlines; .ci/run runs it after the suite"]
fn a_5000_tick_launch_beside_a_cpu_hog_records_every_tick() {
    let args = [
        "--particles",
        "100",
        "--ticks",
        "5000",
        "--seed",
        "6",
        "--method",
        "proposed",
    ];
    let (l, r) = (tempdir(), tempdir());
    let ran = run_trace(&args, r.path());
    // The recorder is what is under test: no sample may miss its deadline, however
    // starved its agent (a missing sample would change the trace for another reason).
    let launch_args = [&args[..], &["--sample-timeout-ms", "120000"]].concat();
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let hog = CpuHog::new(4 * cores.max(2));
    let launcher = spawn_launch(&launch_args, l.path());
    let out = wait_at_most(launcher, Duration::from_secs(900), "the launch beside the hog");
    let load = load();
    drop(hog);
    eprintln!("load average beside the hog: {load}");
    assert!(out.status.success(), "load {load}: {}", stderr(&out));
    assert_complete(&out, l.path(), &ran);
}
