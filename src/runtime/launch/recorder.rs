//! The launcher's recorder: it assembles trace rows from what arrives on the wire
//! (the estimate summaries, which carry the inputs the filter used, and the agents'
//! true poses), in tick order, with the same `tick_record` as `swarmloc run`, and
//! appends each finished row to `trace.csv`. With [`Recorder::log_inputs`] it also
//! appends each finished tick's inputs (the planner's controls and, per agent, the
//! bank angle and SNR the filter used) to `inputs.bin` and `inputs.csv`, the log
//! `swarmloc replay` reads. It never reads the agents' samples: what reaches the
//! record is what passed the estimator's gate, so a rejected sample cannot.
//!
//! A row needs the estimate of its tick and the true pose of every agent whose sample
//! was used (at tick 0, of every agent). A true pose is published before its sample,
//! so it is in by then; for an agent without a sample (missing, or lost) the pose is
//! used if it came and written as NaN if not, and a dead agent is not waited for.

use crate::args::InputError;
use crate::record::inputlog::{self, LogWriter, Record, TickInputs};
use crate::runtime::latency::TickTiming;
use crate::summary::{Missing, SummaryAcc};
use crate::trace::{self, Estimates, TickRecord, tick_record};
use anyhow::{Context, Result, bail};
use nalgebra::Vector2;
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;
use swarmloc_agent::true_emitter_start;
use swarmloc_common::Scenario;
use swarmloc_common::scenario::START_GATE_CHI2;
use swarmloc_common::wire::{AgentStart, Control, EstimateSummary, Truth};

/// What takes each finished row and its tick's inputs (None at tick 0) besides the
/// files: the live view's sender. It must not block.
pub type LiveHook = Box<dyn FnMut(&TickRecord, Option<&TickInputs>) + Send>;

/// What the recorder has of one tick so far.
#[derive(Default)]
pub struct Pending {
    truth: BTreeMap<usize, [f64; 3]>,
    /// Boxed: a pending tick holding only true poses stays small.
    estimate: Option<Box<EstimateSummary>>,
    /// The planner's controls for this tick (none under `--pace realtime` when the
    /// planner skipped the tick), and how long it planned them (µs).
    commanded: Option<(Vec<f64>, u32)>,
}

/// The recorder: assembles rows from estimates and truth, in tick order, and appends
/// each finished row to `trace.csv` (flushed, so a stopped run leaves every finished
/// tick).
pub struct Recorder {
    scenario: Scenario,
    method: swarmloc_common::Method,
    target: Vector2<f64>,
    pending: BTreeMap<u32, Pending>,
    next: u32,
    /// Agents whose process is gone: their true poses are not waited for.
    gone: Vec<bool>,
    /// The summary of the rows written so far (the rows themselves are on disk only).
    pub summary: SummaryAcc,
    /// Per agent, the ticks written without its sample.
    pub missing: Vec<Missing>,
    /// The estimator's rejection counts as of the last row.
    pub rejected: [u32; swarmloc_common::wire::REJECTION_KINDS],
    /// Each written tick's period and runtime overhead.
    pub timing: TickTiming,
    trace: std::io::BufWriter<std::fs::File>,
    inputs: Option<LogWriter>,
    /// Where each finished row and its inputs also go (the live view).
    live: Option<LiveHook>,
    /// When the rows of tick 0 and of the last tick were written.
    pub first_row: Option<Instant>,
    pub last_row: Option<Instant>,
    /// Rows written so far, for a progress display.
    rows_written: Option<Arc<AtomicUsize>>,
    /// Agents whose reported tick-0 pose must lie within the prior of their scenario
    /// start (external agents, when the scenario gives `[[agents.start]]`).
    check_start: Vec<bool>,
    /// The first agent whose start was beyond its prior: fails the run.
    start_mismatch: Option<String>,
    /// The starts agents reported (`AgentStart`), by agent: the estimator's prior of
    /// those agents, logged as start records with the row of tick 0.
    reported: BTreeMap<usize, [f64; 3]>,
}

