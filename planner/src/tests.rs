use super::*;
use proptest::prelude::*;
use swarmloc_common::belief::{Belief, BeliefLayout};
use swarmloc_common::{Pose, Scenario};

pub(super) fn config(n_actions: usize, proposed: bool) -> PlannerConfig {
    let s = Scenario::default_paper()
        .modified(|f| f.planner.actions = n_actions)
        .unwrap();
    PlannerConfig::new(
        &s,
        if proposed {
            Method::Proposed
        } else {
            Method::PfOnly
        },
    )
}

/// A belief from flat random numbers in [0, 1): targets over the region, agents near
/// them with any heading (several turns included), covariances L Lᵀ.
pub(super) fn belief_from(n_p: usize, n_v: usize, u: &[f64]) -> Belief {
    let mut it = u.iter().cycle().copied();
    let mut next = move || it.next().unwrap();
    let mut b = Belief::zeros(BeliefLayout::new(n_p, n_v));
    let mut wsum = 0.0;
    for k in 0..n_p {
        b.data[k] = 40.0 * next() - 20.0;
        b.data[n_p + k] = 40.0 * next() - 20.0;
        let w = 0.01 + next();
        b.data[2 * n_p + k] = w;
        wsum += w;
        for i in 0..n_v {
            let mu = Pose::new(50.0 * next() - 25.0, 50.0 * next() - 25.0, 40.0 * next() - 20.0);
            let l = nalgebra::Matrix3::from_fn(|r, c| if r >= c { 0.3 * (next() - 0.5) } else { 0.0 });
            b.set_agent(i, k, &mu, &(l * l.transpose()));
        }
    }
    b.data[2 * n_p..3 * n_p].iter_mut().for_each(|w| *w /= wsum);
    b
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn fast_equals_reference_and_picks_the_same_action(
        n_p in 1usize..25, n_v in 1usize..4, n_a in prop::sample::select(vec![1usize, 2, 3, 5]),
        proposed in any::<bool>(), dup in any::<bool>(), u in prop::collection::vec(0.0..1.0f64, 64..256),
    ) {
        let mut b = belief_from(n_p, n_v, &u);
        if dup {
            // Resampled copies sit next to their original: copy every even particle
            // over its successor (weights too), then renormalize.
            for k in (0..n_p.saturating_sub(1)).step_by(2) {
                for blk in 0..b.data.len() / n_p {
                    b.data[blk * n_p + k + 1] = b.data[blk * n_p + k];
                }
            }
            let total: f64 = b.data[2 * n_p..3 * n_p].iter().sum();
            b.data[2 * n_p..3 * n_p].iter_mut().for_each(|w| *w /= total);
        }
        let mut p = Planner::new(config(n_a, proposed));
        let fast = p.score_all(&b.view(), Evaluator::Fast).unwrap().to_vec();
        let reference = p.score_all(&b.view(), Evaluator::Reference).unwrap().to_vec();
        prop_assert_eq!(fast.len(), (n_a as u64).pow(n_v as u32) as usize);
        for (j, (f, r)) in fast.iter().zip(&reference).enumerate() {
            prop_assert!((f - r).abs() <= 1e-9 * (1.0 + r.abs()), "joint {}: fast {} reference {}", j, f, r);
        }
        prop_assert_eq!(select_argmax(&fast), select_argmax(&reference));
    }
}

#[test]
fn joint_actions_enumerate_agent_zero_slowest() {
    assert_eq!(joint_action(0, 5, 3), vec![0, 0, 0]);
    assert_eq!(joint_action(1, 5, 3), vec![0, 0, 1]);
    assert_eq!(joint_action(5, 5, 3), vec![0, 1, 0]);
    assert_eq!(joint_action(124, 5, 3), vec![4, 4, 4]);
}

#[test]
fn ties_go_to_the_smallest_index_within_tolerance() {
    assert_eq!(select_argmax(&[1.0, 3.0, 3.0 + 1e-12, 2.0]), 1);
    assert_eq!(select_argmax(&[1.0, 3.0, 3.1, 2.0]), 2);
    assert_eq!(select_argmax(&[f64::NEG_INFINITY, f64::NAN, 0.5]), 2);
    assert_eq!(select_argmax(&[f64::NEG_INFINITY; 3]), 0);
}

