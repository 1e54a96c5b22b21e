//! The Monte Carlo study of the paper: noise levels × trials × methods, in parallel
//! across trials, and the statistics of Table 1 and the error curves. No I/O.

use crate::sim::trial::{self, MethodRun, Observer, World};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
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
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmitterTrial {
    pub final_err_m: f64,
    /// Mean over ticks > T/2 (a moving emitter's tracking error).
    pub second_half_err_m: f64,
    /// Its PCRB at T, and the mean of its bound over ticks > T/2.
    pub final_pcrb_m: f64,
    pub second_half_pcrb_m: f64,
}

impl EmitterTrial {
    /// Emitter `e`'s result in `run`.
    pub fn of(run: &MethodRun, e: usize) -> Self {
        let ticks = run.records.len() - 1;
        let from = ticks / 2 + 1;
        let half = (ticks + 1 - from).max(1) as f64;
        let bound = &run.pcrb_emitters_m[e];
        Self {
            final_err_m: run.records[ticks].emitters[e].err_m,
            second_half_err_m: run.records[from..]
                .iter()
                .map(|r| r.emitters[e].err_m)
                .sum::<f64>()
                / half,
            final_pcrb_m: bound[ticks],
            second_half_pcrb_m: bound[from..].iter().sum::<f64>() / half,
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
            let run = trial::run_method(&scenario, method, &mut obs);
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

/// Runs one (level, trial, method).
pub fn run_job(plan: &StudyPlan, &(l, j, method): &Job) -> TrialResult {
    let scenario = plan.scenario_of(l, j);
    let run = trial::run_method(&scenario, method, &mut ());
    let emitters = match crate::trace::Columns::of(&scenario).emitters {
        None => Vec::new(),
        Some(k) => (0..k).map(|e| EmitterTrial::of(&run, e)).collect(),
    };
    TrialResult {
        level_idx: l,
        trial: j,
        method,
        target_err_m: run.records.iter().map(|r| r.target_err_m).collect(),
        agent_err_m: run.records.iter().map(|r| r.agent_err_m).collect(),
        pcrb_target_m: run.pcrb_target_m,
        pcrb_agent_m: run.pcrb_agent_m,
        emitters,
    }
}

/// Runs every (level, trial, method) on the current rayon pool, in parallel. Stops
/// starting new trials once `stop` is set; `done` counts finished ones. Results come
/// back in (level, trial, method) order, whatever order they finished in.
pub fn run_study(plan: &StudyPlan, stop: &AtomicBool, done: &AtomicUsize) -> Vec<TrialResult> {
    let trials: Vec<usize> = (0..plan.trials()).collect();
    run_jobs(plan, &jobs_of(plan, &trials), stop, done, &|_| {})
}

/// Runs `jobs` as [`run_study`] does, calling `finished` with each result as soon as
/// it is known (from the worker thread that ran it, in any order).
pub fn run_jobs(
    plan: &StudyPlan,
    jobs: &[Job],
    stop: &AtomicBool,
    done: &AtomicUsize,
    finished: &(dyn Fn(&TrialResult) + Sync),
) -> Vec<TrialResult> {
    jobs.par_iter()
        .filter_map(|job| {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            let r = run_job(plan, job);
            finished(&r);
            done.fetch_add(1, Ordering::Relaxed);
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
