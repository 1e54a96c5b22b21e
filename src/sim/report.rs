//! The study's tables: aggregation, CSV and Markdown writers, and the CSV readers that
//! `swarmloc plot` redraws from.

use crate::sim::study::{SnapshotRun, StudyPlan, TrialResult, mean_se, quartiles};
use anyhow::{Context, Result, bail};
use std::fmt::Write as _;
use std::path::Path;
use swarmloc_common::Method;

/// Q1, mean, Q3 of the target and agent errors across trials.
#[derive(Debug, Clone, PartialEq)]
pub struct Stats {
    pub noise: f64,
    pub method: Method,
    pub trials: usize,
    pub target: [f64; 3],
    pub agent: [f64; 3],
    /// The mean across trials of the posterior Cramér–Rao bound (target, agent), the
    /// bound beside each mean error; NaN when read from a study that did not have it.
    pub pcrb: [f64; 2],
}

/// One point of the error curves.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    pub tick: u32,
    pub stats: Stats,
}

fn results_of(results: &[TrialResult], l: usize, m: Method) -> impl Iterator<Item = &TrialResult> {
    results.iter().filter(move |r| r.level_idx == l && r.method == m)
}

fn stats_at(plan: &StudyPlan, results: &[TrialResult], l: usize, m: Method, tick: usize) -> Option<Stats> {
    let runs: Vec<&TrialResult> = results_of(results, l, m).collect();
    stats_of(plan, &runs, l, m, tick)
}

/// The statistics at `tick` of `runs`, the runs of level `l` and method `m`.
fn stats_of(plan: &StudyPlan, runs: &[&TrialResult], l: usize, m: Method, tick: usize) -> Option<Stats> {
    let (t, a): (Vec<f64>, Vec<f64>) = runs
        .iter()
        .map(|r| (r.target_err_m[tick], r.agent_err_m[tick]))
        .unzip();
    let (pt, pa): (Vec<f64>, Vec<f64>) = runs
        .iter()
        .map(|r| (r.pcrb_target_m[tick], r.pcrb_agent_m[tick]))
        .unzip();
    Some(Stats {
        noise: plan.levels()[l],
        method: m,
        trials: t.len(),
        target: quartiles(&t)?,
        agent: quartiles(&a)?,
        pcrb: [quartiles(&pt)?[1], quartiles(&pa)?[1]],
    })
}

/// Table 1: the errors at the last tick, per level and method.
pub fn table1(plan: &StudyPlan, results: &[TrialResult]) -> Vec<Stats> {
    let last = plan.scenario().ticks() as usize;
    (0..plan.levels().len())
        .flat_map(|l| {
            plan.methods()
                .iter()
                .filter_map(move |&m| stats_at(plan, results, l, m, last))
        })
        .collect()
}

/// The points of the error curves (every tick, level and method) one at a time, by
/// level, method and tick, so a long study's curves are never held whole: each level
/// and method's runs are found once, then every tick of them is summarized.
pub fn each_curve_point(
    plan: &StudyPlan,
    results: &[TrialResult],
    mut f: impl FnMut(CurvePoint) -> std::io::Result<()>,
) -> std::io::Result<()> {
    for l in 0..plan.levels().len() {
        for &m in plan.methods() {
            let runs: Vec<&TrialResult> = results_of(results, l, m).collect();
            for tick in 0..=plan.scenario().ticks() {
                if let Some(stats) = stats_of(plan, &runs, l, m, tick as usize) {
                    f(CurvePoint { tick, stats })?;
                }
            }
        }
    }
    Ok(())
}

const STATS_COLUMNS: &str = "target_q1_m,target_mean_m,target_q3_m,agent_q1_m,agent_mean_m,agent_q3_m";
/// Appended after every other column, so the columns of earlier versions stay a
/// byte-identical prefix of each row.
const PCRB_COLUMNS: &str = "pcrb_target_m,pcrb_agent_m";

fn stats_fields(s: &Stats) -> String {
    let [t1, tm, t3] = s.target;
    let [a1, am, a3] = s.agent;
    format!("{t1},{tm},{t3},{a1},{am},{a3}")
}

fn pcrb_fields(s: &Stats) -> String {
    format!("{},{}", s.pcrb[0], s.pcrb[1])
}

pub fn table1_csv(rows: &[Stats]) -> String {
    let mut out = format!("noise,method,trials,{STATS_COLUMNS},{PCRB_COLUMNS}\n");
    for s in rows {
        writeln!(
            out,
            "{},{},{},{},{}",
            s.noise,
            s.method,
            s.trials,
            stats_fields(s),
            pcrb_fields(s)
        )
        .unwrap();
    }
    out
}

