//! `swarmloc run`: reproducibility and the paper's headline effect.

use crate::util::*;

#[test]
fn same_scenario_and_seed_give_a_byte_identical_trace() {
    let (a, b) = (tempdir(), tempdir());
    let args = |d: &std::path::Path| {
        vec![
            "run".to_string(),
            "--seed".into(),
            "11".into(),
            "--particles".into(),
            "300".into(),
            "--ticks".into(),
            "25".into(),
            "--out".into(),
            d.display().to_string(),
        ]
    };
    let args_a = args(a.path());
    let args_b = args(b.path());
    swarmloc_ok(&args_a.iter().map(String::as_str).collect::<Vec<_>>());
    swarmloc_ok(&args_b.iter().map(String::as_str).collect::<Vec<_>>());
    let (ta, tb) = (
        read(&a.path().join("trace.csv")),
        read(&b.path().join("trace.csv")),
    );
    assert_eq!(ta, tb);
    // Ticks 0..=25 for two methods, plus the header.
    assert_eq!(ta.lines().count(), 1 + 26 * 2);
    assert!(
        ta.starts_with("tick,method,target_err_m,agent_err_m,target_x,target_y,n_eff,resampled,u_0,est_x_0")
    );
}

#[test]
fn a_different_seed_gives_a_different_trace() {
    let (a, b) = (tempdir(), tempdir());
    for (d, seed) in [(&a, "1"), (&b, "2")] {
        swarmloc_ok(&[
            "run",
            "--seed",
            seed,
            "--particles",
            "200",
            "--ticks",
            "5",
            "--out",
            &d.path().display().to_string(),
        ]);
    }
    assert_ne!(
        read(&a.path().join("trace.csv")),
        read(&b.path().join("trace.csv"))
    );
}

/// The paper's headline: modelling the motion noise keeps the agents' own position
/// estimates far better than dead reckoning. Seed 0 of the default scenario at noise 2.
#[test]
fn proposed_agent_error_is_below_pf_only_on_a_fixed_seed_noise_two_run() {
    let d = tempdir();
    swarmloc_ok(&[
        "run",
        "--seed",
        "0",
        "--noise",
        "2",
        "--out",
        &d.path().display().to_string(),
    ]);
    let s: serde_json::Value = serde_json::from_str(&read(&d.path().join("summary.json"))).unwrap();
    let err = |m: &str| {
        s["methods"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["method"] == m)
            .unwrap()["final_agent_err_m"]
            .as_f64()
            .unwrap()
    };
    let (proposed, pf_only) = (err("proposed"), err("pf-only"));
    assert!(proposed < pf_only, "proposed {proposed} m vs pf-only {pf_only} m");
}

#[test]
fn single_method_runs_write_only_that_method() {
    let d = tempdir();
    swarmloc_ok(&[
        "run",
        "--method",
        "pf-only",
        "--particles",
        "100",
        "--ticks",
        "3",
        "--out",
        &d.path().display().to_string(),
    ]);
    let trace = read(&d.path().join("trace.csv"));
    assert!(
        trace
            .lines()
            .skip(1)
            .all(|l| l.split(',').nth(1) == Some("pf-only"))
    );
    assert!(d.path().join("scenario.toml").exists());
}

/// With no motion noise the agents' true paths are the commanded ones, so both methods
/// know where the agents are (up to the rounding of the weighted mean).
#[test]
fn with_zero_noise_both_methods_know_the_agents_exactly() {
    let d = tempdir();
    swarmloc_ok(&[
        "run",
        "--noise",
        "0",
        "--particles",
        "300",
        "--ticks",
        "20",
        "--out",
        &d.path().display().to_string(),
    ]);
    let trace = read(&d.path().join("trace.csv"));
    for line in trace.lines().skip(1) {
        let agent_err: f64 = line.split(',').nth(3).unwrap().parse().unwrap();
        assert!(agent_err < 1e-9, "{line}");
    }
}