impl Recorder {
    pub fn new(scenario: &Scenario, method: swarmloc_common::Method, trace_path: &Path) -> Result<Self> {
        let file = std::fs::File::create(trace_path)
            .with_context(|| format!("failed to create {}", trace_path.display()))?;
        let mut trace = std::io::BufWriter::new(file);
        writeln!(trace, "{}", trace::trace_header(trace::Columns::of(scenario)))?;
        trace.flush()?;
        Ok(Self {
            scenario: scenario.clone(),
            method,
            target: true_emitter_start(scenario, 0, scenario.seed()),
            pending: BTreeMap::new(),
            next: 0,
            gone: vec![false; scenario.n_agents()],
            summary: SummaryAcc::of(scenario),
            missing: vec![Missing::default(); scenario.n_agents()],
            rejected: Default::default(),
            timing: Default::default(),
            trace,
            inputs: None,
            live: None,
            first_row: None,
            last_row: None,
            rows_written: None,
            check_start: vec![false; scenario.n_agents()],
            start_mismatch: None,
            reported: BTreeMap::new(),
        })
    }

    /// Checks the tick-0 pose of each agent in `agents` (the external ones) against its
    /// scenario start, if the scenario gives starts: one beyond the prior fails the
    /// run, naming the agent, since the filter would start from a wrong prior.
    pub fn check_starts(mut self, agents: &[usize]) -> Self {
        if !self.scenario.agents().start.is_empty() {
            for &i in agents {
                if let Some(c) = self.check_start.get_mut(i) {
                    *c = true;
                }
            }
        }
        self
    }

    /// Also hands every finished row and the tick's inputs (None at tick 0) to `live`,
    /// which must not block.
    pub fn live(&mut self, live: Option<LiveHook>) {
        self.live = live;
    }

    /// Also counts every row written into `rows` (a progress display reads it).
    pub fn count_rows(mut self, rows: Arc<AtomicUsize>) -> Self {
        self.rows_written = Some(rows);
        self
    }

    /// Also writes the input log (`inputs.bin`, `inputs.csv`) into `dir`: its header
    /// now, then one record per finished tick.
    pub fn log_inputs(&mut self, dir: &Path) -> Result<()> {
        let mut log = LogWriter::create(dir)?;
        log.write(&Record::Header {
            format: inputlog::FORMAT,
            method: self.method,
            seed: self.scenario.seed(),
            n_agents: self.n_agents() as u32,
        })?;
        self.inputs = Some(log);
        Ok(())
    }

    /// Also indexes the input log into `index` every `every` ticks (where the record
    /// after the tick starts): a restarted estimator seeks there
    /// (`estimator::resume`). After [`Self::log_inputs`].
    pub fn index_inputs(&mut self, index: &Path, every: u32) -> Result<()> {
        if let Some(log) = self.inputs.take() {
            self.inputs = Some(log.with_index(index, every)?);
        }
        Ok(())
    }

    fn n_agents(&self) -> usize {
        self.scenario.n_agents()
    }

    /// The next tick whose row is to be written.
    pub fn next_tick(&self) -> u32 {
        self.next
    }

    /// Agent `i`'s process is gone: write its rows without waiting for its true pose.
    pub fn agent_gone(&mut self, i: usize) {
        if let Some(g) = self.gone.get_mut(i) {
            *g = true;
        }
    }

    /// Agent `i` is back (a remote agent whose link came back): its true poses are
    /// waited for again.
    pub fn agent_back(&mut self, i: usize) {
        if let Some(g) = self.gone.get_mut(i) {
            *g = false;
        }
    }

    /// Whether `tick` is one the recorder still waits for; logs why not.
    fn wanted(&self, tick: u32, what: &str) -> bool {
        if tick < self.next || tick > self.scenario.ticks() {
            tracing::warn!(
                "recorder: rejected {what} of tick {tick} (next {}, last {})",
                self.next,
                self.scenario.ticks()
            );
            false
        } else {
            true
        }
    }

    pub fn control(&mut self, c: &Control) {
        match c.validate(1, self.n_agents()) {
            Err(e) => tracing::warn!("recorder: rejected a control: {e}"),
            // A control again for a tick already written: a restarted planner
            // replanned a belief it was sent again (the same control). Dropped quietly.
            Ok(()) if c.tick < self.next => {}
            Ok(()) => {
                if self.wanted(c.tick, "a control") {
                    // The first control of a tick is kept (a replanned one is equal).
                    self.pending
                        .entry(c.tick)
                        .or_default()
                        .commanded
                        .get_or_insert_with(|| (c.controls().to_vec(), c.plan_us));
                }
            }
        }
    }

