//! `swarmloc score` on a belief dumped by `swarmloc run`.

use crate::util::*;

#[test]
fn score_lists_every_joint_action_and_both_evaluators_agree() {
    let d = tempdir();
    let dir = d.path().display().to_string();
    swarmloc_ok(&[
        "run",
        "--method",
        "proposed",
        "--particles",
        "200",
        "--ticks",
        "8",
        "--dump-belief",
        "6",
        "--out",
        &dir,
    ]);
    let belief = d.path().join("belief-proposed-t6.json");
    let b = belief.display().to_string();
    let parse = |ev: &str| -> serde_json::Value {
        serde_json::from_slice(&swarmloc_ok(&["score", "--belief", &b, "--evaluator", ev]).stdout).unwrap()
    };
    let (fast, reference) = (parse("fast"), parse("reference"));
    let fs = fast["scores"].as_array().unwrap();
    let rs = reference["scores"].as_array().unwrap();
    assert_eq!(fs.len(), 625);
    assert_eq!(fast["actions"].as_array().unwrap().len(), 625);
    assert_eq!(fast["actions"][1].as_array().unwrap().len(), 4);
    for (f, r) in fs.iter().zip(rs) {
        let (f, r) = (f.as_f64().unwrap(), r.as_f64().unwrap());
        assert!((f - r).abs() <= 1e-9 * (1.0 + r.abs()), "{f} vs {r}");
    }
    assert_eq!(fast["best"], reference["best"]);
    let best = fast["best"].as_u64().unwrap() as usize;
    let max = fs
        .iter()
        .map(|v| v.as_f64().unwrap())
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(fs[best].as_f64().unwrap() >= max - 1e-9 * (1.0 + max.abs()));
    assert!(fast["elapsed_us"].as_f64().unwrap() > 0.0);
}
