//! The launcher's recorder: it assembles trace rows from what arrives on the wire
//! (the agents' samples for the applied bank angles, their true poses, the estimate
//! summaries), in tick order, with the same `tick_record` as `swarmloc run`, and
//! appends each finished row to `trace.csv`. With [`Recorder::log_inputs`] it also
//! appends each finished tick's inputs (the planner's controls and every agent's
//! applied bank angle and SNR, as received) to `inputs.bin` and `inputs.csv`, the log
//! `swarmloc replay` reads.

use crate::inputlog::{self, LogWriter, Record, TickInputs};
use crate::output;
use crate::roles;
use crate::trial::tick_record;
use anyhow::{Context, Result, bail};
use nalgebra::Vector2;
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::Path;
use std::time::Instant;
use swarmloc_agent::true_target;
use swarmloc_common::Scenario;
use swarmloc_common::wire::{AgentSample, Control, EstimateSummary, Truth};

/// What the recorder has of one tick so far.
#[derive(Default)]
pub struct Pending {
    /// (applied bank angle, SNR) per agent, from the agents' samples.
    applied: BTreeMap<usize, (f64, f64)>,
    truth: BTreeMap<usize, [f64; 3]>,
    estimate: Option<EstimateSummary>,
    /// The planner's controls for this tick (none under `--pace realtime` when the
    /// planner skipped the tick).
    commanded: Option<Vec<f64>>,
}

/// The recorder: assembles rows from samples (the applied bank angles), truth and
/// estimates, in tick order,
/// and appends each finished row to `trace.csv` (flushed, so a stopped run leaves
/// every finished tick).
pub struct Recorder {
    scenario: Scenario,
    method: swarmloc_common::Method,
    target: Vector2<f64>,
    pending: BTreeMap<u32, Pending>,
    next: u32,
    /// The summary of the rows written so far (the rows themselves are on disk only).
    pub summary: crate::cmd_run::SummaryAcc,
    trace: std::io::BufWriter<std::fs::File>,
    inputs: Option<LogWriter>,
    /// When the rows of tick 0 and of the last tick were written.
    pub first_row: Option<Instant>,
    pub last_row: Option<Instant>,
}

impl Recorder {
    pub fn new(scenario: &Scenario, method: swarmloc_common::Method, trace_path: &Path) -> Result<Self> {
        let file = std::fs::File::create(trace_path)
            .with_context(|| format!("failed to create {}", trace_path.display()))?;
        let mut trace = std::io::BufWriter::new(file);
        writeln!(trace, "{}", output::trace_header(scenario.n_agents()))?;
        trace.flush()?;
        Ok(Self {
            scenario: scenario.clone(),
            method,
            target: true_target(scenario, scenario.seed),
            pending: BTreeMap::new(),
            next: 0,
            summary: Default::default(),
            trace,
            inputs: None,
            first_row: None,
            last_row: None,
        })
    }

    /// Also writes the input log (`inputs.bin`, `inputs.csv`) into `dir`: its header
    /// now, then one record per finished tick.
    pub fn log_inputs(&mut self, dir: &Path) -> Result<()> {
        let mut log = LogWriter::create(dir)?;
        log.write(&Record::Header {
            format: inputlog::FORMAT,
            method: self.method,
            seed: self.scenario.seed,
            n_agents: self.n_agents() as u32,
        })?;
        self.inputs = Some(log);
        Ok(())
    }

    fn n_agents(&self) -> usize {
        self.scenario.n_agents()
    }

    /// Whether `tick` is one the recorder still waits for; logs why not.
    fn wanted(&self, tick: u32, what: &str) -> bool {
        if tick < self.next || tick > self.scenario.ticks {
            eprintln!(
                "recorder: rejected {what} of tick {tick} (next {}, last {})",
                self.next, self.scenario.ticks
            );
            false
        } else {
            true
        }
    }

