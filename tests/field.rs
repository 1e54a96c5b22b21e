//! Issue 16: field scenarios (`[[agents.start]]`, `agents.start_cov`, `[target]`) in
//! every command, their bad values, and the check of an external agent's start.

use crate::util::*;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const SMALL: [&str; 6] = ["--particles", "200", "--ticks", "10", "--seed", "6"];

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn field_scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("common/scenarios/field.toml")
}

fn with(args: &[&str], extra: &[&str]) -> Vec<String> {
    args.iter().chain(extra).map(|a| a.to_string()).collect()
}

fn ok(args: &[String]) {
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    swarmloc_ok(&a);
}

#[test]
fn the_example_field_scenario_runs_launches_and_replays_alike() {
    let (r, l) = (tempdir(), tempdir());
    let sc = s(&field_scenario());
    ok(&with(
        &[
            "run",
            "--method",
            "proposed",
            "--scenario",
            &sc,
            "--out",
            &s(r.path()),
        ],
        &SMALL,
    ));
    ok(&with(
        &["launch", "--scenario", &sc, "--out", &s(l.path())],
        &SMALL,
    ));
    // launch = run byte for byte on a field scenario too.
    assert_eq!(
        read(&l.path().join("trace.csv")),
        read(&r.path().join("trace.csv"))
    );
    assert_eq!(
        read(&l.path().join("scenario.toml")),
        read(&r.path().join("scenario.toml"))
    );
    assert_eq!(
        std::fs::read(l.path().join("inputs.bin")).unwrap(),
        std::fs::read(r.path().join("inputs.bin")).unwrap()
    );
    swarmloc_ok(&["replay", &s(r.path())]);
    swarmloc_ok(&["replay", &s(l.path())]);
    // The fixed target is the run's target, and the written scenario keeps every
    // field option (it reruns the same trial).
    let summary: serde_json::Value = serde_json::from_str(&read(&r.path().join("summary.json"))).unwrap();
    assert_eq!(summary["true_target"], serde_json::json!([6.5, 11.0]));
    let written = read(&r.path().join("scenario.toml"));
    for key in ["start_cov", "[[agents.start]]", "[target]"] {
        assert!(written.contains(key), "{key} not in {written}");
    }
    // The agents start near their scenario starts (drawn from N(start, Σ0)), and the
    // estimate starts there.
    let trace = read(&r.path().join("trace.csv"));
    let row0: Vec<f64> = trace
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .skip(8)
        .map(|v| v.parse().unwrap())
        .collect();
    let starts = [(-10.0, -20.0), (-8.0, -20.0), (8.0, -20.0), (10.0, -20.0)];
    for (i, (x, y)) in starts.into_iter().enumerate() {
        let a = &row0[5 * i..5 * i + 5];
        // (the mixture mean Σ w μ of equal copies, up to rounding)
        assert!(
            (a[1] - x).hypot(a[2] - y) < 1e-9,
            "agent {i}'s estimate at tick 0: {a:?}"
        );
        assert!(
            (a[3] - x).hypot(a[4] - y) < 3.0,
            "agent {i} starts at ({}, {})",
            a[3],
            a[4]
        );
        assert!((a[3], a[4]) != (x, y), "agent {i}'s true start was not drawn");
    }
}

#[test]
fn montecarlo_honours_a_field_scenario() {
    let d = tempdir();
    let sc = s(&field_scenario());
    ok(&with(
        &[
            "montecarlo",
            "--scenario",
            &sc,
            "--trials",
            "2",
            "--noise",
            "1",
            "--out",
            &s(d.path()),
        ],
        &["--particles", "100", "--ticks", "5"],
    ));
    let written = read(&d.path().join("scenario.toml"));
    assert!(written.contains("[target]"), "{written}");
}

