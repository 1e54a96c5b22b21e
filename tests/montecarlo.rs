//! `swarmloc montecarlo` and `swarmloc plot` end to end, on a small study.

use crate::util::*;
use std::path::Path;

const SMALL: [&str; 9] = [
    "montecarlo",
    "--trials",
    "3",
    "--noise",
    "0,2",
    "--particles",
    "300",
    "--ticks",
    "30",
];

fn small_study(dir: &Path, extra: &[&str]) -> String {
    let out = dir.display().to_string();
    let mut args: Vec<&str> = SMALL.to_vec();
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", &out]);
    String::from_utf8(swarmloc_ok(&args).stdout).unwrap()
}

fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    read(path)
        .lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

fn assert_figure(dir: &Path, stem: &str) {
    let png = std::fs::read(dir.join(format!("{stem}.png"))).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "{stem}.png is not a PNG");
    assert!(png.len() > 20_000, "{stem}.png is only {} bytes", png.len());
    let svg = read(&dir.join(format!("{stem}.svg")));
    assert!(
        svg.contains("<svg") && svg.trim_end().ends_with("</svg>"),
        "{stem}.svg is not an SVG"
    );
    assert!(svg.len() > 20_000, "{stem}.svg is only {} bytes", svg.len());
    assert_axis_labels_distinct(&svg, stem);
}

/// The bodies of the text elements of an SVG.
fn svg_texts(svg: &str) -> Vec<&str> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| t.split_once('>'))
        .map(|(_, rest)| rest.split("</text>").next().unwrap_or("").trim())
        .collect()
}

/// An error figure of the small study (levels 0 and 2, ticks 0..=30, three methods)
/// has one legend, each method named once in it, and under each level's panel one of
/// its last 60 % of ticks.
fn assert_error_figure_layout(dir: &Path, stem: &str) {
    let svg = read(&dir.join(format!("{stem}.svg")));
    let texts = svg_texts(&svg);
    for name in ["proposed", "pf-only", "lookahead"] {
        let n = texts.iter().filter(|t| **t == name).count();
        assert_eq!(n, 1, "{stem}: {name} is named {n} times: {texts:?}");
    }
    for noise in ["0", "2"] {
        let caption = format!("noise {noise} × P0, last 60 %: t ≥ 12 s");
        assert!(
            texts.contains(&caption.as_str()),
            "{stem}: no {caption}: {texts:?}"
        );
    }
}

#[test]
fn a_small_study_writes_every_table_and_figure() {
    let d = tempdir();
    let stdout = small_study(d.path(), &[]);
    // It ends by printing table1.md, and says how to rerun one trial.
    let md = read(&d.path().join("table1.md"));
    assert!(stdout.contains(md.trim()), "table1.md is printed");
    assert!(stdout.contains("swarmloc run --seed"));
    assert!(md.contains("Paired difference"));

    let t1 = csv_rows(&d.path().join("table1.csv"));
    assert_eq!(
        t1[0].join(","),
        "noise,method,trials,target_q1_m,target_mean_m,target_q3_m,agent_q1_m,agent_mean_m,agent_q3_m,\
         pcrb_target_m,pcrb_agent_m"
    );
    assert_eq!(t1.len(), 1 + 2 * 3, "one row per level and method");
    for row in &t1[1..] {
        assert_eq!(row[2], "3");
        let v: Vec<f64> = row[3..].iter().map(|x| x.parse().unwrap()).collect();
        assert!(v.iter().all(|x| x.is_finite() && *x >= 0.0));
        assert!(v[0] <= v[2] && v[3] <= v[5], "Q1 <= Q3: {row:?}");
        // The bound: positive for the target; never above the prior's √(2 L²/12).
        assert!(v[6] > 0.0 && v[6] < (2.0f64 * 1600.0 / 12.0).sqrt(), "{row:?}");
    }
    assert!(md.contains("posterior Cramér–Rao bound"), "{md}");
    let errors = csv_rows(&d.path().join("errors.csv"));
    assert_eq!(
        errors.len(),
        1 + 31 * 2 * 3,
        "ticks 0..=30, two levels, three methods"
    );
    let trials = csv_rows(&d.path().join("trials.csv"));
    assert_eq!(trials.len(), 1 + 3 * 2 * 3);
    let info: serde_json::Value = serde_json::from_str(&read(&d.path().join("study.json"))).unwrap();
    assert_eq!(info["finished_runs"], 18);
    assert_eq!(info["interrupted"], false);
    for name in [
        "snapshot_particles.csv",
        "snapshot_agents.csv",
        "snapshot_ellipses.csv",
        "snapshot_target.csv",
    ] {
        assert!(csv_rows(&d.path().join(name)).len() > 1, "{name} has data");
    }
    for stem in ["target_error", "agent_error", "snapshots"] {
        assert_figure(d.path(), stem);
    }
    for stem in ["target_error", "agent_error"] {
        assert_error_figure_layout(d.path(), stem);
    }
}

/// A study of `lookahead` alone (neither of the paper's methods) finishes with every
/// figure, its snapshots one row per method it ran (it wrote its tables, then exited 1
/// with "no snapshot data").
#[test]
fn a_study_of_lookahead_alone_draws_its_own_snapshots() {
    let d = tempdir();
    small_study(d.path(), &["--methods", "lookahead"]);
    for stem in ["snapshots", "target_error", "agent_error"] {
        assert_figure(d.path(), stem);
    }
    assert!(read(&d.path().join("snapshots.svg")).contains("(lookahead)"));
}

