//! One planning step, repeated, for instruction counts that do not depend on the
//! machine's load:
//!
//!   cargo build --release -p swarmloc-planner --example plan_step
//!   valgrind --tool=callgrind target/release/examples/plan_step VARIANT AGENTS TICKS PLANS
//!
//! VARIANT is `1`, `3-joint` or `3-sum` (`benches/support/warm.rs`); the belief is the
//! closed loop's after TICKS ticks (2 000 particles per emitter), planned on PLANS
//! times. The instructions of one plan are the difference between PLANS = n and
//! PLANS = 0, over n.

#[path = "../benches/support/warm.rs"]
mod warm;

use std::hint::black_box;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: plan_step VARIANT AGENTS TICKS PLANS (VARIANT: 1, 3-joint, 3-sum)";
    let [variant, n_v, ticks, plans] = &args[..] else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let (Some(variant), Ok(n_v), Ok(ticks), Ok(plans)) = (
        warm::Variant::parse(variant),
        n_v.parse::<usize>(),
        ticks.parse::<u32>(),
        plans.parse::<u32>(),
    ) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let (belief, mut planner) = warm::warmed(variant, 2_000, n_v, ticks);
    let mut score = 0.0;
    for _ in 0..plans {
        score = black_box(planner.plan_at(black_box(&belief.view()), ticks + 1)).score;
    }
    let groups: Vec<usize> = planner
        .evaluators()
        .evaluators()
        .iter()
        .map(|e| e.n_groups())
        .collect();
    println!(
        "{} emitters, {n_v} agents, tick {ticks}: {plans} plans, score {score}, groups per emitter {groups:?}, rescored {}",
        variant.emitters,
        planner.exact_rescores()
    );
}
