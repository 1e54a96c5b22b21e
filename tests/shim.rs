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
