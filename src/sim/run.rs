//! `swarmloc run`: one trial in one process.

use crate::args::{InputError, MethodSelection, ScenarioArgs};
use crate::output;
use crate::progress::{Counted, Progress};
use crate::record::export;
use crate::record::inputlog::{self, Record, TickInputs};
use crate::resources::{self, Need};
use crate::sim::trial::{self, Bound, Observer, Rows, World};
use crate::summary::{Summary, SummaryAcc};
use crate::trace::{self, TickRecord};
use anyhow::{Context, Result};
use clap::Args;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};
use swarmloc_common::belief::BeliefJson;
use swarmloc_common::{BeliefView, Method, Scenario};

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Which filter and planner to run: proposed, pf-only, lookahead, or both (the
    /// paper's two).
    #[arg(long, default_value = "both")]
    pub method: MethodSelection,
    /// Output directory (default: runs/<UTC timestamp>/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Also write the belief after this tick (0 = the prior) as belief-<method>-t<TICK>.json.
    #[arg(long, value_name = "TICK")]
    pub dump_belief: Option<u32>,
    /// Also write run.mcap (for Foxglove; see `swarmloc export mcap`).
    #[arg(long)]
    pub mcap: bool,
}

/// Captures the belief file at one tick.
struct BeliefDump {
    tick: u32,
    json: Option<String>,
}

impl Observer for BeliefDump {
    fn observe(&mut self, tick: u32, belief: &BeliefView<'_>, _: &World<'_>) {
        if tick == self.tick {
            let j = BeliefJson::from_belief(belief, u64::from(tick));
            self.json = Some(serde_json::to_string(&j).expect("a belief always serializes"));
        }
    }
}

/// What one method's trial left: its summary (from the rows as they went by), its time
/// (less the time it waited for the writer) and its belief dump.
struct MethodEnd {
    method: Method,
    summary: SummaryAcc,
    elapsed_ms: f64,
    dump: Option<String>,
}

/// A method's rows on their way to the writer, in batches ([`Batches`]): at most so
/// many wait, so a method that runs ahead of another waits for it (and that wait is not
/// its time). Batches, not rows: a row each would wake the waiting thread each time,
/// which cost more than the rows (a 10⁶-tick run took 82 s instead of 45).
struct Sender {
    tx: SyncSender<Vec<TickRecord>>,
    batch: Vec<TickRecord>,
    rows: usize,
    summary: SummaryAcc,
    waited: Duration,
}

