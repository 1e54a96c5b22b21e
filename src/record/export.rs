//! `swarmloc export mcap RUN_DIR`, and what `run --mcap` and `launch --mcap` call once
//! their files are written: a run directory to `run.mcap`.
//!
//! The directory's files are the whole input: `scenario.toml` (models and seed),
//! `inputs.bin` (what the filter consumed) and `trace.csv` (truth, errors, N_eff). The
//! filter is re-run on the input log, as `replay` does, to recover each tick's
//! particles and the agents' covariances, and every tick's estimate is checked against
//! `trace.csv` bit for bit before it is written, so the file shows the run that was
//! recorded. Since it reads no clock, a launch and a `run` of the same trial give the
//! same bytes.
//!
//! The trace does not record the true heading ψ: a true pose's heading is its
//! direction of travel over the tick before (at tick 0 its scenario start heading).

use crate::args::InputError;
use crate::output::Csv;
use crate::record::inputlog::{self, Record, TickInputs};
use crate::record::mcapfile::{self, Frame, McapWriter};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use nalgebra::Vector2;
use std::path::{Path, PathBuf};
use swarmloc_common::{Method, Pose, Scenario};
use swarmloc_estimator::Filter;

#[derive(Debug, Subcommand)]
pub enum ExportCommand {
    /// A finished run directory as `run.mcap` (for Foxglove), beside its other files.
    Mcap(McapArgs),
}

#[derive(Debug, Clone, Args)]
pub struct McapArgs {
    /// A run directory of `run` or `launch` (scenario.toml, inputs.bin, trace.csv).
    pub run_dir: PathBuf,
}

pub fn run(cmd: &ExportCommand) -> Result<()> {
    match cmd {
        ExportCommand::Mcap(a) => {
            let written = write_run_mcap(&a.run_dir)?;
            println!(
                "{}: {} messages on {} channels",
                written.path.display(),
                written.messages,
                written.channels
            );
            Ok(())
        }
    }
}

/// What [`write_run_mcap`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    pub path: PathBuf,
    pub messages: u64,
    pub channels: usize,
}

/// One method's rows of `trace.csv`, as numbers.
struct TraceRow {
    tick: u32,
    target_err_m: f64,
    agent_err_m: f64,
    target: [String; 2],
    n_eff: f64,
    resampled: bool,
    controls: Vec<f64>,
    true_xy: Vec<Vector2<f64>>,
}

fn trace_rows(trace: &Csv, method: Method, n_v: usize) -> Result<Vec<TraceRow>> {
    let c = |n: &str| trace.col(n);
    let (tick, m, te, ae, tx, ty, ne, rs) = (
        c("tick")?,
        c("method")?,
        c("target_err_m")?,
        c("agent_err_m")?,
        c("target_x")?,
        c("target_y")?,
        c("n_eff")?,
        c("resampled")?,
    );
    let per_agent =
        |name: &str| -> Result<Vec<usize>> { (0..n_v).map(|i| c(&format!("{name}_{i}"))).collect() };
    let (u, x, y) = (per_agent("u")?, per_agent("true_x")?, per_agent("true_y")?);
    let mut rows = Vec::new();
    for r in 0..trace.rows.len() {
        if trace.method(r, m)? != method {
            continue;
        }
        rows.push(TraceRow {
            tick: trace.f64(r, tick)? as u32,
            target_err_m: trace.f64(r, te)?,
            agent_err_m: trace.f64(r, ae)?,
            target: [trace.rows[r][tx].clone(), trace.rows[r][ty].clone()],
            n_eff: trace.f64(r, ne)?,
            resampled: trace.rows[r][rs] == "1",
            controls: u.iter().map(|&k| trace.f64(r, k)).collect::<Result<_>>()?,
            true_xy: x
                .iter()
                .zip(&y)
                .map(|(&a, &b)| Ok(Vector2::new(trace.f64(r, a)?, trace.f64(r, b)?)))
                .collect::<Result<_>>()?,
        });
    }
    Ok(rows)
}

