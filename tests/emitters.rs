//! Several and moving emitters through `run` and `montecarlo` (issue 37), and the
//! commands that do not carry them yet refusing them in one line.

use crate::util::*;
use std::path::Path;

fn scenario(name: &str) -> String {
    format!("{}/common/scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"))
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&read(path)).unwrap()
}

#[test]
fn a_run_of_three_emitters_reports_each_and_means_them() {
    let d = tempdir();
    let out = d.path().display().to_string();
    let three = scenario("three-emitters");
    swarmloc_ok(&[
        "run",
        "--scenario",
        &three,
        "--method",
        "proposed",
        "--particles",
        "300",
        "--ticks",
        "20",
        "--out",
        &out,
    ]);
    let trace = read(&d.path().join("trace.csv"));
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    for e in 0..3 {
        for c in ["err_m_e", "est_x_e", "est_y_e", "true_x_e", "true_y_e", "n_eff_e"] {
            assert!(
                header.contains(&format!("{c}{e}").as_str()),
                "{c}{e} in {header:?}"
            );
        }
    }
    assert!(!header.contains(&"err_m_e3"));
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    // Every row: target_err_m is the mean of the three emitters' errors, and each
    // emitter's error is the distance from its estimate to its truth.
    for line in trace.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap_or(f64::NAN)).collect();
        let errs: Vec<f64> = (0..3).map(|e| v[col(&format!("err_m_e{e}"))]).collect();
        let mean = errs.iter().sum::<f64>() / 3.0;
        assert!(
            (v[col("target_err_m")] - mean).abs() <= 1e-12 * (1.0 + mean),
            "{line}"
        );
        for (e, err) in errs.iter().enumerate() {
            let dx = v[col(&format!("est_x_e{e}"))] - v[col(&format!("true_x_e{e}"))];
            let dy = v[col(&format!("est_y_e{e}"))] - v[col(&format!("true_y_e{e}"))];
            assert!((dx.hypot(dy) - err).abs() <= 1e-9, "{line}");
        }
    }
    let sum = json(&d.path().join("summary.json"));
    let ids: Vec<&str> = sum["emitters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["e0", "e1", "e2"]);
    let m = &sum["methods"][0];
    let per = m["emitters"].as_array().unwrap();
    assert_eq!(per.len(), 3);
    let mean: f64 = per
        .iter()
        .map(|e| e["final_err_m"].as_f64().unwrap())
        .sum::<f64>()
        / 3.0;
    assert!((m["final_target_err_m"].as_f64().unwrap() - mean).abs() < 1e-12);
    // No input log yet for several emitters (docs/emitters.md).
    assert!(!d.path().join("inputs.bin").exists());
}

#[test]
fn one_static_emitter_as_a_targets_table_keeps_the_papers_columns() {
    let d = tempdir();
    let path = d.path().join("one.toml");
    let text = read(Path::new(&scenario("default"))) + "\n[[targets]]\nid = \"only\"\n";
    std::fs::write(&path, text).unwrap();
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    let args = |scen: Option<&Path>, out: &Path| {
        let mut v = vec![
            "run".to_string(),
            "--ticks".into(),
            "10".into(),
            "--particles".into(),
            "200".into(),
        ];
        if let Some(s) = scen {
            v.extend(["--scenario".into(), s.display().to_string()]);
        }
        v.extend(["--out".into(), out.display().to_string()]);
        v
    };
    for (s, o) in [(Some(path.as_path()), &a), (None, &b)] {
        let v = args(s, o);
        swarmloc_ok(&v.iter().map(String::as_str).collect::<Vec<_>>());
    }
    assert_eq!(read(&a.join("trace.csv")), read(&b.join("trace.csv")));
    assert!(json(&a.join("summary.json")).get("emitters").is_none());
}

#[test]
fn a_moving_emitters_truth_moves_and_the_static_model_is_a_choice() {
    let d = tempdir();
    let walk = d.path().join("walk");
    let moving = scenario("moving-emitter");
    let common = [
        "--method",
        "proposed",
        "--particles",
        "300",
        "--ticks",
        "30",
        "--seed",
        "4",
    ];
    swarmloc_ok(
        &[
            &["run", "--scenario", &moving][..],
            &common,
            &["--out", &walk.display().to_string()],
        ]
        .concat(),
    );
    let trace = read(&walk.join("trace.csv"));
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    let tx = header.iter().position(|h| *h == "true_x_e0").unwrap();
    let xs: Vec<&str> = trace
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(tx).unwrap())
        .collect();
    assert_ne!(xs.first(), xs.last(), "the walker's true position moves");
    // The same truth, the filter taking it for static: another estimate, same truth.
    let stat = d.path().join("static.toml");
    std::fs::write(
        &stat,
        read(Path::new(&moving)).replace(
            "resample_ratio = 0.5",
            "resample_ratio = 0.5\nemitter_motion = \"static\"",
        ),
    )
    .unwrap();
    let st = d.path().join("st");
    swarmloc_ok(
        &[
            &["run", "--scenario", &stat.display().to_string()][..],
            &common,
            &["--out", &st.display().to_string()],
        ]
        .concat(),
    );
    let xs2: Vec<String> = read(&st.join("trace.csv"))
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(tx).unwrap().to_string())
        .collect();
    assert_eq!(xs, xs2, "the truth does not depend on the filter's model");
    assert_ne!(read(&st.join("trace.csv")), trace);
}

#[test]
fn montecarlo_of_three_emitters_writes_each_emitter_beside_its_bound() {
    let d = tempdir();
    let out = d.path().display().to_string();
    let three = scenario("three-emitters");
    swarmloc_ok(&[
        "montecarlo",
        "--scenario",
        &three,
        "--methods",
        "proposed",
        "--trials",
        "2",
        "--noise",
        "1",
        "--particles",
        "200",
        "--ticks",
        "10",
        "--out",
        &out,
    ]);
    let csv = read(&d.path().join("emitters.csv"));
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "noise,trial,seed,method,emitter,final_err_m,second_half_err_m,final_pcrb_m,second_half_pcrb_m"
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2 * 3);
    for r in &rows {
        let bound: f64 = r[7].parse().unwrap();
        assert!(bound.is_finite() && bound > 0.0, "{r:?}");
    }
    // The trials' target error is the mean over the three emitters.
    let trials = read(&d.path().join("trials.csv"));
    let first: Vec<&str> = trials.lines().nth(1).unwrap().split(',').collect();
    let mean: f64 = rows[..3]
        .iter()
        .map(|r| r[5].parse::<f64>().unwrap())
        .sum::<f64>()
        / 3.0;
    assert!(
        (first[4].parse::<f64>().unwrap() - mean).abs() < 1e-12,
        "{first:?} {mean}"
    );
}

#[test]
fn the_runtime_refuses_several_emitters_in_one_line_and_writes_nothing() {
    let d = tempdir();
    let out = d.path().join("out");
    let three = scenario("three-emitters");
    let o = swarmloc(&[
        "launch",
        "--scenario",
        &three,
        "--out",
        &out.display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("the runtime carries one static emitter"), "{err}");
    assert!(!out.exists());
    let o = swarmloc(&[
        "run",
        "--scenario",
        &three,
        "--mcap",
        "--out",
        &out.display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`--dump-belief` and `--mcap` carry one emitter; the scenario has 3"));
    assert!(!out.exists());
}
