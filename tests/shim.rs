//! Issue 5: launch records the input log that `swarmloc replay` reads; external agents
//! (`--external-agent`, the stdio shim) stand in for simulated ones.

use crate::util::*;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use swarmloc::record::inputlog::{self, Record};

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
            // Long enough for the started processes to join on a loaded machine: only
            // the external agent is to be missing.
            "--join-timeout-s",
            "3",
        ],
    );
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    // What the external process must open, printed before the wait.
    let printed = String::from_utf8_lossy(&out.stdout).into_owned();
    for want in [
        format!("external agent 1: join run {run_id}"),
        format!("config.global.prefix = \"swl_{run_id}_\""),
        "config.global.root-path = \"/dev/shm/iceoryx2/\"".to_string(),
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
    // The swarm never started: what the launch wrote (logs, the trace's header) is gone.
    let written: Vec<_> = std::fs::read_dir(d.path()).unwrap().flatten().collect();
    assert!(written.is_empty(), "{written:?}");
}

#[test]
fn an_external_agent_index_outside_the_swarm_is_an_input_error() {
    let d = tempdir();
    let out = launch_small(d.path(), &["--external-agent", "9"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("`--external-agent` must be < 4 agents, got 9"));
}

#[test]
fn a_stdio_shim_answering_with_the_recording_reproduces_the_trace_byte_for_byte() {
    let (sim, shimmed) = (tempdir(), tempdir());
    let (samples, poses) = simulated_agent2(sim.path());

    let run_id = format!("shim-stdio-{}", std::process::id());
    let launcher = launch_external(shimmed.path(), &run_id, &SMALL);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_swarmloc"));
    cmd.args(["agent", "--id", "2", "--shim", "stdio", "--run-id", &run_id])
        .args(SMALL);
    let (asked, shim_out) = drive_stdio_shim(cmd, |t, req, to_shim| {
        if let Some((u, _)) = samples.get(&t) {
            assert_eq!(req["bank_rad"].as_f64().unwrap().to_string(), *u, "tick {t}");
        }
        // A malformed line first: rejected, not sent.
        if t == 5 {
            writeln!(to_shim, "{{\"tick\":5,\"bank_rad\":\"fast\"}}").unwrap();
        }
        writeln!(to_shim, "{}", recorded_answer(t, &samples, &poses)).unwrap();
    });
    let shim_err = stderr(&shim_out);
    assert!(shim_out.status.success(), "{shim_err}");
    assert!(
        shim_err.contains("agent-2: rejected a driver line:"),
        "{shim_err}"
    );
    assert_eq!(asked, (0..=20).collect::<Vec<u32>>());
    let out = launcher.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_same_trace_and_replays(shimmed.path(), sim.path());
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
