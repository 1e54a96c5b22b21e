//! Bad input: a one-line error naming what is wrong, exit code 2.

use crate::util::*;

fn expect_input_error(args: &[&str], needle: &str) {
    let out = swarmloc(args);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
    let err = stderr(&out);
    assert_eq!(err.trim_end().lines().count(), 1, "one line expected: {err}");
    assert!(err.contains(needle), "{needle:?} not in {err:?}");
}

fn bad_scenario(from: &str, to: &str, needle: &str) {
    let d = tempdir();
    let path = d.path().join("s.toml");
    std::fs::write(&path, scenario_with(from, to)).unwrap();
    let out = d.path().join("out").display().to_string();
    expect_input_error(
        &["run", "--scenario", &path.display().to_string(), "--out", &out],
        needle,
    );
    assert!(!d.path().join("out").exists(), "nothing is written on bad input");
}

#[test]
fn unknown_scenario_key_is_named() {
    bad_scenario("[filter]", "[filter]\nparticels = 10", "particels");
}

#[test]
fn zero_particles_is_named() {
    bad_scenario("particles = 2000", "particles = 0", "filter.particles");
}

#[test]
fn non_positive_dt_is_named() {
    bad_scenario("dt_s = 1.0", "dt_s = 0.0", "motion.dt_s");
    bad_scenario("dt_s = 1.0", "dt_s = -2.0", "motion.dt_s");
}

#[test]
fn non_positive_minimum_turn_radius_is_named() {
    bad_scenario("r_min_m = 3.0", "r_min_m = 0.0", "motion.r_min_m");
    bad_scenario("r_min_m = 3.0", "r_min_m = -1.0", "motion.r_min_m");
}

#[test]
fn missing_scenario_file_is_named() {
    expect_input_error(
        &["run", "--scenario", "/nonexistent/s.toml"],
        "/nonexistent/s.toml",
    );
}

#[test]
fn command_line_overrides_are_validated_too() {
    expect_input_error(&["run", "--particles", "0"], "filter.particles");
}

#[test]
fn malformed_belief_files_are_rejected() {
    let d = tempdir();
    let cases = [
        ("not json", "belief"),
        (
            r#"{"format": "swarmloc-belief/1", "tick": 0, "particles": [[0, 0]], "weights": [1.0, 0.0], "agent_means": [[[0, 0, 0]]], "agent_covs": [[[0,0,0,0,0,0,0,0,0]]]}"#,
            "weights",
        ),
        (
            r#"{"format": "other/1", "tick": 0, "particles": [[0, 0]], "weights": [1.0], "agent_means": [[[0, 0, 0]]], "agent_covs": [[[0,0,0,0,0,0,0,0,0]]]}"#,
            "format",
        ),
        (
            r#"{"format": "swarmloc-belief/1", "tick": 0, "particles": [[0, 0]], "weights": [1.0], "agent_means": [[[0, 0, 0]]], "agent_covs": [[[0,1,0,0,0,0,0,0,0]]]}"#,
            "agent_covs",
        ),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let p = d.path().join(format!("b{i}.json"));
        std::fs::write(&p, text).unwrap();
        expect_input_error(&["score", "--belief", &p.display().to_string()], needle);
    }
}

/// A belief that cannot fit the machine is refused before any work, with the bytes
/// needed and available (it used to abort in the estimator, or make `run` take 9 GB).
#[test]
fn a_scenario_too_large_for_the_machine_is_refused_with_the_bytes() {
    let d = tempdir();
    let out = d.path().join("out").display().to_string();
    for cmd in ["run", "launch", "montecarlo"] {
        let args = [cmd, "--particles", "2000000", "--agents", "64", "--out", &out];
        expect_input_error(&args, "bytes");
        let err = stderr(&swarmloc(&args));
        assert!(err.contains("available") || err.contains("free"), "{err}");
        assert!(!d.path().join("out").join("trace.csv").exists(), "{cmd} did work");
    }
}

/// Built without `remote` (the default build; `cargo test --workspace --all-targets`
/// runs this, the all-features CI run has the feature): every command that needs Zenoh
/// names the feature and how to rebuild, exit 2, before any work.
#[cfg(not(feature = "remote"))]
#[test]
fn commands_that_need_the_remote_feature_name_it_when_it_is_off() {
    let d = tempdir();
    let out = d.path().join("out").display().to_string();
    for args in [
        &[
            "launch",
            "--remote-agent",
            "1",
            "--listen",
            "tcp/127.0.0.1:7447",
            "--out",
            &out,
        ][..],
        &[
            "agent",
            "--id",
            "1",
            "--run-id",
            "x",
            "--connect",
            "tcp/127.0.0.1:7447",
        ][..],
        &[
            "bench",
            "ipc",
            "--transport",
            "zenoh",
            "--listen",
            "tcp/127.0.0.1:7447",
        ][..],
    ] {
        expect_input_error(args, "needs the `remote` feature");
        expect_input_error(args, "--features remote");
    }
    assert!(!d.path().join("out").exists(), "nothing is written");
}
