//! `swarmloc launch`: the multi-process swarm against the in-process trial, many
//! agents, concurrent swarms, and stopping (SIGINT, SIGKILL). Every launch makes its
//! own run id (from its process id), so these tests run in parallel.

use crate::util::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Every iceoryx2 file (shared memory, root path) of a run.
pub(crate) fn iceoryx2_files(run_id: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(e.path());
            } else if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&e.path(), prefix, out);
            }
        }
    }
    let prefix = swarmloc_common::wire::iceoryx2_prefix(run_id);
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), &prefix, &mut out);
    walk(Path::new("/tmp/iceoryx2"), &prefix, &mut out);
    out
}

pub(crate) fn run_id_of(dir: &Path) -> String {
    read(&dir.join("run-id")).trim().to_string()
}

/// The pids the launcher started, from `logs/pids.txt`.
pub(crate) fn child_pids(dir: &Path) -> Vec<u32> {
    read(&dir.join("logs/pids.txt"))
        .lines()
        .map(|l| l.split(' ').next().unwrap().parse().unwrap())
        .collect()
}

pub(crate) fn alive(pid: u32) -> bool {
    // A zombie has exited; only its entry is left for its parent to reap.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .is_ok_and(|st| st.rsplit(')').next().and_then(|r| r.split_whitespace().next()) != Some("Z"))
}

pub(crate) fn signal(pid: u32, sig: &str) {
    let st = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
    assert!(st.success(), "kill {sig} {pid}");
}

/// A finished launch: its trace, after checking it cleaned up.
fn launch_ok(args: &[&str], dir: &Path) -> String {
    let mut a = vec!["launch", "--out"];
    let d = s(dir);
    a.push(&d);
    a.extend_from_slice(args);
    swarmloc_ok(&a);
    let run_id = run_id_of(dir);
    assert_eq!(
        iceoryx2_files(&run_id),
        Vec::<PathBuf>::new(),
        "files of run {run_id} left"
    );
    for pid in child_pids(dir) {
        assert!(!alive(pid), "process {pid} still alive");
    }
    read(&dir.join("trace.csv"))
}

pub(crate) fn run_trace(args: &[&str], dir: &Path) -> String {
    let mut a = vec!["run", "--out"];
    let d = s(dir);
    a.push(&d);
    a.extend_from_slice(args);
    swarmloc_ok(&a);
    read(&dir.join("trace.csv"))
}

