//! `swarmloc bench planner`: how close the scalable searches come to the exhaustive
//! optimum, on beliefs of real closed-loop runs.
//!
//! For each agent count (small enough to score every joint action), noise level,
//! method and trial, one closed-loop trial runs with the default planner; every belief
//! it plans on is one case. On each case the exhaustive scores are the ground truth
//! (argmax by the tie rule, max and min over the joint actions) and every scalable
//! search plans on the same belief. Per search it reports the share of cases on which
//! it picks the exhaustive argmax, the share on which its score is within the tie
//! tolerance of the maximum, and the score gap (max − its score) as a fraction of
//! (max − min). Writes `cases.csv` (one row per case and search) and `summary.md`.
//!
//! `--emitters K` (K > 1): the default scenario with K static emitters, each drawn
//! over the region, and the objective about all of them (`planner.emitters =
//! "joint"`), in `run`'s closed loop like every other trial.

use crate::args::{InputError, NoiseLevels};
use crate::output;
use crate::resources::{self, Need};
use crate::sim::trial::{Observer, World, run_method};
use anyhow::{Context, Result, anyhow};
use clap::Args;
use rayon::prelude::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;
use swarmloc_common::scenario::{MAX_AGENTS, MAX_EMITTERS, ScenarioDraft, TargetSpec};
use swarmloc_common::{BeliefView, Method, PlannerSearch, Scenario};
use swarmloc_planner::{Evaluator, FOLD_MARGIN, Planner, PlannerConfig, TIE_TOLERANCE, select_argmax};

/// The searches compared with exhaustive.
const SEARCHES: [PlannerSearch; 3] = [
    PlannerSearch::CoordinateAscent,
    PlannerSearch::Greedy,
    PlannerSearch::GreedyAscent,
];

#[derive(Debug, Clone, Args)]
pub struct PlannerStudyArgs {
    /// Agent counts; each must allow exhaustive search (actions^agents within the
    /// scenario's `planner.max_joint_actions`).
    #[arg(long, value_name = "LIST", value_delimiter = ',', default_value = "3,4,5")]
    pub agents: Vec<usize>,
    #[command(flatten)]
    pub levels: NoiseLevels,
    /// Methods whose closed loop supplies the beliefs.
    #[arg(
        long,
        value_name = "LIST",
        value_delimiter = ',',
        default_value = "proposed,pf-only"
    )]
    pub methods: Vec<Method>,
    /// Trials per (agents, level, method); trial j uses seed j.
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub trials: usize,
    /// Ticks per trial; each tick's belief is one case.
    #[arg(long, value_name = "N", default_value_t = 100)]
    pub ticks: u32,
    /// Particles per filter (default: the scenario's).
    #[arg(long, value_name = "N")]
    pub particles: Option<usize>,
    /// Emitters: 1, the paper's; K > 1, K static emitters over the region.
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub emitters: usize,
    /// Worker threads (default: every core).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Output directory (default: runs/bench-planner-<UTC timestamp>/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// What the default planner did on the beliefs of one trial.
#[derive(Debug, Clone, Default)]
struct Check {
    beliefs: usize,
    rescored: u64,
    mismatches: usize,
    max_fold_move: f64,
}

/// One search on one belief.
#[derive(Debug, Clone)]
struct Case {
    n_agents: usize,
    level: f64,
    method: Method,
    seed: u64,
    tick: u32,
    search: PlannerSearch,
    /// The search picked the exhaustive argmax (the same joint action).
    exact: bool,
    /// Its score is within the tie tolerance of the maximum.
    tied: bool,
    /// (max − score) / (max − min); 0 when every joint action scores the same.
    gap: f64,
    /// max − min over the joint actions.
    range: f64,
    /// The maximum score.
    max: f64,
    plan_us: f64,
}

/// Runs every search on each belief the closed loop plans on.
struct Collector {
    exhaustive: Planner,
    /// The default planner (exhaustive here), whose choice must be the exact argmax.
    default: Planner,
    /// Folded scores, to measure how far folding copies moves a score.
    folded: Planner,
    /// max |folded − particle by particle| / (1 + |max|) so far, and disagreements of
    /// the default planner with the particle-by-particle argmax.
    max_fold_move: f64,
    default_mismatches: usize,
    searches: Vec<(PlannerSearch, Planner)>,
    ticks: u32,
    key: (usize, f64, Method, u64),
    cases: Vec<Case>,
}

