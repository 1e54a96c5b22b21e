//! `swarmloc replay`: recorded inputs re-run in one process must reproduce the run.

use crate::util::*;
use swarmloc::record::inputlog::{self, Record};

fn recorded_run(dir: &std::path::Path) {
    swarmloc_ok(&[
        "run",
        "--seed",
        "5",
        "--particles",
        "400",
        "--ticks",
        "40",
        "--out",
        &dir.display().to_string(),
    ]);
}

#[test]
fn replay_of_a_recorded_run_matches_every_control_and_estimate() {
    let d = tempdir();
    recorded_run(d.path());
    let out = swarmloc_ok(&["replay", &d.path().display().to_string()]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("proposed: 40 ticks replayed; every control and estimate matches"),
        "{text}"
    );
    assert!(
        text.contains("pf-only: 40 ticks replayed; every control and estimate matches"),
        "{text}"
    );
    // The CSV form holds the same samples as the binary one.
    let csv = read(&d.path().join("inputs.csv"));
    assert_eq!(csv.lines().filter(|l| l.contains(",sample,")).count(), 2 * 40 * 4);
}

#[test]
fn replay_of_a_lookahead_run_matches_every_control_and_estimate() {
    let d = tempdir();
    swarmloc_ok(&[
        "run",
        "--method",
        "lookahead",
        "--seed",
        "5",
        "--particles",
        "400",
        "--ticks",
        "40",
        "--noise",
        "0",
        "--out",
        &d.path().display().to_string(),
    ]);
    let out = swarmloc_ok(&["replay", &d.path().display().to_string()]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("lookahead: 40 ticks replayed; every control and estimate matches"),
        "{text}"
    );
}

#[test]
fn replay_of_an_edited_log_reports_the_first_tick_that_differs() {
    let d = tempdir();
    recorded_run(d.path());
    let mut records = inputlog::read(d.path()).unwrap();
    for r in &mut records {
        if let Record::Tick(t) = r
            && t.tick == 17
            && t.method == swarmloc_common::Method::Proposed
        {
            t.samples[1].snr += 3.0;
        }
    }
    std::fs::write(d.path().join(inputlog::BIN_NAME), inputlog::encode_all(&records)).unwrap();
    let out = swarmloc(&["replay", &d.path().display().to_string()]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("proposed: first difference at tick 17:"), "{text}");
    assert!(
        text.contains("pf-only: 40 ticks replayed; every control and estimate matches"),
        "{text}"
    );
}

#[test]
fn one_agent_can_be_fed_from_a_shim_csv() {
    let d = tempdir();
    swarmloc_ok(&[
        "run",
        "--method",
        "proposed",
        "--seed",
        "6",
        "--particles",
        "300",
        "--ticks",
        "25",
        "--out",
        &d.path().display().to_string(),
    ]);
    // Agent 2's own recorded samples, as a shim CSV: a full match.
    let mut shim = String::from("tick,bank_rad,snr\n");
    for l in read(&d.path().join("inputs.csv"))
        .lines()
        .filter(|l| l.contains(",sample,2,"))
    {
        let f: Vec<&str> = l.split(',').collect();
        shim.push_str(&format!("{},{},{}\n", f[1], f[4], f[5]));
    }
    let path = d.path().join("shim.csv");
    std::fs::write(&path, &shim).unwrap();
    let (dir, file) = (d.path().display().to_string(), path.display().to_string());
    swarmloc_ok(&["replay", &dir, "--from-shim", "2", &file]);
    // Change the SNR of tick 9: the replay differs from there.
    let edited: String = shim
        .lines()
        .map(|l| {
            if l.starts_with("9,") {
                format!("{},7.5\n", &l[..l.rfind(',').unwrap()])
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    std::fs::write(&path, edited).unwrap();
    let out = swarmloc(&["replay", &dir, "--from-shim", "2", &file]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stdout).contains("first difference at tick 9:"));
}

#[test]
fn a_corrupted_log_is_an_input_error() {
    let d = tempdir();
    recorded_run(d.path());
    let p = d.path().join(inputlog::BIN_NAME);
    let mut bytes = std::fs::read(&p).unwrap();
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&p, bytes).unwrap();
    let out = swarmloc(&["replay", &d.path().display().to_string()]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("inputs.bin") && err.trim_end().lines().count() == 1,
        "{err}"
    );
}