/// Writes `run.mcap` into `dir` from the run's files.
pub fn write_run_mcap(dir: &Path) -> Result<Written> {
    let bad = |e: anyhow::Error| InputError(format!("{e:#}"));
    let scenario_path = dir.join("scenario.toml");
    let text = std::fs::read_to_string(&scenario_path)
        .map_err(|e| InputError(format!("cannot read {}: {e}", scenario_path.display())))?;
    let scenario = Scenario::from_toml(&text, &scenario_path.display().to_string())
        .map_err(|e| InputError(e.to_string()))?;
    let records = inputlog::read(dir).map_err(bad)?;
    let trace = Csv::read(&dir.join("trace.csv")).map_err(bad)?;
    let methods = inputlog::methods(&records, dir).map_err(bad)?;
    let path = dir.join(mcapfile::FILE_NAME);
    let mut w = McapWriter::create(&path, scenario.motion.dt_s)?;
    let mut messages = 0;
    let target = swarmloc_agent::true_target(&scenario, scenario.seed);
    // Method by method, each tick as it is replayed: one belief in memory at a time.
    for &method in &methods {
        let ticks: Vec<&TickInputs> = records
            .iter()
            .filter_map(|r| match r {
                Record::Tick(t) if t.method == method => Some(t),
                _ => None,
            })
            .collect();
        let rows = trace_rows(&trace, method, scenario.n_agents()).context("reading trace.csv")?;
        messages += write_method(&mut w, &scenario, method, &ticks, &rows, target)?;
    }
    w.finish()?;
    Ok(Written {
        path,
        messages,
        channels: methods.len() * mcapfile::CHANNELS.len(),
    })
}

fn write_method(
    w: &mut McapWriter<std::io::BufWriter<std::fs::File>>,
    scenario: &Scenario,
    method: Method,
    ticks: &[&TickInputs],
    rows: &[TraceRow],
    target: Vector2<f64>,
) -> Result<u64> {
    let n_v = scenario.n_agents();
    let (mut filter, mut rng) = Filter::prior(scenario, method);
    let starts = scenario.initial_poses();
    let mut true_poses: Vec<Pose> = Vec::with_capacity(n_v);
    let mut messages = 0;
    if rows.len() != ticks.len() + 1 {
        bail!(
            "{method}: trace.csv has {} rows but the input log {} ticks (and the prior)",
            rows.len(),
            ticks.len()
        );
    }
    for (n, row) in rows.iter().enumerate() {
        let mut samples = vec![(0.0, None); n_v];
        if n > 0 {
            let t = ticks[n - 1];
            if t.tick != row.tick || t.controls.len() != n_v {
                bail!(
                    "{method}: the input log's tick {} does not match trace.csv's {}",
                    t.tick,
                    row.tick
                );
            }
            // As the filter ran: the applied angle (the command if nothing came), and
            // a NaN SNR for a tick without that agent's measurement.
            let mut applied = t.controls.clone();
            let mut z = vec![None; n_v];
            for s in t.samples.iter().filter(|s| (s.agent as usize) < n_v) {
                applied[s.agent as usize] = s.bank_rad;
                z[s.agent as usize] = (!s.snr.is_nan()).then_some(s.snr);
            }
            filter.update(&applied, &z, &mut rng);
            samples = applied.into_iter().zip(z).collect();
        }
        let b = filter.belief();
        let m = b.target_mean();
        if [m.x.to_string(), m.y.to_string()] != row.target {
            bail!(
                "{method}: the input log does not reproduce trace.csv at tick {} (see `swarmloc replay`)",
                row.tick
            );
        }
        let previous = std::mem::take(&mut true_poses);
        true_poses = row
            .true_xy
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let heading = match previous.get(i) {
                    Some(q) if n > 0 => (p.y - q.y).atan2(p.x - q.x),
                    _ => starts[i].z,
                };
                Pose::new(p.x, p.y, heading)
            })
            .collect();
        w.write(&Frame {
            tick: row.tick,
            method,
            belief: b,
            true_target: target,
            true_poses: &true_poses,
            target_err_m: row.target_err_m,
            agent_err_m: row.agent_err_m,
            n_eff: row.n_eff,
            resampled: row.resampled,
            controls: &row.controls,
            samples: &samples,
        })?;
        messages += mcapfile::CHANNELS.len() as u64;
    }
    Ok(messages)
}