pub fn errors_csv(points: &[CurvePoint]) -> String {
    let mut out = Vec::new();
    write_errors_csv(&mut out, |each| points.iter().cloned().try_for_each(each))
        .expect("writing to memory fails nothing");
    String::from_utf8(out).expect("the rows are UTF-8")
}

/// `errors.csv` into `out`, of the points `points` hands on one at a time (in the
/// order [`each_curve_point`] gives them).
pub fn write_errors_csv<W: std::io::Write>(
    out: &mut W,
    points: impl FnOnce(&mut dyn FnMut(CurvePoint) -> std::io::Result<()>) -> std::io::Result<()>,
) -> std::io::Result<()> {
    writeln!(out, "tick,noise,method,trials,{STATS_COLUMNS},{PCRB_COLUMNS}")?;
    points(&mut |p: CurvePoint| {
        let s = &p.stats;
        writeln!(
            out,
            "{},{},{},{},{},{}",
            p.tick,
            s.noise,
            s.method,
            s.trials,
            stats_fields(s),
            pcrb_fields(s)
        )
    })
}

pub fn trials_csv(plan: &StudyPlan, results: &[TrialResult]) -> String {
    let mut out = format!("noise,trial,seed,method,target_err_m,agent_err_m,{PCRB_COLUMNS}\n");
    for r in results {
        let last = r.target_err_m.len() - 1;
        writeln!(
            out,
            "{},{},{},{},{},{},{},{}",
            plan.levels()[r.level_idx],
            r.trial,
            plan.seed_of(r.trial),
            r.method,
            r.target_err_m[last],
            r.agent_err_m[last],
            r.pcrb_target_m[last],
            r.pcrb_agent_m[last]
        )
        .unwrap();
    }
    out
}

/// `emitters.csv`: per trial and emitter, its final error and its mean over the
/// second half of the mission, each beside its bound; `None` when no trial has
/// per-emitter results (the paper's one static emitter, or a merge of shards).
pub fn emitters_csv(plan: &StudyPlan, results: &[TrialResult]) -> Option<String> {
    if results.iter().all(|r| r.emitters.is_empty()) {
        return None;
    }
    let ids: Vec<&str> = plan.scenario().emitters().iter().map(|e| e.id()).collect();
    let mut out = String::from(
        "noise,trial,seed,method,emitter,final_err_m,second_half_err_m,final_pcrb_m,second_half_pcrb_m\n",
    );
    for r in results {
        for (e, t) in r.emitters.iter().enumerate() {
            writeln!(
                out,
                "{},{},{},{},{},{},{},{},{}",
                plan.levels()[r.level_idx],
                r.trial,
                plan.seed_of(r.trial),
                r.method,
                ids[e],
                t.final_err_m,
                t.second_half_err_m,
                t.final_pcrb_m,
                t.second_half_pcrb_m
            )
            .unwrap();
        }
    }
    Some(out)
}

/// The paper's Table 1 means (target, agent) per noise level and method.
pub fn paper_means(noise: f64, method: Method) -> Option<(f64, f64)> {
    const ROWS: [(f64, [f64; 4]); 6] = [
        (0.0, [0.4479, 0.0, 0.4097, 0.0]),
        (0.5, [2.0351, 3.1485, 1.4601, 1.7751]),
        (1.0, [2.4706, 4.5308, 2.1369, 2.6057]),
        (2.0, [4.3329, 6.5438, 3.0980, 3.7702]),
        (4.0, [5.1430, 8.9025, 4.0769, 5.2704]),
        (6.0, [6.5862, 11.115, 5.4246, 6.7993]),
    ];
    let (_, v) = ROWS.iter().find(|(n, _)| *n == noise)?;
    Some(match method {
        Method::PfOnly => (v[0], v[1]),
        Method::Proposed => (v[2], v[3]),
        Method::Lookahead => return None,
    })
}

fn fmt_or_dash(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_string(), |x| format!("{x:.2}"))
}