impl Observer for Collector {
    fn observe(&mut self, tick: u32, belief: &BeliefView<'_>, _: &World<'_>) {
        if tick >= self.ticks {
            return;
        }
        let cfg = self.exhaustive.config().clone();
        let n_a = cfg.actions.len();
        let scores = self
            .exhaustive
            .score_all(belief, Evaluator::Fast)
            .expect("the study checks that exhaustive search fits");
        let best = select_argmax(scores);
        let finite = scores.iter().copied().filter(|s| s.is_finite());
        let max = scores[best];
        let min = finite.fold(f64::INFINITY, f64::min);
        let threshold = max - TIE_TOLERANCE * (1.0 + max.abs());
        let folded = self
            .folded
            .score_all(belief, Evaluator::FastFolded)
            .expect("the study checks that exhaustive search fits");
        for (f, e) in folded.iter().zip(scores) {
            self.max_fold_move = self.max_fold_move.max((f - e).abs() / (1.0 + max.abs()));
        }
        let plan = self.default.plan(belief);
        let default_idx = plan.action_idx.iter().fold(0usize, |acc, &d| acc * n_a + d);
        self.default_mismatches += usize::from(default_idx != best);
        let (n_agents, level, method, seed) = self.key;
        for (search, planner) in &mut self.searches {
            let start = Instant::now();
            let plan = planner.plan(belief);
            let plan_us = start.elapsed().as_secs_f64() * 1e6;
            let idx = plan.action_idx.iter().fold(0usize, |acc, &d| acc * n_a + d);
            let score = scores[idx];
            let gap = if max > min {
                ((max - score) / (max - min)).max(0.0)
            } else {
                0.0
            };
            self.cases.push(Case {
                n_agents,
                level,
                method,
                seed,
                tick,
                search: *search,
                exact: idx == best,
                tied: score >= threshold,
                gap,
                range: max - min,
                max,
                plan_us,
            });
        }
    }
}

/// `bench planner`'s options, validated once; the study reads only this.
pub struct PlannerStudyConfig {
    agents: Vec<usize>,
    levels: Vec<f64>,
    methods: Vec<Method>,
    trials: usize,
    ticks: u32,
    particles: Option<usize>,
    emitters: usize,
    threads: usize,
    out: PathBuf,
}

impl PlannerStudyConfig {
    /// Validates `args` against the default scenario's action set and joint-action cap.
    pub fn from_args(args: &PlannerStudyArgs) -> Result<Self> {
        let base = Scenario::default_paper();
        let bad = |m: String| -> Result<Self> { Err(InputError(m).into()) };
        args.levels.validate()?;
        if args.agents.is_empty() || args.methods.is_empty() {
            return bad("`--agents` and `--methods` must each list at least one value".into());
        }
        if args.trials == 0 || args.ticks == 0 || args.particles == Some(0) || args.jobs == Some(0) {
            return bad("`--trials`, `--ticks`, `--particles` and `--jobs` must be > 0".into());
        }
        if !(1..=MAX_EMITTERS).contains(&args.emitters) {
            return bad(format!(
                "`--emitters` must be in 1..={MAX_EMITTERS}, got {}",
                args.emitters
            ));
        }
        for &n in &args.agents {
            let fits = (base.planner().actions as u64)
                .checked_pow(n as u32)
                .is_some_and(|j| j <= base.planner().max_joint_actions);
            if n == 0 || n > MAX_AGENTS || !fits {
                return bad(format!(
                    "`--agents` must be in 1..={MAX_AGENTS} with actions^agents <= planner.max_joint_actions ({}), got {n}",
                    base.planner().max_joint_actions
                ));
            }
        }
        Ok(Self {
            agents: args.agents.clone(),
            levels: args.levels.noise.clone(),
            methods: args.methods.clone(),
            trials: args.trials,
            ticks: args.ticks,
            particles: args.particles,
            emitters: args.emitters,
            threads: args
                .jobs
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
            out: args
                .out
                .clone()
                .unwrap_or_else(|| output::fresh_run_dir(Path::new("runs"), "bench-planner-")),
        })
    }
}