    /// Agent `i`'s reported start (its `agent/<i>/start` service): the first valid one
    /// before the row of tick 0 is what the estimator, which takes the first valid one
    /// before tick 0, built that agent's prior from. Its tick-0 pose is then checked
    /// against this start, not the scenario's.
    pub fn start(&mut self, i: usize, s: &AgentStart) {
        if let Err(e) = s.validate(i, self.n_agents()) {
            tracing::warn!("recorder: rejected a start of agent {i}: {e}");
        } else if self.next > 0 {
            tracing::warn!("recorder: ignored a start of agent {i} after tick 0");
        } else if let std::collections::btree_map::Entry::Vacant(v) = self.reported.entry(i) {
            v.insert(s.pose);
            self.scenario = self.scenario.with_start(i, &swarmloc_common::Pose::from(s.pose));
        }
    }

    pub fn truth(&mut self, t: &Truth) {
        match t.validate(self.n_agents()) {
            Err(e) => tracing::warn!("recorder: rejected a true pose: {e}"),
            // A true pose that comes after its row was written (an agent without a
            // sample that tick) is dropped quietly: the row says NaN.
            Ok(_) if t.tick < self.next => {}
            Ok(i) => {
                // An unknown pose (all NaN: the agent did not say) is not checked.
                let known = t.pose.iter().all(|v| v.is_finite());
                if t.tick == 0 && self.check_start[i] && known && self.start_mismatch.is_none() {
                    let pose = swarmloc_common::Pose::from(t.pose);
                    let d2 = self.scenario.start_distance2(i, &pose);
                    if d2.is_nan() || d2 > START_GATE_CHI2 {
                        let s = self.scenario.initial_poses()[i];
                        self.start_mismatch = Some(format!(
                            "agent {i} reported its start at (x, y, psi) = ({}, {}, {}), beyond the prior of its \
                             {} start ({}, {}, {}): squared Mahalanobis distance {d2:.1} > \
                             {START_GATE_CHI2} (chi-square, 3 dof, 99.9 %); fix `[[agents.start]]` or \
                             `agents.start_cov`",
                            pose.x,
                            pose.y,
                            pose.z,
                            if self.reported.contains_key(&i) {
                                "reported"
                            } else {
                                "scenario"
                            },
                            s.x,
                            s.y,
                            s.z
                        ));
                    }
                }
                if self.wanted(t.tick, "a true pose") {
                    self.pending.entry(t.tick).or_default().truth.insert(i, t.pose);
                }
            }
        }
    }

    pub fn estimate(&mut self, e: &EstimateSummary) {
        if let Err(err) = e.validate(self.n_agents()) {
            tracing::warn!("recorder: rejected an estimate: {err}");
        } else if self.wanted(e.tick, "an estimate") {
            self.pending.entry(e.tick).or_default().estimate = Some(Box::new(*e));
        }
    }

    /// Whether the row of `t` has all it waits for.
    fn complete(&self, t: u32) -> bool {
        let Some(e) = self.pending.get(&t).and_then(|p| p.estimate.as_ref()) else {
            return false;
        };
        let p = &self.pending[&t];
        let next_estimate = self.pending.get(&(t + 1)).is_some_and(|q| q.estimate.is_some());
        next_estimate
            || (0..self.n_agents())
                .all(|i| p.truth.contains_key(&i) || self.gone[i] || (t > 0 && !e.was_sampled(i)))
    }

