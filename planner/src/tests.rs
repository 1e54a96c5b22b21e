use super::*;
use proptest::prelude::*;
use swarmloc_common::belief::{Belief, BeliefLayout};
use swarmloc_common::{Pose, Scenario};

fn config(n_actions: usize, proposed: bool) -> PlannerConfig {
    let mut s = Scenario::default_paper();
    s.planner.actions = n_actions;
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
fn belief_from(n_p: usize, n_v: usize, u: &[f64]) -> Belief {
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
fn without_agent(b: &Belief, j: usize) -> Belief {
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