/// One closed-loop trial of the study: (agents, level, method, seed) and its scenario.
type Job = (usize, f64, Method, u64, Scenario);

/// The job's scenario: the embedded default with the job's counts, level and seed (and
/// `--emitters` static emitters over the region), validated.
fn scenario_of(args: &PlannerStudyConfig, n: usize, level: f64, seed: u64) -> Result<Scenario> {
    let mut draft = ScenarioDraft::default_paper();
    let f = draft.fields();
    f.agents.count = n;
    f.noise.level = level;
    f.seed = seed;
    f.ticks = args.ticks;
    if let Some(p) = args.particles {
        f.filter.particles = p;
    }
    if args.emitters > 1 {
        f.targets = (0..args.emitters).map(static_emitter).collect();
    }
    draft.validate().map_err(|e| anyhow!("bench planner: {e}"))
}

/// Emitter `e` of a `--emitters` scenario: static, drawn over the region, always heard.
fn static_emitter(e: usize) -> TargetSpec {
    TargetSpec {
        id: format!("emitter-{e}"),
        x_m: None,
        y_m: None,
        prior: Default::default(),
        motion: Default::default(),
        sigma_mps: None,
        period_ticks: 1,
        phase_ticks: 0,
        range_m: None,
    }
}

/// Every job, validated once here (a bad combination is an error before any work).
fn jobs_of(args: &PlannerStudyConfig) -> Result<Vec<Job>> {
    let mut jobs = Vec::new();
    for &n in &args.agents {
        for &level in &args.levels {
            let scenarios = (0..args.trials as u64)
                .map(|seed| scenario_of(args, n, level, seed))
                .collect::<Result<Vec<_>>>()?;
            for &method in &args.methods {
                for (seed, s) in scenarios.iter().enumerate() {
                    jobs.push((n, level, method, seed as u64, s.clone()));
                }
            }
        }
    }
    Ok(jobs)
}

/// One job: its closed loop with every search run on every belief.
fn run_job(args: &PlannerStudyConfig, job: &Job) -> (Vec<Case>, Check) {
    let (n, level, method, seed, s) = job;
    let cfg = PlannerConfig::new(s, *method);
    let with = |search| {
        let mut c = cfg.clone();
        c.search = search;
        Planner::new(c)
    };
    let mut collector = Collector {
        exhaustive: with(PlannerSearch::Exhaustive),
        default: with(PlannerSearch::Auto),
        folded: with(PlannerSearch::Exhaustive),
        max_fold_move: 0.0,
        default_mismatches: 0,
        searches: SEARCHES.iter().map(|&k| (k, with(k))).collect(),
        ticks: args.ticks,
        key: (*n, *level, *method, *seed),
        cases: Vec::new(),
    };
    run_method(s, *method, &mut collector);
    let check = Check {
        beliefs: collector.cases.len() / SEARCHES.len(),
        rescored: collector.default.exact_rescores(),
        mismatches: collector.default_mismatches,
        max_fold_move: collector.max_fold_move,
    };
    (collector.cases, check)
}

/// What the study holds at once: `threads` trials running, each with its filter and
/// the default, exhaustive, folded and compared planners and its whole trace (a
/// several-emitter trial's closed loop keeps none, `run_method`'s keeps every row),
/// and every case of every job until the tables are written.
fn need(args: &PlannerStudyConfig, jobs: &[Job]) -> Need {
    let Some(widest) = jobs.iter().map(|j| &j.4).max_by_key(|s| s.n_agents()) else {
        return Need::new("`bench planner`", &Scenario::default_paper());
    };
    let planners = 4 + SEARCHES.len() as u64;
    let ticks = u64::from(args.ticks);
    let cases = (jobs.len() as u64)
        .saturating_mul(ticks)
        .saturating_mul(SEARCHES.len() as u64)
        .saturating_mul(std::mem::size_of::<Case>() as u64);
    let rows = (args.threads as u64)
        .saturating_mul(ticks + 1)
        .saturating_mul(resources::row_bytes(widest.n_agents()));
    Need::new("`bench planner`", widest)
        .trials(widest, (args.threads as u64).saturating_mul(planners))
        .part("the cases kept", cases)
        .part("each running trial's rows", rows)
}

