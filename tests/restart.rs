//! Crash-only supervision: a killed estimator or planner is started again and the run
//! finishes as if nothing happened (the estimator rebuilds its state from the input
//! log), a role that dies at every start is given up, realtime runs count the ticks
//! missed while recovering.

use crate::launch::{alive, child_pids, iceoryx2_files, run_id_of, signal, spawn_launch, wait_for_rows};
use crate::util::*;
use std::path::Path;

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&read(&dir.join("summary.json"))).unwrap()
}

/// The pid of the newest process of `role` in `logs/pids.txt` (a restarted role is
/// listed again).
fn newest(dir: &Path, role: &str) -> u32 {
    read(&dir.join("logs/pids.txt"))
        .lines()
        .rev()
        .find_map(|l| l.strip_suffix(&format!(" {role}")))
        .unwrap_or_else(|| panic!("no {role} in pids.txt"))
        .parse()
        .unwrap()
}

/// Waits until `logs/pids.txt` lists a process of `role` started after `pid`.
fn wait_for_replacement(dir: &Path, role: &str, pid: u32, child: &mut std::process::Child) {
    let start = std::time::Instant::now();
    while newest(dir, role) == pid {
        if let Some(st) = child.try_wait().unwrap() {
            let mut err = String::new();
            if let Some(mut e) = child.stderr.take() {
                let _ = std::io::Read::read_to_string(&mut e, &mut err);
            }
            panic!(
                "the launch ended before {role} {pid} was replaced: {st}
{err}"
            );
        }
        // A guard against a hang, not a timing assertion.
        assert!(
            start.elapsed() < std::time::Duration::from_secs(120),
            "no replacement"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// Ten kills at seeded random ticks, estimator or planner as the seed says.
fn chaos_plan(seed: u64, ticks: u32, kills: usize) -> Vec<(u32, &'static str)> {
    let mut x = seed;
    let mut next = || {
        // SplitMix64: a fixed, documented sequence.
        x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    // Kill k falls in its own slice of the run, so each recovery is over before the
    // next kill. The slices end at three quarters of the run: the rows a test sees lag
    // the swarm by up to the launcher's poll and the test's own (tens of ms, over a
    // hundred ticks at asap), and a kill that lands after the last tick is no restart.
    let slice = ticks * 3 / 4 / kills as u32;
    (0..kills)
        .map(|k| {
            let r = next();
            let tick = slice * k as u32 + 20 + (r % u64::from(slice - 40)) as u32;
            (tick, if r >> 32 & 1 == 0 { "estimator" } else { "planner" })
        })
        .collect()
}

/// The chaos test of the issue: a 2000-tick asap run whose estimator or planner is
/// killed with SIGKILL at 10 seeded random ticks writes the clean run's `trace.csv` and
/// `inputs.bin` byte for byte, lists every restart, and leaves no process and no
/// shared-memory file.
#[test]
fn a_swarm_killed_ten_times_finishes_with_the_uninterrupted_trace() {
    let args = ["--ticks", "2000", "--particles", "500"];
    let (clean, d) = (tempdir(), tempdir());
    let mut a = vec!["launch", "--out"];
    let c = s(clean.path());
    a.push(&c);
    a.extend_from_slice(&args);
    swarmloc_ok(&a);

    let mut chaos_args = args.to_vec();
    chaos_args.extend(["--max-restarts", "10"]);
    let mut child = spawn_launch(&chaos_args, d.path());
    let plan = chaos_plan(7, 2000, 10);
    for &(tick, role) in &plan {
        wait_for_rows(d.path(), tick as usize, &mut child);
        let pid = newest(d.path(), role);
        signal(pid, "-KILL");
        // The rows lag the estimator by a few ticks and appear in bursts, so the next
        // kill's row can already be there: each kill waits for the last one's
        // recovery (its replacement listed, then 20 more rows, more than the dead
        // process can have left in flight), or it would hit the dead process again or
        // its replacement before it recovered.
        wait_for_replacement(d.path(), role, pid, &mut child);
        let rows = read(&d.path().join("trace.csv")).lines().count();
        wait_for_rows(d.path(), rows + 20, &mut child);
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        read(&d.path().join("trace.csv")),
        read(&clean.path().join("trace.csv"))
    );
    assert_eq!(
        std::fs::read(d.path().join("inputs.bin")).unwrap(),
        std::fs::read(clean.path().join("inputs.bin")).unwrap()
    );
    let sum = summary(d.path());
    let restarts = sum["swarm"]["restarts"].as_array().unwrap();
    let logs = ["estimator", "planner"].map(|r| read(&d.path().join(format!("logs/{r}.log"))));
    assert_eq!(
        restarts.len(),
        10,
        "{restarts:?}\n{}\n{}\n{}",
        stderr(&out),
        logs[0],
        logs[1]
    );
    let mut ms: Vec<f64> = restarts
        .iter()
        .zip(&plan)
        .map(|(r, (_, role))| {
            assert_eq!(r["role"], *role);
            assert!(r["exit"].as_str().unwrap().contains("SIGKILL"), "{r}");
            r["recovery_ms"].as_f64().expect("every restart recovered")
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    eprintln!(
        "recovery ms: p50 {:.1}, max {:.1}, all {ms:?}",
        ms[ms.len() / 2],
        ms[ms.len() - 1]
    );
    for pid in child_pids(d.path()) {
        assert!(!alive(pid), "process {pid} still alive");
    }
    assert!(iceoryx2_files(&run_id_of(d.path())).is_empty());
    swarmloc_ok(&["replay", &s(d.path())]);
}

/// An estimator that cannot rebuild (its input log was corrupted) dies at every start:
/// it is given up after `--max-restarts`, the run ends with exit 1 naming it, and the
/// trace keeps every tick written before, equal to the in-process trial's.
#[test]
fn an_estimator_that_dies_at_every_start_is_given_up_and_nothing_written_is_lost() {
    let d = tempdir();
    let args = [
        "--pace",
        "realtime",
        "--time-scale",
        "20",
        "--ticks",
        "400",
        "--particles",
        "300",
    ];
    let mut a = args.to_vec();
    a.extend(["--max-restarts", "2"]);
    let mut child = spawn_launch(&a, d.path());
    wait_for_rows(d.path(), 10, &mut child);
    // Scramble the log's header: a restarted estimator cannot read it.
    {
        use std::io::{Seek, Write};
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open(d.path().join("inputs.bin"))
            .unwrap();
        f.seek(std::io::SeekFrom::Start(0)).unwrap();
        f.write_all(&[0xff; 8]).unwrap();
    }
    signal(newest(d.path(), "estimator"), "-KILL");
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(err.contains("given up after 2 restarts"), "{err}");
    assert_eq!(err.matches("restarting it").count(), 2, "{err}");
    let trace = read(&d.path().join("trace.csv"));
    let rows = trace.lines().count() - 1;
    let r = tempdir();
    let ticks = (rows - 1).to_string();
    let mut run = vec![
        "run",
        "--method",
        "proposed",
        "--particles",
        "300",
        "--ticks",
        &ticks,
        "--out",
    ];
    let rd = s(r.path());
    run.push(&rd);
    swarmloc_ok(&run);
    assert_eq!(trace, read(&r.path().join("trace.csv")));
    for pid in child_pids(d.path()) {
        assert!(!alive(pid), "process {pid} still alive");
    }
    assert!(iceoryx2_files(&run_id_of(d.path())).is_empty());
}

/// Under realtime pace the ticks that pass while the estimator restarts are missed
/// (their samples count as missing, as a late sample's does), the run finishes, and
/// the run directory replays.
#[test]
fn a_realtime_run_counts_the_ticks_missed_while_the_estimator_restarts_and_replays() {
    let d = tempdir();
    let args = [
        "--pace",
        "realtime",
        "--time-scale",
        "50",
        "--ticks",
        "150",
        "--particles",
        "300",
    ];
    let mut child = spawn_launch(&args, d.path());
    wait_for_rows(d.path(), 20, &mut child);
    signal(newest(d.path(), "estimator"), "-KILL");
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(read(&d.path().join("trace.csv")).lines().count(), 152);
    let sum = summary(d.path());
    assert_eq!(sum["swarm"]["restarts"].as_array().unwrap().len(), 1);
    swarmloc_ok(&["replay", &s(d.path())]);
    assert!(iceoryx2_files(&run_id_of(d.path())).is_empty());
}

/// Issue 26, item 9: a restarted estimator starts from its newest checkpoint (every
/// 64 ticks: the belief, the stream's position, the assembly's state), reads only the
/// input log after it (the recorder's index gives the offset) and replays those ticks,
/// and the run still writes the uninterrupted run's trace byte for byte.
#[test]
fn a_restarted_estimator_resumes_from_its_checkpoint_and_changes_no_byte() {
    let args = [
        "--ticks",
        "4000",
        "--particles",
        "200",
        "--seed",
        "9",
        "--method",
        "proposed",
    ];
    resumes_from_a_checkpoint(&args, 700, 640);
}

/// The same for `lookahead`, whose checkpoint also holds its move step's history and
/// each particle's log-likelihood of it: it used to replay the whole log from the
/// prior, every move again.
#[test]
fn a_restarted_lookahead_estimator_resumes_from_its_checkpoint_and_changes_no_byte() {
    let args = [
        "--ticks",
        "3000",
        "--particles",
        "100",
        "--seed",
        "9",
        "--method",
        "lookahead",
    ];
    resumes_from_a_checkpoint(&args, 100, 64);
}

/// Kills the estimator of a launch of `args` once `kill_at` rows are in, and checks
/// the run's trace equals `run`'s and the restarted estimator resumed from a
/// checkpoint of tick `min_tick` or later, reading the input log from its offset on
/// (not from the start).
///
/// `args` must leave thousands of ticks after `kill_at`: the rows this test sees lag
/// the swarm by the launcher's poll and its own (tens of ms), and an asap tick here
/// takes about 0.25 ms, so a kill meant for tick 100 of a 200-tick run could land after
/// the last tick, where there is nothing to restart (a CI run failed so).
fn resumes_from_a_checkpoint(args: &[&str], kill_at: usize, min_tick: u32) {
    let (l, r) = (tempdir(), tempdir());
    let ran = crate::launch::run_trace(args, r.path());
    let mut launcher = spawn_launch(args, l.path());
    wait_for_rows(l.path(), kill_at, &mut launcher);
    let pid = newest(l.path(), "estimator");
    signal(pid, "-KILL");
    wait_for_replacement(l.path(), "estimator", pid, &mut launcher);
    // A guard against a hang, not a timing assertion.
    let start = std::time::Instant::now();
    while launcher.try_wait().unwrap().is_none() {
        if start.elapsed() > std::time::Duration::from_secs(300) {
            let _ = launcher.kill();
            panic!("the launch did not end");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let out = launcher.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        read(&l.path().join("trace.csv")) == ran,
        "the restarted run's trace differs"
    );
    let log = read(&l.path().join("logs/estimator.log"));
    let line = log
        .lines()
        .find(|l| l.contains("resumed from the checkpoint of tick"))
        .unwrap_or_else(|| panic!("no checkpoint used:\n{log}"));
    let tick: u32 = line
        .split("checkpoint of tick ")
        .nth(1)
        .and_then(|r| r.split(',').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("{line}"));
    assert!(tick >= min_tick && tick.is_multiple_of(64), "{line}");
    // It read the log from the checkpoint's offset on: a small part of it.
    let (at, bytes): (u64, u64) = line
        .split("read from byte ")
        .nth(1)
        .and_then(|r| r.split_once(": "))
        .and_then(|(a, b)| Some((a.parse().ok()?, b.split(' ').next()?.parse().ok()?)))
        .unwrap_or_else(|| panic!("no offset in {line}"));
    let total = std::fs::metadata(l.path().join("inputs.bin")).unwrap().len();
    assert!(
        at > 0 && at + bytes <= total,
        "{line} (inputs.bin: {total} bytes)"
    );
    assert_eq!(
        iceoryx2_files(&run_id_of(l.path())),
        Vec::<std::path::PathBuf>::new()
    );
}
