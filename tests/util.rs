//! Helpers shared by the integration tests.

use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};

/// Runs the `swarmloc` binary with `args`.
pub fn swarmloc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(args)
        .output()
        .expect("the swarmloc binary starts")
}

/// Runs `swarmloc` and insists on success.
pub fn swarmloc_ok(args: &[&str]) -> Output {
    let out = swarmloc(args);
    assert!(
        out.status.success(),
        "swarmloc {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    out
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("a temporary directory")
}

/// The embedded default scenario with one textual replacement.
pub fn scenario_with(from: &str, to: &str) -> String {
    let text = swarmloc_common::scenario::DEFAULT_SCENARIO_TOML;
    assert!(text.contains(from), "the default scenario has no {from:?}");
    text.replace(from, to)
}

/// Launches with agent 2 external (`extra`: more launch options); returns the launcher
/// once it has printed what the external agent must open, and keeps draining its
/// stdout so it never blocks on a full pipe.
pub fn launch_external(dir: &Path, run_id: &str, extra: &[&str]) -> Child {
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(["launch", "--out"])
        .arg(dir)
        .args(["--external-agent", "2", "--run-id", run_id])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut printed = std::io::BufReader::new(launcher.stdout.take().unwrap());
    let mut line = String::new();
    while !line.contains("docs/wire.md") {
        line.clear();
        assert!(
            printed.read_line(&mut line).unwrap() > 0,
            "the launcher printed no instructions"
        );
    }
    std::thread::spawn(move || std::io::copy(&mut printed, &mut std::io::sink()));
    launcher
}

/// Checks that every axis of an SVG figure written by plotters has distinct tick
/// labels. An axis's labels are drawn one after another: a run of consecutive
/// `<text>` elements anchored at the end with one `x` (a y axis) or centred with one
/// `y` (an x axis). Captions and legends are runs of one and are left alone.
pub fn assert_axis_labels_distinct(svg: &str, what: &str) {
    let attr = |tag: &str, name: &str| -> String {
        tag.split(&format!(" {name}=\""))
            .nth(1)
            .and_then(|r| r.split('"').next())
            .unwrap_or("")
            .to_string()
    };
    // (anchor, x, y, text) of every text element, in document order.
    let texts: Vec<(String, String, String, String)> = svg
        .split("<text")
        .skip(1)
        .map(|t| {
            let (tag, rest) = t.split_once('>').unwrap_or((t, ""));
            let body = rest.split("</text>").next().unwrap_or("").trim().to_string();
            (attr(tag, "text-anchor"), attr(tag, "x"), attr(tag, "y"), body)
        })
        .collect();
    let key = |t: &(String, String, String, String)| match t.0.as_str() {
        "end" => Some(("y", t.1.clone())),
        "middle" => Some(("x", t.2.clone())),
        _ => None,
    };
    let mut axes = 0;
    let mut i = 0;
    while i < texts.len() {
        let Some(k) = key(&texts[i]) else {
            i += 1;
            continue;
        };
        let mut j = i + 1;
        while j < texts.len() && key(&texts[j]).as_ref() == Some(&k) {
            j += 1;
        }
        if j - i > 1 {
            axes += 1;
            let labels: Vec<&str> = texts[i..j].iter().map(|t| t.3.as_str()).collect();
            let mut unique = labels.clone();
            unique.sort_unstable();
            unique.dedup();
            assert_eq!(
                unique.len(),
                labels.len(),
                "{what}: a {} axis repeats a label: {labels:?}",
                k.0
            );
        }
        i = j;
    }
    assert!(axes >= 2, "{what}: found {axes} axes");
}

/// Waits for `launcher`, then for `agent`, an external agent of its swarm that the
/// launcher's STOP ends. An agent still running 30 s after the launcher ended (one that
/// failed before its STOP) is killed, so such a failure fails the test, naming the
/// launcher's error, rather than hanging the suite. Returns (agent, launcher) outputs.
pub fn wait_launcher_then_agent(launcher: Child, mut agent: Child) -> (Output, Output) {
    let launched = launcher.wait_with_output().unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while agent.try_wait().unwrap().is_none() {
        if std::time::Instant::now() > deadline {
            let _ = agent.kill();
            let agent_out = agent.wait_with_output().unwrap();
            panic!(
                "the external agent did not exit after the launcher ended ({}): {}\nagent: {}",
                launched.status,
                stderr(&launched),
                stderr(&agent_out)
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    (agent.wait_with_output().unwrap(), launched)
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> String {
    p.display().to_string()
}

/// The small trial the shim tests fly: 300 particles, 20 ticks, seed 8.
pub const SMALL: [&str; 6] = ["--particles", "300", "--ticks", "20", "--seed", "8"];

/// Per tick, two numbers as recorded (text, so they pass through unchanged).
pub type ByTick = std::collections::BTreeMap<u32, (String, String)>;

/// Runs the all-simulated trial of [`SMALL`] into `dir` and returns agent 2's recorded
/// samples (tick → (bank_rad, snr)) and true positions (tick → (x, y)).
pub fn simulated_agent2(dir: &Path) -> (ByTick, ByTick) {
    let d = s(dir);
    let mut a = vec!["run", "--method", "proposed", "--out", &d];
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    let mut samples = ByTick::new();
    for l in read(&dir.join("inputs.csv"))
        .lines()
        .filter(|l| l.contains(",sample,2,"))
    {
        let f: Vec<&str> = l.split(',').collect();
        samples.insert(f[1].parse().unwrap(), (f[4].to_string(), f[5].to_string()));
    }
    let trace = read(&dir.join("trace.csv"));
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (x, y) = (col("true_x_2"), col("true_y_2"));
    let poses = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), (f[x].to_string(), f[y].to_string()))
        })
        .collect();
    (samples, poses)
}

/// The stdio driver's answer for tick t from agent 2's recording (ψ is not recorded:
/// 0, the recorder uses x and y only).
pub fn recorded_answer(t: u32, samples: &ByTick, poses: &ByTick) -> String {
    let (x, y) = &poses[&t];
    match samples.get(&t) {
        None => format!("{{\"tick\":{t},\"true_pose\":[{x},{y},0]}}"),
        Some((u, z)) => format!("{{\"tick\":{t},\"bank_rad\":{u},\"snr\":{z},\"true_pose\":[{x},{y},0]}}"),
    }
}

/// Agent 2's recording as the Python shims' replay file (`tick,bank_rad,snr,true_x,
/// true_y,true_psi`), written into `dir`: the recorded text unchanged (Python's
/// float() of Rust's shortest round-trip text is the recorded double, bit for bit);
/// ψ is not recorded: 0.
pub fn replay_csv(dir: &Path, samples: &ByTick, poses: &ByTick) -> std::path::PathBuf {
    use std::fmt::Write;
    let mut csv = String::from("tick,bank_rad,snr,true_x,true_y,true_psi\n");
    for (t, (x, y)) in poses {
        match samples.get(t) {
            None => writeln!(csv, "{t},,,{x},{y},0"),
            Some((u, z)) => writeln!(csv, "{t},{u},{z},{x},{y},0"),
        }
        .unwrap();
    }
    let path = dir.join("agent2.csv");
    std::fs::write(&path, csv).unwrap();
    path
}

/// Drives a stdio shim started by `cmd` (its stdin, stdout and stderr piped here):
/// for each request line, `answer(tick, request, stdin)` writes what the driver says.
/// Returns the ticks asked, in order, and the shim's output once it ended.
pub fn drive_stdio_shim(
    mut cmd: Command,
    mut answer: impl FnMut(u32, &serde_json::Value, &mut std::process::ChildStdin),
) -> (Vec<u32>, Output) {
    let mut shim = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the shim starts");
    let mut to_shim = shim.stdin.take().unwrap();
    let from_shim = std::io::BufReader::new(shim.stdout.take().unwrap());
    let mut asked = Vec::new();
    for req in from_shim.lines() {
        let req: serde_json::Value = serde_json::from_str(&req.unwrap()).unwrap();
        let t = req["tick"].as_u64().unwrap() as u32;
        asked.push(t);
        answer(t, &req, &mut to_shim);
    }
    drop(to_shim);
    (asked, shim.wait_with_output().unwrap())
}

/// The run in `shimmed` recorded the trace of the all-simulated run in `sim` byte for
/// byte, and `swarmloc replay` matches its input log.
pub fn assert_same_trace_and_replays(shimmed: &Path, sim: &Path) {
    assert!(
        read(&shimmed.join("trace.csv")) == read(&sim.join("trace.csv")),
        "the trace in {} differs from the simulated agent's",
        shimmed.display()
    );
    swarmloc_ok(&["replay", &s(shimmed)]);
}

/// Waits for `child` at most `limit` (a guard against a hang, not a timing
/// assertion); a child still running then is killed and the test fails, quoting its
/// stderr.
pub fn wait_at_most(mut child: Child, limit: std::time::Duration, what: &str) -> Output {
    let start = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!("{what} still ran after {limit:?}:\n{}", stderr(&out));
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    child.wait_with_output().unwrap()
}

/// A node of its own in run `run_id`, named `name`, as an observer (a probe, a
/// monitor) makes one: the run's iceoryx2 configuration, nothing else.
pub fn observer_node(
    run_id: &str,
    name: &str,
) -> Result<iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>, String> {
    use iceoryx2::prelude::*;
    let config = swarmloc::runtime::ipc::run_config(run_id).map_err(|e| format!("{e:#}"))?;
    NodeBuilder::new()
        .name(&NodeName::new(name).map_err(|e| format!("{e:?}"))?)
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| format!("{e:?}"))
}