/// The study (see the module doc): runs, prints the summary table and writes the files.
pub fn run(args: &PlannerStudyConfig) -> Result<()> {
    let out = &args.out;
    let jobs = jobs_of(args)?;
    let threads = args.threads;
    need(args, &jobs).check()?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("failed to start worker threads")?;
    tracing::info!(
        "bench planner: {} trials of {} ticks ({} agent counts x {} levels x {} methods x {} seeds, {} emitters), {} threads",
        jobs.len(),
        args.ticks,
        args.agents.len(),
        args.levels.len(),
        args.methods.len(),
        args.trials,
        args.emitters,
        threads
    );
    let start = Instant::now();
    let results = pool.install(|| jobs.par_iter().map(|job| run_job(args, job)).collect::<Vec<_>>());
    let check = results.iter().fold(Check::default(), |acc, (_, c)| Check {
        beliefs: acc.beliefs + c.beliefs,
        rescored: acc.rescored + c.rescored,
        mismatches: acc.mismatches + c.mismatches,
        max_fold_move: acc.max_fold_move.max(c.max_fold_move),
    });
    let cases: Vec<Case> = results.into_iter().flat_map(|(c, _)| c).collect();
    let wall_s = start.elapsed().as_secs_f64();
    let mut summary = summary_md(args, &cases, wall_s, threads);
    writeln!(
        summary,
        "\nThe default planner (exhaustive, folding copies, rescoring particle by particle where its choice is not clear by {FOLD_MARGIN:e}·(1 + |max|)): \
         {} of {} choices differ from the particle-by-particle argmax; {} plans ({:.1} %) were rescored; \
         the largest move of a score by folding was {:.2e}·(1 + |max|).",
        check.mismatches,
        check.beliefs,
        check.rescored,
        pct(check.rescored as usize, check.beliefs),
        check.max_fold_move
    )
    .unwrap();
    print!("{summary}");
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    std::fs::write(out.join("summary.md"), &summary).context("failed to write summary.md")?;
    std::fs::write(out.join("cases.csv"), cases_csv(&cases)).context("failed to write cases.csv")?;
    println!("output: {}", out.display());
    Ok(())
}

fn cases_csv(cases: &[Case]) -> String {
    let mut s = String::from("agents,noise,method,seed,tick,search,exact,tied,gap,range,max,plan_us\n");
    for c in cases {
        writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{:.1}",
            c.n_agents,
            c.level,
            c.method,
            c.seed,
            c.tick,
            c.search,
            u8::from(c.exact),
            u8::from(c.tied),
            c.gap,
            c.range,
            c.max,
            c.plan_us
        )
        .expect("writing to a String");
    }
    s
}

/// Shares and gaps of a set of cases of one search.
struct Tally {
    n: usize,
    exact: usize,
    tied: usize,
    misses: usize,
    gap_sum_misses: f64,
    gap_max: f64,
    us_sum: f64,
}

impl Tally {
    /// The mean gap of the misses as a percentage of (max − min), or "–" without misses.
    fn mean_gap_of_misses(&self) -> String {
        if self.misses > 0 {
            format!("{:.4} %", 100.0 * self.gap_sum_misses / self.misses as f64)
        } else {
            "–".to_string()
        }
    }
}

fn tally<'a>(cases: impl Iterator<Item = &'a Case>) -> Tally {
    let mut t = Tally {
        n: 0,
        exact: 0,
        tied: 0,
        misses: 0,
        gap_sum_misses: 0.0,
        gap_max: 0.0,
        us_sum: 0.0,
    };
    for c in cases {
        t.n += 1;
        t.exact += usize::from(c.exact);
        t.tied += usize::from(c.tied);
        if !c.exact {
            t.misses += 1;
            t.gap_sum_misses += c.gap;
        }
        t.gap_max = t.gap_max.max(c.gap);
        t.us_sum += c.plan_us;
    }
    t
}

/// A belief's score range must exceed this times (1 + |max|) to count as informative.
const INFORMATIVE: f64 = 1e-6;

fn informative(c: &Case) -> bool {
    c.range > INFORMATIVE * (1.0 + c.max.abs())
}

fn pct(a: usize, n: usize) -> f64 {
    100.0 * a as f64 / n.max(1) as f64
}