#[test]
fn cholesky_logdet_matches_the_determinant() {
    let m = nalgebra::Matrix3::new(4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0);
    let mut flat: Vec<f64> = m.transpose().iter().copied().collect();
    let ld = cholesky_logdet(&mut flat, 3).unwrap();
    assert!((ld - m.determinant().ln()).abs() < 1e-12);
    let mut not_pd = vec![1.0, 2.0, 2.0, 1.0];
    assert_eq!(cholesky_logdet(&mut not_pd, 2), None);
}

#[test]
fn too_many_joint_actions_is_an_error_for_score_all() {
    let mut cfg = config(5, true);
    cfg.max_joint_actions = 100;
    let b = belief_from(3, 3, &[0.3, 0.6, 0.9, 0.1]);
    let e = Planner::new(cfg)
        .score_all(&b.view(), Evaluator::Fast)
        .unwrap_err();
    assert_eq!(
        e,
        PlanError::TooManyJointActions {
            n_actions: 5,
            n_agents: 3,
            limit: 100
        }
    );
}

/// Beyond the exhaustive limit the planner returns a local optimum: no single agent
/// can change its action and gain more than the tie tolerance.
#[test]
fn coordinate_ascent_returns_a_single_agent_local_optimum() {
    let u: Vec<f64> = (0..997).map(|x| ((x * 7919) % 1000) as f64 / 1000.0).collect();
    let b = belief_from(40, 4, &u);
    let mut cfg = config(5, true);
    cfg.max_joint_actions = 10;
    let mut p = Planner::new(cfg.clone());
    let plan = p.plan(&b.view());
    assert_eq!(plan.search, Search::CoordinateAscent);
    cfg.max_joint_actions = 1000;
    let mut full = Planner::new(cfg);
    let scores = full.score_all(&b.view(), Evaluator::Fast).unwrap().to_vec();
    let index = |a: &[usize]| a.iter().fold(0usize, |acc, &d| acc * 5 + d);
    let here = scores[index(&plan.action_idx)];
    assert!((here - plan.score).abs() <= 1e-12 * (1.0 + here.abs()));
    for i in 0..4 {
        for alt in 0..5 {
            let mut a = plan.action_idx.clone();
            a[i] = alt;
            assert!(scores[index(&a)] <= here + 1e-9 * (1.0 + here.abs()));
        }
    }
    assert!(here <= scores[select_argmax(&scores)]);
}

#[test]
fn pf_only_innovation_variance_is_exactly_r() {
    // With Σ = 0 and P = 0 every Σ̃ is R, so the conditional term is n_v log R.
    let mut b = belief_from(10, 2, &[0.2, 0.7, 0.4, 0.9, 0.5]);
    for i in 0..2 {
        for k in 0..10 {
            let mu = b.view().mu(i, k);
            b.set_agent(i, k, &mu, &nalgebra::Matrix3::zeros());
        }
    }
    let mut p = Planner::new(config(1, false));
    let fast = p.score_all(&b.view(), Evaluator::Fast).unwrap()[0];
    let v = b.view();
    let m: Vec<Vec<f64>> = (0..2)
        .map(|i| {
            (0..10)
                .map(|k| {
                    p.config()
                        .sensor
                        .h(&p.config().motion.f(&v.mu(i, k), 0.0), &v.theta(k))
                })
                .collect()
        })
        .collect();
    let w = v.weights();
    let mean = |i: usize| (0..10).map(|k| w[k] * m[i][k]).sum::<f64>();
    let cov = |i: usize, j: usize| {
        (0..10)
            .map(|k| w[k] * (m[i][k] - mean(i)) * (m[j][k] - mean(j)))
            .sum::<f64>()
    };
    let det = (cov(0, 0) + 2.0) * (cov(1, 1) + 2.0) - cov(0, 1).powi(2);
    let expect = det.ln() - 2.0 * 2.0f64.ln();
    assert!((fast - expect).abs() < 1e-9, "{fast} vs {expect}");
}

