//! Helpers shared by the integration tests.

use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};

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

/// Launches with agent 2 external (`extra`: more launch options); returns the launcher
/// once it has printed what the external agent must open, and keeps draining its
/// stdout so it never blocks on a full pipe.
pub fn launch_external(dir: &Path, run_id: &str, extra: &[&str]) -> Child {
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(["launch", "--out"])
        .arg(dir)
        .args(["--external-agent", "2", "--run-id", run_id])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut printed = std::io::BufReader::new(launcher.stdout.take().unwrap());
    let mut line = String::new();
    while !line.contains("docs/wire.md") {
        line.clear();
        assert!(
            printed.read_line(&mut line).unwrap() > 0,
            "the launcher printed no instructions"
        );
    }
    std::thread::spawn(move || std::io::copy(&mut printed, &mut std::io::sink()));
    launcher
}