fn expect_input_error(scenario: &str, needle: &str) {
    let d = tempdir();
    let path = d.path().join("s.toml");
    std::fs::write(&path, scenario).unwrap();
    let out = swarmloc(&["run", "--scenario", &s(&path), "--out", &s(&d.path().join("out"))]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert_eq!(err.trim_end().lines().count(), 1, "one line expected: {err}");
    assert!(err.contains(needle), "{needle:?} not in {err:?}");
    assert!(!d.path().join("out").exists());
}

#[test]
fn bad_field_values_are_one_line_errors_naming_the_field() {
    let field = read(&field_scenario());
    expect_input_error(
        &field.replace("x_m = -10.0", "x_m = -30.0"),
        "`agents.start` must lie inside the region",
    );
    expect_input_error(
        &field.replace("count = 4", "count = 3"),
        "`agents.start` must list one start per agent",
    );
    expect_input_error(
        &field.replace("[0.0, 0.0, 0.00274]", "[0.0, 0.0, -0.00274]"),
        "`agents.start_cov` must be a finite, symmetric, positive-definite",
    );
    expect_input_error(
        &field.replace(
            "[[0.25, 0.0, 0.0], [0.0, 0.25, 0.0]",
            "[[0.25, 0.5, 0.0], [0.0, 0.25, 0.0]",
        ),
        "`agents.start_cov`",
    );
    expect_input_error(
        &field.replace("y_m = 11.0", "y_m = 21.0"),
        "`target` must lie inside the region",
    );
    // An override that no longer matches the starts.
    let d = tempdir();
    let out = swarmloc(&[
        "run",
        "--scenario",
        &s(&field_scenario()),
        "--agents",
        "5",
        "--out",
        &s(d.path()),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("`agents.start`"), "{}", stderr(&out));
}

/// Launches the example field scenario with agent 2 external, spoken for by a stdio
/// shim that reports `pose` as its true pose every tick (none if `None`); returns the
/// launcher's output.
fn launch_with_external_agent2_at(dir: &Path, run_id: &str, pose: Option<[f64; 3]>) -> std::process::Output {
    let sc = s(&field_scenario());
    let small: Vec<&str> = ["--scenario", sc.as_str()].into_iter().chain(SMALL).collect();
    let launcher = launch_external(dir, run_id, &small);
    let mut shim = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(["agent", "--id", "2", "--shim", "stdio", "--run-id", run_id])
        .args(&small)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut to_shim = shim.stdin.take().unwrap();
    let pose = pose.map_or(String::new(), |[x, y, psi]| {
        format!(",\"true_pose\":[{x},{y},{psi}]")
    });
    for req in BufReader::new(shim.stdout.take().unwrap()).lines() {
        let req: serde_json::Value = serde_json::from_str(&req.unwrap()).unwrap();
        let answer = match req["tick"].as_u64().unwrap() {
            0 => format!("{{\"tick\":0{pose}}}"),
            t => format!("{{\"tick\":{t},\"bank_rad\":0,\"snr\":5{pose}}}"),
        };
        if writeln!(to_shim, "{answer}").is_err() {
            break;
        }
    }
    drop(to_shim);
    shim.wait().unwrap();
    launcher.wait_with_output().unwrap()
}

#[test]
fn an_external_agent_starting_beyond_its_prior_fails_the_launch_naming_it() {
    let d = tempdir();
    // Agent 2 starts at (8, -20) ± 0.5 m: it says it is 5 m away.
    let out = launch_with_external_agent2_at(
        d.path(),
        &format!("field-far-{}", std::process::id()),
        Some([13.0, -20.0, 1.8]),
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    let last = err.trim_end().lines().last().unwrap_or("");
    assert!(
        last.contains("agent 2 reported its start") && last.contains("beyond the prior"),
        "{err}"
    );
}

#[test]
fn an_external_agent_starting_within_its_prior_is_accepted() {
    let d = tempdir();
    // 0.3 m and 0.02 rad from its start: well within Σ0.
    let out = launch_with_external_agent2_at(
        d.path(),
        &format!("field-near-{}", std::process::id()),
        Some([8.3, -20.0, 1.82]),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(read(&d.path().join("trace.csv")).lines().count(), 12);
}

#[test]
fn an_external_agent_that_reports_no_pose_is_not_checked() {
    let d = tempdir();
    let out = launch_with_external_agent2_at(d.path(), &format!("field-nopose-{}", std::process::id()), None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(read(&d.path().join("trace.csv")).lines().count(), 12);
}
