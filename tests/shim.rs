//! Issue 5: launch records the input log that `swarmloc replay` reads; external agents
//! (`--external-agent`, the stdio shim) stand in for simulated ones.

use crate::util::*;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use swarmloc::record::inputlog::{self, Record};

fn s(p: &Path) -> String {
    p.display().to_string()
}

pub(crate) const SMALL: [&str; 6] = ["--particles", "300", "--ticks", "20", "--seed", "8"];

fn launch_small(dir: &Path, extra: &[&str]) -> std::process::Output {
    let d = s(dir);
    let mut a = vec!["launch", "--out", &d];
    a.extend_from_slice(&SMALL);
    a.extend_from_slice(extra);
    swarmloc(&a)
}

#[test]
fn a_launch_run_records_the_input_log_that_replay_matches() {
    let (l, r) = (tempdir(), tempdir());
    let out = launch_small(l.path(), &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let replayed = swarmloc_ok(&["replay", &s(l.path())]);
    let text = String::from_utf8(replayed.stdout).unwrap();
    assert!(
        text.contains("proposed: 20 ticks replayed; every control and estimate matches"),
        "{text}"
    );
    // Simulated agents apply exactly their command: the log is the in-process one.
    let d = s(r.path());
    let mut a = vec!["run", "--method", "proposed", "--out", &d];
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    assert_eq!(
        read(&l.path().join("inputs.csv")),
        read(&r.path().join("inputs.csv"))
    );
    assert_eq!(
        std::fs::read(l.path().join("inputs.bin")).unwrap(),
        std::fs::read(r.path().join("inputs.bin")).unwrap()
    );

    // One SNR changed: the replay names the first tick that differs.
    let mut records = inputlog::read(l.path()).unwrap();
    for r in &mut records {
        if let Record::Tick(t) = r
            && t.tick == 11
        {
            t.samples[0].snr += 2.0;
        }
    }
    std::fs::write(l.path().join(inputlog::BIN_NAME), inputlog::encode_all(&records)).unwrap();
    let out = swarmloc(&["replay", &s(l.path())]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("proposed: first difference at tick 11:"), "{text}");
}

#[test]
fn an_external_agent_that_never_joins_fails_the_launch_naming_it() {
    let d = tempdir();
    let run_id = format!("shim-nojoin-{}", std::process::id());
    let out = launch_small(
        d.path(),
        &[
            "--external-agent",
            "1",
            "--run-id",
            &run_id,
            "--join-timeout-s",
            "0.3",
        ],
    );
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    // What the external process must open, printed before the wait.
    let printed = String::from_utf8_lossy(&out.stdout).into_owned();
    for want in [
        format!("external agent 1: join run {run_id}"),
        format!("config.global.prefix = \"swl_{run_id}_\""),
        format!("swarmloc/{run_id}/control: pub-sub swarmloc::Control (536 B)"),
        format!("swarmloc/{run_id}/agent/1/sample: pub-sub swarmloc::AgentSample (40 B)"),
        format!("swarmloc/{run_id}/agent/1/truth: pub-sub swarmloc::Truth (48 B)"),
        format!("swarmloc/{run_id}/ready: event id 3"),
    ] {
        assert!(printed.contains(&want), "no {want:?} in\n{printed}");
    }
    let err = stderr(&out);
    assert!(
        err.contains(&format!(
            "missing: external agent 1 (no ready event 3 on swarmloc/{run_id}/ready)"
        )),
        "{err}"
    );
    let prefix = format!("swl_{run_id}_");
    let left: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    // The simulated agents were started, the external one was not.
    let pids = read(&d.path().join("logs/pids.txt"));
    assert!(pids.contains("agent-0") && pids.contains("agent-2") && !pids.contains("agent-1"));
}

#[test]
fn an_external_agent_index_outside_the_swarm_is_an_input_error() {
    let d = tempdir();
    let out = launch_small(d.path(), &["--external-agent", "9"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("`--external-agent` must be < 4 agents, got 9"));
}

/// Agent 2's recorded samples (tick → (bank_rad, snr)) and true positions (tick → x, y)
/// of an all-simulated run.
/// Per tick, two numbers as recorded (text, so they pass through unchanged).
pub(crate) type ByTick = BTreeMap<u32, (String, String)>;

/// Runs the all-simulated trial of [`SMALL`] into `dir` and returns agent 2's
/// recording ([`agent2_recording`]).
pub(crate) fn simulated_agent2(dir: &Path) -> (ByTick, ByTick) {
    let d = s(dir);
    let mut a = vec!["run", "--method", "proposed", "--out", &d];
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    agent2_recording(dir)
}

fn agent2_recording(dir: &Path) -> (ByTick, ByTick) {
    let mut samples = BTreeMap::new();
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
pub(crate) fn recorded_answer(t: u32, samples: &ByTick, poses: &ByTick) -> String {
    let (x, y) = &poses[&t];
    match samples.get(&t) {
        None => format!("{{\"tick\":{t},\"true_pose\":[{x},{y},0]}}"),
        Some((u, z)) => format!("{{\"tick\":{t},\"bank_rad\":{u},\"snr\":{z},\"true_pose\":[{x},{y},0]}}"),
    }
}

#[test]
fn a_stdio_shim_answering_with_the_recording_reproduces_the_trace_byte_for_byte() {
    let (sim, shimmed) = (tempdir(), tempdir());
    let (samples, poses) = simulated_agent2(sim.path());

    let run_id = format!("shim-stdio-{}", std::process::id());
    let launcher = launch_external(shimmed.path(), &run_id, &SMALL);
    let mut shim = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(["agent", "--id", "2", "--shim", "stdio", "--run-id", &run_id])
        .args(SMALL)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut to_shim = shim.stdin.take().unwrap();
    let from_shim = BufReader::new(shim.stdout.take().unwrap());
    let mut asked = Vec::new();
    for req in from_shim.lines() {
        let req: serde_json::Value = serde_json::from_str(&req.unwrap()).unwrap();
        let t = req["tick"].as_u64().unwrap() as u32;
        asked.push(t);
        if let Some((u, _)) = samples.get(&t) {
            assert_eq!(req["bank_rad"].as_f64().unwrap().to_string(), *u, "tick {t}");
        }
        let answer = recorded_answer(t, &samples, &poses);
        // A malformed line first: rejected, not sent.
        if t == 5 {
            writeln!(to_shim, "{{\"tick\":5,\"bank_rad\":\"fast\"}}").unwrap();
        }
        writeln!(to_shim, "{answer}").unwrap();
    }
    let shim_out = shim.wait_with_output().unwrap();
    let shim_err = String::from_utf8_lossy(&shim_out.stderr).into_owned();
    assert!(shim_out.status.success(), "{shim_err}");
    assert!(
        shim_err.contains("agent-2: rejected a driver line:"),
        "{shim_err}"
    );
    assert_eq!(asked, (0..=20).collect::<Vec<u32>>());
    let out = launcher.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        read(&shimmed.path().join("trace.csv")),
        read(&sim.path().join("trace.csv"))
    );
    swarmloc_ok(&["replay", &s(shimmed.path())]);
}

#[test]
fn without_true_poses_the_recorder_writes_nan_for_the_shimmed_agents_position() {
    let (sim, shimmed) = (tempdir(), tempdir());
    let (samples, _) = simulated_agent2(sim.path());
    let run_id = format!("shim-nopose-{}", std::process::id());
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args([
            "launch",
            "--out",
            &s(shimmed.path()),
            "--external-agent",
            "2",
            "--run-id",
            &run_id,
        ])
        .args(SMALL)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut printed = BufReader::new(launcher.stdout.take().unwrap());
    let mut line = String::new();
    while !line.contains("docs/wire.md") {
        line.clear();
        assert!(printed.read_line(&mut line).unwrap() > 0);
    }
    let mut shim = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(["agent", "--id", "2", "--shim", "stdio", "--run-id", &run_id])
        .args(SMALL)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut to_shim = shim.stdin.take().unwrap();
    for req in BufReader::new(shim.stdout.take().unwrap()).lines() {
        let req: serde_json::Value = serde_json::from_str(&req.unwrap()).unwrap();
        let t = req["tick"].as_u64().unwrap() as u32;
        match samples.get(&t) {
            None => writeln!(to_shim, "{{\"tick\":{t}}}"),
            Some((u, z)) => writeln!(to_shim, "{{\"tick\":{t},\"bank_rad\":{u},\"snr\":{z}}}"),
        }
        .unwrap();
    }
    assert!(shim.wait().unwrap().success());
    let out = launcher.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let trace = read(&shimmed.path().join("trace.csv"));
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    let x = header.iter().position(|h| *h == "true_x_2").unwrap();
    let err = header.iter().position(|h| *h == "agent_err_m").unwrap();
    for l in trace.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        // The agent error is then the mean over the agents whose truth is known.
        assert_eq!(f[x], "NaN", "{l}");
        assert!(f[err].parse::<f64>().unwrap().is_finite(), "{l}");
    }
    // The estimates do not depend on the truth: they match the simulated run.
    swarmloc_ok(&["replay", &s(shimmed.path())]);
}
