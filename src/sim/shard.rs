//! One shard of a Monte Carlo study (`montecarlo --shard I/N`): the trials j with
//! j mod N = I, every level and every method of each (so paired differences stay
//! paired), written as a shard directory that `montecarlo merge` turns into the
//! study's files:
//!
//! - `rows.csv`: every run's errors and bounds at every tick, in (level, trial,
//!   method) order, floats in shortest round-trip form (read back bit for bit);
//! - `scenario.toml`: the effective scenario; the snapshot CSVs in shard 0 (it holds
//!   trial 0, the snapshot trial);
//! - `manifest.json`, written last (by a rename): the study it belongs to (the
//!   scenario's hash, the options, the version and the binary's hash), the trials and
//!   seeds it holds, and each file's size and hash.
//!
//! Requeue-safe: a shard directory whose manifest validates against its files is not
//! run again. Until then every finished run is appended (one write, a closing marker)
//! to `rows.partial.csv`, so a shard that was interrupted or killed resumes with the
//! runs that finished and reruns only the rest.

use crate::args::InputError;
use crate::output;
use crate::progress::{Counted, Done, Progress};
use crate::sim::report;
use crate::sim::study::{Job, StudyPlan, TrialResult, jobs_of, run_jobs, run_snapshots};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::io::Write as _;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Instant, SystemTime};
use swarmloc_common::Method;

pub const MANIFEST: &str = "manifest.json";
pub const ROWS: &str = "rows.csv";
const PARTIAL: &str = "rows.partial.csv";
const FORMAT: &str = "swarmloc-montecarlo-shard-1";
const ROWS_HEADER: &str = "level,trial,method,tick,target_err_m,agent_err_m,pcrb_target_m,pcrb_agent_m";
/// The line that closes one run's block in `rows.partial.csv`.
const DONE: &str = "#done";

/// Shard `index` of `count` (`--shard I/N`, 0 ≤ I < N, as Slurm numbers array tasks).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || format!("expected I/N with 0 <= I < N (for example 0/3), got {s:?}");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            i.trim().parse::<usize>().map_err(|_| bad())?,
            n.trim().parse::<usize>().map_err(|_| bad())?,
        );
        if index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Shard {
    /// The trials this shard holds, of `trials`.
    pub fn trials(&self, trials: usize) -> Vec<usize> {
        (self.index..trials).step_by(self.count).collect()
    }
}

/// FNV-1a, 64 bit: the shard files' and the scenario's fingerprint (it detects a
/// truncated, changed or foreign file; it is no defence against forgery).
pub fn fnv1a64(bytes: &[u8]) -> String {
    let mut h = Fnv::default();
    h.add(bytes);
    h.hex()
}

/// [`fnv1a64`] a piece at a time, with the bytes counted: a long study's rows are
/// hashed as they are written or read, never held whole.
#[derive(Debug, Clone, Copy)]
struct Fnv {
    h: u64,
    bytes: u64,
}

impl Default for Fnv {
    fn default() -> Self {
        Self {
            h: FNV_OFFSET,
            bytes: 0,
        }
    }
}

impl Fnv {
    fn add(&mut self, bytes: &[u8]) {
        self.h = bytes
            .iter()
            .fold(self.h, |h, &b| (h ^ u64::from(b)).wrapping_mul(FNV_PRIME));
        self.bytes += bytes.len() as u64;
    }

    fn hex(&self) -> String {
        format!("{:016x}", self.h)
    }

    /// The hash and size of the file at `path`, read a piece at a time.
    fn of_file(path: &Path) -> std::io::Result<Self> {
        use std::io::Read as _;
        let mut f = std::fs::File::open(path)?;
        let mut h = Self::default();
        let mut buf = vec![0u8; 1 << 16];
        loop {
            match f.read(&mut buf)? {
                0 => return Ok(h),
                n => h.add(&buf[..n]),
            }
        }
    }
}

