//! Whether a command fits the machine, checked before any work: a belief of millions
//! of particles (and the shared-memory samples a swarm allocates for it), or what a
//! command keeps per tick of a long mission, would otherwise abort in an allocation,
//! or make the machine swap. What `run` and `montecarlo` keep per tick, and why, is
//! in their [`Need`]s (`sim::run`, `sim::montecarlo`).

use crate::args::InputError;
use crate::trace::TickRecord;
use anyhow::Result;
use swarmloc_common::models::{Ahead, Predicted};
use swarmloc_common::{Method, Scenario};

/// Belief-sized samples the belief service preallocates in `/dev/shm`, the most that
/// can be in use at once: the one the planner plans on (borrowed), the newest sent (in
/// the planner's buffer and held by the estimator as belief t − 1), the estimator's
/// loan of belief t and its loan of the resampled belief, plus one spare (a planner
/// that died holding one, until its node is cleaned up). See docs/runtime.md, "The
/// belief in shared memory"; `runtime::ipc` sizes the service with it.
pub const SHM_BELIEFS: u64 = 5;

/// What one filter and one planner of `scenario` hold, in bytes. The filter: the
/// belief and its resampling buffer, the per-particle log-likelihoods and ancestors
/// (and `lookahead`'s running log-likelihoods), and in the estimator process the two
/// parts of every EKF prediction it makes ahead ([`Ahead`]). The planner: its
/// per-(agent, action) moments and per-action rows, the grouping of resampled copies,
/// and the part of every EKF prediction it hands the filter ([`Predicted`], per agent
/// and particle, pushed into vectors that may hold twice as many). Measured beside
/// it: BENCHMARKS.md, "Long missions".
pub fn trial_bytes(scenario: &Scenario) -> u64 {
    let (n_p, n_v, n_a) = (
        scenario.filter().particles as u64,
        scenario.n_agents() as u64,
        scenario.planner().actions as u64,
    );
    let size = |s: usize| s as u64;
    let belief = emitter_belief_bytes(scenario);
    // The log-likelihoods and ancestors, and `lookahead`'s running log-likelihoods.
    let filter = 2 * belief + 32 * n_p + n_v * n_p * size(std::mem::size_of::<Ahead>());
    let moments = 2 * n_v * n_a * n_p * 8 + 2 * n_a * n_p * 8;
    let groups = 17 * n_p;
    let predicted = 2 * n_v * n_p * size(std::mem::size_of::<Predicted>());
    // Every emitter has its own particle set, filter and planner evaluator.
    (filter + moments + groups + predicted) * scenario.n_emitters() as u64
}

/// One belief: `n_p · (3 + 9 n_v)` f64 values per emitter.
pub fn belief_bytes(scenario: &Scenario) -> u64 {
    emitter_belief_bytes(scenario) * scenario.n_emitters() as u64
}

/// One emitter's part of a belief.
fn emitter_belief_bytes(scenario: &Scenario) -> u64 {
    scenario.filter().particles as u64 * (3 + 9 * scenario.n_agents() as u64) * 8
}

/// The variable that makes a command take less memory as available than the machine
/// has (bytes; the smaller of the two counts), so that the size check can be tested
/// on a machine of that size (tests/long_missions.rs).
pub const AVAILABLE_VAR: &str = "SWARMLOC_MEMORY_AVAILABLE";

/// The memory a command may use: the machine's available memory ([`meminfo`]), or less
/// where [`AVAILABLE_VAR`] says so.
fn memory_available() -> Option<u64> {
    let told = std::env::var(AVAILABLE_VAR)
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok());
    match (meminfo(), told) {
        (Some(m), Some(t)) => Some(m.min(t)),
        (m, t) => m.or(t),
    }
}

/// The machine's memory available to a new process (MemAvailable), in bytes.
fn meminfo() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb: u64 = text
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb * 1024)
}

/// The free bytes of the `/dev/shm` file system.
fn shm_available() -> Option<u64> {
    let st = rustix::fs::statvfs("/dev/shm").ok()?;
    Some(st.f_bavail * st.f_frsize)
}

fn gb(b: u64) -> String {
    format!("{:.2} GB", b as f64 / 1e9)
}

/// A part of what a command needs, in the largest unit below it.
fn size(b: u64) -> String {
    match b {
        0..1_000_000 => format!("{:.1} kB", b as f64 / 1e3),
        1_000_000..1_000_000_000 => format!("{:.1} MB", b as f64 / 1e6),
        1_000_000_000..1_000_000_000_000 => format!("{:.1} GB", b as f64 / 1e9),
        _ => format!("{:.1} TB", b as f64 / 1e12),
    }
}

