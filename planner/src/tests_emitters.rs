//! The planner with several emitters (`joint.rs`): the fast evaluator against the
//! reference, the searches' guarantees over K summed scores, which emitters enter,
//! the checks and the predictions per emitter; and one emitter unchanged.

use super::*;
use crate::tests::{belief_from, config, without_agent};
use proptest::prelude::*;
use swarmloc_common::belief::{Belief, BeliefLayout};
use swarmloc_common::scenario::{MotionKind, PriorSpec, TargetSpec};

/// One emitter of a test scenario: the walk's σ (m/s, 0: static), period and phase.
#[derive(Debug, Clone, Copy)]
struct Spec {
    sigma_mps: f64,
    period: u32,
    phase: u32,
}

const STATIC: Spec = Spec {
    sigma_mps: 0.0,
    period: 1,
    phase: 0,
};

fn scenario_k(n_actions: usize, specs: &[Spec], objective: EmitterObjective) -> Scenario {
    let targets = specs
        .iter()
        .enumerate()
        .map(|(e, s)| TargetSpec {
            id: format!("e{e}"),
            x_m: None,
            y_m: None,
            prior: PriorSpec::default(),
            motion: if s.sigma_mps > 0.0 {
                MotionKind::RandomWalk
            } else {
                MotionKind::Static
            },
            sigma_mps: (s.sigma_mps > 0.0).then_some(s.sigma_mps),
            period_ticks: s.period,
            phase_ticks: s.phase,
            range_m: None,
        })
        .collect();
    Scenario::default_paper()
        .modified(|f| {
            f.planner.actions = n_actions;
            f.planner.emitters = objective;
            f.targets = targets;
        })
        .unwrap()
}

fn config_k(n_actions: usize, proposed: bool, specs: &[Spec], objective: EmitterObjective) -> PlannerConfig {
    let method = if proposed {
        Method::Proposed
    } else {
        Method::PfOnly
    };
    PlannerConfig::new(&scenario_k(n_actions, specs, objective), method)
}

/// K emitter beliefs from flat random numbers, each its own (as [`belief_from`]).
fn belief_k(n_p: usize, n_v: usize, k: usize, u: &[f64]) -> Belief {
    let mut b = Belief::zeros(BeliefLayout::with_emitters(n_p, n_v, k));
    for e in 0..k {
        let shifted: Vec<f64> = u.iter().cycle().skip(7 * e + 1).take(u.len()).copied().collect();
        let one = belief_from(n_p, n_v, &shifted);
        b.data[b.layout.emitter(e)].copy_from_slice(&one.data);
    }
    b
}

/// Resampled copies: every even particle copied over its successor in every emitter's
/// belief, the weights renormalized.
fn with_copies(b: &mut Belief) {
    let (n_p, len) = (b.layout.n_particles, b.layout.emitter_len());
    for e in 0..b.layout.n_emitters {
        let d = &mut b.data[e * len..(e + 1) * len];
        for k in (0..n_p.saturating_sub(1)).step_by(2) {
            for blk in 0..len / n_p {
                d[blk * n_p + k + 1] = d[blk * n_p + k];
            }
        }
        let total: f64 = d[2 * n_p..3 * n_p].iter().sum();
        d[2 * n_p..3 * n_p].iter_mut().for_each(|w| *w /= total);
    }
}

