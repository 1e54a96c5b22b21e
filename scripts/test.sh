#!/usr/bin/env bash
# The test suite, as README's "Two commands" gives it and `.ci/run` runs it: every cargo
# feature on, the `#[ignore]`d (root-only) tests included: they fail, saying why, where
# they cannot run. The benches run once each, in test mode.
#
# Three cargo commands, not one: the test that loads every core with busy loops
# (about 20 s) runs alone afterwards, since beside the others its hog makes their
# realtime deadlines fail; and the benches' harness takes no `--skip`.
set -euo pipefail
cd "$(dirname "$0")/.."
hog=recorder::a_5000_tick_launch_beside_a_cpu_hog_records_every_tick
cargo test --workspace --lib --bins --tests --examples --all-features -- --include-ignored --skip "$hog"
cargo test --workspace --benches --all-features -- --include-ignored
# `--workspace` as above, so that feature unification is the same and nothing is
# rebuilt (without it this line rebuilt for 3 minutes of a clean-clone CI).
cargo test --workspace --all-features --test tests -- --include-ignored --exact "$hog"