    /// Writes every row that is complete, in order; true once the last one is written.
    pub fn flush_ready(&mut self) -> Result<bool> {
        if let Some(e) = self.start_mismatch.take() {
            return Err(InputError(e).into());
        }
        while self.next <= self.scenario.ticks() {
            let t = self.next;
            if !self.complete(t) {
                // Lockstep: a later estimate means this tick's was lost. The estimator
                // waits for a recorder with a full queue (`ipc::estimate_publisher`),
                // so this is a defect, never load: fail rather than write a hole.
                if self.pending.range(t + 1..).any(|(_, q)| q.estimate.is_some()) {
                    bail!(
                        "the recorder lost a message of tick {t} (the estimate of a later tick came first)"
                    );
                }
                break;
            }
            let pending = self.pending.remove(&t).expect("complete");
            self.write_tick(t, pending)?;
        }
        Ok(self.next > self.scenario.ticks())
    }

    /// Writes the complete tick `t`: its row, its inputs (and at tick 0 the reported
    /// starts) into the log, both to the live view; then counts it.
    fn write_tick(&mut self, t: u32, pending: Pending) -> Result<()> {
        let e = pending.estimate.as_deref().expect("complete");
        let row = self.row(t, &pending, e);
        writeln!(
            self.trace,
            "{}",
            trace::trace_row(&row, trace::Columns::of(&self.scenario))
        )?;
        self.trace.flush()?;
        let inputs = (t > 0).then(|| self.inputs_of(t, &pending, e));
        if t == 0
            && let Some(log) = &mut self.inputs
        {
            for (&agent, &pose) in &self.reported {
                log.write(&Record::Start {
                    method: self.method,
                    agent: agent as u32,
                    pose,
                })?;
            }
        }
        if let Some(inputs) = &inputs {
            for (agent_idx, m) in self.missing.iter_mut().enumerate() {
                if !e.was_sampled(agent_idx) {
                    m.add(t);
                }
            }
            if let Some(log) = &mut self.inputs {
                log.write(&Record::Tick(inputs.clone()))?;
            }
        }
        if let Some(live) = &mut self.live {
            live(&row, inputs.as_ref());
        }
        self.rejected = e.rejected;
        self.timing.add(
            t,
            e.stamp_ns,
            e.update_ns,
            pending.commanded.as_ref().map(|c| c.1),
        );
        self.summary.add(&row);
        let now = Instant::now();
        self.first_row.get_or_insert(now);
        self.last_row = Some(now);
        self.next += 1;
        if let Some(rows) = &self.rows_written {
            rows.store(self.next as usize, Ordering::Relaxed);
        }
        Ok(())
    }

    /// The trace row of tick `t` from its estimate `e` and the true poses that came
    /// (NaN for an agent whose pose did not).
    fn row(&self, t: u32, pending: &Pending, e: &EstimateSummary) -> TickRecord {
        let n_v = self.n_agents();
        let controls = e.bank_rad[..n_v].to_vec();
        let agent_est = (0..n_v)
            .map(|i| Vector2::new(e.agent_mean[2 * i], e.agent_mean[2 * i + 1]))
            .collect();
        let agent_true = (0..n_v)
            .map(|i| {
                pending
                    .truth
                    .get(&i)
                    .map_or(Vector2::repeat(f64::NAN), |q| Vector2::new(q[0], q[1]))
            })
            .collect();
        // The runtime carries one emitter (the launcher refuses more).
        let estimates = Estimates {
            targets: vec![Vector2::new(e.target_mean[0], e.target_mean[1])],
            agent_est,
            n_eff: vec![e.n_eff],
            resampled: vec![e.resampled == 1],
        };
        let truth = trace::Truth {
            targets: vec![self.target],
            agents: agent_true,
        };
        let mut row = tick_record(t, self.method, estimates, truth, &controls);
        row.samples = (0..n_v).map(|i| e.was_sampled(i).then_some(e.snr[i])).collect();
        row
    }