/// A launch of [`SMALL`] with agent 2 external (`launch_external`), for this test
/// process to play (`faults::be_agent2`), beside the all-simulated run it must equal.
pub struct Agent2Run {
    pub sim: tempfile::TempDir,
    pub dir: tempfile::TempDir,
    pub samples: ByTick,
    pub poses: ByTick,
    pub run_id: String,
    /// The launcher, until [`Self::assert_unchanged`] waits for it.
    pub launcher: Option<Child>,
}

impl Agent2Run {
    /// The all-simulated run, then the launch (run id `<name>-<pid>`).
    pub fn start(name: &str) -> Self {
        let (sim, dir) = (tempdir(), tempdir());
        let (samples, poses) = simulated_agent2(sim.path());
        let run_id = format!("{name}-{}", std::process::id());
        let launcher = launch_external(dir.path(), &run_id, &SMALL);
        Self {
            sim,
            dir,
            samples,
            poses,
            run_id,
            launcher: Some(launcher),
        }
    }

    /// Waits for the launcher (agent 2's ports released before) and checks that the
    /// run changed nothing: it succeeded, its `trace.csv` is the all-simulated run's
    /// byte for byte, and no iceoryx2 file of it is left. Its stderr.
    pub fn assert_unchanged(&mut self) -> String {
        let launcher = self.launcher.take().expect("the launcher is waited for once");
        let out = wait_at_most(launcher, std::time::Duration::from_secs(120), "the launcher");
        let err = stderr(&out);
        assert!(out.status.success(), "{err}");
        assert_eq!(
            read(&self.dir.path().join("trace.csv")),
            read(&self.sim.path().join("trace.csv"))
        );
        assert!(crate::launch::iceoryx2_files(&self.run_id).is_empty());
        err
    }
}