pub(crate) fn spawn_launch(args: &[&str], dir: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .arg("launch")
        .arg("--out")
        .arg(dir)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits until `trace.csv` holds at least `rows` rows besides the header.
pub(crate) fn wait_for_rows(dir: &Path, rows: usize, child: &mut Child) {
    let start = Instant::now();
    loop {
        let n = std::fs::read_to_string(dir.join("trace.csv")).map_or(0, |t| t.lines().count());
        if n > rows {
            return;
        }
        if let Some(st) = child.try_wait().unwrap() {
            let mut err = String::new();
            if let Some(mut e) = child.stderr.take() {
                let _ = std::io::Read::read_to_string(&mut e, &mut err);
            }
            panic!(
                "the launch ended early: {st}
{err}"
            );
        }
        // A guard against a hang, not a timing assertion.
        assert!(start.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn equivalence(method: &str) {
    let (l, r) = (tempdir(), tempdir());
    let launched = launch_ok(&["--seed", "5", "--method", method], l.path());
    let ran = run_trace(&["--seed", "5", "--method", method], r.path());
    // The default scenario: 100 ticks plus the prior, and the header.
    assert_eq!(launched.lines().count(), 102);
    let summary: serde_json::Value = serde_json::from_str(&read(&l.path().join("summary.json"))).unwrap();
    // A sample later than the deadline would explain a difference: say so first.
    for (i, m) in summary["swarm"]["missing_samples"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        assert_eq!(m["count"], 0, "agent {i} missed a deadline: {m}");
    }
    assert_eq!(launched, ran);
    let solo: serde_json::Value = serde_json::from_str(&read(&r.path().join("summary.json"))).unwrap();
    for key in [
        "final_target_err_m",
        "final_agent_err_m",
        "mean_agent_err_m",
        "resamples",
    ] {
        assert_eq!(summary["methods"][0][key], solo["methods"][0][key], "{key}");
    }
}

#[test]
fn launch_and_run_write_byte_identical_traces_for_the_proposed_method() {
    equivalence("proposed");
}

#[test]
fn launch_and_run_write_byte_identical_traces_for_pf_only() {
    equivalence("pf-only");
}

#[test]
fn launch_and_run_write_byte_identical_traces_for_lookahead() {
    equivalence("lookahead");
}

/// `lookahead` with the sigma-point update (`[lookahead] unscented_spread`), gated so
/// that both updates run within the trial: the swarm writes `run`'s trace too.
#[test]
fn launch_and_run_write_byte_identical_traces_for_lookahead_with_the_sigma_point_update() {
    let (l, r, sc) = (tempdir(), tempdir(), tempdir());
    let path = sc.path().join("s.toml");
    let text = format!(
        "{}\n[lookahead]\nunscented_spread = 1.7320508075688772\nunscented_above_deg = 10\n",
        swarmloc_common::scenario::DEFAULT_SCENARIO_TOML
    );
    std::fs::write(&path, text).unwrap();
    let p = s(&path);
    let args = [
        "--scenario",
        &p,
        "--seed",
        "5",
        "--method",
        "lookahead",
        "--noise",
        "2",
    ];
    let launched = launch_ok(&args, l.path());
    let ran = run_trace(&args, r.path());
    assert_eq!(launched.lines().count(), 102);
    assert_eq!(launched, ran);
    // The option is on: the trace is not the EKF's.
    let e = tempdir();
    let ekf = run_trace(
        &["--seed", "5", "--method", "lookahead", "--noise", "2"],
        e.path(),
    );
    assert_ne!(ran, ekf);
}

#[test]
fn a_sixteen_agent_swarm_launches_and_completes_twenty_ticks() {
    let d = tempdir();
    let args = ["--agents", "16", "--particles", "300", "--ticks", "20"];
    let trace = launch_ok(&args, d.path());
    assert_eq!(trace.lines().count(), 1 + 21);
    assert!(trace.lines().next().unwrap().ends_with("true_y_15"));
    for i in 0..16 {
        assert!(read(&d.path().join(format!("logs/agent-{i}.log"))).contains("stopped after tick 20"));
    }
    let r = tempdir();
    let mut run_args = args.to_vec();
    run_args.extend(["--method", "proposed"]);
    assert_eq!(trace, run_trace(&run_args, r.path()));
}

#[test]
fn two_swarms_at_once_each_give_their_solo_result() {
    let (a, b) = (tempdir(), tempdir());
    let common = ["--particles", "500", "--ticks", "30"];
    let args = |seed: &'static str| {
        let mut v = common.to_vec();
        v.extend(["--seed", seed]);
        v
    };
    let mut ca = spawn_launch(&args("21"), a.path());
    let mut cb = spawn_launch(&args("22"), b.path());
    for c in [&mut ca, &mut cb] {
        let out = c.wait().unwrap();
        assert!(out.success());
    }
    let (ta, tb) = (
        read(&a.path().join("trace.csv")),
        read(&b.path().join("trace.csv")),
    );
    assert_ne!(ta, tb);
    for (trace, seed, dir) in [(&ta, "21", &a), (&tb, "22", &b)] {
        let r = tempdir();
        let mut v = args(seed);
        v.extend(["--method", "proposed"]);
        assert_eq!(trace, &run_trace(&v, r.path()));
        assert!(iceoryx2_files(&run_id_of(dir.path())).is_empty());
    }
}

/// Realtime pace (5 ticks per second of wall time) keeps a long run going while the
/// test interrupts it.
pub(crate) const SLOW: [&str; 8] = [
    "--pace",
    "realtime",
    "--time-scale",
    "5",
    "--ticks",
    "1000",
    "--particles",
    "500",
];

#[test]
fn sigint_stops_the_whole_swarm_and_leaves_a_complete_partial_trace() {
    stop_with("-INT");
}

#[test]
fn sigterm_stops_the_whole_swarm_and_leaves_a_complete_partial_trace() {
    stop_with("-TERM");
}

/// Ctrl-C in a terminal: SIGINT to the launcher's whole process group at once.
#[test]
fn sigint_to_the_process_group_stops_the_swarm_cleanly() {
    stop_with("group");
}

fn stop_with(sig: &str) {
    let d = tempdir();
    let mut child = if sig == "group" {
        use std::os::unix::process::CommandExt;
        Command::new(env!("CARGO_BIN_EXE_swarmloc"))
            .arg("launch")
            .arg("--out")
            .arg(d.path())
            .args(SLOW)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0)
            .spawn()
            .unwrap()
    } else {
        spawn_launch(&SLOW, d.path())
    };
    wait_for_rows(d.path(), 4, &mut child);
    let pids = child_pids(d.path());
    let run_id = run_id_of(d.path());
    if sig == "group" {
        let st = Command::new("kill")
            .args(["-INT", "--", &format!("-{}", child.id())])
            .status()
            .unwrap();
        assert!(st.success());
    } else {
        signal(child.id(), sig);
    }
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "an interrupted launch reports failure");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("interrupted"),
        "{}",
        stderr(&out)
    );
    for pid in &pids {
        assert!(!alive(*pid), "process {pid} outlived the launcher");
    }
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
    // Every row written is a whole row, ticks 0..k in order, each equal to the
    // in-process trial's.
    let trace = read(&d.path().join("trace.csv"));
    assert!(trace.ends_with('\n'));
    let rows: Vec<&str> = trace.lines().collect();
    assert!(rows.len() >= 5);
    let r = tempdir();
    let solo = run_trace(
        &[
            "--method",
            "proposed",
            "--particles",
            "500",
            "--ticks",
            &(rows.len() - 2).to_string(),
        ],
        r.path(),
    );
    assert_eq!(trace, solo);
    // The input log is complete up to the same tick: the run directory replays.
    let rep = swarmloc_ok(&["replay", &s(d.path())]);
    assert!(String::from_utf8_lossy(&rep.stdout).contains("match"), "{rep:?}");
}

