//! The Monte Carlo study of the paper: noise levels × trials × methods, in parallel
//! across trials, and the statistics of Table 1 and the error curves. No I/O.

use crate::progress::Done;
use crate::resources::{self, Need};
use crate::sim::trial::{self, Bound, Kept, MethodRun, Observer, Rows, World};
use crate::trace::TickRecord;
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use swarmloc_common::scenario::ScenarioError;
use swarmloc_common::{BeliefView, Method, Scenario};

/// The snapshot times of the paper's figure 2P.
pub const SNAPSHOT_TICKS: [u32; 3] = [3, 17, 55];

/// What a study runs: built once by [`StudyPlan::new`], which validates the scenario of
/// every level; a trial's scenario is then its level's with the trial's seed.
#[derive(Debug, Clone)]
pub struct StudyPlan {
    /// The base scenario (its noise level is not used: each level has its own).
    scenario: Scenario,
    levels: Vec<f64>,
    /// The scenario of each level, validated, in `levels`' order.
    at_level: Vec<Scenario>,
    methods: Vec<Method>,
    trials: usize,
    /// Trial j uses seed `base_seed + j` at every level and for every method.
    base_seed: u64,
    /// Ticks at which the snapshot trial keeps its belief.
    snapshot_ticks: Vec<u32>,
}

impl StudyPlan {
    /// The plan of `trials` trials of each method at each level; the error names the
    /// first level whose scenario is invalid.
    pub fn new(
        scenario: Scenario,
        levels: Vec<f64>,
        methods: Vec<Method>,
        trials: usize,
        base_seed: u64,
        snapshot_ticks: Vec<u32>,
    ) -> Result<Self, ScenarioError> {
        let at_level = levels
            .iter()
            .map(|&l| scenario.at_noise_level(l))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            scenario,
            levels,
            at_level,
            methods,
            trials,
            base_seed,
            snapshot_ticks,
        })
    }

    /// The base scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The motion-noise levels, in the order the tables list them.
    pub fn levels(&self) -> &[f64] {
        &self.levels
    }

    pub fn methods(&self) -> &[Method] {
        &self.methods
    }

    /// Trials per level.
    pub fn trials(&self) -> usize {
        self.trials
    }

    pub fn base_seed(&self) -> u64 {
        self.base_seed
    }

    pub fn snapshot_ticks(&self) -> &[u32] {
        &self.snapshot_ticks
    }

    pub fn seed_of(&self, trial: usize) -> u64 {
        self.base_seed.wrapping_add(trial as u64)
    }

    /// The scenario of trial `trial` at level index `level`.
    pub fn scenario_of(&self, level: usize, trial: usize) -> Scenario {
        self.at_level[level].with_seed(self.seed_of(trial))
    }

    /// The index of the level whose trial 0 is snapshotted: 2 × P0 as in the paper,
    /// else the nearest (the first of equals).
    pub fn snapshot_level_idx(&self) -> usize {
        let off = |k: usize| (self.levels[k] - 2.0).abs();
        (0..self.levels.len()).fold(0, |best, k| if off(k) < off(best) { k } else { best })
    }

    /// What a study of `runs` runs on `jobs` workers holds at once, for `what` (the
    /// command): each worker's filter and planner (a worker runs one trial at a time);
    /// every run's errors and bounds per tick (the table and curves are of all of them
    /// at once, so they are kept, allocated once per run; `errors.csv` is then written
    /// point by point from them, and a shard's `rows.csv` row by row); the move history of
    /// each `lookahead` run at once; and, when `figures`, what drawing the curves takes
    /// per point. The snapshot trial ends at its last snapshot tick (55), so it keeps no
    /// more rows than that.
    pub fn need(&self, what: &str, runs: u64, jobs: u64, figures: bool) -> Need {
        let s = &self.scenario;
        let rows = u64::from(s.ticks()) + 1;
        let methods = self.methods.len().max(1) as u64;
        let keeping = self
            .methods
            .iter()
            .filter(|&&m| resources::keeps_history(s, m))
            .count() as u64;
        let history = jobs
            .min(runs / methods * keeping)
            .saturating_mul(resources::history_bytes(s));
        let points = (self.levels.len() * self.methods.len()) as u64 * rows;
        let figures = if figures {
            points.saturating_mul(resources::FIGURE_POINT_BYTES)
        } else {
            0
        };
        let need = Need::new(what, s);
        let need = if jobs > 0 { need.trials(s, jobs) } else { need };
        let errors = runs
            .saturating_mul(rows)
            .saturating_mul(resources::RESULT_TICK_BYTES);
        need.part(format!("the errors per tick of {runs} runs"), errors)
            .part("`lookahead`'s move history", history)
            .part("the figures' curves", figures)
    }

    /// The level whose trial 0 is snapshotted ([`Self::snapshot_level_idx`]).
    pub fn snapshot_level(&self) -> f64 {
        self.levels
            .get(self.snapshot_level_idx())
            .copied()
            .unwrap_or(f64::NAN)
    }
}