/// A writer that hashes what goes through it ([`Fnv`]).
struct Hashed<W> {
    inner: W,
    fnv: Fnv,
}

impl<W: std::io::Write> std::io::Write for Hashed<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.fnv.add(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// The running executable's fingerprint: FNV-1a's steps over 8-byte little-endian
/// words (then the tail's bytes), 8 times faster than bytewise on a binary of
/// hundreds of MB. Shards merge only with shards of the same build.
fn binary_hash() -> Result<String> {
    let exe = std::env::current_exe().context("cannot find the running executable")?;
    word_hash(&exe)
}

/// [`binary_hash`] of the file at `path`, read a MiB at a time (a multiple of 8
/// bytes): a binary of hundreds of MB is not held whole.
fn word_hash(path: &Path) -> Result<String> {
    use std::io::Read as _;
    let cannot = || format!("cannot read {}", path.display());
    let mut f = std::fs::File::open(path).with_context(cannot)?;
    let mut buf = vec![0u8; 1 << 20];
    let (mut h, mut filled) = (FNV_OFFSET, 0);
    loop {
        let n = f.read(&mut buf[filled..]).with_context(cannot)?;
        filled += n;
        if n > 0 && filled < buf.len() {
            continue;
        }
        let words = buf[..filled].chunks_exact(8);
        let tail = words.remainder();
        h = words.fold(h, |h, w| {
            (h ^ u64::from_le_bytes(w.try_into().unwrap_or([0; 8]))).wrapping_mul(FNV_PRIME)
        });
        if n == 0 {
            let h = tail
                .iter()
                .fold(h, |h, &b| (h ^ u64::from(b)).wrapping_mul(FNV_PRIME));
            return Ok(format!("{h:016x}"));
        }
        filled = 0;
    }
}

/// What every shard of one study shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identity {
    pub format: String,
    pub swarmloc_version: String,
    pub binary_fnv1a64: String,
    /// Of the effective scenario's TOML (`scenario.toml`).
    pub scenario_fnv1a64: String,
    pub levels: Vec<f64>,
    pub methods: Vec<Method>,
    pub trials_per_level: usize,
    pub base_seed: u64,
    pub shard_count: usize,
}

impl Identity {
    pub fn of(plan: &StudyPlan, shard_count: usize) -> Result<Self> {
        Ok(Self {
            format: FORMAT.to_string(),
            swarmloc_version: env!("CARGO_PKG_VERSION").to_string(),
            binary_fnv1a64: binary_hash()?,
            scenario_fnv1a64: fnv1a64(plan.scenario().to_toml().as_bytes()),
            levels: plan.levels().to_vec(),
            methods: plan.methods().to_vec(),
            trials_per_level: plan.trials(),
            base_seed: plan.base_seed(),
            shard_count,
        })
    }

    /// The first field in which `other` differs from `self`, as "name: theirs, expected ours".
    pub fn difference(&self, other: &Self) -> Option<String> {
        let f = |name: &str, a: String, b: String| (a != b).then(|| format!("{name} {b}, expected {a}"));
        f("format", self.format.clone(), other.format.clone())
            .or_else(|| {
                f(
                    "swarmloc version",
                    self.swarmloc_version.clone(),
                    other.swarmloc_version.clone(),
                )
            })
            .or_else(|| {
                f(
                    "binary hash",
                    self.binary_fnv1a64.clone(),
                    other.binary_fnv1a64.clone(),
                )
            })
            .or_else(|| {
                f(
                    "another scenario: hash",
                    self.scenario_fnv1a64.clone(),
                    other.scenario_fnv1a64.clone(),
                )
            })
            .or_else(|| {
                f(
                    "levels",
                    format!("{:?}", self.levels),
                    format!("{:?}", other.levels),
                )
            })
            .or_else(|| {
                f(
                    "methods",
                    format!("{:?}", self.methods),
                    format!("{:?}", other.methods),
                )
            })
            .or_else(|| {
                f(
                    "trials per level",
                    self.trials_per_level.to_string(),
                    other.trials_per_level.to_string(),
                )
            })
            .or_else(|| {
                f(
                    "base seed",
                    self.base_seed.to_string(),
                    other.base_seed.to_string(),
                )
            })
            .or_else(|| {
                f(
                    "shard count",
                    self.shard_count.to_string(),
                    other.shard_count.to_string(),
                )
            })
    }
}