/// Issue 26, item 9: every iceoryx2 file of a running swarm is on tmpfs (the root path
/// `wire::ICEORYX2_ROOT` under /dev/shm, not the library's /tmp/iceoryx2), where a
/// node's creation does not wait on a disk's journal; and all of them go at the end.
#[test]
fn a_running_swarms_iceoryx2_files_are_all_on_tmpfs() {
    let d = tempdir();
    let mut child = spawn_launch(&SLOW, d.path());
    wait_for_rows(d.path(), 2, &mut child);
    let run_id = run_id_of(d.path());
    let files = iceoryx2_files(&run_id);
    signal(child.id(), "-INT");
    let out = child.wait_with_output().unwrap();
    let root = Path::new(swarmloc_common::wire::ICEORYX2_ROOT);
    assert!(
        files.iter().any(|f| f.starts_with(root.join("nodes"))),
        "no node under {}: {files:?}",
        root.display()
    );
    let elsewhere: Vec<_> = files.iter().filter(|f| !f.starts_with("/dev/shm")).collect();
    assert!(elsewhere.is_empty(), "{elsewhere:?}");
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new(), "{out:?}");
}

#[test]
fn after_a_swarm_killed_with_sigkill_the_next_launch_starts_and_cleans_up() {
    let d = tempdir();
    let mut child = spawn_launch(&SLOW, d.path());
    wait_for_rows(d.path(), 2, &mut child);
    let run_id = run_id_of(d.path());
    let pids = child_pids(d.path());
    signal(child.id(), "-KILL");
    for pid in &pids {
        signal(*pid, "-KILL");
    }
    child.wait().unwrap();
    let start = Instant::now();
    while pids.iter().any(|p| alive(*p)) {
        assert!(start.elapsed() < Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(10));
    }
    // A killed swarm leaves its files (unless a launch of a concurrent test already
    // removed them, so this is not asserted).
    let files = iceoryx2_files(&run_id);
    // The library keeps a node's files in a directory named by the node id.
    let node_dirs: Vec<PathBuf> = files
        .iter()
        .filter_map(|f| f.parent())
        .filter(|p| p.parent() == Some(&Path::new(swarmloc_common::wire::ICEORYX2_ROOT).join("nodes")))
        .map(Path::to_path_buf)
        .collect();
    let next = tempdir();
    let trace = launch_ok(&["--particles", "200", "--ticks", "3"], next.path());
    assert_eq!(trace.lines().count(), 1 + 4);
    assert_eq!(
        iceoryx2_files(&run_id),
        Vec::<PathBuf>::new(),
        "the next launch removed them"
    );
    for dir in node_dirs {
        assert!(!dir.exists(), "{} left", dir.display());
    }
}

