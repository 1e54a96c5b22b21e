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

/// Every command that needs a feature names it and how to rebuild, exit 2, before any
/// work, when the binary lacks the feature. Runs in every build: a build with the
/// feature is told to act as one without it (`SWARMLOC_FEATURES_OFF`, src/features.rs),
/// so the all-features CI build checks each refusal too.
#[test]
fn commands_that_need_a_feature_name_it_when_it_is_off() {
    let d = tempdir();
    let out = d.path().join("out").display().to_string();
    let cases: [(&str, &[&str]); 6] = [
        (
            "remote",
            &[
                "launch",
                "--remote-agent",
                "1",
                "--listen",
                "tcp/127.0.0.1:7447",
                "--out",
                &out,
            ],
        ),
        (
            "remote",
            &[
                "agent",
                "--id",
                "1",
                "--run-id",
                "x",
                "--connect",
                "tcp/127.0.0.1:7447",
            ],
        ),
        (
            "remote",
            &[
                "bench",
                "ipc",
                "--transport",
                "zenoh",
                "--listen",
                "tcp/127.0.0.1:7447",
            ],
        ),
        (
            "remote",
            &[
                "bench",
                "ipc-echo",
                "--transport",
                "zenoh",
                "--name",
                "x",
                "--max-len",
                "64",
            ],
        ),
        (
            "foxglove",
            &["launch", "--foxglove", "127.0.0.1:8765", "--out", &out],
        ),
        (
            "mavlink",
            &[
                "agent",
                "--id",
                "1",
                "--run-id",
                "x",
                "--shim",
                "mavlink",
                "--mavlink",
                "udpin:127.0.0.1:14550",
            ],
        ),
    ];
    for (feature, args) in cases {
        let run = std::process::Command::new(env!("CARGO_BIN_EXE_swarmloc"))
            .args(args)
            .env("SWARMLOC_FEATURES_OFF", format!("foo, {feature}"))
            .output()
            .expect("the swarmloc binary starts");
        assert_eq!(run.status.code(), Some(2), "{args:?}: {}", stderr(&run));
        let err = stderr(&run);
        assert_eq!(err.trim_end().lines().count(), 1, "one line expected: {err}");
        for needle in [
            format!("needs the `{feature}` feature"),
            format!("--features {feature}"),
        ] {
            assert!(err.contains(&needle), "{args:?}: {needle:?} not in {err:?}");
        }
    }
    assert!(!d.path().join("out").exists(), "nothing is written");
}
