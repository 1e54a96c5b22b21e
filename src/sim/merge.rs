//! `swarmloc montecarlo merge OUT SHARD_DIR…`: the shards of a study (`shard.rs`) back
//! into the files an unsharded study writes, byte for byte (`study.json`'s times
//! aside). Everything is read and checked before anything is written: a missing,
//! duplicated, unfinished or foreign shard is refused with one line naming it (exit 2),
//! and OUT is left as it was.

use crate::args::InputError;
use crate::sim::shard::{self, Manifest, ROWS};
use crate::sim::study::{SNAPSHOT_TICKS, StudyPlan, TrialResult, jobs_of};
use crate::sim::study_files::{ShardTime, ShardTimes, StudyInfo, StudyRun, write_study};
use anyhow::Result;
use clap::Args;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use swarmloc_common::Scenario;

#[derive(Debug, Clone, Args)]
pub struct MergeArgs {
    /// Output directory of the merged study.
    #[arg(value_name = "OUT")]
    pub out: PathBuf,
    /// The shard directories (`montecarlo --shard I/N --out DIR`), every shard once.
    #[arg(value_name = "SHARD_DIR", required = true, num_args = 1..)]
    pub shards: Vec<PathBuf>,
}

/// A checked merge request: OUT and the shard directories.
#[derive(Debug)]
pub struct MergeOptions {
    out: PathBuf,
    shards: Vec<PathBuf>,
}

impl MergeOptions {
    pub fn from_args(a: &MergeArgs) -> Result<Self, InputError> {
        let same = |p: &Path, q: &Path| match (p.canonicalize(), q.canonicalize()) {
            (Ok(a), Ok(b)) => a == b,
            _ => p == q,
        };
        if let Some(d) = a.shards.iter().find(|d| same(d, &a.out)) {
            return Err(InputError(format!(
                "merge: OUT {} is also a shard directory; give another OUT",
                d.display()
            )));
        }
        Ok(Self {
            out: a.out.clone(),
            shards: a.shards.clone(),
        })
    }
}

fn refuse(msg: String) -> anyhow::Error {
    InputError(format!("merge refused: {msg}; nothing written")).into()
}

/// Reads and checks every shard; the error names the one at fault.
fn check(dirs: &[PathBuf]) -> Result<Vec<(PathBuf, Manifest)>> {
    let mut shards: Vec<(PathBuf, Manifest)> = Vec::new();
    for d in dirs {
        let m =
            shard::read_finished(d).map_err(|e| refuse(format!("shard directory {}: {e}", d.display())))?;
        if let Some((d0, m0)) = shards.first()
            && let Some(why) = m0.identity.difference(&m.identity)
        {
            return Err(refuse(format!(
                "shard directory {} is of another study than {} ({why})",
                d.display(),
                d0.display()
            )));
        }
        if let Some((d0, _)) = shards.iter().find(|(_, o)| o.shard_index == m.shard_index) {
            return Err(refuse(format!(
                "shard {} is given twice: {} and {}",
                m.shard(),
                d0.display(),
                d.display()
            )));
        }
        shards.push((d.clone(), m));
    }
    let count = shards[0].1.identity.shard_count;
    let have: HashSet<usize> = shards.iter().map(|(_, m)| m.shard_index).collect();
    if let Some(i) = (0..count).find(|i| !have.contains(i)) {
        let trials = shard::Shard { index: i, count }.trials(shards[0].1.identity.trials_per_level);
        let shown: Vec<String> = trials.iter().take(5).map(usize::to_string).collect();
        return Err(refuse(format!(
            "shard {i}/{count} is missing (trials {}{})",
            shown.join(", "),
            if trials.len() > 5 { ", …" } else { "" }
        )));
    }
    shards.sort_by_key(|(_, m)| m.shard_index);
    Ok(shards)
}

fn read(dir: &Path, name: &str) -> Result<String> {
    std::fs::read_to_string(dir.join(name)).map_err(|e| {
        refuse(format!(
            "shard directory {}: cannot read {name}: {e}",
            dir.display()
        ))
    })
}