/// One finished (level, trial, method).
#[derive(Debug, Clone)]
pub struct TrialResult {
    pub level_idx: usize,
    pub trial: usize,
    pub method: Method,
    /// Errors per tick, 0..=ticks.
    pub target_err_m: Vec<f64>,
    pub agent_err_m: Vec<f64>,
    /// The bound beside each, per tick ([`MethodRun::pcrb_target_m`]).
    pub pcrb_target_m: Vec<f64>,
    pub pcrb_agent_m: Vec<f64>,
    /// Per emitter, for a scenario beyond the paper's one static emitter (empty
    /// otherwise, and from shards, whose rows carry the means only).
    pub emitters: Vec<EmitterTrial>,
}

/// One emitter's result in a trial (m).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EmitterTrial {
    pub final_err_m: f64,
    /// Mean over ticks > T/2 (a moving emitter's tracking error).
    pub second_half_err_m: f64,
    /// Its PCRB at T, and the mean of its bound over ticks > T/2.
    pub final_pcrb_m: f64,
    pub second_half_pcrb_m: f64,
}

/// Running sums of one emitter's [`EmitterTrial`], row by row.
#[derive(Debug, Clone, Copy, Default)]
struct EmitterSums {
    last: (f64, f64),
    half: (f64, f64),
    rows: usize,
}

impl EmitterSums {
    fn add(&mut self, tick: u32, from: u32, e: &crate::trace::EmitterRow) {
        self.last = (e.err_m, e.pcrb_m);
        if tick >= from {
            self.half.0 += e.err_m;
            self.half.1 += e.pcrb_m;
            self.rows += 1;
        }
    }

    fn result(&self) -> EmitterTrial {
        let n = self.rows.max(1) as f64;
        EmitterTrial {
            final_err_m: self.last.0,
            second_half_err_m: self.half.0 / n,
            final_pcrb_m: self.last.1,
            second_half_pcrb_m: self.half.1 / n,
        }
    }
}

/// The belief of the snapshot trial at one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub method: Method,
    pub tick: u32,
    /// (x, y, w) per particle, every emitter's in turn.
    pub particles: Vec<[f64; 3]>,
    /// Per agent: estimated (x, y) and the position covariance (xx, xy, yy).
    pub agent_est: Vec<[f64; 5]>,
}

/// The snapshot trial of one method: its whole run (for trails) and its snapshots.
#[derive(Debug, Clone)]
pub struct SnapshotRun {
    pub noise: f64,
    pub seed: u64,
    pub run: MethodRun,
    pub snapshots: Vec<Snapshot>,
}

struct SnapshotObserver<'a> {
    method: Method,
    ticks: &'a [u32],
    out: Vec<Snapshot>,
}

impl Observer for SnapshotObserver<'_> {
    fn observe(&mut self, tick: u32, b: &BeliefView<'_>, _: &World<'_>) {
        if !self.ticks.contains(&tick) {
            return;
        }
        // Every emitter's particles, emitter after emitter (one emitter: the paper's
        // cloud); the agents' moments of emitter 0's mixture.
        let particles = b
            .emitters()
            .flat_map(|e| {
                let w = e.weights();
                (0..w.len()).map(move |k| [e.theta_x()[k], e.theta_y()[k], w[k]])
            })
            .collect();
        let b0 = b.emitter(0);
        let agent_est = (0..b.layout.n_agents)
            .map(|i| {
                let (m, c) = b0.agent_moments(i);
                [m.x, m.y, c[(0, 0)], c[(0, 1)], c[(1, 1)]]
            })
            .collect();
        self.out.push(Snapshot {
            method: self.method,
            tick,
            particles,
            agent_est,
        });
    }
}