/// The small study the shard and Slurm tests split, as options after `--trials`: two
/// levels, every method, 60 particles, 20 ticks.
pub const SMALL_STUDY: [&str; 8] = [
    "--noise",
    "0,2",
    "--particles",
    "60",
    "--ticks",
    "20",
    "--methods",
    "pf-only,proposed,lookahead",
];

/// Its trial count: 7, so that 7 shards hold one trial each.
pub const SMALL_STUDY_TRIALS: &str = "7";

/// `montecarlo --trials TRIALS`, `options`, then `extra`: the arguments of a study.
pub fn study_args(trials: &str, options: &[&str], extra: &[&str]) -> Vec<String> {
    ["montecarlo", "--trials", trials]
        .iter()
        .chain(options)
        .chain(extra)
        .map(|a| a.to_string())
        .collect()
}

/// Runs `swarmloc` with `args` and `--out OUT`, and insists on success.
pub fn study_into(args: &[String], out: &Path) -> Output {
    let mut a: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = s(out);
    a.extend_from_slice(&["--out", &out]);
    swarmloc_ok(&a)
}

/// `study.json` without what describes the machines and times rather than the study:
/// the wall time, the threads and cores (a merge's are its first shard's) and the
/// merge's `shards` section.
fn study_json_without_times(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_str(&read(&dir.join("study.json"))).unwrap();
    let o = v.as_object_mut().unwrap();
    for k in ["wall_s", "jobs", "cores", "shards"] {
        o.remove(k);
    }
    v
}

/// Every file of study `a` is in study `b` with the same bytes, and no other;
/// `study.json` equal but for its times.
pub fn assert_same_study(a: &Path, b: &Path) {
    let names = |d: &Path| {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        names(a),
        names(b),
        "{} and {} hold other files",
        a.display(),
        b.display()
    );
    for n in names(a) {
        if n == "study.json" {
            assert_eq!(study_json_without_times(a), study_json_without_times(b));
        } else {
            let (x, y) = (
                std::fs::read(a.join(&n)).unwrap(),
                std::fs::read(b.join(&n)).unwrap(),
            );
            assert!(x == y, "{n} differs between {} and {}", a.display(), b.display());
        }
    }
}