/// What one row of a trial ([`TickRecord`]) holds: the struct and its four per-agent
/// vectors (controls, samples, estimated and true positions), with an allocator's
/// header each.
pub fn row_bytes(n_agents: usize) -> u64 {
    let n = n_agents as u64;
    std::mem::size_of::<TickRecord>() as u64 + n * (8 + 16 + 16 + 16) + 4 * 32
}

/// The rows of one method that `run` lets wait for its writer, in bytes (thousands of
/// rows of a few agents, hundreds of 64, in batches of about 64 kB; a method that runs
/// ahead waits beyond them).
pub const ROW_BUFFER_BYTES: u64 = 1 << 20;

/// What a study keeps of a run per tick: its two errors and two bounds (f64 each).
pub const RESULT_TICK_BYTES: u64 = 32;

/// What drawing a study's error curves takes per point (tick, level and method): the
/// point read back from `errors.csv`, the curves and bands the panels draw of it and
/// the SVG text they become (measured: BENCHMARKS.md, "Long missions").
pub const FIGURE_POINT_BYTES: u64 = 512;

/// What `run --mcap`'s export holds per row (tick and method) of the run it reads back
/// whole: the input log's record, `trace.csv`'s row as text and as fields, the parsed
/// row and the MCAP file's index of its messages (measured: BENCHMARKS.md, "Long
/// missions").
pub fn mcap_row_bytes(n_agents: usize) -> u64 {
    2048 + 640 * n_agents as u64
}

/// `lookahead`'s move step keeps every tick's inputs, per agent: its turn and SNR
/// (16 bytes), and while the EKFs do not depend on θ (motion noise 0) the predicted
/// pose and a rerun's factor too (32 more); counted twice over, for the room a vector
/// grows into.
pub const MOVE_HISTORY_TICK_BYTES_PER_AGENT: u64 = 2 * (16 + 32);

/// Whether `method` keeps the move step's history in `scenario` (`lookahead`, its
/// move step on).
pub fn keeps_history(scenario: &Scenario, method: Method) -> bool {
    method == Method::Lookahead && scenario.lookahead().is_none_or(|l| l.move_step)
}

/// The move step's history of one `lookahead` trial over the whole scenario, in bytes.
pub fn history_bytes(scenario: &Scenario) -> u64 {
    MOVE_HISTORY_TICK_BYTES_PER_AGENT
        .saturating_mul(scenario.n_agents() as u64)
        .saturating_mul(u64::from(scenario.ticks()))
}

/// What a command holds at once, part by part, checked against the machine before any
/// work by [`Need::check`]: the filters and planners of its trials and whatever it
/// keeps per tick.
#[derive(Debug, Clone)]
pub struct Need {
    what: String,
    particles: usize,
    agents: usize,
    ticks: u32,
    parts: Vec<(String, u64)>,
    shm: u64,
}

impl Need {
    /// Nothing yet, for `what` (the command, as its message starts) on `scenario`.
    pub fn new(what: &str, scenario: &Scenario) -> Self {
        Self {
            what: what.to_string(),
            particles: scenario.filter().particles,
            agents: scenario.n_agents(),
            ticks: scenario.ticks(),
            parts: Vec::new(),
            shm: 0,
        }
    }

    /// `copies` trials of `scenario` at once: their filters and planners.
    pub fn trials(self, scenario: &Scenario, copies: u64) -> Self {
        let label = if copies == 1 {
            "1 filter and planner".to_string()
        } else {
            format!("{copies} filters and planners")
        };
        self.part(label, trial_bytes(scenario).saturating_mul(copies))
    }

    /// `bytes` more, for what `label` names.
    pub fn part(mut self, label: impl Into<String>, bytes: u64) -> Self {
        self.parts.push((label.into(), bytes));
        self
    }

    /// `bytes` of `/dev/shm` besides.
    pub fn shm(mut self, bytes: u64) -> Self {
        self.shm = bytes;
        self
    }

    /// The memory needed, in bytes.
    pub fn heap(&self) -> u64 {
        self.parts.iter().fold(0u64, |a, (_, b)| a.saturating_add(*b))
    }

    /// Refuses (exit 2) what does not fit the memory the machine has available, with
    /// one line naming what it needs and for what; where the machine does not say (no
    /// /proc), nothing is checked.
    pub fn check(&self) -> Result<()> {
        self.check_against(memory_available(), shm_available())
    }