    /// What the filter consumed at tick `t` > 0, for the input log.
    fn inputs_of(&self, t: u32, pending: &Pending, e: &EstimateSummary) -> TickInputs {
        let n_v = self.n_agents();
        TickInputs {
            method: self.method,
            tick: t,
            // A tick the planner skipped (realtime pace) had no command: NaN (the
            // agents held the previous one; the samples below say which angle the
            // filter used).
            controls: pending
                .commanded
                .as_ref()
                .map_or_else(|| vec![f64::NAN; n_v], |c| c.0.clone()),
            samples: (0..n_v)
                .map(|i| inputlog::Sample {
                    agent: i as u32,
                    bank_rad: e.bank_rad[i],
                    snr: if e.was_sampled(i) { e.snr[i] } else { f64::NAN },
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmloc_common::wire;

    /// The estimate of `tick` with the samples of the agents in `sampled` used.
    fn estimate(tick: u32, n_agents: usize, sampled: &[usize]) -> EstimateSummary {
        let mut e = EstimateSummary {
            version: wire::PROTOCOL_VERSION,
            tick,
            n_agents: n_agents as u32,
            resampled: 0,
            stamp_ns: 0,
            sampled: 0,
            update_ns: 0,
            rejected: [0; wire::REJECTION_KINDS],
            n_eff: 10.0,
            target_mean: [1.0, 2.0],
            target_cov: [1.0, 0.0, 0.0, 1.0],
            agent_mean: [0.0; 2 * wire::MAX_AGENTS],
            bank_rad: [0.0; wire::MAX_AGENTS],
            snr: [0.0; wire::MAX_AGENTS],
        };
        for &i in sampled {
            e.sampled |= 1 << i;
            e.bank_rad[i] = 0.1;
            e.snr[i] = 3.0;
        }
        e
    }

    fn recorder(ticks: u32) -> (Recorder, tempfile::TempDir) {
        let s = Scenario::default_paper()
            .modified(|f| {
                f.agents.count = 2;
                f.ticks = ticks;
            })
            .unwrap();
        let d = tempfile::tempdir().unwrap();
        let mut r =
            Recorder::new(&s, swarmloc_common::Method::Proposed, &d.path().join("trace.csv")).unwrap();
        r.log_inputs(d.path()).unwrap();
        (r, d)
    }

    fn feed(r: &mut Recorder, tick: u32) {
        for i in 0..2 {
            r.truth(&Truth::new(tick, i, [0.0, 0.0, 0.0], 0));
        }
        r.estimate(&estimate(tick, 2, if tick > 0 { &[0, 1] } else { &[] }));
    }

    fn rows(d: &tempfile::TempDir) -> Vec<Vec<String>> {
        std::fs::read_to_string(d.path().join("trace.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect()
    }

    #[test]
    fn rows_are_written_in_tick_order_once_complete() {
        let (mut r, d) = recorder(2);
        // Tick 0 waits for every true pose.
        r.truth(&Truth::new(0, 0, [0.0; 3], 0));
        r.estimate(&estimate(0, 2, &[]));
        assert!(!r.flush_ready().unwrap());
        r.truth(&Truth::new(0, 1, [0.0; 3], 0));
        // Tick 1 lacks the true pose of agent 1, whose sample was used.
        r.truth(&Truth::new(1, 0, [0.0; 3], 0));
        r.estimate(&estimate(1, 2, &[0, 1]));
        assert!(!r.flush_ready().unwrap());
        assert_eq!(r.summary.rows, 1);
        r.truth(&Truth::new(1, 1, [0.0; 3], 0));
        feed(&mut r, 2);
        assert!(r.flush_ready().unwrap());
        let rows = rows(&d);
        let ticks: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
        assert_eq!(ticks, ["0", "1", "2"]);
        // Tick 1's applied bank angles, u_0 and u_1, from the estimate.
        assert_eq!((rows[1][8].as_str(), rows[1][13].as_str()), ("0.1", "0.1"));
        assert!(r.missing.iter().all(|m| m.count == 0));
    }

    #[test]
    fn a_tick_without_an_agents_sample_is_written_without_waiting_for_its_pose() {
        let (mut r, d) = recorder(4);
        feed(&mut r, 0);
        for t in 1..=3 {
            r.truth(&Truth::new(t, 0, [0.0; 3], 0));
            r.estimate(&estimate(t, 2, &[0]));
        }
        assert!(!r.flush_ready().unwrap());
        // Agent 1 is back at tick 4.
        feed(&mut r, 4);
        assert!(r.flush_ready().unwrap());
        let rows = rows(&d);
        let header = trace::trace_header(trace::Columns::paper(2));
        let col = |n: &str| header.split(',').position(|h| h == n).unwrap();
        assert_eq!(rows[2][col("true_x_1")], "NaN");
        assert_eq!(rows[4][col("true_x_1")], "0");
        assert_eq!(r.missing[1].count, 3);
        assert_eq!(r.missing[1].ranges, [[1, 3]]);
        // The mean agent error is over the agents whose true pose is known.
        assert!(rows[2][col("agent_err_m")].parse::<f64>().unwrap().is_finite());
        // The input log says what the filter did: no measurement of agent 1 at tick 2.
        let log = std::fs::read_to_string(d.path().join(inputlog::CSV_NAME)).unwrap();
        assert!(
            log.lines()
                .any(|l| l.starts_with("proposed,2,sample,1,") && l.ends_with("NaN")),
            "{log}"
        );
    }

    #[test]
    fn a_reported_start_is_logged_once_before_the_first_tick_and_a_late_one_is_not() {
        let (mut r, d) = recorder(1);
        let start = AgentStart::new(1, [3.0, -4.0, 0.5], 0);
        r.start(
            1,
            &AgentStart {
                agent_idx: 0,
                ..start
            },
        );
        r.start(1, &start);
        r.start(1, &AgentStart::new(1, [9.0, 9.0, 0.0], 0));
        feed(&mut r, 0);
        assert!(!r.flush_ready().unwrap());
        r.start(0, &AgentStart::new(0, [1.0, 1.0, 0.0], 0));
        feed(&mut r, 1);
        assert!(r.flush_ready().unwrap());
        let log = std::fs::read_to_string(d.path().join(inputlog::CSV_NAME)).unwrap();
        let starts: Vec<&str> = log.lines().filter(|l| l.contains(",start_")).collect();
        assert_eq!(
            starts,
            [
                "proposed,0,start_x_m,1,3,",
                "proposed,0,start_y_m,1,-4,",
                "proposed,0,start_heading_rad,1,0.5,"
            ]
        );
        let records = inputlog::read(d.path()).unwrap();
        assert!(
            matches!(records[1], Record::Start { agent: 1, .. }),
            "{records:?}"
        );
        assert!(matches!(records[2], Record::Tick(_)), "{records:?}");
    }

    #[test]
    fn a_gone_agent_is_not_waited_for_even_at_tick_0() {
        let (mut r, _d) = recorder(1);
        r.truth(&Truth::new(0, 0, [0.0; 3], 0));
        r.estimate(&estimate(0, 2, &[]));
        assert!(!r.flush_ready().unwrap());
        r.agent_gone(1);
        assert!(!r.flush_ready().unwrap() && r.next_tick() == 1);
    }

    #[test]
    fn a_hole_in_the_record_fails_loudly() {
        let (mut r, _d) = recorder(3);
        feed(&mut r, 0);
        // Tick 1's estimate never comes, tick 2's does: a lost message.
        for i in 0..2 {
            r.truth(&Truth::new(1, i, [0.0; 3], 0));
        }
        feed(&mut r, 2);
        assert_eq!(
            r.flush_ready().unwrap_err().to_string(),
            "the recorder lost a message of tick 1 (the estimate of a later tick came first)"
        );
    }

    #[test]
    fn bad_messages_are_dropped_not_recorded() {
        let (mut r, d) = recorder(1);
        r.truth(&Truth::new(0, 5, [0.0; 3], 0));
        r.truth(&Truth::new(0, 0, [f64::NAN, 0.0, 0.0], 0));
        r.estimate(&EstimateSummary {
            version: 99,
            ..estimate(0, 2, &[])
        });
        r.estimate(&estimate(7, 2, &[]));
        r.estimate(&EstimateSummary {
            sampled: 1 << 5,
            ..estimate(1, 2, &[])
        });
        // None of them is held for a row...
        assert!(
            r.pending.is_empty(),
            "held for ticks {:?}",
            r.pending.keys().collect::<Vec<_>>()
        );
        // ...and the good messages of tick 0 then make its row alone.
        feed(&mut r, 0);
        assert!(!r.flush_ready().unwrap());
        assert_eq!(r.summary.rows, 1);
        let rows = rows(&d);
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0][0], "0");
        assert!(rows[0].iter().all(|v| v != "NaN"), "{:?}", rows[0]);
    }
}