fn specs_from(k: usize, moving: u8, period: u8) -> Vec<Spec> {
    (0..k)
        .map(|e| Spec {
            sigma_mps: if moving >> e & 1 == 1 {
                0.3 + 0.2 * e as f64
            } else {
                0.0
            },
            period: if period >> e & 1 == 1 { 2 } else { 1 },
            phase: (e % 2) as u32,
        })
        .map(|s| Spec {
            phase: s.phase % s.period,
            ..s
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// The fast evaluator equals Algorithm 1 as written (every emitter's predictions,
    /// the coupling per agent from its definition) to rounding, joint and sum, static
    /// and moving emitters, every subset of emitters heard, with and without copies.
    #[test]
    fn fast_equals_reference_for_several_emitters(
        n_p in 1usize..16, n_v in 1usize..4, k in 2usize..4,
        n_a in prop::sample::select(vec![1usize, 2, 3, 5]), proposed in any::<bool>(),
        joint in any::<bool>(), moving in 0u8..8, period in 0u8..8, tick in 0u32..4, dup in any::<bool>(),
        u in prop::collection::vec(0.0..1.0f64, 64..256),
    ) {
        let objective = if joint { EmitterObjective::Joint } else { EmitterObjective::Sum };
        let specs = specs_from(k, moving, period);
        let mut b = belief_k(n_p, n_v, k, &u);
        if dup {
            with_copies(&mut b);
        }
        let mut p = Planner::new(config_k(n_a, proposed, &specs, objective));
        let fast = p.score_all_at(&b.view(), Evaluator::Fast, Some(tick)).unwrap().to_vec();
        let reference = p.score_all_at(&b.view(), Evaluator::Reference, Some(tick)).unwrap().to_vec();
        for (j, (f, r)) in fast.iter().zip(&reference).enumerate() {
            prop_assert!((f - r).abs() <= 1e-9 * (1.0 + r.abs()), "joint {}: fast {} reference {}", j, f, r);
        }
        prop_assert_eq!(select_argmax(&fast), select_argmax(&reference));
    }

    /// The exhaustive scorer gives every joint action exactly the score of its own
    /// factorizations (one per emitter) with K emitters too.
    #[test]
    fn exhaustive_scores_are_bit_equal_to_single_scores_for_several_emitters(
        n_p in 1usize..12, n_v in 1usize..4, k in 1usize..4, n_a in prop::sample::select(vec![1usize, 3, 5]),
        joint in any::<bool>(), u in prop::collection::vec(0.0..1.0f64, 64..256),
    ) {
        let objective = if joint { EmitterObjective::Joint } else { EmitterObjective::Sum };
        let cfg = config_k(n_a, true, &vec![STATIC; k], objective);
        let b = belief_k(n_p, n_v, k, &u);
        let mut ev = Joint::default();
        ev.select(&cfg, k, None);
        ev.prepare(&cfg, &b.view(), &vec![true; n_v], Moments::PerParticle);
        let n_joint = n_a.pow(n_v as u32);
        let mut all = vec![0.0; n_joint];
        objective::score_exhaustive(&mut ev, &mut all, &mut Vec::new());
        for (j, s) in all.iter().enumerate() {
            let single = objective::score(&mut ev, &joint_action(j as u64, n_a, n_v), &mut Vec::new());
            prop_assert_eq!(s.to_bits(), single.to_bits(), "joint {}", j);
        }
    }

    /// The searches over K summed scores: coordinate ascent and greedy-ascent end where
    /// no single agent can gain beyond the tie tolerance, greedy-ascent never below
    /// greedy, nothing above the exhaustive maximum; the incremental coordinate ascent
    /// decides as the one that factors afresh; with one agent every search is exhaustive.
    #[test]
    fn the_searches_keep_their_guarantees_for_several_emitters(
        n_p in 1usize..16, n_v in 1usize..5, k in 2usize..4, n_a in prop::sample::select(vec![2usize, 3, 5]),
        joint in any::<bool>(), u in prop::collection::vec(0.0..1.0f64, 64..256),
    ) {
        let objective = if joint { EmitterObjective::Joint } else { EmitterObjective::Sum };
        let cfg = config_k(n_a, true, &vec![STATIC; k], objective);
        let b = belief_k(n_p, n_v, k, &u);
        let plan_with = |search: PlannerSearch| {
            let mut c = cfg.clone();
            c.search = search;
            Planner::new(c).plan(&b.view())
        };
        let exhaustive = plan_with(PlannerSearch::Exhaustive);
        let greedy = plan_with(PlannerSearch::Greedy);
        let ascent = plan_with(PlannerSearch::GreedyAscent);
        let coordinate = plan_with(PlannerSearch::CoordinateAscent);
        let tol = |s: f64| 1e-9 * (1.0 + s.abs());
        prop_assert!(ascent.score >= greedy.score - tol(greedy.score));
        let scores = Planner::new(cfg.clone()).score_all(&b.view(), Evaluator::Fast).unwrap().to_vec();
        let index = |a: &[usize]| a.iter().fold(0usize, |acc, &d| acc * n_a + d);
        let max = scores[select_argmax(&scores)];
        for plan in [&ascent, &coordinate] {
            let here = scores[index(&plan.action_idx)];
            prop_assert!((here - plan.score).abs() <= 1e-9 * (1.0 + here.abs()) || !here.is_finite());
            prop_assert!(here <= max + tol(max));
            for i in 0..n_v {
                for alt in 0..n_a {
                    let mut a = plan.action_idx.clone();
                    a[i] = alt;
                    prop_assert!(scores[index(&a)] <= here + tol(here), "agent {} action {}", i, alt);
                }
            }
        }
        let mut ev = Joint::default();
        ev.select(&cfg, k, None);
        ev.prepare(&cfg, &b.view(), &vec![true; n_v], Moments::PerParticle);
        let start = objective::marginal_best(&ev);
        let (mut fast, mut plain) = (start.clone(), start);
        search::coordinate_ascent(&mut ev, &mut fast, &mut search::Scratch::default(), MAX_SWEEPS);
        search::coordinate_ascent_plain(&mut ev, &mut plain, MAX_SWEEPS);
        prop_assert_eq!(fast, plain);
        if n_v == 1 {
            for p in [&greedy, &ascent, &coordinate] {
                prop_assert_eq!(&p.action_idx, &exhaustive.action_idx);
            }
        }
    }

    /// The exhaustive plan folds copies in every emitter's belief but picks what the
    /// particle-by-particle scores pick, also on collapsed beliefs.
    #[test]
    fn the_exhaustive_plan_picks_the_particle_by_particle_argmax_for_several_emitters(
        n_distinct in 1usize..4, reps in 1usize..30, n_v in 1usize..4, k in 2usize..4,
        joint in any::<bool>(), u in prop::collection::vec(0.0..1.0f64, 64..256),
    ) {
        let small = belief_k(n_distinct, n_v, k, &u);
        let n_p = n_distinct * reps;
        let mut b = Belief::zeros(BeliefLayout::with_emitters(n_p, n_v, k));
        let (small_len, len) = (small.layout.emitter_len(), b.layout.emitter_len());
        for e in 0..k {
            for kk in 0..n_p {
                for blk in 0..len / n_p {
                    b.data[e * len + blk * n_p + kk] = small.data[e * small_len + blk * n_distinct + kk / reps];
                }
                b.data[e * len + 2 * n_p + kk] = small.data[e * small_len + 2 * n_distinct + kk / reps] / reps as f64;
            }
        }
        let objective = if joint { EmitterObjective::Joint } else { EmitterObjective::Sum };
        let mut p = Planner::new(config_k(5, true, &vec![STATIC; k], objective));
        let exact = p.score_all(&b.view(), Evaluator::Fast).unwrap().to_vec();
        let plan = p.plan(&b.view());
        prop_assert_eq!(plan.search, Search::Exhaustive);
        prop_assert_eq!(plan.action_idx, joint_action(select_argmax(&exact) as u64, 5, n_v));
    }

    /// Planning without agent j is planning on the K-emitter belief without agent j,
    /// bit for bit, exhaustive and by coordinate ascent.
    #[test]
    fn an_inactive_agent_is_left_out_of_every_emitters_objective(
        n_p in 1usize..12, n_v in 2usize..5, k in 2usize..4, ascent in any::<bool>(),
        u in prop::collection::vec(0.0..1.0f64, 64..256), j_raw in 0usize..8,
    ) {
        let j = j_raw % n_v;
        let b = belief_k(n_p, n_v, k, &u);
        let mut cfg = config_k(3, true, &vec![STATIC; k], EmitterObjective::Joint);
        if ascent {
            cfg.max_joint_actions = 1;
        }
        let mut active = vec![true; n_v];
        active[j] = false;
        let plan = Planner::new(cfg.clone()).plan_for(&b.view(), &active);
        let mut reduced = Belief::zeros(BeliefLayout::with_emitters(n_p, n_v - 1, k));
        for e in 0..k {
            let one = Belief { layout: b.layout.one_emitter(), data: b.data[b.layout.emitter(e)].to_vec() };
            let r = reduced.layout.emitter(e);
            reduced.data[r].copy_from_slice(&without_agent(&one, j).data);
        }
        let expect = Planner::new(cfg).plan(&reduced.view());
        let others: Vec<usize> = (0..n_v).filter(|&i| i != j).map(|i| plan.action_idx[i]).collect();
        prop_assert_eq!(others, expect.action_idx);
        prop_assert_eq!(plan.score.to_bits(), expect.score.to_bits());
    }
}

/// One emitter: `joint` and `sum` are the same planner, and the planned tick changes
/// nothing (the one emitter is always in the objective, heard then or not).
#[test]
fn one_emitter_plans_the_same_whatever_the_objective_and_the_tick() {
    let u: Vec<f64> = (0..997).map(|x| ((x * 7919) % 1000) as f64 / 1000.0).collect();
    let mut b = belief_from(30, 4, &u);
    with_copies(&mut b);
    for max_joint in [100_000, 1] {
        let mut base = config(5, true);
        base.max_joint_actions = max_joint;
        let plan = Planner::new(base.clone()).plan(&b.view());
        for (objective, period) in [(EmitterObjective::Sum, 1), (EmitterObjective::Joint, 2)] {
            let mut cfg = config_k(5, true, &[Spec { period, ..STATIC }], objective);
            cfg.max_joint_actions = max_joint;
            for tick in 0..3 {
                let mut p = Planner::new(cfg.clone());
                assert_eq!(
                    p.plan_at(&b.view(), tick),
                    plan,
                    "{objective:?} period {period} tick {tick}"
                );
                assert_eq!(p.evaluators().entering(), &[0]);
            }
        }
    }
}

/// Only the emitters that transmit at the planned tick are in the objective: with one
/// of them, the plan is that emitter's one-emitter plan on its own belief, bit for
/// bit; with none, every emitter is.
#[test]
fn only_the_emitters_heard_at_the_planned_tick_enter() {
    let u: Vec<f64> = (0..1999)
        .map(|x| ((x * 7919 + 13) % 1000) as f64 / 1000.0)
        .collect();
    let b = belief_k(25, 3, 3, &u);
    let specs = [
        Spec {
            period: 2,
            phase: 0,
            ..STATIC
        },
        Spec {
            period: 2,
            phase: 1,
            ..STATIC
        },
        Spec {
            period: 4,
            phase: 1,
            ..STATIC
        },
    ];
    let cfg = config_k(5, true, &specs, EmitterObjective::Joint);
    let mut p = Planner::new(cfg.clone());
    for (tick, expect) in [(0u32, vec![0usize]), (1, vec![1, 2]), (2, vec![0]), (3, vec![1])] {
        let plan = p.plan_at(&b.view(), tick);
        assert_eq!(p.evaluators().entering(), &expect[..], "tick {tick}");
        assert!(p.predictions()[expect[0]].per_agent.iter().any(|v| !v.is_empty()));
        for e in (0..3).filter(|e| !expect.contains(e)) {
            assert!(
                p.predictions()[e].per_agent.iter().all(Vec::is_empty),
                "tick {tick}, emitter {e}"
            );
        }
        if let [e] = expect[..] {
            let one = Belief {
                layout: b.layout.one_emitter(),
                data: b.data[b.layout.emitter(e)].to_vec(),
            };
            assert_eq!(
                plan,
                Planner::new(config(5, true)).plan(&one.view()),
                "tick {tick}"
            );
        }
    }
    // No emitter transmits at tick 1 of these: all of them enter, as without a tick.
    let quiet = [
        Spec {
            period: 3,
            phase: 0,
            ..STATIC
        },
        Spec {
            period: 3,
            phase: 2,
            ..STATIC
        },
    ];
    let b2 = belief_k(25, 3, 2, &u);
    let mut q = Planner::new(config_k(5, true, &quiet, EmitterObjective::Joint));
    let at = q.plan_at(&b2.view(), 1);
    assert_eq!(q.evaluators().entering(), &[0, 1]);
    assert_eq!(at, q.plan(&b2.view()));
}

/// The coupling through the shared pose is there with `joint` and not with `sum`, and
/// `sum` is the sum of the emitters' one-emitter scores.
#[test]
fn sum_is_the_per_emitter_sum_and_joint_adds_the_pose_coupling() {
    let u: Vec<f64> = (0..1999)
        .map(|x| ((x * 7919 + 5) % 1000) as f64 / 1000.0)
        .collect();
    let b = belief_k(20, 2, 3, &u);
    let sum = Planner::new(config_k(3, true, &[STATIC; 3], EmitterObjective::Sum))
        .score_all(&b.view(), Evaluator::Fast)
        .unwrap()
        .to_vec();
    let mut per_emitter = vec![0.0; sum.len()];
    for e in 0..3 {
        let one = Belief {
            layout: b.layout.one_emitter(),
            data: b.data[b.layout.emitter(e)].to_vec(),
        };
        let s = Planner::new(config(3, true))
            .score_all(&one.view(), Evaluator::Fast)
            .unwrap()
            .to_vec();
        per_emitter.iter_mut().zip(s).for_each(|(t, v)| *t += v);
    }
    for (a, b) in sum.iter().zip(&per_emitter) {
        assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
    }
    let mut joint = Planner::new(config_k(3, true, &[STATIC; 3], EmitterObjective::Joint));
    let scores = joint.score_all(&b.view(), Evaluator::Fast).unwrap().to_vec();
    let corr: Vec<f64> = (0..2)
        .flat_map(|p| (0..3).map(move |a| (p, a)))
        .map(|(p, a)| joint.evaluators().corr(p, a))
        .collect();
    assert!(corr.iter().any(|c| c.abs() > 1e-6), "{corr:?}");
    let gap = scores
        .iter()
        .zip(&sum)
        .map(|(j, s)| (j - s).abs())
        .fold(0.0, f64::max);
    assert!(gap > 1e-6, "{gap}");
}

/// A moving emitter's walk enters the conditional variance: the planner scores it as
/// less known than the same emitter standing still.
#[test]
fn a_moving_emitter_adds_its_walk_to_the_conditional_variance() {
    let u: Vec<f64> = (0..997)
        .map(|x| ((x * 7919 + 3) % 1000) as f64 / 1000.0)
        .collect();
    let b = belief_from(20, 3, &u);
    let walking = config_k(
        5,
        true,
        &[Spec {
            sigma_mps: 0.5,
            ..STATIC
        }],
        EmitterObjective::Joint,
    );
    let still = config_k(5, true, &[STATIC], EmitterObjective::Joint);
    let mut w = FastEvaluator::new(&walking);
    let mut s = FastEvaluator::new(&still);
    w.prepare(&walking, &b.view());
    s.prepare(&still, &b.view());
    for p in 0..3 {
        for a in 0..5 {
            assert!(w.lsum(p, a) > s.lsum(p, a), "agent {p} action {a}");
            assert!(w.var(p, a) > s.var(p, a), "agent {p} action {a}");
        }
    }
    // Its predictions are not handed on: θ walks before the filter predicts.
    assert!(w.predictions().models.is_none() && s.predictions().models.is_some());
}

/// The planner role's check covers every emitter's belief, in the objective or not.
#[test]
fn try_plan_for_refuses_a_non_finite_value_in_any_emitters_belief() {
    let u: Vec<f64> = (0..600).map(|i| ((i * 37 % 101) as f64) / 101.0).collect();
    let (n_p, n_v) = (9, 2);
    let mut b = belief_k(n_p, n_v, 3, &u);
    with_copies(&mut b);
    let specs = [
        STATIC,
        Spec {
            period: 2,
            phase: 1,
            ..STATIC
        },
        STATIC,
    ];
    let mut planner = Planner::new(config_k(3, true, &specs, EmitterObjective::Joint));
    let active = vec![true; n_v];
    let plan = planner.plan_for_at(&b.view(), &active, 0);
    assert_eq!(planner.try_plan_for_at(&b.view(), &active, 0), Ok(plan));
    assert_eq!(planner.evaluators().entering(), &[0, 2]);
    let len = b.layout.emitter_len();
    for e in 0..3 {
        for at in [0, 2 * n_p + 4, len - 1] {
            let mut c = b.clone();
            c.data[e * len + at] = f64::NAN;
            assert_eq!(
                planner.try_plan_for_at(&c.view(), &active, 0),
                Err(PlanError::NonFiniteBelief),
                "emitter {e} at {at}"
            );
        }
    }
}

/// The filter's update with the planner's predictions of every emitter is the update
/// without them, bit for bit, with three emitters (one of them moving, one heard every
/// other tick), and the static emitters' predictions are used.
#[test]
fn the_filter_with_every_emitters_predictions_updates_as_without_them() {
    use swarmloc_agent::{SimAgent, TrueEmitters};
    use swarmloc_estimator::Filter;
    let specs = [
        STATIC,
        Spec {
            sigma_mps: 0.3,
            ..STATIC
        },
        Spec {
            period: 2,
            phase: 1,
            ..STATIC
        },
    ];
    let s = scenario_k(5, &specs, EmitterObjective::Joint)
        .modified(|f| f.filter.particles = 200)
        .unwrap();
    for method in [Method::PfOnly, Method::Proposed] {
        let (mut with, mut rw) = Filter::prior(&s, method);
        let (mut without, mut ro) = Filter::prior(&s, method);
        let mut planner = Planner::new(PlannerConfig::new(&s, method));
        let mut truth = TrueEmitters::new(&s, s.seed());
        let mut agents: Vec<SimAgent> = (0..s.n_agents())
            .map(|i| SimAgent::new(&s, i, s.seed()))
            .collect();
        let mut samples = vec![None; s.n_agents() * 3];
        for tick in 1..=30u32 {
            let plan = planner.plan_at(&with.belief(), tick);
            truth.advance();
            for (i, a) in agents.iter_mut().enumerate() {
                a.step_all(plan.controls[i], &truth, &mut samples[i * 3..(i + 1) * 3]);
            }
            let a = with.update_with(&plan.controls, &samples, &mut rw, planner.predictions());
            let b = without.update(&plan.controls, &samples, &mut ro);
            assert_eq!(a, b, "{method:?}, tick {tick}");
            let bits = |f: &Filter| f.belief().data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert!(bits(&with) == bits(&without), "{method:?}, tick {tick}");
        }
        assert!(with.shared_predictions_used() > 0, "{method:?}");
    }
}