/// A file of a shard directory, as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileSum {
    pub name: String,
    pub bytes: u64,
    pub fnv1a64: String,
}

impl FileSum {
    fn of(name: &str, text: &str) -> Self {
        let mut h = Fnv::default();
        h.add(text.as_bytes());
        Self::hashed(name, h)
    }

    fn hashed(name: &str, h: Fnv) -> Self {
        Self {
            name: name.to_string(),
            bytes: h.bytes,
            fnv1a64: h.hex(),
        }
    }
}

/// `manifest.json` of a finished shard.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    pub identity: Identity,
    pub shard_index: usize,
    pub scenario_origin: String,
    pub trials: Vec<usize>,
    pub seeds: Vec<u64>,
    pub files: Vec<FileSum>,
    pub jobs: usize,
    pub cores: usize,
    pub started_unix_s: f64,
    pub wall_s: f64,
}

impl Manifest {
    pub fn shard(&self) -> Shard {
        Shard {
            index: self.shard_index,
            count: self.identity.shard_count,
        }
    }
}

/// Reads `dir`'s manifest and checks every file it lists (size and hash) and that
/// the trials are the shard's; the error says what is wrong, without the directory.
pub fn read_finished(dir: &Path) -> Result<Manifest, String> {
    let path = dir.join(MANIFEST);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(format!("no {MANIFEST}: not a finished shard"));
        }
        Err(e) => return Err(format!("cannot read {MANIFEST}: {e}")),
    };
    let m: Manifest =
        serde_json::from_str(&text).map_err(|e| format!("{MANIFEST} is not a shard manifest: {e}"))?;
    if m.identity.format != FORMAT {
        return Err(format!(
            "{MANIFEST} has format {:?}, expected {FORMAT:?}",
            m.identity.format
        ));
    }
    let shard = m.shard();
    if shard.count == 0 || shard.index >= shard.count {
        return Err(format!("{MANIFEST} names shard {shard}, which does not exist"));
    }
    if m.trials != shard.trials(m.identity.trials_per_level) {
        return Err(format!("its trials are not those of shard {shard}"));
    }
    for f in &m.files {
        let h = Fnv::of_file(&dir.join(&f.name)).map_err(|e| format!("cannot read {}: {e}", f.name))?;
        if h.bytes != f.bytes || h.hex() != f.fnv1a64 {
            return Err(format!(
                "{} does not match {MANIFEST} (truncated or changed)",
                f.name
            ));
        }
    }
    if !m.files.iter().any(|f| f.name == ROWS) {
        return Err(format!("{MANIFEST} lists no {ROWS}"));
    }
    Ok(m)
}

/// One run's rows, written into `out` as they are formatted.
fn block(r: &TrialResult, out: &mut impl std::io::Write) -> std::io::Result<()> {
    for t in 0..r.target_err_m.len() {
        writeln!(
            out,
            "{},{},{},{t},{},{},{},{}",
            r.level_idx,
            r.trial,
            r.method,
            r.target_err_m[t],
            r.agent_err_m[t],
            r.pcrb_target_m[t],
            r.pcrb_agent_m[t]
        )?;
    }
    Ok(())
}

/// `rows.csv` of these results.
fn write_rows(out: &mut impl std::io::Write, results: &[TrialResult]) -> std::io::Result<()> {
    writeln!(out, "{ROWS_HEADER}")?;
    results.iter().try_for_each(|r| block(r, out))
}

