//! Planning steps, for instruction counts that do not depend on the machine's load
//! (and wall times that do):
//!
//!   cargo build --release -p swarmloc-planner --example plan_step
//!   valgrind --tool=callgrind --collect-atstart=no --toggle-collect='plan_step::plan_once' \
//!     target/release/examples/plan_step VARIANT AGENTS TICKS MODE
//!
//! VARIANT is `1`, `3-joint` or `3-sum` (`benches/support/warm.rs`: the default scenario
//! with one emitter or three, 2 000 particles per emitter, seed 1). MODE `run`: the
//! closed loop for TICKS ticks, every plan counted (the instructions of a run's
//! planning steps); MODE n: the closed loop's belief after TICKS ticks, planned on n
//! more times (only those counted). Prints the mean wall time of the plans counted.

#[path = "../benches/support/warm.rs"]
mod warm;

use std::hint::black_box;
use std::time::Instant;
use swarmloc_common::BeliefView;
use swarmloc_planner::{Plan, Planner};

/// One planning step: what callgrind counts (`--toggle-collect`).
#[inline(never)]
fn plan_once(planner: &mut Planner, belief: &BeliefView<'_>, tick: u32) -> Plan {
    planner.plan_at(black_box(belief), tick)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage =
        "usage: plan_step VARIANT AGENTS TICKS MODE (VARIANT: 1, 3-joint, 3-sum; MODE: run or a count)";
    let (Some(variant), Some(Ok(n_v)), Some(Ok(ticks)), Some(mode)) = (
        args.first().and_then(|v| warm::Variant::parse(v)),
        args.get(1).map(|v| v.parse::<usize>()),
        args.get(2).map(|v| v.parse::<u32>()),
        args.get(3),
    ) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let mut spent = 0.0;
    let mut timed = |planner: &mut Planner, belief: &BeliefView<'_>, tick: u32| {
        let start = Instant::now();
        let plan = plan_once(planner, belief, tick);
        spent += start.elapsed().as_secs_f64();
        plan
    };
    let (plans, planner) = if mode == "run" {
        let (_, planner) = warm::closed_loop(variant, 2_000, n_v, ticks, &mut timed);
        (ticks, planner)
    } else {
        let Ok(n) = mode.parse::<u32>() else {
            eprintln!("{usage}");
            std::process::exit(2);
        };
        let (belief, mut planner) = warm::warmed(variant, 2_000, n_v, ticks);
        for _ in 0..n {
            black_box(timed(&mut planner, &belief.view(), ticks + 1));
        }
        (n, planner)
    };
    let groups: Vec<usize> = planner
        .evaluators()
        .evaluators()
        .iter()
        .map(|e| e.n_groups())
        .collect();
    println!(
        "{} ({} emitters), {n_v} agents, {ticks} ticks, mode {mode}: {plans} plans counted, mean {:.1} us; last groups per emitter {groups:?}; rescored {}",
        variant.name(),
        variant.emitters,
        1e6 * spent / f64::from(plans.max(1)),
        planner.exact_rescores()
    );
}