/// `table1.md`: the paper's layout with its published means beside ours, then the
/// paired differences.
pub fn table1_md(plan: &StudyPlan, rows: &[Stats], results: &[TrialResult]) -> String {
    let s = plan.scenario();
    let mut out = String::new();
    writeln!(out, "# Table 1: estimation errors [m] at t = {}\n", s.ticks()).unwrap();
    writeln!(
        out,
        "{} trials per level (seeds {}..{}), {} particles, {} agents; Q1 / mean / Q3 across trials; \
         (paper) is the mean published in Table 1 of Min, Park & Choi.\n",
        plan.trials(),
        plan.base_seed(),
        plan.seed_of(plan.trials().saturating_sub(1)),
        s.filter().particles,
        s.n_agents()
    )
    .unwrap();
    out.push_str("| noise [×P0] | method | trials | target Q1 | target mean | (paper) | target Q3 | agent Q1 | agent mean | (paper) | agent Q3 |\n");
    out.push_str("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        let paper = paper_means(r.noise, r.method);
        writeln!(
            out,
            "| {} | {} | {} | {:.2} | **{:.2}** | {} | {:.2} | {:.2} | **{:.2}** | {} | {:.2} |",
            r.noise,
            r.method,
            r.trials,
            r.target[0],
            r.target[1],
            fmt_or_dash(paper.map(|p| p.0)),
            r.target[2],
            r.agent[0],
            r.agent[1],
            fmt_or_dash(paper.map(|p| p.1)),
            r.agent[2]
        )
        .unwrap();
    }
    if plan.methods().contains(&Method::Proposed) && plan.methods().contains(&Method::PfOnly) {
        out.push_str("\n## Paired difference, PF-only − proposed (same target, same noise)\n\n");
        out.push_str("Mean ± standard error over the trials both methods finished; *wins*: the share of trials in which the proposed method's error is lower.\n\n");
        out.push_str(
            "| noise [×P0] | pairs | target diff [m] | target wins | agent diff [m] | agent wins |\n",
        );
        out.push_str("|---:|---:|---:|---:|---:|---:|\n");
        for (l, &noise) in plan.levels().iter().enumerate() {
            let last = s.ticks() as usize;
            let mut dt = Vec::new();
            let mut da = Vec::new();
            for j in 0..plan.trials() {
                let find = |m| results_of(results, l, m).find(|r| r.trial == j);
                if let (Some(p), Some(q)) = (find(Method::PfOnly), find(Method::Proposed)) {
                    dt.push(p.target_err_m[last] - q.target_err_m[last]);
                    da.push(p.agent_err_m[last] - q.agent_err_m[last]);
                }
            }
            let (Some((mt, st, n)), Some((ma, sa, _))) = (mean_se(&dt), mean_se(&da)) else {
                continue;
            };
            let wins = |d: &[f64]| 100.0 * d.iter().filter(|x| **x > 0.0).count() as f64 / d.len() as f64;
            writeln!(
                out,
                "| {noise} | {n} | {mt:+.2} ± {st:.2} | {:.0} % | {ma:+.2} ± {sa:.2} | {:.0} % |",
                wins(&dt),
                wins(&da)
            )
            .unwrap();
        }
    }
    rmse_pcrb_md(plan, rows, results, &mut out);
    out
}

/// The section of `table1.md` that sets each method's RMSE at the last tick beside
/// the posterior Cramér–Rao bound along its own trajectories.
fn rmse_pcrb_md(plan: &StudyPlan, rows: &[Stats], results: &[TrialResult], out: &mut String) {
    out.push_str("\n## RMSE and the posterior Cramér–Rao bound at the last tick\n\n");
    out.push_str(
        "RMSE = √(mean of the squared errors across trials); PCRB = the mean across trials of the bound \
         along each trial's true trajectory under the method's own controls (θ prior: L²/12 per axis; \
         see `estimator/src/pcrb.rs`). The ratio says how far the estimator is from what any estimator \
         could reach on those trajectories.\n\n",
    );
    out.push_str(
        "| noise [×P0] | method | target RMSE | target PCRB | ratio | agent RMSE | agent PCRB | ratio |\n",
    );
    out.push_str("|---:|---|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        let Some(l) = plan.levels().iter().position(|&n| n == r.noise) else {
            continue;
        };
        let rms = |f: fn(&TrialResult) -> f64| {
            let v: Vec<f64> = results_of(results, l, r.method).map(f).collect();
            (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
        };
        let rt = rms(|t| t.target_err_m[t.target_err_m.len() - 1]);
        let ra = rms(|t| t.agent_err_m[t.agent_err_m.len() - 1]);
        let ratio = |a: f64, b: f64| {
            if b > 0.0 {
                format!("{:.2}", a / b)
            } else {
                "–".to_string()
            }
        };
        writeln!(
            out,
            "| {} | {} | {rt:.3} | {:.3} | {} | {ra:.3} | {:.3} | {} |",
            r.noise,
            r.method,
            r.pcrb[0],
            ratio(rt, r.pcrb[0]),
            r.pcrb[1],
            ratio(ra, r.pcrb[1])
        )
        .unwrap();
    }
}