/// Parses rows (of `rows.csv`, or of a partial log with `#done` markers when
/// `markers`) into results; each run must have ticks 0..=`ticks` in order. With
/// markers, a block not closed by its marker (a write cut short) is dropped.
pub fn parse_rows(plan: &StudyPlan, text: &str, markers: bool) -> Result<Vec<TrialResult>, String> {
    parse_lines(plan, text.lines().map(|l| Ok(l.into())), markers)
}

/// [`parse_rows`] of a file, read a line at a time: `cannot read` names what failed.
pub fn parse_rows_file(plan: &StudyPlan, path: &Path, markers: bool) -> Result<Vec<TrialResult>, String> {
    use std::io::BufRead as _;
    let f = std::fs::File::open(path).map_err(|e| format!("cannot read it: {e}"))?;
    let lines = std::io::BufReader::new(f).lines().map(|l| {
        l.map(std::borrow::Cow::Owned)
            .map_err(|e| format!("cannot read it: {e}"))
    });
    parse_lines(plan, lines, markers)
}

/// [`parse_rows`] of lines as they come (a line that cannot be read ends the parse as
/// a line that does not parse does).
fn parse_lines<'a>(
    plan: &StudyPlan,
    lines: impl Iterator<Item = Result<std::borrow::Cow<'a, str>, String>>,
    markers: bool,
) -> Result<Vec<TrialResult>, String> {
    let mut lines = lines.enumerate();
    match lines.next() {
        Some((_, Ok(h))) if h == ROWS_HEADER => {}
        Some((_, Err(e))) => return Err(e),
        _ => return Err(format!("the first line is not `{ROWS_HEADER}`")),
    }
    let ticks = plan.scenario().ticks() as usize;
    let finished = |r: &TrialResult| r.target_err_m.len() == ticks + 1;
    let mut out = Vec::new();
    let mut cur: Option<TrialResult> = None;
    for (n, line) in lines {
        let line = match line {
            Ok(l) => l,
            // The torn end of an interrupted write: keep the runs closed before it.
            Err(_) if markers => return Ok(out),
            Err(e) => return Err(format!("line {}: {e}", n + 1)),
        };
        match parse_line(plan, &line, markers, &mut cur) {
            Ok(Line::Value) => {}
            Ok(Line::Done) => match cur.take() {
                Some(r) if finished(&r) => out.push(r),
                _ => break,
            },
            Ok(Line::Start(next)) => {
                if let Some(r) = cur.replace(next) {
                    if markers {
                        // A block without its marker: keep the runs closed before it.
                        return Ok(out);
                    }
                    if !finished(&r) {
                        return Err(format!("line {}: the run before ends early", n + 1));
                    }
                    out.push(r);
                }
            }
            // The torn end of an interrupted write: keep the runs closed before it.
            Err(_) if markers => return Ok(out),
            Err(e) => return Err(format!("line {}: {e}", n + 1)),
        }
    }
    match cur {
        Some(r) if !markers => {
            if !finished(&r) {
                return Err("the last run ends before its last tick".into());
            }
            out.push(r);
        }
        _ => {}
    }
    Ok(out)
}

enum Line {
    /// A tick's values, added to the current run.
    Value,
    /// Tick 0 of a new run.
    Start(TrialResult),
    /// The marker that closes a run.
    Done,
}

