//! Issue 16: `run.mcap`, read back by an independent reader (the Python `mcap`
//! package from PyPI, in the test venv): its channels and schemas, one message per
//! channel per trace row, monotonic timestamps; and the same bytes from `run --mcap`,
//! `export mcap` and `launch --mcap` of one trial.

use crate::pyshim::python;
use crate::util::*;
use std::path::Path;
use std::process::Command;

const SMALL: [&str; 6] = ["--particles", "200", "--ticks", "12", "--seed", "4"];

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// What `tests/py/read_mcap.py` says about `path`.
fn read_with_python(path: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/read_mcap.py");
    let out = Command::new(python()).arg(script).arg(path).output().unwrap();
    assert!(out.status.success(), "the Python reader failed: {}", stderr(&out));
    serde_json::from_slice(&out.stdout).unwrap()
}

const CHANNELS: [(&str, &str); 7] = [
    ("particles", "foxglove.PointCloud"),
    ("poses/true", "foxglove.PosesInFrame"),
    ("poses/estimated", "foxglove.PosesInFrame"),
    ("scene", "foxglove.SceneUpdate"),
    ("errors", "swarmloc.Errors"),
    ("samples", "swarmloc.Samples"),
    ("controls", "swarmloc.Controls"),
];

fn check_file(dir: &Path, methods: &[&str], ticks: u64, particles: u64) {
    let r = read_with_python(&dir.join("run.mcap"));
    assert_eq!(r["indexed"], true, "{r}");
    let channels = r["channels"].as_object().unwrap();
    assert_eq!(channels.len(), CHANNELS.len() * methods.len(), "{r}");
    for m in methods {
        for (topic, schema) in CHANNELS {
            let c = &channels[&format!("/{m}/{topic}")];
            assert_eq!(c["schema"], schema, "{topic}: {c}");
            assert_eq!(c["schema_title"], schema, "{topic}: {c}");
            assert_eq!(c["schema_encoding"], "jsonschema", "{topic}: {c}");
            assert_eq!(c["message_encoding"], "json", "{topic}: {c}");
            // Ticks 0..=T: one message per trace row.
            assert_eq!(c["count"], ticks + 1, "{topic}: {c}");
            assert_eq!(c["monotonic"], true, "{topic}: {c}");
            assert_eq!(c["first_ns"], 0, "{topic}: {c}");
            // dt = 1 s.
            assert_eq!(c["last_ns"], ticks * 1_000_000_000, "{topic}: {c}");
        }
        let pc = &channels[&format!("/{m}/particles")];
        assert_eq!(pc["points"], particles, "{pc}");
        assert_eq!(pc["fields"], serde_json::json!(["x", "y", "z", "weight"]), "{pc}");
    }
    let total = CHANNELS.len() as u64 * methods.len() as u64 * (ticks + 1);
    assert_eq!(r["statistics_count"], total, "{r}");
}

#[test]
fn run_mcap_reads_back_with_every_channel_schema_and_tick() {
    let d = tempdir();
    let mut a = vec!["run", "--mcap", "--out"];
    let out = s(d.path());
    a.push(&out);
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    check_file(d.path(), &["proposed", "pf-only"], 12, 200);
    // The export of the same directory writes the same bytes.
    let first = std::fs::read(d.path().join("run.mcap")).unwrap();
    let printed = swarmloc_ok(&["export", "mcap", &out]);
    assert!(String::from_utf8_lossy(&printed.stdout).contains("run.mcap"));
    assert_eq!(std::fs::read(d.path().join("run.mcap")).unwrap(), first);
}

#[test]
fn without_mcap_a_run_writes_no_mcap_file() {
    let d = tempdir();
    let out = s(d.path());
    let mut a = vec!["run", "--out", &out];
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    assert!(!d.path().join("run.mcap").exists());
}

#[test]
fn launch_mcap_equals_the_run_mcap_of_the_same_trial() {
    let (l, r) = (tempdir(), tempdir());
    let (lo, ro) = (s(l.path()), s(r.path()));
    let mut a = vec!["launch", "--mcap", "--out", &lo];
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    let mut b = vec!["run", "--mcap", "--method", "proposed", "--out", &ro];
    b.extend_from_slice(&SMALL);
    swarmloc_ok(&b);
    check_file(l.path(), &["proposed"], 12, 200);
    assert_eq!(
        std::fs::read(l.path().join("run.mcap")).unwrap(),
        std::fs::read(r.path().join("run.mcap")).unwrap()
    );
}

#[test]
fn exporting_a_directory_that_is_not_a_run_is_a_one_line_input_error() {
    let d = tempdir();
    let out = swarmloc(&["export", "mcap", &s(d.path())]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("scenario.toml"), "{err}");
}