/// Runs the snapshot trial (trial 0 at the snapshot level) of every method.
pub fn run_snapshots(plan: &StudyPlan) -> Vec<SnapshotRun> {
    let scenario = plan.scenario_of(plan.snapshot_level_idx(), 0);
    let mut ticks: Vec<u32> = plan
        .snapshot_ticks
        .iter()
        .copied()
        .filter(|&t| t <= scenario.ticks())
        .collect();
    if ticks.is_empty() {
        // A study shorter than the first snapshot time still gets one: its last tick.
        ticks.push(scenario.ticks());
    }
    plan.methods()
        .par_iter()
        .map(|&method| {
            let mut obs = SnapshotObserver {
                method,
                ticks: &ticks,
                out: Vec::new(),
            };
            // Its files use the rows up to the last snapshot tick: the trial ends there
            // (the same bits: a tick depends on the ticks before it alone).
            let last = ticks.iter().copied().max().unwrap_or(0);
            let mut kept = Kept {
                until: Some(last),
                ..Kept::default()
            };
            let ended = trial::run_method_into(&scenario, method, &mut obs, Bound::Computed, &mut kept);
            let run = kept.into_run(method, ended);
            SnapshotRun {
                noise: scenario.noise().level,
                seed: scenario.seed(),
                run,
                snapshots: obs.out,
            }
        })
        .collect()
}

/// One run of a study: (level index, trial, method).
pub type Job = (usize, usize, Method);

/// The runs of these trials, in (level, trial, method) order: every level and every
/// method of a trial, so a subset of trials keeps each trial's runs together.
pub fn jobs_of(plan: &StudyPlan, trials: &[usize]) -> Vec<Job> {
    (0..plan.levels().len())
        .flat_map(|l| {
            trials
                .iter()
                .flat_map(move |&j| plan.methods().iter().map(move |&m| (l, j, m)))
        })
        .collect()
}

/// A run's errors and bounds per tick, as its rows come: 32 bytes a tick
/// ([`crate::resources::RESULT_TICK_BYTES`]), allocated once for the whole run.
struct Errors<'a> {
    r: TrialResult,
    /// Ticks done, across the study (its progress).
    ticks: &'a AtomicU64,
    /// Per emitter when the scenario reports them (empty otherwise), from tick
    /// `second_half_from` on for the second half's means.
    emitters: Vec<EmitterSums>,
    second_half_from: u32,
}

impl Rows for Errors<'_> {
    fn row(&mut self, record: TickRecord, pcrb_target_m: f64, pcrb_agent_m: f64) -> bool {
        let r = &mut self.r;
        r.target_err_m.push(record.target_err_m);
        r.agent_err_m.push(record.agent_err_m);
        r.pcrb_target_m.push(pcrb_target_m);
        r.pcrb_agent_m.push(pcrb_agent_m);
        for (sums, e) in self.emitters.iter_mut().zip(&record.emitters) {
            sums.add(record.tick, self.second_half_from, e);
        }
        self.ticks.fetch_add(1, Ordering::Relaxed);
        true
    }
}

/// Runs one (level, trial, method); `ticks` counts its ticks as they finish.
pub fn run_job(plan: &StudyPlan, &(l, j, method): &Job, ticks: &AtomicU64) -> TrialResult {
    let scenario = plan.scenario_of(l, j);
    let n = scenario.ticks() as usize + 1;
    let series = || Vec::with_capacity(n);
    let k = crate::trace::Columns::of(&scenario).emitters.unwrap_or(0);
    let mut errors = Errors {
        r: TrialResult {
            level_idx: l,
            trial: j,
            method,
            target_err_m: series(),
            agent_err_m: series(),
            pcrb_target_m: series(),
            pcrb_agent_m: series(),
            emitters: Vec::new(),
        },
        ticks,
        emitters: vec![EmitterSums::default(); k],
        second_half_from: scenario.ticks() / 2 + 1,
    };
    trial::run_method_into(&scenario, method, &mut (), Bound::Computed, &mut errors);
    errors.r.emitters = errors.emitters.iter().map(EmitterSums::result).collect();
    errors.r
}

