#!/usr/bin/env bash
# The test suite, as README's "Two commands" gives it and `.ci/run` runs it: every cargo
# feature on, the `#[ignore]`d (root-only) tests included: they fail, saying why, where
# they cannot run. The benches run once each, in test mode.
#
# Three cargo commands, not one: the test that loads every core with busy loops
# (about 20 s) runs alone afterwards, since beside the others its hog makes their
# realtime deadlines fail; and the benches' harness takes no `--skip`.
#
# Clippy's lints ride on the test build. `cargo clippy` is `cargo check` with
# clippy-driver as the compiler of the workspace's own crates (RUSTC_WORKSPACE_WRAPPER;
# the dependencies get plain rustc, their lints capped); here the same driver compiles
# those crates for the tests, and CLIPPY_ARGS carries `-D warnings` to it the way
# `cargo clippy -- -D warnings` does. Every target `cargo clippy --all-targets` checks
# is compiled by the lines below (lib, bins, tests, examples, benches, their test
# builds), so a lint fails the test command as it fails clippy, and a clean clone
# compiles its ~500 dependencies once, not checked and then built again.
set -euo pipefail
cd "$(dirname "$0")/.."
RUSTC_WORKSPACE_WRAPPER=$(command -v clippy-driver) || {
    echo "scripts/test.sh: clippy-driver is missing (rustup component add clippy)" >&2
    exit 1
}
export RUSTC_WORKSPACE_WRAPPER
export CLIPPY_ARGS=-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__
hog=recorder::a_5000_tick_launch_beside_a_cpu_hog_records_every_tick
cargo test --workspace --lib --bins --tests --examples --all-features -- --include-ignored --skip "$hog"
cargo test --workspace --benches --all-features -- --include-ignored
# `--workspace` as above, so that feature unification is the same and nothing is
# rebuilt (without it this line rebuilt for 3 minutes of a clean-clone CI).
cargo test --workspace --all-features --test tests -- --include-ignored --exact "$hog"