/// `b` without agent `j`: the same particles, one agent fewer.
pub(super) fn without_agent(b: &Belief, j: usize) -> Belief {
    let (n_p, n_v) = (b.layout.n_particles, b.layout.n_agents);
    let mut r = Belief::zeros(BeliefLayout::new(n_p, n_v - 1));
    r.data[..3 * n_p].copy_from_slice(&b.data[..3 * n_p]);
    for (dst, i) in (0..n_v).filter(|&i| i != j).enumerate() {
        let (from, to) = (b.layout.agent_base(i) * n_p, r.layout.agent_base(dst) * n_p);
        r.data[to..to + 9 * n_p].copy_from_slice(&b.data[from..from + 9 * n_p]);
    }
    r
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// Planning without agent j (lost) is planning on the belief without agent j, bit
    /// for bit, exhaustive and by coordinate ascent; agent j is commanded straight.
    #[test]
    fn an_inactive_agent_is_planned_as_if_it_were_not_in_the_swarm(
        n_p in 1usize..20, n_v in 2usize..5, n_a in prop::sample::select(vec![1usize, 3, 5]),
        ascent in any::<bool>(), u in prop::collection::vec(0.0..1.0f64, 64..256), j_raw in 0usize..8,
    ) {
        let j = j_raw % n_v;
        let b = belief_from(n_p, n_v, &u);
        let mut cfg = config(n_a, true);
        if ascent {
            cfg.max_joint_actions = 1;
        }
        let mut p = Planner::new(cfg.clone());
        let mut active = vec![true; n_v];
        active[j] = false;
        let plan = p.plan_for(&b.view(), &active);
        let reduced = Planner::new(cfg).plan(&without_agent(&b, j).view());
        let others: Vec<usize> = (0..n_v).filter(|&i| i != j).map(|i| plan.action_idx[i]).collect();
        prop_assert_eq!(others, reduced.action_idx);
        prop_assert_eq!(plan.score.to_bits(), reduced.score.to_bits());
        prop_assert_eq!(plan.action_idx[j], p.straight_action());
        prop_assert_eq!(plan.controls[j], p.config().actions[p.straight_action()]);
        // Every agent active is the plain plan.
        let all = p.plan_for(&b.view(), &vec![true; n_v]);
        prop_assert_eq!(all, p.plan(&b.view()));
    }
}

#[test]
fn with_no_agent_active_every_agent_flies_straight() {
    let b = belief_from(5, 3, &[0.2, 0.7, 0.4]);
    let mut p = Planner::new(config(5, true));
    let plan = p.plan_for(&b.view(), &[false; 3]);
    assert_eq!(plan.action_idx, vec![2; 3]);
    assert_eq!(plan.controls, vec![0.0; 3]);
}

/// A symmetric positive definite n×n matrix (row-major) from flat numbers in [0, 1).
fn spd_from(n: usize, u: &[f64]) -> Vec<f64> {
    let mut it = u.iter().cycle().copied();
    let b: Vec<f64> = (0..n * n).map(|_| 2.0 * it.next().unwrap() - 1.0).collect();
    let mut a = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            a[i * n + j] =
                (0..n).map(|k| b[i * n + k] * b[j * n + k]).sum::<f64>() + if i == j { 0.5 } else { 0.0 };
        }
    }
    a
}

