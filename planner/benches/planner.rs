//! One planning step on fixed beliefs of the closed loop.
//!
//! `plan_agents`: 2 000 particles, the paper's models and noise level 2, 5 actions, at
//! 4 agents (625 joint actions, exhaustive), 16 and 64 agents (beyond
//! `max_joint_actions`: the scalable search). Each on two beliefs: `prior` (every
//! particle distinct, the worst case) and `tick10` (the closed loop's belief after 10
//! ticks, most particles resampled copies: typical of a run).
//!
//! `plan_fast_*`: 4 agents at 1 000, 10 000 and 100 000 particles; `plan_reference`
//! (Algorithm 1 as written) at 1 000.
//!
//! `plan_emitters`: one planning step with one emitter and with three (static, drawn
//! over the region; `joint` and `sum`), 2 000 particles per emitter, at 4 agents
//! (exhaustive) and 64 (coordinate ascent), on the prior and on the closed loop's
//! belief after 10 ticks of the same seed (`support/warm.rs`).
//! Criterion's ids: `{prior,tick10}/{1,3-joint,3-sum}/{4,64}`.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use swarmloc_agent::{SimAgent, true_emitter_start};
use swarmloc_common::{Method, Scenario};
use swarmloc_estimator::Filter;
use swarmloc_planner::{Evaluator, Planner, PlannerConfig};

#[path = "support/warm.rs"]
mod warm;

fn warmed(n_p: usize, n_v: usize, ticks: usize) -> (Filter, Planner) {
    let s = Scenario::default_paper()
        .modified(|f| {
            f.filter.particles = n_p;
            f.agents.count = n_v;
            f.seed = 1;
        })
        .unwrap();
    let target = true_emitter_start(&s, 0, 1);
    let mut agents: Vec<SimAgent> = (0..n_v).map(|i| SimAgent::new(&s, i, 1)).collect();
    let (mut f, mut rng) = Filter::prior(&s, Method::Proposed);
    let mut planner = Planner::new(PlannerConfig::new(&s, Method::Proposed));
    for _ in 0..ticks {
        let plan = planner.plan(&f.belief());
        let z: Vec<Option<f64>> = agents
            .iter_mut()
            .zip(&plan.controls)
            .map(|(a, &u)| Some(a.step(u, &target)))
            .collect();
        f.update(&plan.controls, &z, &mut rng);
    }
    (f, planner)
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("plan_agents");
    group.sample_size(20);
    for (state, ticks) in [("prior", 0), ("tick10", 10)] {
        for n_v in [4usize, 16, 64] {
            let (f, mut planner) = warmed(2_000, n_v, ticks);
            group.bench_function(BenchmarkId::new(state, n_v), |b| {
                b.iter(|| black_box(planner.plan(black_box(&f.belief()))))
            });
        }
    }
    group.finish();
    for (name, ticks) in [("plan_fast_prior", 0), ("plan_fast_tick10", 10)] {
        let mut group = c.benchmark_group(name);
        group.sample_size(20);
        for n_p in [1_000usize, 10_000, 100_000] {
            let (f, mut planner) = warmed(n_p, 4, ticks);
            group.bench_with_input(BenchmarkId::from_parameter(n_p), &n_p, |b, _| {
                b.iter(|| black_box(planner.plan(black_box(&f.belief()))))
            });
        }
        group.finish();
    }
    let mut group = c.benchmark_group("plan_reference");
    group.sample_size(10);
    for (name, ticks) in [("prior", 0), ("tick10", 10)] {
        let (f, mut planner) = warmed(1_000, 4, ticks);
        group.bench_function(BenchmarkId::new(name, 1_000), |b| {
            b.iter(|| {
                black_box(
                    planner
                        .score_all(black_box(&f.belief()), Evaluator::Reference)
                        .unwrap()[0],
                )
            })
        });
    }
    group.finish();
}

fn emitters(c: &mut Criterion) {
    let mut group = c.benchmark_group("plan_emitters");
    group.sample_size(10);
    for (state, ticks) in [("prior", 0u32), ("tick10", 10)] {
        for n_v in [4usize, 64] {
            for variant in warm::VARIANTS {
                let (belief, mut planner) = warm::warmed(variant, 2_000, n_v, ticks);
                let id = BenchmarkId::new(format!("{state}/{}", variant.name()), n_v);
                group.bench_function(id, |b| {
                    b.iter(|| black_box(planner.plan_at(black_box(&belief.view()), ticks + 1)))
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, bench, emitters);
criterion_main!(benches);