#[test]
fn roles_reject_bad_input_with_exit_code_two() {
    for args in [
        &["agent", "--id", "9", "--run-id", "x1"][..],
        &["estimator", "--run-id", "a/b"],
        &["launch", "--agents", "65"],
        &["launch", "--pace", "realtime", "--time-scale", "0"],
        &["launch", "--sample-timeout-ms", "0"],
        &["estimator", "--run-id", "x2", "--sample-timeout-ms", "-5"],
        &["launch", "--sample-timeout-ms", "inf"],
    ] {
        let out = swarmloc(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
    }
}

/// Under `--pace realtime` a sample that misses its tick's deadline counts as missing:
/// at 10 µs per tick no agent can answer in time, and the run still completes.
#[test]
fn realtime_samples_that_miss_the_deadline_count_as_missing() {
    let d = tempdir();
    let trace = launch_ok(
        &[
            "--pace",
            "realtime",
            "--time-scale",
            "100000",
            "--ticks",
            "5",
            "--particles",
            "200",
        ],
        d.path(),
    );
    assert_eq!(trace.lines().count(), 1 + 6);
    assert!(read(&d.path().join("logs/estimator.log")).contains("by the deadline"));
    // The log holds what the filter used (and NaN controls for ticks the planner
    // skipped), so even this run replays exactly.
    swarmloc_ok(&["replay", &s(d.path())]);
}

/// A crashed estimator or planner under `--restart never`: the launcher stops the swarm, fails naming the
/// process and how it ended, and leaves a consistent run directory: no process and no
/// shared-memory file of the run, and a trace whose rows are the in-process trial's.
fn crash(role: &str) {
    let d = tempdir();
    let mut args = SLOW.to_vec();
    args.extend(["--restart", "never"]);
    let mut child = spawn_launch(&args, d.path());
    wait_for_rows(d.path(), 4, &mut child);
    let run_id = run_id_of(d.path());
    let pids = child_pids(d.path());
    let victim = read(&d.path().join("logs/pids.txt"))
        .lines()
        .find_map(|l| {
            l.strip_suffix(&format!(" {role}"))
                .map(|p| p.parse::<u32>().unwrap())
        })
        .unwrap_or_else(|| panic!("no {role} in pids.txt"));
    signal(victim, "-KILL");
    let out = child.wait_with_output().unwrap();
    assert!(
        !out.status.success(),
        "a launch that lost its {role} reports failure"
    );
    let err = stderr(&out);
    assert!(
        err.contains(&format!("the {role} process exited early")) && err.contains("SIGKILL"),
        "{err}"
    );
    for pid in &pids {
        assert!(!alive(*pid), "process {pid} outlived the launcher");
    }
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
    let trace = read(&d.path().join("trace.csv"));
    assert!(trace.ends_with('\n'));
    let rows = trace.lines().count();
    let r = tempdir();
    let ticks = (rows - 2).to_string();
    let solo = run_trace(
        &["--method", "proposed", "--particles", "500", "--ticks", &ticks],
        r.path(),
    );
    assert_eq!(trace, solo);
    // The input log is complete up to the same tick: the run directory replays.
    let rep = swarmloc_ok(&["replay", &s(d.path())]);
    assert!(String::from_utf8_lossy(&rep.stdout).contains("match"), "{rep:?}");
}

#[test]
fn a_crashed_planner_not_restarted_stops_the_swarm_and_leaves_a_consistent_run_directory() {
    crash("planner");
}

#[test]
fn a_crashed_estimator_not_restarted_stops_the_swarm_and_leaves_a_consistent_run_directory() {
    crash("estimator");
}

/// `--pin-roles 0` pins the estimator, the planner and every agent to CPU 0 (the
/// launcher stays free), and changes nothing in the results.
#[test]
fn pinned_roles_run_on_the_cpu_given_and_give_the_same_trace() {
    let cpus = |pid: u32| -> String {
        let status = read(Path::new(&format!("/proc/{pid}/status")));
        let line = status
            .lines()
            .find(|l| l.starts_with("Cpus_allowed_list:"))
            .unwrap();
        line.split_whitespace().nth(1).unwrap().to_string()
    };
    let d = tempdir();
    let mut child = spawn_launch(
        &["--pin-roles", "0", "--particles", "200", "--ticks", "3000"],
        d.path(),
    );
    wait_for_rows(d.path(), 5, &mut child);
    let pinned: Vec<String> = child_pids(d.path()).into_iter().map(cpus).collect();
    let launcher = cpus(child.id());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(pinned.iter().all(|c| c == "0"), "{pinned:?}");
    if std::thread::available_parallelism().map_or(1, |n| n.get()) > 1 {
        assert_ne!(launcher, "0", "the launcher is left to the scheduler");
    }
    let r = tempdir();
    let solo = run_trace(
        &["--method", "proposed", "--particles", "200", "--ticks", "3000"],
        r.path(),
    );
    assert_eq!(read(&d.path().join("trace.csv")), solo);
    // A CPU the process may not use is an input error before anything starts.
    assert_eq!(
        swarmloc(&["launch", "--pin-roles", "4096"]).status.code(),
        Some(2)
    );
}

/// A launch that fails before its swarm starts (here: the external agent never joins)
/// removes its iceoryx2 files and what it wrote to the output directory (the directory
/// itself when it created it, else only its own files), so the same command with the
/// same run id runs at once.
#[test]
fn a_launch_that_fails_before_the_start_removes_what_it_created() {
    let d = tempdir();
    let fresh = d.path().join("fresh");
    let existing = d.path().join("existing");
    std::fs::create_dir(&existing).unwrap();
    std::fs::write(existing.join("keep.txt"), "mine\n").unwrap();
    let run_id = format!("failed-{}", std::process::id());
    for out in [&fresh, &existing] {
        let o = s(out);
        let mut a = vec![
            "launch",
            "--out",
            &o,
            "--run-id",
            &run_id,
            "--external-agent",
            "2",
        ];
        a.extend(["--join-timeout-s", "1"]);
        a.extend_from_slice(&SMALL);
        let r = swarmloc(&a);
        assert_eq!(r.status.code(), Some(1), "{}", stderr(&r));
        assert!(stderr(&r).contains("not every process joined"), "{}", stderr(&r));
        assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
    }
    assert!(!fresh.exists(), "the failed launch left {}", fresh.display());
    let left: Vec<_> = std::fs::read_dir(&existing)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, ["keep.txt"]);
    // The corrected command: the same run id, every agent simulated.
    let o = s(&fresh);
    let mut a = vec!["launch", "--out", &o, "--run-id", &run_id];
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
}

