//! Helpers shared by the integration tests.

use std::path::Path;
use std::process::{Command, Output};

/// Runs the `swarmloc` binary with `args`.
pub fn swarmloc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(args)
        .output()
        .expect("the swarmloc binary starts")
}

/// Runs `swarmloc` and insists on success.
pub fn swarmloc_ok(args: &[&str]) -> Output {
    let out = swarmloc(args);
    assert!(
        out.status.success(),
        "swarmloc {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    out
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("a temporary directory")
}

/// The embedded default scenario with one textual replacement.
pub fn scenario_with(from: &str, to: &str) -> String {
    let text = swarmloc_common::scenario::DEFAULT_SCENARIO_TOML;
    assert!(text.contains(from), "the default scenario has no {from:?}");
    text.replace(from, to)
}