impl Sender {
    /// Sends the rows so far; false once the writer has stopped (a write failed).
    fn send(&mut self) -> bool {
        if self.batch.is_empty() {
            return true;
        }
        let batch = std::mem::replace(&mut self.batch, Vec::with_capacity(self.rows));
        match self.tx.try_send(batch) {
            Ok(()) => true,
            Err(TrySendError::Full(batch)) => {
                let t = Instant::now();
                let sent = self.tx.send(batch).is_ok();
                self.waited += t.elapsed();
                sent
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }
}

impl Rows for Sender {
    fn row(&mut self, r: TickRecord, _: f64, _: f64) -> bool {
        self.summary.add(&r);
        self.batch.push(r);
        // The writer stopped: so does the trial.
        self.batch.len() < self.rows || self.send()
    }
}

/// The rows of one method that may wait for the writer: `rows` a batch (about 64 kB
/// of them), `waiting` batches in the channel; with the one filling and the one being
/// written, about [`resources::ROW_BUFFER_BYTES`] in all.
#[derive(Debug, Clone, Copy)]
struct Batches {
    rows: usize,
    waiting: usize,
}

impl Batches {
    fn of(n_agents: usize) -> Self {
        let row = resources::row_bytes(n_agents);
        let rows = ((64 << 10) / row).max(1);
        let waiting = (resources::ROW_BUFFER_BYTES / (rows * row))
            .saturating_sub(2)
            .max(1);
        Self {
            rows: rows as usize,
            waiting: waiting as usize,
        }
    }

    /// What they hold at most, in bytes.
    fn bytes(self, n_agents: usize) -> u64 {
        ((self.waiting + 2) * self.rows) as u64 * resources::row_bytes(n_agents)
    }
}

/// A method's batches as the writer takes them, a row at a time.
struct Incoming {
    rx: Receiver<Vec<TickRecord>>,
    rows: std::vec::IntoIter<TickRecord>,
}

impl Incoming {
    /// The next row; `None` once the trial has ended without it (it panicked).
    fn next(&mut self) -> Option<TickRecord> {
        loop {
            if let Some(r) = self.rows.next() {
                return Some(r);
            }
            self.rows = self.rx.recv().ok()?.into_iter();
        }
    }
}

/// `trace.csv` and the input log of in-process runs, written as the rows come: per
/// tick, one row per method in the order given; the input log has a header per
/// method, then per tick (as in the trace) the commanded controls and every agent's
/// sample (a simulated agent applies exactly its command).
struct Files {
    trace: BufWriter<std::fs::File>,
    columns: trace::Columns,
    /// The input log carries one SNR per agent and tick: the paper's one emitter. Its
    /// several-emitter form is not built yet, so such a run writes none (replay and
    /// export say the log is missing).
    log: Option<inputlog::LogWriter>,
    flushed: Instant,
}

/// How long rows may wait in `trace.csv`'s buffer: a run stopped by a signal leaves
/// every row but those of this last moment.
const FLUSH_EVERY: Duration = Duration::from_millis(100);

impl Files {
    fn create(dir: &Path, scenario: &Scenario, methods: &[Method]) -> Result<Self> {
        let path = dir.join("trace.csv");
        let file =
            std::fs::File::create(&path).with_context(|| format!("failed to create {}", path.display()))?;
        let mut trace = BufWriter::new(file);
        let columns = trace::Columns::of(scenario);
        writeln!(trace, "{}", trace::trace_header(columns))?;
        let log = if scenario.n_emitters() == 1 {
            let mut log = inputlog::LogWriter::create(dir)?;
            for &method in methods {
                log.write(&Record::Header {
                    format: inputlog::FORMAT,
                    method,
                    seed: scenario.seed(),
                    n_agents: scenario.n_agents() as u32,
                })?;
            }
            Some(log)
        } else {
            None
        };
        Ok(Self {
            trace,
            columns,
            log,
            flushed: Instant::now(),
        })
    }

    fn write(&mut self, r: &TickRecord) -> Result<()> {
        writeln!(self.trace, "{}", trace::trace_row(r, self.columns)).context("failed to write trace.csv")?;
        if r.tick > 0
            && let Some(log) = &mut self.log
        {
            let samples = (0..r.controls.len())
                .filter_map(|i| {
                    r.samples[i].map(|snr| inputlog::Sample {
                        agent: i as u32,
                        bank_rad: r.controls[i],
                        snr,
                    })
                })
                .collect();
            log.write(&Record::Tick(TickInputs {
                method: r.method,
                tick: r.tick,
                controls: r.controls.clone(),
                samples,
            }))?;
        }
        Ok(())
    }

    /// After a tick's rows: flushes `trace.csv` now and then (the input log flushes
    /// itself every tick).
    fn tick_done(&mut self) -> Result<()> {
        if self.flushed.elapsed() >= FLUSH_EVERY {
            self.trace.flush().context("failed to write trace.csv")?;
            self.flushed = Instant::now();
        }
        Ok(())
    }

    fn finish(mut self) -> Result<()> {
        self.trace.flush().context("failed to write trace.csv")
    }
}

/// Runs each method on its own thread (they share nothing) while this one writes their
/// rows into `dir` tick by tick, and returns what each left, in order. `rows` counts
/// the ticks written (the progress).
fn run_methods(
    scenario: &Scenario,
    methods: &[Method],
    dump_tick: Option<u32>,
    dir: &Path,
    rows: &AtomicUsize,
) -> Result<Vec<MethodEnd>> {
    let mut files = Files::create(dir, scenario, methods)?;
    let batches = Batches::of(scenario.n_agents());
    std::thread::scope(|scope| {
        let (handles, mut incoming): (Vec<_>, Vec<_>) = methods
            .iter()
            .map(|&m| {
                let (tx, rx) = sync_channel(batches.waiting);
                let handle = scope.spawn(move || {
                    let start = Instant::now();
                    let mut dump = BeliefDump {
                        tick: dump_tick.unwrap_or(u32::MAX),
                        json: None,
                    };
                    let mut sender = Sender {
                        tx,
                        batch: Vec::with_capacity(batches.rows),
                        rows: batches.rows,
                        summary: SummaryAcc::of(scenario),
                        waited: Duration::ZERO,
                    };
                    trial::run_method_into(scenario, m, &mut dump, Bound::Computed, &mut sender);
                    sender.send();
                    MethodEnd {
                        method: m,
                        summary: sender.summary,
                        elapsed_ms: start.elapsed().saturating_sub(sender.waited).as_secs_f64() * 1e3,
                        dump: dump.json,
                    }
                });
                (
                    handle,
                    Incoming {
                        rx,
                        rows: Vec::new().into_iter(),
                    },
                )
            })
            .unzip();
        // A write that fails drops the receivers, which ends every trial.
        let written = (|| -> Result<()> {
            for t in 0..=scenario.ticks() {
                for method in &mut incoming {
                    // No row: its trial panicked, which the join below reports.
                    let Some(r) = method.next() else { return Ok(()) };
                    debug_assert_eq!(r.tick, t);
                    files.write(&r)?;
                }
                files.tick_done()?;
                rows.store(t as usize + 1, Ordering::Relaxed);
            }
            Ok(())
        })();
        drop(incoming);
        let ends: Vec<MethodEnd> = handles
            .into_iter()
            .map(|h| h.join().expect("a trial thread panicked"))
            .collect();
        written?;
        files.finish()?;
        Ok(ends)
    })
}

/// What `run` holds at once: every method's filter and planner, and of what is sized
/// by the ticks only the rows waiting for the writer (`trace.csv` and the input log are
/// written as the rows come, the summary is summed as they go by), `lookahead`'s move
/// history (its move step reruns the whole history, so keeps it), and with `--mcap`
/// the export, which reads the run back whole.
pub fn need(scenario: &Scenario, methods: &[Method], mcap: bool) -> Need {
    let n_v = scenario.n_agents();
    let copies = methods.len() as u64;
    let waiting = copies * Batches::of(n_v).bytes(n_v);
    let keeping = methods
        .iter()
        .filter(|&&m| resources::keeps_history(scenario, m))
        .count() as u64;
    let rows = copies.saturating_mul(u64::from(scenario.ticks()) + 1);
    Need::new("`run`", scenario)
        .trials(scenario, copies)
        .part("rows waiting to be written", waiting)
        .part(
            "`lookahead`'s move history",
            keeping.saturating_mul(resources::history_bytes(scenario)),
        )
        .part(
            "run.mcap's export",
            if mcap {
                rows.saturating_mul(resources::mcap_row_bytes(n_v))
            } else {
                0
            },
        )
}

/// `run`'s options, validated: the scenario after its overrides, and a belief dump
/// tick that the trial reaches.
#[derive(Debug, Clone)]
pub struct RunConfig {
    scenario: Scenario,
    origin: String,
    methods: Vec<Method>,
    out: PathBuf,
    dump_belief: Option<u32>,
    mcap: bool,
}

impl RunConfig {
    /// Validates `args` once; nothing after reads them.
    pub fn from_args(args: &RunArgs) -> Result<Self> {
        let scenario = args.scenario.load()?;
        if let Some(t) = args.dump_belief.filter(|&t| t > scenario.ticks()) {
            return Err(InputError(format!(
                "`--dump-belief` must be <= ticks ({}), got {t}",
                scenario.ticks()
            ))
            .into());
        }
        if scenario.n_emitters() > 1 && (args.dump_belief.is_some() || args.mcap) {
            return Err(InputError(format!(
                "`--dump-belief` and `--mcap` carry one emitter; the scenario has {}",
                scenario.n_emitters()
            ))
            .into());
        }
        need(&scenario, &args.method.0, args.mcap).check()?;
        Ok(Self {
            origin: args.scenario.origin(),
            scenario,
            methods: args.method.0.clone(),
            out: args
                .out
                .clone()
                .unwrap_or_else(|| output::fresh_run_dir(std::path::Path::new("runs"), "")),
            dump_belief: args.dump_belief,
            mcap: args.mcap,
        })
    }
}

pub fn run(cfg: &RunConfig) -> Result<()> {
    let (scenario, out) = (&cfg.scenario, &cfg.out);
    output::write_file(out, "scenario.toml", &scenario.to_toml())?;
    let rows = Arc::new(AtomicUsize::new(0));
    let bar = Progress::start(
        Arc::clone(&rows),
        scenario.ticks() as usize + 1,
        Counted {
            command: "run",
            unit: "ticks",
        },
    );
    let ends = run_methods(scenario, &cfg.methods, cfg.dump_belief, out, &rows);
    bar.finish();
    let ends = ends?;
    for end in &ends {
        if let (Some(json), Some(t)) = (&end.dump, cfg.dump_belief) {
            output::write_file(out, &format!("belief-{}-t{t}.json", end.method), json)?;
        }
    }
    let summary = Summary::new(
        scenario,
        cfg.origin.clone(),
        ends.iter()
            .map(|e| e.summary.summary(e.method, e.elapsed_ms))
            .collect(),
    );
    output::write_file(out, "summary.json", &serde_json::to_string_pretty(&summary)?)?;
    if cfg.mcap {
        export::write_run_mcap(out).context("failed to write run.mcap")?;
    }
    println!(
        "swarmloc run: seed {}, noise {} x P0, {} particles, {} agents, {} ticks",
        scenario.seed(),
        scenario.noise().level,
        scenario.filter().particles,
        scenario.n_agents(),
        scenario.ticks()
    );
    println!(
        "  {:<10} {:>16} {:>16} {:>10}",
        "method", "target err (m)", "agent err (m)", "time (s)"
    );
    for m in &summary.methods {
        println!(
            "  {:<10} {:>16.3} {:>16.3} {:>10.2}",
            m.method.name(),
            m.final_target_err_m,
            m.final_agent_err_m,
            m.elapsed_ms / 1e3
        );
    }
    println!(
        "  (errors at t = {}; agent error is the mean over agents)",
        scenario.ticks()
    );
    println!("output: {}", out.display());
    Ok(())
}
