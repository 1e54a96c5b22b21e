//! Issue 5: launch records the input log that `swarmloc replay` reads; external agents
//! (`--external-agent`, the stdio shim) stand in for simulated ones.

use crate::util::*;
use std::path::Path;
use swarmloc::inputlog::{self, Record};

fn s(p: &Path) -> String {
    p.display().to_string()
}

const SMALL: [&str; 6] = ["--particles", "300", "--ticks", "20", "--seed", "8"];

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