/// A run id whose iceoryx2 files a live process holds is in use, and the error names
/// the process; once that process is dead, its files are leftovers: the next launch
/// removes them with a one-line note and runs.
#[test]
fn a_run_id_is_in_use_only_while_a_live_process_holds_it() {
    let (d, first_out) = (tempdir(), tempdir());
    let run_id = format!("leftover-{}", std::process::id());
    // A launcher waiting for its external agent holds the run's files.
    let mut first = launch_external(first_out.path(), &run_id, &SMALL);
    let start = Instant::now();
    while iceoryx2_files(&run_id).is_empty() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the first launcher created no files"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let o = s(d.path());
    let mut a = vec!["launch", "--out", &o, "--run-id", &run_id];
    a.extend_from_slice(&SMALL);
    let r = swarmloc(&a);
    assert_eq!(r.status.code(), Some(2), "{}", stderr(&r));
    let err = stderr(&r);
    // The holders are listed in node order: the launcher, and the roles it started.
    assert!(
        err.contains(&format!("run id {run_id} is in use by a live process: pid "))
            && err.contains(&format!("pid {} (node \"launcher\")", first.id())),
        "{err}"
    );
    // Killed, the launcher cleans nothing; its roles see it gone and exit.
    first.kill().unwrap();
    first.wait().unwrap();
    assert!(
        !iceoryx2_files(&run_id).is_empty(),
        "a killed launcher cleans nothing"
    );
    // Until its roles have noticed (within 2 s each), the run id is still in use.
    let start = Instant::now();
    let r = loop {
        let r = swarmloc(&a);
        if r.status.code() != Some(2) || start.elapsed() > Duration::from_secs(30) {
            break r;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(r.status.success(), "{}", stderr(&r));
    let err = stderr(&r);
    let notes: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("iceoryx2 files of a dead run"))
        .collect();
    assert_eq!(notes.len(), 1, "{err}");
    assert!(notes[0].contains(&format!("run id {run_id}: removed")), "{err}");
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
}

/// The integrator's case: the ground station's endpoint is an address this host does
/// not have (os error 99), so the launch fails before the swarm starts; it leaves no
/// iceoryx2 file and no output directory, and the corrected command runs at once.
#[cfg(feature = "remote")]
#[test]
fn a_launch_whose_listen_endpoint_fails_frees_its_run_id() {
    let d = tempdir();
    let out = d.path().join("ground");
    let o = s(&out);
    let run_id = format!("listen-{}", std::process::id());
    let mut a = vec!["launch", "--out", &o, "--run-id", &run_id];
    a.extend(["--remote-agent", "2", "--listen", "tcp/192.0.2.1:7447"]);
    a.extend_from_slice(&SMALL);
    let r = swarmloc(&a);
    assert_eq!(r.status.code(), Some(1), "{}", stderr(&r));
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
    assert!(!out.exists(), "the failed launch left {}", out.display());
    let mut a = vec!["launch", "--out", &o, "--run-id", &run_id];
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
}