/// Runs every (level, trial, method) on the current rayon pool, in parallel. Stops
/// starting new trials once `stop` is set; `done` counts finished runs and the ticks
/// of every run. Results come back in (level, trial, method) order, whatever order
/// they finished in.
pub fn run_study(plan: &StudyPlan, stop: &AtomicBool, done: &Done) -> Vec<TrialResult> {
    let trials: Vec<usize> = (0..plan.trials()).collect();
    run_jobs(plan, &jobs_of(plan, &trials), stop, done, &|_| {})
}

/// Runs `jobs` as [`run_study`] does, calling `finished` with each result as soon as
/// it is known (from the worker thread that ran it, in any order).
pub fn run_jobs(
    plan: &StudyPlan,
    jobs: &[Job],
    stop: &AtomicBool,
    done: &Done,
    finished: &(dyn Fn(&TrialResult) + Sync),
) -> Vec<TrialResult> {
    jobs.par_iter()
        .filter_map(|job| {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            let r = run_job(plan, job, &done.ticks);
            finished(&r);
            done.units.fetch_add(1, Ordering::Relaxed);
            Some(r)
        })
        .collect()
}

/// Q1, mean and Q3 of a sample. Quartiles interpolate linearly between order
/// statistics (type 7 of Hyndman & Fan, numpy's default). `None` for an empty sample.
pub fn quartiles(values: &[f64]) -> Option<[f64; 3]> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let h = (v.len() - 1) as f64 * p;
        let lo = h.floor() as usize;
        let hi = h.ceil() as usize;
        v[lo] + (h - lo as f64) * (v[hi] - v[lo])
    };
    Some([q(0.25), v.iter().sum::<f64>() / v.len() as f64, q(0.75)])
}

/// Mean, standard error and count of a sample of paired differences.
pub fn mean_se(d: &[f64]) -> Option<(f64, f64, usize)> {
    let n = d.len();
    if n == 0 {
        return None;
    }
    let mean = d.iter().sum::<f64>() / n as f64;
    let se = if n > 1 {
        (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64 / n as f64).sqrt()
    } else {
        f64::NAN
    };
    Some((mean, se, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quartiles_interpolate_like_numpy() {
        assert_eq!(quartiles(&[4.0, 1.0, 3.0, 2.0]), Some([1.75, 2.5, 3.25]));
        assert_eq!(quartiles(&[5.0]), Some([5.0, 5.0, 5.0]));
        assert_eq!(quartiles(&[]), None);
    }

    #[test]
    fn standard_error_of_a_known_sample() {
        let (m, se, n) = mean_se(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!((m, n), (2.5, 4));
        assert!((se - (1.666_666_666_666_666_7f64 / 4.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn snapshot_level_prefers_two() {
        let plan = |levels: Vec<f64>| {
            StudyPlan::new(
                Scenario::default_paper(),
                levels,
                Method::ALL.to_vec(),
                1,
                0,
                vec![3],
            )
            .unwrap()
        };
        let p = plan(vec![0.0, 1.0, 4.0]);
        assert_eq!((p.snapshot_level(), p.snapshot_level_idx()), (1.0, 1));
        let p = plan(vec![0.0, 1.0, 4.0, 2.0]);
        assert_eq!((p.snapshot_level(), p.snapshot_level_idx()), (2.0, 3));
    }

    #[test]
    fn a_trials_scenario_is_its_levels_with_its_seed_and_a_bad_level_is_refused() {
        let base = Scenario::default_paper();
        let p = StudyPlan::new(
            base.clone(),
            vec![0.5, 3.0],
            vec![Method::Proposed],
            2,
            40,
            vec![3],
        )
        .unwrap();
        let s = p.scenario_of(1, 1);
        assert_eq!((s.noise().level, s.seed()), (3.0, 41));
        let want = base.modified(|f| (f.noise.level, f.seed) = (3.0, 41)).unwrap();
        assert_eq!(s, want);
        let e = StudyPlan::new(base, vec![1.0, -2.0], vec![Method::Proposed], 1, 0, vec![3]).unwrap_err();
        assert!(e.to_string().contains("noise.level"), "{e}");
    }
}
