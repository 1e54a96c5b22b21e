//! One tick of the posterior Cramér–Rao bound along the truth (`Pcrb::step_truth`) at
//! 4 and 64 agents, every emitter heard by every agent, after 20 ticks of the same
//! truth (the cost does not depend on the state): one or three static emitters (the
//! structured form, O(n K²) a tick) and one moving or one moving beside two static
//! (the dense form, O(n K d²), d = 2K + 3n).

use criterion::{BatchSize, BenchmarkId, Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use swarmloc_agent::{SimAgent, TrueEmitters};
use swarmloc_common::scenario::DEFAULT_SCENARIO_TOML;
use swarmloc_common::{Pose, Scenario};
use swarmloc_estimator::pcrb::{Pcrb, TruthModels, TruthTick};

const CASES: [(&str, &str); 4] = [
    ("static1", ""),
    (
        "static3",
        "[[targets]]\nid = \"a\"\n[[targets]]\nid = \"b\"\n[[targets]]\nid = \"c\"\n",
    ),
    (
        "moving1",
        "[[targets]]\nid = \"a\"\nmotion = \"random-walk\"\nsigma_mps = 0.05\n",
    ),
    (
        "moving1static2",
        "[[targets]]\nid = \"a\"\nmotion = \"random-walk\"\nsigma_mps = 0.05\n[[targets]]\nid = \"b\"\n[[targets]]\nid = \"c\"\n",
    ),
];

/// The bound after 20 ticks of straight flight, and the next tick of the truth.
struct State {
    pcrb: Pcrb,
    models: TruthModels,
    before: Vec<Pose>,
    after: Vec<Pose>,
    emitters: Vec<nalgebra::Vector2<f64>>,
    heard: Vec<bool>,
}

fn state(targets: &str, n: usize) -> State {
    let s = Scenario::from_toml(&format!("{DEFAULT_SCENARIO_TOML}\n{targets}"), "bench.toml")
        .unwrap()
        .modified(|f| f.agents.count = n)
        .unwrap();
    let k = s.n_emitters();
    let models = TruthModels::of(&s);
    let mut pcrb = Pcrb::prior(&s);
    let mut world = TrueEmitters::new(&s, 1);
    let mut agents: Vec<SimAgent> = (0..n).map(|i| SimAgent::new(&s, i, 1)).collect();
    let mut out = vec![None; k];
    let heard = vec![true; n * k];
    let mut before: Vec<Pose> = agents.iter().map(|a| a.pose).collect();
    for t in 0..=20 {
        before = agents.iter().map(|a| a.pose).collect();
        world.advance();
        for a in &mut agents {
            a.step_all(0.0, &world, &mut out);
        }
        if t < 20 {
            let after: Vec<Pose> = agents.iter().map(|a| a.pose).collect();
            let tick = TruthTick {
                before: &before,
                after: &after,
                emitters: world.positions(),
                heard: &heard,
            };
            pcrb.step_truth(&models, &tick);
        }
    }
    State {
        pcrb,
        models,
        before,
        after: agents.iter().map(|a| a.pose).collect(),
        emitters: world.positions().to_vec(),
        heard,
    }
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("pcrb_step_truth");
    group.sample_size(20);
    for n in [4usize, 64] {
        for (name, targets) in CASES {
            let st = state(targets, n);
            let tick = TruthTick {
                before: &st.before,
                after: &st.after,
                emitters: &st.emitters,
                heard: &st.heard,
            };
            group.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter_batched_ref(
                    || st.pcrb.clone(),
                    |p| p.step_truth(&st.models, black_box(&tick)),
                    BatchSize::LargeInput,
                )
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