/// `a` (n×n) without row and column `skip`.
fn minor(a: &[f64], n: usize, skip: usize) -> Vec<f64> {
    let keep: Vec<usize> = (0..n).filter(|&i| i != skip).collect();
    keep.iter()
        .flat_map(|&i| keep.iter().map(move |&j| a[i * n + j]))
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]
    /// The factor the scalable searches keep: built row by row, a row taken out and
    /// a row put back, its log-determinant and Schur complements equal a fresh Cholesky.
    #[test]
    fn incremental_logdet_equals_a_fresh_cholesky(
        n in 1usize..14, u in prop::collection::vec(0.0..1.0f64, 16..256), pos_raw in 0usize..64,
    ) {
        let a = spd_from(n, &u);
        let mut f = search::Factor::default();
        f.reset(n);
        let mut x = vec![0.0; n];
        for p in 0..n {
            let c: Vec<f64> = (0..p).map(|q| a[p * n + q]).collect();
            let s = a[p * n + p] - f.solve(&c, &mut x);
            // The Schur complement is the ratio of the leading determinants.
            let lead = |k: usize| {
                let mut m: Vec<f64> = (0..k).flat_map(|i| (0..k).map(move |j| (i, j))).map(|(i, j)| a[i * n + j]).collect();
                cholesky_logdet(&mut m, k).unwrap()
            };
            prop_assert!((s.ln() - (lead(p + 1) - lead(p))).abs() <= 1e-9);
            f.push(p, &x, s);
        }
        let fresh = cholesky_logdet(&mut a.clone(), n).unwrap();
        prop_assert!((f.logdet() - fresh).abs() <= 1e-10 * (1.0 + fresh.abs()), "{} vs {}", f.logdet(), fresh);
        // Take one row out: the minor's log-determinant.
        let pos = pos_raw % n;
        let mut tmp = Vec::new();
        f.remove(pos, &mut tmp);
        let mut mi = minor(&a, n, pos);
        let fresh_minor = cholesky_logdet(&mut mi, n - 1).unwrap();
        prop_assert!((f.logdet() - fresh_minor).abs() <= 1e-10 * (1.0 + fresh_minor.abs()));
        prop_assert_eq!(f.order().len(), n - 1);
        prop_assert!(!f.order().contains(&pos));
        // Put it back at the end: the whole matrix again (in another order).
        let c: Vec<f64> = f.order().iter().map(|&q| a[pos * n + q]).collect();
        let s = a[pos * n + pos] - f.solve(&c, &mut x);
        f.push(pos, &x, s);
        prop_assert!((f.logdet() - fresh).abs() <= 1e-10 * (1.0 + fresh.abs()));
    }

    /// The exhaustive scorer's shared rows give every joint action exactly the score of
    /// its own factorization, and a belief's resampled copies count once with their
    /// total weight: the same scores as the belief with them merged.
    #[test]
    fn exhaustive_scores_are_bit_equal_to_single_scores_and_copies_fold(
        n_p in 1usize..20, n_v in 1usize..4, n_a in prop::sample::select(vec![1usize, 2, 3, 5]),
        proposed in any::<bool>(), u in prop::collection::vec(0.0..1.0f64, 64..256),
    ) {
        let b = belief_from(n_p, n_v, &u);
        let cfg = config(n_a, proposed);
        let mut ev = FastEvaluator::new(&cfg);
        ev.prepare(&cfg, &b.view());
        let n_joint = n_a.pow(n_v as u32);
        let mut all = vec![0.0; n_joint];
        ev.score_exhaustive(&mut all);
        for (j, s) in all.iter().enumerate() {
            let single = ev.score(&joint_action(j as u64, n_a, n_v));
            prop_assert_eq!(s.to_bits(), single.to_bits(), "joint {}", j);
        }
        // Each particle k repeated 1 + k % 3 times, its weight split among the copies.
        let reps: Vec<usize> = (0..n_p).map(|k| 1 + k % 3).collect();
        let n_big: usize = reps.iter().sum();
        let mut big = Belief::zeros(BeliefLayout::new(n_big, n_v));
        let mut at = 0;
        for (k, &r) in reps.iter().enumerate() {
            for _ in 0..r {
                for blk in 0..b.data.len() / n_p {
                    big.data[blk * n_big + at] = b.data[blk * n_p + k];
                }
                big.data[2 * n_big + at] = b.data[2 * n_p + k] / r as f64;
                at += 1;
            }
        }
        let mut ev_big = FastEvaluator::new(&cfg);
        ev_big.prepare_with(&cfg, &big.view(), &vec![true; n_v], Moments::FoldCopies);
        prop_assert!(ev_big.n_groups() <= n_p);
        let mut folded = vec![0.0; n_joint];
        ev_big.score_exhaustive(&mut folded);
        for (f, s) in folded.iter().zip(&all) {
            prop_assert!((f - s).abs() <= 1e-10 * (1.0 + s.abs()), "{} vs {}", f, s);
        }
        // Unfolded, the copies give the same scores up to rounding too.
        let mut ev_unfolded = FastEvaluator::new(&cfg);
        ev_unfolded.prepare(&cfg, &big.view());
        prop_assert_eq!(ev_unfolded.n_groups(), n_big);
        let mut unfolded = vec![0.0; n_joint];
        ev_unfolded.score_exhaustive(&mut unfolded);
        for (f, s) in unfolded.iter().zip(&all) {
            prop_assert!((f - s).abs() <= 1e-10 * (1.0 + s.abs()), "{} vs {}", f, s);
        }
    }

    /// Greedy's invariants: its first commitment is the best single (agent, action);
    /// greedy-ascent ends where no single agent can gain, never below greedy; with one
    /// agent every search is the exhaustive argmax.
    #[test]
    fn greedy_commits_the_best_single_gain_first_and_ascent_only_improves(
        n_p in 1usize..20, n_v in 1usize..5, n_a in prop::sample::select(vec![1usize, 2, 3, 5]),
        u in prop::collection::vec(0.0..1.0f64, 64..256),
    ) {
        let b = belief_from(n_p, n_v, &u);
        let mut cfg = config(n_a, true);
        let plan_with = |cfg: &PlannerConfig, search: PlannerSearch| {
            let mut cfg = cfg.clone();
            cfg.search = search;
            Planner::new(cfg).plan(&b.view())
        };
        let exhaustive = plan_with(&cfg, PlannerSearch::Exhaustive);
        let greedy = plan_with(&cfg, PlannerSearch::Greedy);
        let ascent = plan_with(&cfg, PlannerSearch::GreedyAscent);
        prop_assert_eq!(greedy.search, Search::Greedy);
        prop_assert_eq!(ascent.search, Search::GreedyAscent);
        prop_assert!(ascent.score >= greedy.score - 1e-9 * (1.0 + greedy.score.abs()));
        prop_assert!(ascent.score <= exhaustive.score + 1e-9 * (1.0 + exhaustive.score.abs()));
        cfg.search = PlannerSearch::Exhaustive;
        let mut full = Planner::new(cfg.clone());
        let scores = full.score_all(&b.view(), Evaluator::Fast).unwrap().to_vec();
        let index = |a: &[usize]| a.iter().fold(0usize, |acc, &d| acc * n_a + d);
        let here = scores[index(&ascent.action_idx)];
        for i in 0..n_v {
            for alt in 0..n_a {
                let mut a = ascent.action_idx.clone();
                a[i] = alt;
                prop_assert!(scores[index(&a)] <= here + 1e-9 * (1.0 + here.abs()));
            }
        }
        // The first commitment: the largest single-agent score over every (agent, action).
        let mut ev = FastEvaluator::new(&cfg);
        ev.prepare(&cfg, &b.view());
        let singles: Vec<f64> = (0..n_v)
            .flat_map(|p| (0..n_a).map(move |a| (p, a)))
            .map(|(p, a)| ev.var(p, a).ln() - ev.lsum(p, a))
            .collect();
        let first = select_argmax(&singles);
        prop_assert_eq!(greedy.action_idx[first / n_a], first % n_a);
        if n_v == 1 {
            for p in [&greedy, &ascent, &plan_with(&cfg, PlannerSearch::CoordinateAscent)] {
                prop_assert_eq!(&p.action_idx, &exhaustive.action_idx);
            }
        }
    }
}