#[test]
fn plot_redraws_every_figure_from_the_csv_files_alone() {
    let d = tempdir();
    small_study(d.path(), &[]);
    for stem in ["target_error", "agent_error", "snapshots"] {
        for ext in ["png", "svg"] {
            std::fs::remove_file(d.path().join(format!("{stem}.{ext}"))).unwrap();
        }
    }
    swarmloc_ok(&["plot", &d.path().display().to_string()]);
    for stem in ["target_error", "agent_error", "snapshots"] {
        assert_figure(d.path(), stem);
    }
    let out = swarmloc(&["plot", "/nonexistent-study"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn results_do_not_depend_on_the_number_of_threads() {
    let (a, b) = (tempdir(), tempdir());
    small_study(a.path(), &["--jobs", "1"]);
    small_study(b.path(), &["--jobs", "2"]);
    for f in ["table1.csv", "errors.csv", "trials.csv", "snapshot_particles.csv"] {
        assert_eq!(read(&a.path().join(f)), read(&b.path().join(f)), "{f}");
    }
}

/// Every trial can be rerun alone: `swarmloc run --seed S --noise L` gives the final
/// errors that trials.csv recorded.
#[test]
fn each_trial_is_reproducible_with_swarmloc_run() {
    let d = tempdir();
    small_study(d.path(), &[]);
    let trials = csv_rows(&d.path().join("trials.csv"));
    let row = trials
        .iter()
        .find(|r| r[0] == "2" && r[1] == "1" && r[3] == "proposed")
        .expect("trial 1 at level 2");
    let run_dir = d.path().join("single");
    swarmloc_ok(&[
        "run",
        "--seed",
        &row[2],
        "--noise",
        "2",
        "--particles",
        "300",
        "--ticks",
        "30",
        "--method",
        "proposed",
        "--out",
        &run_dir.display().to_string(),
    ]);
    let s: serde_json::Value = serde_json::from_str(&read(&run_dir.join("summary.json"))).unwrap();
    let m = &s["methods"][0];
    assert_eq!(m["final_target_err_m"].as_f64().unwrap().to_string(), row[4]);
    assert_eq!(m["final_agent_err_m"].as_f64().unwrap().to_string(), row[5]);
}

/// SIGINT stops the study: the running trials finish, the rest are not started, and
/// everything that finished is written.
#[test]
fn ctrl_c_keeps_what_finished() {
    let d = tempdir();
    let out = d.path().display().to_string();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args([
            "montecarlo",
            "--trials",
            "100",
            "--particles",
            "2000",
            "--out",
            &out,
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Let it start its trials (the whole study takes far longer than this).
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let status = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let output = child.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let info: serde_json::Value = serde_json::from_str(&read(&d.path().join("study.json"))).unwrap();
    assert_eq!(info["interrupted"], true);
    let finished = info["finished_runs"].as_u64().unwrap();
    assert!(finished < info["planned_runs"].as_u64().unwrap());
    assert_eq!(csv_rows(&d.path().join("trials.csv")).len() as u64, 1 + finished);
    assert!(d.path().join("table1.md").exists());
}

#[test]
fn bad_study_options_are_input_errors() {
    for args in [
        vec!["montecarlo", "--trials", "0"],
        vec!["montecarlo", "--noise", "-1"],
        vec!["montecarlo", "--methods", "kalman"],
        vec!["montecarlo", "--jobs", "0"],
    ] {
        let out = swarmloc(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
    }
}

#[test]
fn a_study_shorter_than_the_snapshot_times_snapshots_its_last_tick() {
    let d = tempdir();
    let out = d.path().display().to_string();
    swarmloc_ok(&[
        "montecarlo",
        "--trials",
        "2",
        "--noise",
        "1",
        "--particles",
        "100",
        "--ticks",
        "2",
        "--out",
        &out,
    ]);
    let rows = csv_rows(&d.path().join("snapshot_target.csv"));
    assert!(
        rows.len() > 1 && rows[1..].iter().all(|r| r[1] == "2"),
        "{rows:?}"
    );
    assert_figure(d.path(), "snapshots");
}

/// `table1.csv` of the small study as the release before the `lookahead` method wrote
/// it (`/work/baseline/swarmloc-main`, the same arguments).
const PAPER_ROWS_BEFORE: &str = "\
0,pf-only,3,0.7587757158713788,0.8741379219119448,0.9475991663061948,0.000000000000024208175803284557,0.000000000000028550706367911796,0.00000000000003423237613695038
0,proposed,3,0.7587757158713788,0.8741379219119448,0.9475991663061948,0.000000000000024208175803284557,0.000000000000028550706367911796,0.00000000000003423237613695038
2,pf-only,3,2.4320516369876732,4.038370955501066,5.219071950548599,1.6103336688115515,2.1020740181376802,2.468090225456188
2,proposed,3,2.8240650364640905,3.301162233705066,3.9250502419331736,1.8235212871258826,1.9736602939271457,2.1115657482659427
";

/// The paper's reproduction stays as it was: the `pf-only` and `proposed` rows of
/// `table1.csv`, without the columns appended since, are byte for byte those of the
/// release before, with the third method in the same study.
#[test]
fn the_paper_methods_rows_are_byte_identical_to_the_release_before() {
    let d = tempdir();
    small_study(d.path(), &[]);
    let now: String = read(&d.path().join("table1.csv"))
        .lines()
        .skip(1)
        .filter(|l| !l.contains(",lookahead,"))
        .map(|l| l.split(',').take(9).collect::<Vec<_>>().join(",") + "\n")
        .collect();
    assert_eq!(now, PAPER_ROWS_BEFORE);
}
