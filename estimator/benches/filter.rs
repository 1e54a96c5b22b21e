//! One filter update (4 agents, paper models, noise level 2) at 1 000, 10 000 and
//! 100 000 particles, from two fixed states, each iteration on a fresh clone:
//! - `prior`: the uniform prior, every particle distinct (the worst case: no
//!   resampled copies to share work);
//! - `tick10`: the closed loop's belief after 10 ticks (typical of a run).
//!
//! And the estimator process's out-of-place step of the `tick10` belief
//! (`Stepper::step_into`, 2 000 and 100 000 particles) without and with the prediction
//! ahead it makes while the planner plans (`Stepper::predict`, timed alone too).

use criterion::{BatchSize, BenchmarkId, Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use swarmloc_agent::{SimAgent, true_emitter_start};
use swarmloc_common::rng::StreamRng;
use swarmloc_common::{Method, Scenario};
use swarmloc_estimator::Filter;

/// The filter after `ticks` ticks of straight flight with simulated SNR, and the next
/// tick's samples.
fn state(n_p: usize, ticks: usize) -> (Filter, Vec<Option<f64>>, StreamRng) {
    let s = Scenario::default_paper()
        .modified(|f| {
            f.filter.particles = n_p;
            f.seed = 1;
        })
        .unwrap();
    let target = true_emitter_start(&s, 0, 1);
    let mut agents: Vec<SimAgent> = (0..4).map(|i| SimAgent::new(&s, i, 1)).collect();
    let (mut f, mut rng) = Filter::prior(&s, Method::Proposed);
    let mut z = vec![None; 4];
    for t in 0..=ticks {
        for (i, a) in agents.iter_mut().enumerate() {
            z[i] = Some(a.step(0.0, &target));
        }
        if t < ticks {
            f.update(&[0.0; 4], &z, &mut rng);
        }
    }
    (f, z, rng)
}

fn bench(c: &mut Criterion) {
    for (name, ticks) in [("filter_update_prior", 0), ("filter_update_tick10", 10)] {
        let mut group = c.benchmark_group(name);
        group.sample_size(20);
        for n_p in [1_000usize, 10_000, 100_000] {
            let (f, z, rng) = state(n_p, ticks);
            group.bench_with_input(BenchmarkId::from_parameter(n_p), &n_p, |b, _| {
                b.iter_batched_ref(
                    || (f.clone(), rng.clone()),
                    |(f, rng)| black_box(f.update(&[0.0; 4], black_box(&z), rng)),
                    BatchSize::LargeInput,
                )
            });
        }
        group.finish();
    }
    let mut group = c.benchmark_group("step_into_tick10");
    group.sample_size(20);
    for n_p in [2_000usize, 100_000] {
        let (f, z, rng) = state(n_p, 10);
        let prev = f.belief().data.to_vec();
        let stepper = f.into_stepper();
        let mut ahead = Vec::new();
        stepper.predict(&prev, &mut ahead);
        for (name, with) in [("plain", None), ("ahead", Some(ahead.as_slice()))] {
            group.bench_with_input(BenchmarkId::new(name, n_p), &n_p, |b, _| {
                b.iter_batched_ref(
                    || (stepper.clone(), rng.clone(), vec![0.0; prev.len()]),
                    |(s, rng, next)| black_box(s.step_into(&prev, next, &[0.0; 4], black_box(&z), rng, with)),
                    BatchSize::LargeInput,
                )
            });
        }
        let mut out = Vec::new();
        group.bench_with_input(BenchmarkId::new("predict", n_p), &n_p, |b, _| {
            b.iter(|| black_box(stepper.predict(black_box(&prev), &mut out)))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
