//! Long missions (issue 46): a command sized by its ticks, particles or agents either
//! refuses before any work (exit 2, one line naming what it needs and what is
//! available, nothing written) or runs within what its size check said it needs; none
//! aborts or dies on a signal. `run` streams its rows, so a long `run` runs with
//! bounded memory and says how long it will take.

use crate::util::*;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use swarmloc::resources::AVAILABLE_VAR;

const BIN: &str = env!("CARGO_BIN_EXE_swarmloc");

/// What a process may use beyond what its size check counts: the binary, its threads'
/// stacks, the allocator's arenas and the small buffers of any run (5–14 MB measured,
/// BENCHMARKS.md "Long missions").
const UNCOUNTED: u64 = 24 << 20;

/// No case here takes near this long; a process past it is stuck, not slow.
const STUCK: Duration = Duration::from_secs(900);

/// Waits for `child`, killing it (and failing) once it is [`STUCK`].
fn wait(mut child: Child, what: &str) -> ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().expect("the child can be waited for") {
            return s;
        }
        if start.elapsed() > STUCK {
            child.kill().ok();
            child.wait().ok();
            panic!("{what}: still running after {STUCK:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `swarmloc args` told that `avail` bytes are available, its data segment (heap and
/// anonymous mappings) limited to `data` bytes when given: its status and stderr.
fn limited(args: &[&str], avail: u64, data: Option<u64>) -> (ExitStatus, String) {
    let mut cmd = match data {
        Some(bytes) => {
            let mut c = Command::new("sh");
            c.arg("-c")
                .arg(r#"ulimit -d "$1" && shift && exec "$@""#)
                .arg("sh")
                .arg((bytes / 1024).to_string())
                .arg(BIN);
            c
        }
        None => Command::new(BIN),
    };
    let mut child = cmd
        .args(args)
        .env(AVAILABLE_VAR, avail.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the swarmloc binary starts");
    let stderr = child.stderr.take().expect("piped");
    let err = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let status = wait(child, &format!("{args:?}"));
    (status, err.join().expect("stderr is read"))
}

/// Asserts a refusal: exit 2, one line naming what is needed and what is available,
/// and `out` not created.
fn assert_refused(status: ExitStatus, err: &str, out: &Path, what: &str) {
    assert_eq!(status.code(), Some(2), "{what}: {status:?} {err}");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{what}: one line expected: {err}"
    );
    assert!(
        err.contains(" needs ") && err.contains(" bytes (") && err.contains("are available"),
        "{what}: {err}"
    );
    assert!(!out.exists(), "{what}: refused, yet {} exists", out.display());
}

/// The bytes `args` needs, as its refusal says when nothing is available.
fn needs(args: &[&str], out: &Path) -> u64 {
    let (status, err) = limited(args, 1, None);
    assert_refused(status, &err, out, &format!("{args:?} with 1 byte available"));
    let n = err
        .split(" needs ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok());
    n.unwrap_or_else(|| panic!("no byte count in {err}"))
}

/// For every command and each of the sizes a command's memory grows with (ticks,
/// particles, agents, runs), the machine sized around what the command needs: a byte
/// less is refused (exit 2, one line, nothing written); exactly that much runs to its
/// end, inside a data segment of that much and [`UNCOUNTED`] (an allocation beyond
/// would abort it), so the size check counts every buffer that grows.
#[test]
fn every_command_sized_around_the_memory_available_refuses_or_runs_within_it() {
    let d = tempdir();
    let dir = |name: &str| d.path().join(name).display().to_string();
    let (shard0, merged) = (dir("shard-0"), dir("merged"));
    let one = ["--particles", "1", "--agents", "1"];
    let cases: Vec<(&str, Vec<&str>)> = vec![
        // Particles: the filter and planner.
        (
            "run",
            vec![
                "run",
                "--method",
                "proposed",
                "--particles",
                "200000",
                "--agents",
                "1",
                "--ticks",
                "3",
            ],
        ),
        // Agents.
        (
            "run",
            vec![
                "run",
                "--method",
                "pf-only",
                "--particles",
                "6000",
                "--agents",
                "40",
                "--ticks",
                "2",
            ],
        ),
        // Ticks: `lookahead`'s move history (at motion noise 0, where it is largest).
        (
            "run",
            vec![
                "run",
                "--method",
                "lookahead",
                "--particles",
                "1",
                "--agents",
                "16",
                "--noise",
                "0",
                "--ticks",
                "40000",
            ],
        ),
        // Ticks and `--mcap`'s export.
        (
            "run",
            [
                &["run", "--method", "pf-only", "--mcap", "--ticks", "40000"][..],
                &one,
            ]
            .concat(),
        ),
        // Ticks: the errors per tick and the figures.
        (
            "montecarlo",
            [
                &[
                    "montecarlo",
                    "--methods",
                    "proposed",
                    "--trials",
                    "1",
                    "--noise",
                    "1",
                    "--ticks",
                    "150000",
                ][..],
                &one,
            ]
            .concat(),
        ),
        // Runs and ticks of a shard, then their merge (below).
        (
            "shard",
            [
                &[
                    "montecarlo",
                    "--methods",
                    "proposed,pf-only",
                    "--trials",
                    "2",
                    "--noise",
                    "1",
                    "--ticks",
                    "50000",
                    "--shard",
                    "0/1",
                ][..],
                &one,
            ]
            .concat(),
        ),
        ("merge", vec!["montecarlo", "merge"]),
        // Particles, in a swarm.
        (
            "launch",
            vec!["launch", "--particles", "100000", "--agents", "1", "--ticks", "2"],
        ),
    ];
    for (i, (name, args)) in cases.iter().enumerate() {
        let out = match *name {
            "shard" => shard0.clone(),
            "merge" => merged.clone(),
            _ => dir(&format!("out-{i}")),
        };
        let mut args = args.clone();
        if *name == "merge" {
            args.extend([out.as_str(), shard0.as_str()]);
        } else {
            args.extend(["--out", out.as_str()]);
        }
        let what = format!("{args:?}");
        let need = needs(&args, Path::new(&out));
        let (status, err) = limited(&args, need - 1, None);
        assert_refused(status, &err, Path::new(&out), &format!("{what}, a byte short"));
        assert!(err.contains(&format!("needs {need} bytes")), "{what}: {err}");
        let (status, err) = limited(&args, need, Some(need + UNCOUNTED));
        assert!(
            status.success(),
            "{what}: with the {need} bytes it needs available (and a data segment of \
             {} more) it ended {status:?}: {err}",
            UNCOUNTED
        );
    }
}

/// The long missions of the issue, as a user tried them: each is refused before any
/// work (exit 2, one line, no output directory) or runs with bounded memory; a scenario
/// file's ticks count as `--ticks` do.
#[test]
fn the_long_missions_of_the_issue_are_refused_or_run_with_bounded_memory() {
    let d = tempdir();
    let file = d.path().join("long.toml");
    std::fs::write(&file, scenario_with("ticks = 100", "ticks = 4000000000")).unwrap();
    let file = file.display().to_string();
    let cases: [&[&str]; 5] = [
        &["run", "--ticks", "4000000000"],
        &["run", "--ticks", "200000000", "--particles", "1", "--agents", "1"],
        &[
            "montecarlo",
            "--ticks",
            "4000000000",
            "--trials",
            "1",
            "--noise",
            "1",
        ],
        &["run", "--scenario", &file],
        &["montecarlo", "--scenario", &file, "--trials", "1", "--noise", "1"],
    ];
    for (i, args) in cases.iter().enumerate() {
        let out = d.path().join(format!("out-{i}"));
        let mut child = Command::new(BIN)
            .args(*args)
            .arg("--out")
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let what = format!("{args:?}");
        let trace = out.join("trace.csv");
        // Refused at once, or running: its rows come.
        let start = Instant::now();
        while child.try_wait().unwrap().is_none() && file_len(&trace) < 2 << 20 {
            assert!(
                start.elapsed() < STUCK,
                "{what}: neither refused nor writing rows"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        if let Some(status) = child.try_wait().unwrap() {
            let err = std::io::read_to_string(child.stderr.take().unwrap()).unwrap();
            assert_refused(status, &err, &out, &what);
            continue;
        }
        // Running: its memory stays where it is while the rows grow twentyfold (or for
        // 10 s, for the slow ones). Kept rows would grow it by ~300 bytes a row: by
        // ~40 MB for the rows of one agent (~150 bytes of trace.csv each).
        let before = rss_bytes(child.id());
        let rows_before = file_len(&trace);
        let start = Instant::now();
        while file_len(&trace) < 20 * rows_before && start.elapsed() < Duration::from_secs(10) {
            assert!(
                child.try_wait().unwrap().is_none(),
                "{what} ended while writing rows"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let after = rss_bytes(child.id());
        assert!(
            child.try_wait().unwrap().is_none(),
            "{what} ended while writing rows"
        );
        child.kill().unwrap();
        child.wait().unwrap();
        assert!(
            after < before + (16 << 20),
            "{what}: resident memory grew from {before} to {after} bytes while trace.csv grew \
             from {rows_before} to {} bytes",
            file_len(&trace)
        );
    }
}

/// A long run that fits says how long it will take: every 10 s (stderr not a
/// terminal), its ticks out of all, its rate and the time left.
#[test]
fn a_long_run_and_a_long_study_say_their_rate_and_time_left() {
    let d = tempdir();
    let run_out = d.path().join("run").display().to_string();
    let mc_out = d.path().join("mc").display().to_string();
    let cases: [(&[&str], &str); 2] = [
        (
            &[
                "run",
                "--ticks",
                "50000000",
                "--particles",
                "1",
                "--agents",
                "1",
                "--out",
                &run_out,
            ],
            "run: ",
        ),
        (
            &[
                "montecarlo",
                "--methods",
                "proposed",
                "--trials",
                "1",
                "--noise",
                "1",
                "--particles",
                "1",
                "--agents",
                "1",
                "--ticks",
                "5000000",
                "--out",
                &mc_out,
            ],
            "montecarlo: 0/1 runs, ",
        ),
    ];
    for (args, starts) in cases {
        let mut child = Command::new(BIN)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = std::io::BufRead::lines(std::io::BufReader::new(child.stderr.take().unwrap()));
        let line = lines
            .find_map(|l| l.ok().filter(|l| l.starts_with(starts)))
            .unwrap_or_else(|| panic!("{args:?}: no progress line"));
        child.kill().unwrap();
        child.wait().unwrap();
        let total = if starts.starts_with("run") {
            "/50000001 ticks, "
        } else {
            "/5000001 ticks, "
        };
        let rate: f64 = line
            .split(total)
            .nth(1)
            .and_then(|r| r.split(" ticks/s, ETA ").next())
            .and_then(|r| r.parse().ok())
            .unwrap_or_else(|| panic!("{args:?}: no ticks out of all and rate in {line:?}"));
        assert!(rate > 0.0, "{line}");
        let eta = line.split(", ETA ").nth(1).unwrap_or_default();
        assert!(
            [" s", " min ", " h ", " d "].iter().any(|u| eta.contains(u)),
            "{args:?}: no time left in {line:?}"
        );
    }
}

/// Work a random case may take in this (unoptimized) build: particles × agents ×
/// ticks of one method's trial (`lookahead` scores a move per particle: a tenth).
const CASE_WORK: f64 = 2e6;

/// One random case: `run` of one method (`command` 0-2) or a one-run `montecarlo`
/// (3-5), with 1 to 10⁵ ticks, particles and agents within [`CASE_WORK`].
fn random_case(command: usize, log_ticks: f64, particle_share: f64, agents: usize) -> Vec<String> {
    let method = ["proposed", "pf-only", "lookahead"][command % 3];
    let ticks = 10f64.powf(log_ticks).round().max(1.0);
    let work = if method == "lookahead" {
        CASE_WORK / 10.0
    } else {
        CASE_WORK
    };
    let max_particles = (work / ticks / agents as f64).clamp(1.0, 20_000.0);
    let particles = max_particles.powf(particle_share).round().max(1.0);
    let (particles, ticks) = (particles.to_string(), ticks.to_string());
    let agents = agents.to_string();
    let sizes = ["--particles", &particles, "--agents", &agents, "--ticks", &ticks];
    let args: Vec<&str> = if command < 3 {
        [&["run", "--method", method][..], &sizes].concat()
    } else {
        let trials = ["--methods", method, "--trials", "1", "--noise", "1"];
        [&["montecarlo"][..], &trials, &sizes].concat()
    };
    args.iter().map(|a| a.to_string()).collect()
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig {
        cases: 24,
        failure_persistence: None,
        ..proptest::prelude::ProptestConfig::default()
    })]
    /// Random sizes (ticks, particles, agents, method, `run` or `montecarlo`) and a
    /// machine of a random fraction of what the command needs: below its need it is
    /// refused (exit 2, one line, nothing written); at or above it runs to its end
    /// inside a data segment of what is available and [`UNCOUNTED`]. No case dies on a
    /// signal.
    #[test]
    fn random_sizes_around_the_memory_available_are_refused_or_run_within_it(
        command in 0usize..6,
        log_ticks in 0.0f64..5.0,
        particle_share in 0.0f64..1.0,
        agents in 1usize..=4,
        fraction in 0.5f64..1.5,
    ) {
        let d = tempdir();
        let out = d.path().join("out");
        let mut args = random_case(command, log_ticks, particle_share, agents);
        args.extend(["--out".to_string(), out.display().to_string()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let what = format!("{args:?}");
        let need = needs(&args, &out);
        let avail = ((need as f64 * fraction) as u64).max(1);
        let (status, err) = limited(&args, avail, Some(avail + UNCOUNTED));
        if avail < need {
            assert_refused(status, &err, &out, &format!("{what} with {avail} of its {need} bytes"));
        } else {
            assert!(
                status.success(),
                "{what}: with {avail} bytes available (it needs {need}) and a data segment of \
                 {UNCOUNTED} more it ended {status:?}: {err}"
            );
            assert!(out.join("summary.json").exists() || out.join("study.json").exists(), "{what}: no summary");
        }
    }
}

fn file_len(p: &Path) -> u64 {
    std::fs::metadata(p).map_or(0, |m| m.len())
}

/// The resident anonymous memory (heap and stacks) of process `pid` (Linux).
fn rss_bytes(pid: u32) -> u64 {
    let status = read(Path::new(&format!("/proc/{pid}/status")));
    let kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("RssAnon:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("RssAnon in /proc/PID/status");
    kb * 1024
}

/// `bench planner` keeps a case per tick and search of every trial: a mission too
/// long for the machine is refused before any work (exit 2, one line, nothing
/// written), and its need grows with the ticks.
#[test]
fn bench_planner_sizes_its_cases_and_refuses_what_does_not_fit() {
    let d = tempdir();
    let out = d.path().join("out");
    let o = out.display().to_string();
    let args = |ticks: &'static str| -> Vec<&str> {
        vec![
            "bench",
            "planner",
            "--agents",
            "2",
            "--trials",
            "2",
            "--ticks",
            ticks,
            "--out",
            o.as_str(),
        ]
    };
    let (status, err) = limited(&args("4000000000"), 1 << 34, None);
    assert_refused(status, &err, &out, "bench planner --ticks 4000000000");
    assert!(err.contains("the cases kept"), "{err}");
    let (short, long) = (needs(&args("100"), &out), needs(&args("1000"), &out));
    assert!(long > short, "{short} {long}");
}
