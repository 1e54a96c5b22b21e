//! What a finished study writes (`table1.csv`, `table1.md`, `errors.csv`,
//! `trials.csv`, `scenario.toml`, the snapshot CSVs, `study.json`, the figures), for
//! `montecarlo` and `montecarlo merge` alike, so a merged study is written by the
//! same code from the same values as an unsharded one.

use crate::output;
use crate::sim::study::{StudyPlan, TrialResult};
use crate::sim::{plot, report};
use anyhow::{Context, Result};
use serde::Serialize;
use std::io::Write as _;
use std::path::Path;
use swarmloc_common::Method;

/// `study.json`.
#[derive(Debug, Serialize)]
pub struct StudyInfo {
    pub swarmloc_version: &'static str,
    pub scenario_origin: String,
    pub levels: Vec<f64>,
    pub methods: Vec<Method>,
    pub trials_per_level: usize,
    pub base_seed: u64,
    pub n_particles: usize,
    pub ticks: u32,
    pub jobs: usize,
    pub cores: usize,
    pub finished_runs: usize,
    pub planned_runs: usize,
    pub interrupted: bool,
    /// Unsharded: the study's wall time. Merged: the span from the first shard's
    /// start to the last one's end.
    pub wall_s: f64,
    /// Merged studies only: each shard's threads, cores and times.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shards: Option<ShardTimes>,
}

/// How the study ran: threads, cores, how many of its runs finished, and its time.
pub struct StudyRun {
    pub jobs: usize,
    pub cores: usize,
    pub finished_runs: usize,
    pub interrupted: bool,
    pub wall_s: f64,
    pub shards: Option<ShardTimes>,
}

impl StudyInfo {
    /// `study.json` of `plan`, run as `run` says, its scenario named `scenario_origin`.
    pub fn new(plan: &StudyPlan, scenario_origin: String, run: StudyRun) -> Self {
        Self {
            swarmloc_version: env!("CARGO_PKG_VERSION"),
            scenario_origin,
            levels: plan.levels().to_vec(),
            methods: plan.methods().to_vec(),
            trials_per_level: plan.trials(),
            base_seed: plan.base_seed(),
            n_particles: plan.scenario().filter().particles,
            ticks: plan.scenario().ticks(),
            jobs: run.jobs,
            cores: run.cores,
            finished_runs: run.finished_runs,
            planned_runs: plan.levels().len() * plan.trials() * plan.methods().len(),
            interrupted: run.interrupted,
            wall_s: run.wall_s,
            shards: run.shards,
        }
    }
}

/// The shards a merged study came from.
#[derive(Debug, Serialize)]
pub struct ShardTimes {
    pub count: usize,
    /// The sum of the shards' wall times.
    pub wall_s_sum: f64,
    pub each: Vec<ShardTime>,
}

#[derive(Debug, Serialize)]
pub struct ShardTime {
    pub index: usize,
    pub jobs: usize,
    pub cores: usize,
    pub started_unix_s: f64,
    pub wall_s: f64,
}

/// Writes every file of a study into `out` and returns `table1.md`.
pub fn write_study(
    out: &Path,
    plan: &StudyPlan,
    results: &[TrialResult],
    snapshot_csvs: &[(&str, String)],
    info: &StudyInfo,
) -> Result<String> {
    let table = report::table1(plan, results);
    let md = report::table1_md(plan, &table, results);
    output::write_file(out, "table1.csv", &report::table1_csv(&table))?;
    output::write_file(out, "table1.md", &md)?;
    // Point by point: a long study's curves are never held whole.
    let path = out.join("errors.csv");
    let failed = || format!("failed to write {}", path.display());
    let mut errors = std::io::BufWriter::new(std::fs::File::create(&path).with_context(failed)?);
    report::write_errors_csv(&mut errors, |each| report::each_curve_point(plan, results, each))
        .and_then(|()| errors.flush())
        .with_context(failed)?;
    output::write_file(out, "trials.csv", &report::trials_csv(plan, results))?;
    if let Some(csv) = report::emitters_csv(plan, results) {
        output::write_file(out, "emitters.csv", &csv)?;
    }
    output::write_file(out, "scenario.toml", &plan.scenario().to_toml())?;
    for (name, text) in snapshot_csvs {
        output::write_file(out, name, text)?;
    }
    output::write_file(out, "study.json", &serde_json::to_string_pretty(info)?)?;
    if !results.is_empty() {
        plot::plot_dir(out)?;
    }
    Ok(md)
}