fn summary_md(args: &PlannerStudyConfig, cases: &[Case], wall_s: f64, threads: usize) -> String {
    let mut s = String::new();
    writeln!(s, "# Scalable searches against exhaustive\n").unwrap();
    let emitters = if args.emitters > 1 {
        format!(
            " with {} static emitters (the objective about all of them)",
            args.emitters
        )
    } else {
        String::new()
    };
    writeln!(
        s,
        "Beliefs of closed-loop runs{emitters}: noise levels {:?} x P0, methods {}, {} trials each (seeds 0..{}), {} ticks, every tick's belief one case. \
         *exact*: the search picks the exhaustive argmax; *tied*: its score is within the tie tolerance of the maximum; \
         *gap*: (max − its score) / (max − min) over the joint actions, mean over the misses and max over all; \
         *all tied*: beliefs whose max − min is at most 1e-8 (ten tie tolerances). \
         *µs*: mean wall time of one plan (indicative: {} threads share the machine).\n",
        args.levels,
        args.methods.iter().map(|m| m.name()).collect::<Vec<_>>().join(", "),
        args.trials,
        args.trials - 1,
        args.ticks,
        threads
    )
    .unwrap();
    all_beliefs_table(&mut s, args, cases);
    informative_table(&mut s, args, cases);
    by_level_table(&mut s, args, cases);
    writeln!(s, "\n{} cases in {wall_s:.1} s on {threads} threads", cases.len()).unwrap();
    s
}

/// Per agent count and search, over every belief.
fn all_beliefs_table(s: &mut String, args: &PlannerStudyConfig, cases: &[Case]) {
    let degenerate = |n: usize| {
        cases
            .iter()
            .filter(|c| c.n_agents == n && c.search == SEARCHES[0] && c.range <= TIE_TOLERANCE * 10.0)
            .count()
    };
    writeln!(
        s,
        "| agents | joint actions | beliefs | all tied | search | exact | tied | misses | mean gap of misses | max gap | µs |"
    )
    .unwrap();
    writeln!(s, "|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|").unwrap();
    let n_a = Scenario::default_paper().planner().actions;
    for &n in &args.agents {
        for search in SEARCHES {
            let t = tally(cases.iter().filter(|c| c.n_agents == n && c.search == search));
            let mean_gap = t.mean_gap_of_misses();
            writeln!(
                s,
                "| {n} | {} | {} | {} | {search} | {:.1} % | {:.1} % | {} | {mean_gap} | {:.4} % | {:.0} |",
                n_a.pow(n as u32),
                t.n,
                degenerate(n),
                pct(t.exact, t.n),
                pct(t.tied, t.n),
                t.misses,
                100.0 * t.gap_max,
                t.us_sum / t.n.max(1) as f64
            )
            .unwrap();
        }
    }
}

/// The same over the informative beliefs only.
fn informative_table(s: &mut String, args: &PlannerStudyConfig, cases: &[Case]) {
    writeln!(
        s,
        "\nThe same over the *informative* beliefs only: those whose score range (max − min) exceeds {INFORMATIVE:e}·(1 + |max|), \
         {:.0}× the tie tolerance. On the others every joint action scores within about the tie tolerance of every other \
         (the particle set has collapsed), the choice among them is the tie rule's, and a gap there is a fraction of rounding-sized differences.\n",
        INFORMATIVE / TIE_TOLERANCE
    )
    .unwrap();
    writeln!(
        s,
        "| agents | informative beliefs | search | exact | tied | misses | mean gap of misses | max gap |"
    )
    .unwrap();
    writeln!(s, "|---:|---:|---|---:|---:|---:|---:|---:|").unwrap();
    for &n in &args.agents {
        for search in SEARCHES {
            let t = tally(
                cases
                    .iter()
                    .filter(|c| c.n_agents == n && c.search == search && informative(c)),
            );
            let mean_gap = t.mean_gap_of_misses();
            writeln!(
                s,
                "| {n} | {} | {search} | {:.1} % | {:.1} % | {} | {mean_gap} | {:.4} % |",
                t.n,
                pct(t.exact, t.n),
                pct(t.tied, t.n),
                t.misses,
                100.0 * t.gap_max
            )
            .unwrap();
        }
    }
}