fn parse_line(
    plan: &StudyPlan,
    line: &str,
    markers: bool,
    cur: &mut Option<TrialResult>,
) -> Result<Line, &'static str> {
    if markers && line == DONE {
        return Ok(Line::Done);
    }
    let f: Vec<&str> = line.split(',').collect();
    if f.len() != 8 {
        return Err("not 8 fields");
    }
    let level: usize = f[0].parse().map_err(|_| "bad level")?;
    let trial: usize = f[1].parse().map_err(|_| "bad trial")?;
    let method: Method = f[2].parse().map_err(|_| "bad method")?;
    let tick: usize = f[3].parse().map_err(|_| "bad tick")?;
    let mut v = [0.0; 4];
    for (x, s) in v.iter_mut().zip(&f[4..]) {
        *x = s.parse().map_err(|_| "a value is not a number")?;
    }
    if level >= plan.levels().len() || trial >= plan.trials() || !plan.methods().contains(&method) {
        return Err("a run that is not in the study");
    }
    let push = |r: &mut TrialResult| {
        r.target_err_m.push(v[0]);
        r.agent_err_m.push(v[1]);
        r.pcrb_target_m.push(v[2]);
        r.pcrb_agent_m.push(v[3]);
    };
    if tick == 0 {
        // Room for the whole run at once, as a study allocates it.
        let n = plan.scenario().ticks() as usize + 1;
        let mut r = TrialResult {
            level_idx: level,
            trial,
            method,
            target_err_m: Vec::with_capacity(n),
            emitters: Vec::new(),
            agent_err_m: Vec::with_capacity(n),
            pcrb_target_m: Vec::with_capacity(n),
            pcrb_agent_m: Vec::with_capacity(n),
        };
        push(&mut r);
        return Ok(Line::Start(r));
    }
    let r = cur.as_mut().ok_or("a run does not start at tick 0")?;
    if (r.level_idx, r.trial, r.method) != (level, trial, method)
        || tick != r.target_err_m.len()
        || tick > plan.scenario().ticks() as usize
    {
        return Err("ticks out of order");
    }
    push(r);
    Ok(Line::Value)
}

/// Sorts results into the study's (level, trial, method) order.
pub fn sort_results(plan: &StudyPlan, results: &mut [TrialResult]) {
    let m_idx = |m: Method| plan.methods().iter().position(|&x| x == m).unwrap_or(usize::MAX);
    results.sort_by_key(|r| (r.level_idx, r.trial, m_idx(r.method)));
}

fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// What one shard run needs.
pub struct ShardRun<'a> {
    pub plan: &'a StudyPlan,
    pub shard: Shard,
    pub out: &'a Path,
    pub jobs: usize,
    pub cores: usize,
    pub origin: &'a str,
    pub pool: &'a rayon::ThreadPool,
    pub stop: &'a AtomicBool,
}

/// The runs a partial log of this study and shard already holds (none if it is
/// absent, of another study, or unreadable).
fn resume_from(s: &ShardRun, first_line: &str) -> Vec<TrialResult> {
    use std::io::BufRead as _;
    let Ok(f) = std::fs::File::open(s.out.join(PARTIAL)) else {
        return Vec::new();
    };
    // A line at a time: the log of a long study is not held whole.
    let mut lines = std::io::BufReader::new(f).lines();
    match lines.next() {
        Some(Ok(head)) if head == first_line => {}
        Some(Ok(_)) => {
            tracing::warn!("montecarlo: {PARTIAL} is of another study or shard; starting the shard afresh");
            return Vec::new();
        }
        _ => return Vec::new(),
    }
    let wanted: HashSet<Job> = jobs_of(s.plan, &s.shard.trials(s.plan.trials()))
        .into_iter()
        .collect();
    let lines = lines.map(|l| l.map(std::borrow::Cow::Owned).map_err(|e| e.to_string()));
    match parse_lines(s.plan, lines, true) {
        Ok(mut rows) => {
            let mut seen = HashSet::new();
            rows.retain(|r| {
                let j = (r.level_idx, r.trial, r.method);
                wanted.contains(&j) && seen.insert(j)
            });
            rows
        }
        Err(e) => {
            tracing::warn!("montecarlo: {PARTIAL}: {e}; starting the shard afresh");
            Vec::new()
        }
    }
}