    pub fn sample(&mut self, agent_idx: usize, a: &AgentSample) {
        match a.validate(a.tick, agent_idx, self.n_agents()) {
            Err(e) => eprintln!("recorder: rejected a sample of agent {agent_idx}: {e}"),
            Ok(()) if a.tick == 0 => eprintln!("recorder: rejected a sample for tick 0"),
            Ok(()) => {
                if self.wanted(a.tick, "a sample") {
                    self.pending
                        .entry(a.tick)
                        .or_default()
                        .applied
                        .insert(agent_idx, (a.bank_rad, a.snr));
                }
            }
        }
    }

    pub fn control(&mut self, c: &Control) {
        match c.validate(1, self.n_agents()) {
            Err(e) => eprintln!("recorder: rejected a control: {e}"),
            Ok(()) => {
                if self.wanted(c.tick, "a control") {
                    self.pending.entry(c.tick).or_default().commanded = Some(c.controls().to_vec());
                }
            }
        }
    }

    pub fn truth(&mut self, t: &Truth) {
        match t.validate(self.n_agents()) {
            Err(e) => eprintln!("recorder: rejected a true pose: {e}"),
            Ok(i) => {
                if self.wanted(t.tick, "a true pose") {
                    self.pending.entry(t.tick).or_default().truth.insert(i, t.pose);
                }
            }
        }
    }

    pub fn estimate(&mut self, e: &EstimateSummary) {
        if let Err(err) = e.validate(self.n_agents()) {
            eprintln!("recorder: rejected an estimate: {err}");
        } else if self.wanted(e.tick, "an estimate") {
            self.pending.entry(e.tick).or_default().estimate = Some(*e);
        }
    }