/// The exact-argmax share per agent count, search and noise level.
fn by_level_table(s: &mut String, args: &PlannerStudyConfig, cases: &[Case]) {
    writeln!(s, "\nExact-argmax share by noise level (all beliefs):\n").unwrap();
    write!(s, "| agents | search |").unwrap();
    for l in &args.levels {
        write!(s, " {l} |").unwrap();
    }
    writeln!(s).unwrap();
    writeln!(s, "|---:|---|{}", "---:|".repeat(args.levels.len())).unwrap();
    for &n in &args.agents {
        for search in SEARCHES {
            write!(s, "| {n} | {search} |").unwrap();
            for &l in &args.levels {
                let t = tally(
                    cases
                        .iter()
                        .filter(|c| c.n_agents == n && c.search == search && c.level == l),
                );
                write!(s, " {:.1} % |", pct(t.exact, t.n)).unwrap();
            }
            writeln!(s).unwrap();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_study_writes_one_row_per_belief_and_search() {
        let dir = tempfile::tempdir().unwrap();
        let args = PlannerStudyArgs {
            agents: vec![2, 3],
            levels: NoiseLevels { noise: vec![2.0] },
            methods: vec![Method::Proposed],
            trials: 1,
            ticks: 4,
            particles: Some(300),
            emitters: 1,
            jobs: Some(1),
            out: Some(dir.path().to_path_buf()),
        };
        run(&PlannerStudyConfig::from_args(&args).unwrap()).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("cases.csv")).unwrap();
        let rows: Vec<&str> = csv.lines().skip(1).collect();
        assert_eq!(rows.len(), 2 * 4 * SEARCHES.len());
        for r in rows {
            let f: Vec<&str> = r.split(',').collect();
            assert!(f[6] == "0" || f[6] == "1", "{r}");
            let gap: f64 = f[8].parse().unwrap();
            assert!((0.0..=1.0).contains(&gap), "{r}");
        }
        let md = std::fs::read_to_string(dir.path().join("summary.md")).unwrap();
        assert!(
            md.contains("| 3 | 125 |") && md.contains("coordinate-ascent"),
            "{md}"
        );
    }

    #[test]
    fn agent_counts_beyond_exhaustive_search_are_an_input_error() {
        let args = PlannerStudyArgs {
            agents: vec![8],
            levels: NoiseLevels { noise: vec![0.0] },
            methods: vec![Method::Proposed],
            trials: 1,
            ticks: 1,
            particles: None,
            emitters: 1,
            jobs: None,
            out: None,
        };
        let e = PlannerStudyConfig::from_args(&args)
            .err()
            .expect("8 agents is refused");
        assert!(e.chain().any(|c| c.is::<InputError>()), "{e:#}");
    }

    /// With three emitters every belief is a case, and the default planner's choice
    /// (folding copies, rescoring where unclear) is the particle-by-particle argmax.
    #[test]
    fn a_study_with_three_emitters_plans_on_every_emitters_belief() {
        let dir = tempfile::tempdir().unwrap();
        let args = PlannerStudyArgs {
            agents: vec![2],
            levels: NoiseLevels { noise: vec![2.0] },
            methods: vec![Method::Proposed],
            trials: 1,
            ticks: 5,
            particles: Some(200),
            emitters: 3,
            jobs: Some(1),
            out: Some(dir.path().to_path_buf()),
        };
        run(&PlannerStudyConfig::from_args(&args).unwrap()).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("cases.csv")).unwrap();
        assert_eq!(csv.lines().skip(1).count(), 5 * SEARCHES.len());
        let md = std::fs::read_to_string(dir.path().join("summary.md")).unwrap();
        assert!(
            md.contains("with 3 static emitters") && md.contains("0 of 5 choices differ"),
            "{md}"
        );
    }

    #[test]
    fn an_emitter_count_out_of_range_is_an_input_error() {
        for k in [0, MAX_EMITTERS + 1] {
            let args = PlannerStudyArgs {
                agents: vec![2],
                levels: NoiseLevels { noise: vec![0.0] },
                methods: vec![Method::Proposed],
                trials: 1,
                ticks: 1,
                particles: None,
                emitters: k,
                jobs: None,
                out: None,
            };
            let e = PlannerStudyConfig::from_args(&args).err().expect("refused");
            assert!(e.chain().any(|c| c.is::<InputError>()), "{e:#}");
            assert_eq!(e.to_string(), format!("`--emitters` must be in 1..=16, got {k}"));
        }
    }
}