/// Runs one shard into `s.out` (see the module's documentation).
pub fn run(s: &ShardRun) -> Result<()> {
    let plan = s.plan;
    let identity = Identity::of(plan, s.shard.count)?;
    let out = s.out;
    if out.join(MANIFEST).exists() {
        match read_finished(out) {
            Ok(m) if m.identity == identity && m.shard_index == s.shard.index => {
                println!(
                    "montecarlo: shard {} is already finished in {} (its manifest validates); not run again",
                    s.shard,
                    out.display()
                );
                return Ok(());
            }
            Ok(m) => {
                let why = identity
                    .difference(&m.identity)
                    .unwrap_or_else(|| format!("shard {}", m.shard()));
                return Err(InputError(format!(
                    "{} holds a finished shard of another study ({why}); refusing to overwrite it",
                    out.display()
                ))
                .into());
            }
            Err(e) => {
                tracing::warn!(
                    "montecarlo: {}: {e}; running the shard again",
                    out.join(MANIFEST).display()
                );
                std::fs::remove_file(out.join(MANIFEST))
                    .with_context(|| format!("cannot remove {}", out.join(MANIFEST).display()))?;
            }
        }
    }
    std::fs::create_dir_all(out)
        .with_context(|| format!("failed to create the shard directory {}", out.display()))?;
    let first_line = format!("# {} shard {}", serde_json::to_string(&identity)?, s.shard.index);
    let kept = resume_from(s, &first_line);
    let kept_jobs: HashSet<Job> = kept.iter().map(|r| (r.level_idx, r.trial, r.method)).collect();
    let trials = s.shard.trials(plan.trials());
    let all = jobs_of(plan, &trials);
    let todo: Vec<Job> = all.iter().copied().filter(|j| !kept_jobs.contains(j)).collect();
    // The partial log: rewritten with what it keeps, then appended to run by run,
    // each run's block written as it is formatted and closed by its marker (a block cut
    // short has none, and is dropped when the log is read).
    let partial_path = out.join(PARTIAL);
    let closed = |f: &mut dyn std::io::Write, r: &TrialResult| -> std::io::Result<()> {
        let mut w = std::io::BufWriter::new(f);
        block(r, &mut w)?;
        writeln!(w, "{DONE}")?;
        w.flush()
    };
    (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&partial_path)?;
        writeln!(f, "{first_line}\n{ROWS_HEADER}")?;
        kept.iter().try_for_each(|r| closed(&mut f, r))
    })()
    .with_context(|| format!("failed to write {}", partial_path.display()))?;
    let log = Mutex::new(
        std::fs::OpenOptions::new()
            .append(true)
            .open(&partial_path)
            .with_context(|| format!("failed to open {}", partial_path.display()))?,
    );
    let log_failed = AtomicBool::new(false);
    let append = |r: &TrialResult| {
        let mut f = log.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if closed(&mut *f, r).is_err() {
            log_failed.store(true, Ordering::Relaxed);
        }
    };

    tracing::info!(
        "montecarlo: shard {} of trials {} per level: {} trials x {} levels x {} methods = {} runs ({} kept from an earlier attempt), {} threads",
        s.shard,
        plan.trials(),
        trials.len(),
        plan.levels().len(),
        plan.methods().len(),
        all.len(),
        kept.len(),
        s.jobs
    );
    let (started_unix_s, start) = (unix_now_s(), Instant::now());
    // Shard 0 holds trial 0, the snapshot trial.
    let snapshots = if s.shard.index == 0 {
        report::snapshot_csvs(&s.pool.install(|| run_snapshots(plan)))
    } else {
        Vec::new()
    };
    let done = std::sync::Arc::new(Done::default());
    let bar = Progress::start_ticks(
        std::sync::Arc::clone(&done),
        todo.len(),
        todo.len() as u64 * (u64::from(plan.scenario().ticks()) + 1),
        Counted {
            command: "montecarlo",
            unit: "runs",
        },
    );
    let fresh = s.pool.install(|| run_jobs(plan, &todo, s.stop, &done, &append));
    bar.finish();
    if log_failed.load(Ordering::Relaxed) {
        bail!("failed to append to {}", partial_path.display());
    }
    if s.stop.load(Ordering::SeqCst) {
        bail!(
            "interrupted: {} of the shard's {} runs are kept in {}; run the same command again to finish the shard",
            kept.len() + fresh.len(),
            all.len(),
            partial_path.display()
        );
    }
    let mut results = kept;
    results.extend(fresh);
    sort_results(plan, &mut results);

    let mut files = Vec::new();
    // Row by row, hashed as written: a long study's rows are never held whole.
    let rows_path = out.join(ROWS);
    let mut rows = Hashed {
        inner: std::io::BufWriter::new(
            std::fs::File::create(&rows_path)
                .with_context(|| format!("failed to write {}", rows_path.display()))?,
        ),
        fnv: Fnv::default(),
    };
    write_rows(&mut rows, &results)
        .and_then(|()| rows.flush())
        .with_context(|| format!("failed to write {}", rows_path.display()))?;
    files.push(FileSum::hashed(ROWS, rows.fnv));
    let toml = plan.scenario().to_toml();
    output::write_file(out, "scenario.toml", &toml)?;
    files.push(FileSum::of("scenario.toml", &toml));
    for (name, text) in &snapshots {
        output::write_file(out, name, text)?;
        files.push(FileSum::of(name, text));
    }
    let manifest = Manifest {
        identity,
        shard_index: s.shard.index,
        scenario_origin: s.origin.to_string(),
        seeds: trials.iter().map(|&j| plan.seed_of(j)).collect(),
        trials,
        files,
        jobs: s.jobs,
        cores: s.cores,
        started_unix_s,
        wall_s: start.elapsed().as_secs_f64(),
    };
    let tmp = format!("{MANIFEST}.tmp");
    output::write_file(out, &tmp, &serde_json::to_string_pretty(&manifest)?)?;
    std::fs::rename(out.join(&tmp), out.join(MANIFEST))
        .with_context(|| format!("failed to write {}", out.join(MANIFEST).display()))?;
    std::fs::remove_file(&partial_path)
        .with_context(|| format!("failed to remove {}", partial_path.display()))?;
    println!(
        "shard {}: {} runs in {:.1} s on {} threads; merge with: swarmloc montecarlo merge OUT SHARD_DIR...",
        s.shard,
        results.len(),
        manifest.wall_s,
        s.jobs
    );
    println!("output: {}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The word-wise hash read a MiB at a time is the hash of the whole file at once
    /// (what shards of earlier versions recorded), for a file of whole MiBs and a tail.
    #[test]
    fn the_binarys_hash_read_in_pieces_is_that_of_the_whole_file() {
        let whole = |bytes: &[u8]| {
            let words = bytes.chunks_exact(8);
            let tail = words.remainder();
            let h = words.fold(FNV_OFFSET, |h, w| {
                (h ^ u64::from_le_bytes(w.try_into().unwrap())).wrapping_mul(FNV_PRIME)
            });
            let h = tail
                .iter()
                .fold(h, |h, &b| (h ^ u64::from(b)).wrapping_mul(FNV_PRIME));
            format!("{h:016x}")
        };
        let d = tempfile::tempdir().unwrap();
        for len in [0, 5, 8, 1 << 20, 3 * (1 << 20) + 13] {
            let bytes: Vec<u8> = (0..len)
                .map(|i: usize| (i.wrapping_mul(2_654_435_761) >> 7) as u8)
                .collect();
            let p = d.path().join(format!("f{len}"));
            std::fs::write(&p, &bytes).unwrap();
            assert_eq!(word_hash(&p).unwrap(), whole(&bytes), "{len} bytes");
            let mut h = Fnv::default();
            h.add(&bytes);
            let f = Fnv::of_file(&p).unwrap();
            assert_eq!((f.hex(), f.bytes), (fnv1a64(&bytes), len as u64), "{len} bytes");
            assert_eq!((h.hex(), h.bytes), (f.hex(), f.bytes));
        }
    }
}