/// The incremental coordinate ascent takes the decisions of the one that factors Σ̂
/// afresh for every candidate.
#[test]
fn incremental_coordinate_ascent_decides_as_the_plain_one() {
    for (seed, n_v, n_p) in [(1u64, 3usize, 30usize), (2, 6, 50), (3, 10, 40), (4, 16, 25)] {
        let u: Vec<f64> = (0..2003u64)
            .map(|x| ((x * 7919 + seed * 104_729) % 1000) as f64 / 1000.0)
            .collect();
        let b = belief_from(n_p, n_v, &u);
        let cfg = config(5, true);
        let mut ev = FastEvaluator::new(&cfg);
        ev.prepare(&cfg, &b.view());
        let start = ev.marginal_best();
        let (mut fast, mut plain) = (start.clone(), start);
        search::coordinate_ascent(&mut ev, &mut fast, &mut search::Scratch::default(), MAX_SWEEPS);
        search::coordinate_ascent_plain(&mut ev, &mut plain, MAX_SWEEPS);
        assert_eq!(fast, plain, "seed {seed}, {n_v} agents");
    }
}

/// `auto` is exhaustive while it fits and coordinate ascent beyond; the others are what
/// they say whatever the count.
#[test]
fn the_configured_search_is_the_one_run() {
    let b = belief_from(10, 3, &[0.2, 0.7, 0.4, 0.9, 0.5, 0.33]);
    for (search, limit, expect) in [
        (PlannerSearch::Auto, 125, Search::Exhaustive),
        (PlannerSearch::Auto, 124, Search::CoordinateAscent),
        (PlannerSearch::Exhaustive, 125, Search::Exhaustive),
        (PlannerSearch::CoordinateAscent, 125, Search::CoordinateAscent),
        (PlannerSearch::Greedy, 125, Search::Greedy),
        (PlannerSearch::GreedyAscent, 1, Search::GreedyAscent),
    ] {
        let mut cfg = config(5, true);
        cfg.search = search;
        cfg.max_joint_actions = limit;
        assert_eq!(
            Planner::new(cfg).plan(&b.view()).search,
            expect,
            "{search} at {limit}"
        );
    }
}