/// The snapshot trial as CSV: (name, contents) of `snapshot_particles.csv`,
/// `snapshot_agents.csv` (every tick up to the last snapshot: trails),
/// `snapshot_ellipses.csv` and `snapshot_target.csv`.
pub fn snapshot_csvs(runs: &[SnapshotRun]) -> Vec<(&'static str, String)> {
    let mut particles = String::from("method,tick,x,y,w\n");
    let mut agents = String::from("method,tick,agent,true_x,true_y,est_x,est_y\n");
    let mut ellipses = String::from("method,tick,agent,est_x,est_y,cov_xx,cov_xy,cov_yy\n");
    let mut target = String::from("method,tick,noise,seed,true_x,true_y,est_x,est_y\n");
    for sr in runs {
        let m = sr.run.method;
        let last = sr.snapshots.iter().map(|s| s.tick).max().unwrap_or(0);
        for r in sr.run.records.iter().take_while(|r| r.tick <= last) {
            for (i, (t, e)) in r.agent_true.iter().zip(&r.agent_est).enumerate() {
                writeln!(agents, "{m},{},{i},{},{},{},{}", r.tick, t.x, t.y, e.x, e.y).unwrap();
            }
        }
        for s in &sr.snapshots {
            for p in &s.particles {
                writeln!(particles, "{m},{},{},{},{}", s.tick, p[0], p[1], p[2]).unwrap();
            }
            for (i, a) in s.agent_est.iter().enumerate() {
                writeln!(
                    ellipses,
                    "{m},{},{i},{},{},{},{},{}",
                    s.tick, a[0], a[1], a[2], a[3], a[4]
                )
                .unwrap();
            }
            // One line per emitter: its truth and estimate at the snapshot's tick.
            let (n, seed) = (sr.noise, sr.seed);
            for e in &sr.run.records[s.tick as usize].emitters {
                let (t, est) = (e.truth, e.est);
                writeln!(
                    target,
                    "{m},{},{n},{seed},{},{},{},{}",
                    s.tick, t.x, t.y, est.x, est.y
                )
                .unwrap();
            }
        }
    }
    vec![
        ("snapshot_particles.csv", particles),
        ("snapshot_agents.csv", agents),
        ("snapshot_ellipses.csv", ellipses),
        ("snapshot_target.csv", target),
    ]
}

/// Reads `errors.csv` back into curve points, a line at a time (a long study's file is
/// never held whole: only its points), with the checks and errors of
/// [`crate::output::Csv::read`].
pub fn read_errors(path: &Path) -> Result<Vec<CurvePoint>> {
    use std::io::BufRead as _;
    let p = path.display().to_string();
    let cannot = || format!("cannot read {p}");
    let file = std::fs::File::open(path).with_context(cannot)?;
    let mut lines = std::io::BufReader::new(file).lines();
    let header = lines.next().transpose().with_context(cannot)?.unwrap_or_default();
    let header: Vec<&str> = header.split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{p}: no column `{name}`"))
    };
    let cols: Vec<usize> = ["tick", "noise", "method", "trials"]
        .into_iter()
        .chain(STATS_COLUMNS.split(','))
        .map(col)
        .collect::<Result<_>>()?;
    // Studies written before the bound have no PCRB columns: NaN, drawn as nothing.
    let pcrb_cols: Vec<Option<usize>> = PCRB_COLUMNS.split(',').map(|c| col(c).ok()).collect();
    let mut points = Vec::new();
    for (r, line) in lines.enumerate() {
        let line = line.with_context(cannot)?;
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != header.len() {
            bail!(
                "{p}: line {} has a different number of fields than the header",
                r + 2
            );
        }
        let num = |c: usize| -> Result<f64> {
            fields[c]
                .parse()
                .with_context(|| format!("{p}: line {}: `{}` is not a number", r + 2, fields[c]))
        };
        let v = |i: usize| num(cols[i]);
        let pcrb = |i: usize| pcrb_cols[i].map_or(Ok(f64::NAN), num);
        points.push(CurvePoint {
            tick: v(0)? as u32,
            stats: Stats {
                noise: v(1)?,
                method: fields[cols[2]]
                    .parse()
                    .map_err(|e: String| anyhow::anyhow!("{p}: line {}: {e}", r + 2))?,
                trials: v(3)? as usize,
                target: [v(4)?, v(5)?, v(6)?],
                agent: [v(7)?, v(8)?, v(9)?],
                pcrb: [pcrb(0)?, pcrb(1)?],
            },
        });
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_csv_round_trips() {
        let p = CurvePoint {
            tick: 7,
            stats: Stats {
                noise: 0.5,
                method: Method::PfOnly,
                trials: 3,
                target: [0.1, 0.2, 0.3],
                agent: [1.0, 2.0, 3.5],
                pcrb: [0.05, 0.5],
            },
        };
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("errors.csv");
        std::fs::write(&path, errors_csv(std::slice::from_ref(&p))).unwrap();
        assert_eq!(read_errors(&path).unwrap(), vec![p]);
    }

    #[test]
    fn paper_means_cover_the_six_levels() {
        for n in [0.0, 0.5, 1.0, 2.0, 4.0, 6.0] {
            assert!(paper_means(n, Method::Proposed).is_some());
        }
        assert_eq!(paper_means(3.0, Method::PfOnly), None);
        assert_eq!(paper_means(2.0, Method::PfOnly), Some((4.3329, 6.5438)));
    }
}
