//! `swarmloc export mcap RUN_DIR`, and what `run --mcap` and `launch --mcap` call once
//! their files are written: a run directory to `run.mcap`.
//!
//! The directory's files are the whole input: `scenario.toml` (models and seed),
//! `inputs.bin` (what the filter consumed) and `trace.csv` (truth, errors, N_eff). The
//! filter is re-run on the input log, as `replay` does, to recover each tick's
//! particles and the agents' covariances, and every tick's estimate is checked against
//! `trace.csv` bit for bit before it is written, so the file shows the run that was
//! recorded. Since it reads no clock, a launch and a `run` of the same trial give the
//! same bytes. The methods are replayed side by side and written tick by tick, so the
//! file is in time order; [`MethodReplay`] is also what the live view
//! (`launch --foxglove`) replays the inputs with, tick by tick as they are recorded.
//!
//! The trace does not record the true heading ψ: a true pose's heading is its
//! direction of travel over the tick before (at tick 0 its scenario start heading).

use crate::args::{InputError, ScenarioInputError};
use crate::output::Csv;
use crate::record::inputlog::{self, Record, TickInputs};
use crate::record::mcapfile::{self, McapWriter};
use crate::record::messages::{self, Frame};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use nalgebra::Vector2;
use std::path::{Path, PathBuf};
use swarmloc_common::rng::StreamRng;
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

/// One trace row of one method, as numbers: what a [`Frame`] takes from `trace.csv`
/// (or, live, from the recorder's row).
#[derive(Debug, Clone)]
pub struct TraceRow {
    pub tick: u32,
    pub target_err_m: f64,
    pub agent_err_m: f64,
    /// The estimate θ̂ the row recorded, checked against the replayed filter's.
    pub target: Vector2<f64>,
    pub n_eff: f64,
    pub resampled: bool,
    pub controls: Vec<f64>,
    pub true_xy: Vec<Vector2<f64>>,
}

impl From<&crate::trace::TickRecord> for TraceRow {
    fn from(r: &crate::trace::TickRecord) -> Self {
        Self {
            tick: r.tick,
            target_err_m: r.target_err_m,
            agent_err_m: r.agent_err_m,
            target: r.target_est,
            n_eff: r.n_eff,
            resampled: r.resampled,
            controls: r.controls.clone(),
            true_xy: r.agent_true.clone(),
        }
    }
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
            target: Vector2::new(trace.f64(r, tx)?, trace.f64(r, ty)?),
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
        .map_err(ScenarioInputError::Invalid)?;
    let records = inputlog::read(dir).map_err(bad)?;
    let trace = Csv::read(&dir.join("trace.csv")).map_err(bad)?;
    let methods = inputlog::methods(&records, dir).map_err(bad)?;
    let mut per_method = Vec::with_capacity(methods.len());
    for &method in &methods {
        let ticks: Vec<&TickInputs> = records
            .iter()
            .filter_map(|r| match r {
                Record::Tick(t) if t.method == method => Some(t),
                _ => None,
            })
            .collect();
        let rows = trace_rows(&trace, method, scenario.n_agents()).context("reading trace.csv")?;
        if rows.len() != ticks.len() + 1 {
            bail!(
                "{method}: trace.csv has {} rows but the input log {} ticks (and the prior)",
                rows.len(),
                ticks.len()
            );
        }
        per_method.push((MethodReplay::new(&scenario, method), ticks, rows));
    }
    let path = dir.join(mcapfile::FILE_NAME);
    let mut w = McapWriter::create(&path, scenario.motion().dt_s, &methods)?;
    let mut messages = 0;
    // Tick by tick, every method's row n before any method's row n + 1: the file is in
    // time order (the methods' rows share their ticks).
    let n_rows = per_method
        .iter()
        .map(|(_, _, rows)| rows.len())
        .max()
        .unwrap_or(0);
    for n in 0..n_rows {
        for (replay, ticks, rows) in &mut per_method {
            let Some(row) = rows.get(n) else { continue };
            let inputs = n.checked_sub(1).map(|k| ticks[k]);
            w.write(&replay.step(inputs, row)?)?;
            messages += messages::CHANNELS.len() as u64;
        }
    }
    w.finish()?;
    Ok(Written {
        path,
        messages,
        channels: methods.len() * messages::CHANNELS.len(),
    })
}

/// One method's filter re-run on its input log, a trace row at a time: the frame of
/// each row, with its estimate checked against the row bit for bit.
pub struct MethodReplay {
    method: Method,
    filter: Filter,
    rng: StreamRng,
    starts: Vec<Pose>,
    target: Vector2<f64>,
    true_poses: Vec<Pose>,
    samples: Vec<(f64, Option<f64>)>,
    rows: usize,
}

impl MethodReplay {
    pub fn new(scenario: &Scenario, method: Method) -> Self {
        let (filter, rng) = Filter::prior(scenario, method);
        Self {
            method,
            filter,
            rng,
            starts: scenario.initial_poses(),
            target: swarmloc_agent::true_emitter_start(scenario, 0, scenario.seed()),
            true_poses: Vec::new(),
            samples: Vec::new(),
            rows: 0,
        }
    }

    /// The frame of the next row, `row`, after the filter consumed `inputs` (None for
    /// the row of tick 0, the prior).
    pub fn step<'a>(&'a mut self, inputs: Option<&TickInputs>, row: &'a TraceRow) -> Result<Frame<'a>> {
        let method = self.method;
        let n_v = self.starts.len();
        let n = self.rows;
        self.samples = vec![(0.0, None); n_v];
        match (n, inputs) {
            (0, None) => {}
            (n, Some(t)) if n > 0 => {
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
                self.filter.update(&applied, &z, &mut self.rng);
                self.samples = applied.into_iter().zip(z).collect();
            }
            _ => bail!("{method}: row {n} of trace.csv without its inputs (or the prior with some)"),
        }
        let m = self.filter.belief().target_mean();
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
        if !same(m.x, row.target.x) || !same(m.y, row.target.y) {
            bail!(
                "{method}: the input log does not reproduce trace.csv at tick {} (see `swarmloc replay`)",
                row.tick
            );
        }
        let previous = std::mem::take(&mut self.true_poses);
        self.true_poses = row
            .true_xy
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let heading = match previous.get(i) {
                    Some(q) if n > 0 => (p.y - q.y).atan2(p.x - q.x),
                    _ => self.starts[i].z,
                };
                Pose::new(p.x, p.y, heading)
            })
            .collect();
        self.rows += 1;
        Ok(Frame {
            tick: row.tick,
            method,
            belief: self.filter.belief(),
            true_target: self.target,
            true_poses: &self.true_poses,
            target_err_m: row.target_err_m,
            agent_err_m: row.agent_err_m,
            n_eff: row.n_eff,
            resampled: row.resampled,
            controls: &row.controls,
            samples: &self.samples,
        })
    }
}