pub fn run(opts: &MergeOptions) -> Result<()> {
    let shards = check(&opts.shards)?;
    let (dir0, m0) = &shards[0];
    let id = &m0.identity;
    let toml = read(dir0, "scenario.toml")?;
    if shard::fnv1a64(toml.as_bytes()) != id.scenario_fnv1a64 {
        return Err(refuse(format!(
            "shard directory {}: scenario.toml is not the scenario its manifest names",
            dir0.display()
        )));
    }
    let scenario = Scenario::from_toml(&toml, &dir0.join("scenario.toml").display().to_string())
        .map_err(|e| refuse(format!("shard directory {}: {e}", dir0.display())))?;
    let plan = StudyPlan::new(
        scenario,
        id.levels.clone(),
        id.methods.clone(),
        id.trials_per_level,
        id.base_seed,
        SNAPSHOT_TICKS.to_vec(),
    )
    .map_err(|e| refuse(format!("shard directory {}: manifest.json: {e}", dir0.display())))?;
    if plan.scenario().to_toml() != toml {
        anyhow::bail!("scenario.toml of {} does not read back to itself", dir0.display());
    }
    // Every run's errors, held at once, and the figures: what the study itself holds.
    let runs = (plan.levels().len() * plan.trials() * plan.methods().len()) as u64;
    plan.need("`montecarlo merge`", runs, 0, true).check()?;
    let mut results: Vec<TrialResult> = Vec::new();
    for (d, m) in &shards {
        let rows = shard::parse_rows_file(&plan, &d.join(ROWS), false)
            .map_err(|e| refuse(format!("shard directory {}: {ROWS}: {e}", d.display())))?;
        let want = jobs_of(&plan, &m.trials);
        let got: Vec<_> = rows.iter().map(|r| (r.level_idx, r.trial, r.method)).collect();
        if got != want {
            return Err(refuse(format!(
                "shard directory {}: {ROWS} does not hold exactly the runs of shard {}",
                d.display(),
                m.shard()
            )));
        }
        results.extend(rows);
    }
    shard::sort_results(&plan, &mut results);
    let mut snapshots = Vec::new();
    for name in [
        "snapshot_particles.csv",
        "snapshot_agents.csv",
        "snapshot_ellipses.csv",
        "snapshot_target.csv",
    ] {
        if m0.files.iter().any(|f| f.name == name) {
            snapshots.push((name, read(dir0, name)?));
        }
    }
    let start = shards
        .iter()
        .map(|(_, m)| m.started_unix_s)
        .fold(f64::INFINITY, f64::min);
    let end = shards
        .iter()
        .map(|(_, m)| m.started_unix_s + m.wall_s)
        .fold(f64::NEG_INFINITY, f64::max);
    let info = StudyInfo::new(
        &plan,
        m0.scenario_origin.clone(),
        StudyRun {
            jobs: m0.jobs,
            cores: m0.cores,
            finished_runs: results.len(),
            interrupted: false,
            wall_s: end - start,
            shards: Some(ShardTimes {
                count: shards.len(),
                wall_s_sum: shards.iter().map(|(_, m)| m.wall_s).sum(),
                each: shards
                    .iter()
                    .map(|(_, m)| ShardTime {
                        index: m.shard_index,
                        jobs: m.jobs,
                        cores: m.cores,
                        started_unix_s: m.started_unix_s,
                        wall_s: m.wall_s,
                    })
                    .collect(),
            }),
        },
    );
    let md = write_study(&opts.out, &plan, &results, &snapshots, &info)?;
    println!("{md}");
    println!(
        "{} runs from {} shards (shard wall times: sum {:.1} s, span {:.1} s)",
        results.len(),
        shards.len(),
        info.shards.as_ref().map_or(0.0, |s| s.wall_s_sum),
        info.wall_s
    );
    println!("output: {}", opts.out.display());
    Ok(())
}