/// The sweeps ask only for the cross moments against the other agents' current
/// actions, far fewer than the full table.
#[test]
fn coordinate_ascent_computes_cross_moments_lazily() {
    let u: Vec<f64> = (0..1999u64)
        .map(|x| ((x * 7919) % 1000) as f64 / 1000.0)
        .collect();
    let b = belief_from(20, 24, &u);
    let mut cfg = config(5, true);
    cfg.max_joint_actions = 1;
    let mut p = Planner::new(cfg);
    p.plan(&b.view());
    let full = (24 * 23 / 2 * 25) as u64;
    let used = p.evaluator().n_cross_computed();
    assert!(used > 0 && used < full / 2, "{used} of {full}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]
    /// The exhaustive plan folds copies but picks what the particle-by-particle scores
    /// pick, also on collapsed beliefs (a few distinct particles, many copies), where
    /// the scores are within rounding of the tie tolerance and folding alone could
    /// change the choice.
    #[test]
    fn the_exhaustive_plan_picks_the_particle_by_particle_argmax(
        n_distinct in 1usize..5, reps in 1usize..40, n_v in 1usize..4,
        proposed in any::<bool>(), u in prop::collection::vec(0.0..1.0f64, 64..256),
    ) {
        let small = belief_from(n_distinct, n_v, &u);
        let n_p = n_distinct * reps;
        let mut b = Belief::zeros(BeliefLayout::new(n_p, n_v));
        for k in 0..n_p {
            for blk in 0..small.data.len() / n_distinct {
                b.data[blk * n_p + k] = small.data[blk * n_distinct + k / reps];
            }
            b.data[2 * n_p + k] = small.data[2 * n_distinct + k / reps] / reps as f64;
        }
        let mut p = Planner::new(config(5, proposed));
        let exact = p.score_all(&b.view(), Evaluator::Fast).unwrap().to_vec();
        let plan = p.plan(&b.view());
        prop_assert_eq!(plan.search, Search::Exhaustive);
        prop_assert_eq!(plan.action_idx, joint_action(select_argmax(&exact) as u64, 5, n_v));
    }
}

#[test]
fn a_choice_is_clear_only_beyond_the_fold_margin() {
    // One clear winner.
    assert!(choice_is_clear(&[0.0, 1.0, 0.5], 1));
    // An earlier index just below the tie threshold: rounding could let it in.
    let max = 1.0;
    let threshold = max - TIE_TOLERANCE * (1.0 + max);
    assert!(!choice_is_clear(&[threshold - 1e-12, max], 1));
    // The winner itself barely over the threshold.
    assert!(!choice_is_clear(&[0.0, threshold + 1e-12, max], 1));
    assert!(!choice_is_clear(&[f64::NEG_INFINITY, 1.0], 1));
}

/// The planner role's check, fused into planning's first pass: any NaN or infinity,
/// in any block (θ, weights, an active agent's, an inactive agent's) and at any
/// particle (first, inside, last), is refused; a finite belief, with resampled copies
/// or not, gets exactly `plan_for`'s plan.
#[test]
fn try_plan_for_refuses_any_non_finite_value_and_plans_a_finite_belief_as_plan_for() {
    let (n_p, n_v) = (13, 3);
    let u: Vec<f64> = (0..200).map(|i| ((i * 37 % 101) as f64) / 101.0).collect();
    let mut b = belief_from(n_p, n_v, &u);
    for k in (0..n_p - 1).step_by(3) {
        for blk in 0..b.data.len() / n_p {
            b.data[blk * n_p + k + 1] = b.data[blk * n_p + k];
        }
    }
    let total: f64 = b.data[2 * n_p..3 * n_p].iter().sum();
    b.data[2 * n_p..3 * n_p].iter_mut().for_each(|w| *w /= total);
    let mut planner = Planner::new(config(3, true));
    for active in [vec![true; n_v], vec![true, false, true]] {
        let plan = planner.plan_for(&b.view(), &active);
        assert_eq!(planner.try_plan_for(&b.view(), &active), Ok(plan));
        let layout = b.layout;
        let blocks = [0, 1, 2, layout.agent_base(1) + 4, layout.agent_base(2) + 8];
        for blk in blocks {
            for k in [0, 5, n_p - 1] {
                for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                    let mut c = b.clone();
                    c.data[blk * n_p + k] = bad;
                    assert_eq!(
                        planner.try_plan_for(&c.view(), &active),
                        Err(PlanError::NonFiniteBelief),
                        "{bad} in block {blk} at particle {k}, active {active:?}"
                    );
                }
            }
        }
    }
    assert!(fast::all_finite(&[-0.0, f64::MAX, f64::MIN_POSITIVE, 5e-324]));
    assert!(fast::all_finite(&[]));
}