    fn check_against(&self, memory: Option<u64>, shm_free: Option<u64>) -> Result<()> {
        let heap = self.heap();
        if let Some(avail) = memory
            && heap > avail
        {
            let parts: Vec<String> = self
                .parts
                .iter()
                .filter(|(_, b)| *b > 0)
                .map(|(l, b)| format!("{l} {}", size(*b)))
                .collect();
            return Err(InputError(format!(
                "{} needs {heap} bytes ({}) of memory for {} particles, {} agents and {} ticks ({}), \
                 {avail} bytes ({}) are available",
                self.what,
                gb(heap),
                self.particles,
                self.agents,
                self.ticks,
                parts.join(", "),
                gb(avail)
            ))
            .into());
        }
        if self.shm > 0
            && let Some(avail) = shm_free
            && self.shm > avail
        {
            return Err(InputError(format!(
                "{} needs {} bytes ({}) of /dev/shm for the belief of {} particles and {} \
                 agents, {avail} bytes ({}) are free",
                self.what,
                self.shm,
                gb(self.shm),
                self.particles,
                self.agents,
                gb(avail)
            ))
            .into());
        }
        Ok(())
    }
}

/// Refuses (exit 2) `copies` trials of `scenario` at once, plus `shm` bytes of shared
/// memory, if they do not fit what the machine has available (a [`Need`] of the
/// trials alone). Where the machine does not say (no /proc), nothing is checked.
pub fn check_fits(scenario: &Scenario, copies: u64, shm: u64, what: &str) -> Result<()> {
    Need::new(what, scenario)
        .trials(scenario, copies)
        .shm(shm)
        .check()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_scenario_fits_and_two_million_particles_for_64_agents_do_not() {
        let s = Scenario::default_paper();
        // 2000 · 39 · 8 bytes per belief.
        assert_eq!(belief_bytes(&s), 624_000);
        assert!(check_fits(&s, 2, SHM_BELIEFS * belief_bytes(&s), "run").is_ok());
        let s = s.modified(|f| f.filter.particles = 2_000_000).unwrap();
        let s = s.modified(|f| f.agents.count = 64).unwrap();
        assert_eq!(belief_bytes(&s), 2_000_000 * 579 * 8);
        if memory_available().is_some() {
            let e = check_fits(&s, 1, 0, "run").unwrap_err().to_string();
            assert!(
                e.contains("bytes") && e.contains("available") && !e.contains('\n'),
                "{e}"
            );
        }
    }

    #[test]
    fn a_need_fits_up_to_what_is_available_and_is_refused_above_with_its_parts() {
        let s = Scenario::default_paper()
            .modified(|f| f.ticks = 4_000_000_000)
            .unwrap();
        let need = Need::new("`run`", &s)
            .trials(&s, 1)
            .part("nothing", 0)
            .part("`lookahead`'s move history", history_bytes(&s));
        let history = 96 * 4 * 4_000_000_000u64;
        assert_eq!(need.heap(), trial_bytes(&s) + history);
        assert!(need.check_against(Some(need.heap()), None).is_ok());
        assert!(
            need.check_against(None, None).is_ok(),
            "nothing said, nothing checked"
        );
        let e = need.check_against(Some(need.heap() - 1), None).unwrap_err();
        let e = e.downcast::<InputError>().expect("an input error (exit 2)").0;
        assert_eq!(
            e,
            format!(
                "`run` needs {} bytes ({}) of memory for 2000 particles, 4 agents and 4000000000 \
                 ticks (1 filter and planner {}, `lookahead`'s move history 1.5 TB), {} bytes \
                 ({}) are available",
                need.heap(),
                gb(need.heap()),
                size(trial_bytes(&s)),
                need.heap() - 1,
                gb(need.heap() - 1)
            )
        );
        // Saturating, not wrapping: a need beyond u64 is still refused.
        let huge = Need::new("`montecarlo`", &s).part("a", u64::MAX).part("b", 5);
        assert_eq!(huge.heap(), u64::MAX);
        assert!(huge.check_against(Some(u64::MAX - 1), None).is_err());
    }

    #[test]
    fn only_lookahead_with_its_move_step_keeps_a_history() {
        let s = Scenario::default_paper().modified(|f| f.ticks = 1_000).unwrap();
        assert!(keeps_history(&s, Method::Lookahead));
        assert!(!keeps_history(&s, Method::Proposed) && !keeps_history(&s, Method::PfOnly));
        let off = s
            .modified(|f| {
                f.lookahead = Some(swarmloc_common::scenario::Lookahead {
                    move_step: false,
                    ..Default::default()
                })
            })
            .unwrap();
        assert!(!keeps_history(&off, Method::Lookahead));
        assert_eq!(history_bytes(&s), 96 * 4 * 1_000);
    }
}