    /// Writes every row that is complete, in order; true once the last one is written.
    pub fn flush_ready(&mut self) -> Result<bool> {
        let n_v = self.n_agents();
        while self.next <= self.scenario.ticks {
            let t = self.next;
            let Some(p) = self.pending.get(&t) else { break };
            let complete = p.estimate.is_some() && p.truth.len() == n_v && (t == 0 || p.applied.len() == n_v);
            if !complete {
                // Lockstep: a later tick complete means this one lost a message.
                if self
                    .pending
                    .range(t + 1..)
                    .any(|(_, q)| q.estimate.is_some() && q.truth.len() == n_v)
                {
                    bail!(
                        "the recorder lost a message of tick {t} (it fell more than {} ticks behind)",
                        roles::RECORDER_BUFFER
                    );
                }
                break;
            }
            let p = self.pending.remove(&t).expect("present");
            let e = p.estimate.expect("complete");
            // Tick 0 is the prior, before any command.
            let controls: Vec<f64> = (0..n_v).map(|i| p.applied.get(&i).map_or(0.0, |a| a.0)).collect();
            let agent_est = (0..n_v)
                .map(|i| Vector2::new(e.agent_mean[2 * i], e.agent_mean[2 * i + 1]))
                .collect();
            let agent_true = (0..n_v)
                .map(|i| Vector2::new(p.truth[&i][0], p.truth[&i][1]))
                .collect();
            let mut rec = tick_record(
                t,
                self.method,
                Vector2::new(e.target_mean[0], e.target_mean[1]),
                agent_est,
                agent_true,
                &self.target,
                &controls,
                e.n_eff,
                e.resampled == 1,
            );
            // What the agents measured (under `--pace realtime` the estimator may have
            // treated a late one as missing; its log says which).
            rec.samples = (0..n_v).map(|i| p.applied.get(&i).map(|a| a.1)).collect();
            writeln!(self.trace, "{}", output::trace_row(&rec))?;
            self.trace.flush()?;
            if let Some(log) = &mut self.inputs
                && t > 0
            {
                log.write(&Record::Tick(TickInputs {
                    method: self.method,
                    tick: t,
                    // A skipped tick (realtime pace) had no command: the agents held
                    // the previous one, which is what they report as applied.
                    controls: p.commanded.clone().unwrap_or_else(|| controls.clone()),
                    samples: p
                        .applied
                        .iter()
                        .map(|(&i, &(bank_rad, snr))| inputlog::Sample {
                            agent: i as u32,
                            bank_rad,
                            snr,
                        })
                        .collect(),
                }))?;
            }
            self.summary.add(&rec);
            let now = Instant::now();
            self.first_row.get_or_insert(now);
            self.last_row = Some(now);
            self.next += 1;
        }
        Ok(self.next > self.scenario.ticks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmloc_common::wire;

    fn sample(tick: u32, i: usize) -> AgentSample {
        AgentSample::new(tick, i, 0.1, 1.0, 0)
    }

    fn estimate(tick: u32, n_agents: usize) -> EstimateSummary {
        EstimateSummary {
            version: wire::PROTOCOL_VERSION,
            tick,
            n_agents: n_agents as u32,
            resampled: 0,
            stamp_ns: 0,
            n_eff: 10.0,
            target_mean: [1.0, 2.0],
            target_cov: [1.0, 0.0, 0.0, 1.0],
            agent_mean: [0.0; 2 * wire::MAX_AGENTS],
        }
    }

    fn recorder(ticks: u32) -> (Recorder, tempfile::TempDir) {
        let mut s = Scenario::default_paper();
        s.agents.count = 2;
        s.ticks = ticks;
        let d = tempfile::tempdir().unwrap();
        let r = Recorder::new(&s, swarmloc_common::Method::Proposed, &d.path().join("trace.csv")).unwrap();
        (r, d)
    }

    fn feed(r: &mut Recorder, tick: u32) {
        for i in 0..2 {
            r.truth(&Truth::new(tick, i, [0.0, 0.0, 0.0], 0));
            if tick > 0 {
                r.sample(i, &sample(tick, i));
            }
        }
        r.estimate(&estimate(tick, 2));
    }

    #[test]
    fn rows_are_written_in_tick_order_once_complete() {
        let (mut r, d) = recorder(2);
        feed(&mut r, 0);
        // Tick 1 lacks agent 1's sample: nothing past tick 0 yet.
        r.truth(&Truth::new(1, 0, [0.0; 3], 0));
        r.truth(&Truth::new(1, 1, [0.0; 3], 0));
        r.sample(0, &sample(1, 0));
        r.estimate(&estimate(1, 2));
        assert!(!r.flush_ready().unwrap());
        assert_eq!(r.summary.rows, 1);
        r.sample(1, &sample(1, 1));
        feed(&mut r, 2);
        assert!(r.flush_ready().unwrap());
        let trace = std::fs::read_to_string(d.path().join("trace.csv")).unwrap();
        let ticks: Vec<&str> = trace
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap())
            .collect();
        assert_eq!(ticks, ["0", "1", "2"]);
        // Tick 1's applied bank angles, u_0 and u_1.
        let row1: Vec<&str> = trace.lines().nth(2).unwrap().split(',').collect();
        assert_eq!((row1[8], row1[13]), ("0.1", "0.1"));
    }

    #[test]
    fn a_hole_in_the_record_fails_loudly() {
        let (mut r, _d) = recorder(3);
        feed(&mut r, 0);
        // Tick 1's estimate never comes, tick 2 is complete: a lost message.
        for i in 0..2 {
            r.truth(&Truth::new(1, i, [0.0; 3], 0));
            r.sample(i, &sample(1, i));
        }
        feed(&mut r, 2);
        assert!(r.flush_ready().unwrap_err().to_string().contains("tick 1"));
    }

    #[test]
    fn bad_messages_are_dropped_not_recorded() {
        let (mut r, _d) = recorder(1);
        r.truth(&Truth::new(0, 5, [0.0; 3], 0));
        r.truth(&Truth::new(0, 0, [f64::NAN, 0.0, 0.0], 0));
        r.estimate(&EstimateSummary {
            version: 99,
            ..estimate(0, 2)
        });
        r.estimate(&estimate(7, 2));
        r.sample(1, &sample(1, 0));
        assert!(
            r.pending
                .values()
                .all(|p| p.truth.is_empty() && p.estimate.is_none() && p.applied.is_empty())
        );
    }
}