/// The filter's update with the planner's predictions of the belief it planned for is
/// the update without them, bit for bit, for every method, with and without motion
/// noise, with missing samples, through resamplings and (`lookahead`) moves; and the
/// predictions are used.
#[test]
fn the_filter_with_the_planners_predictions_updates_as_without_them() {
    use swarmloc_agent::{SimAgent, true_emitter_start};
    use swarmloc_common::Method;
    use swarmloc_estimator::Filter;
    for method in [Method::PfOnly, Method::Proposed, Method::Lookahead] {
        for level in [0.0, 2.0] {
            let s = Scenario::default_paper()
                .modified(|f| {
                    f.filter.particles = 300;
                    f.noise.level = level;
                })
                .unwrap();
            let (mut with, mut rw) = Filter::prior(&s, method);
            let (mut without, mut ro) = Filter::prior(&s, method);
            let mut planner = Planner::new(PlannerConfig::new(&s, method));
            let target = true_emitter_start(&s, 0, s.seed());
            let mut agents: Vec<SimAgent> = (0..s.n_agents())
                .map(|i| SimAgent::new(&s, i, s.seed()))
                .collect();
            let mut shared = 0;
            for tick in 0..40 {
                let plan = planner.plan(&with.belief());
                let samples: Vec<Option<f64>> = agents
                    .iter_mut()
                    .enumerate()
                    .map(|(i, a)| {
                        let z = a.step(plan.controls[i], &target);
                        (tick % 5 != i).then_some(z)
                    })
                    .collect();
                let p = &planner.predictions()[0];
                shared += p.per_agent.iter().map(Vec::len).sum::<usize>();
                let a = with.update_with(&plan.controls, &samples, &mut rw, std::slice::from_ref(p));
                let b = without.update(&plan.controls, &samples, &mut ro);
                assert_eq!(a, b, "{method:?} at {level}, tick {tick}");
                let bits = |f: &Filter| f.belief().data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert!(
                    bits(&with) == bits(&without),
                    "{method:?} at {level}, tick {tick}"
                );
            }
            assert!(shared > 0, "{method:?} at {level}: no prediction made");
            let used = with.shared_predictions_used() as usize;
            assert_eq!(used, shared, "{method:?} at {level}: predictions made and used");
        }
    }
}
