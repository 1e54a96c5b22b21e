//! Issues 16 and 23: `run.mcap`, read back by independent readers (the Python `mcap`
//! and `mcap-protobuf-support` packages from PyPI, in the test venv) with the schemas
//! the file embeds: every message decoded, the values checked against `trace.csv`,
//! log time monotonic in file order, every JSON schema one Foxglove's parser takes;
//! and the same bytes from `run --mcap`, `export mcap` and `launch --mcap` of one trial.

use crate::pyshim::python;
use crate::util::*;
use serde_json::Value;
use std::path::Path;
use std::process::Command;

pub const SMALL: [&str; 6] = ["--particles", "200", "--ticks", "12", "--seed", "4"];

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn script() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/read_mcap.py")
}

/// What `tests/py/read_mcap.py` says about the run directory `dir` (dt = 1 s).
fn read_with_python(dir: &Path) -> Value {
    let out = Command::new(python())
        .arg(script())
        .arg(dir.join("run.mcap"))
        .arg(dir.join("trace.csv"))
        .arg("1.0")
        .output()
        .unwrap();
    assert!(out.status.success(), "the Python reader failed: {}", stderr(&out));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Per topic, per log time (ns, as text), the message bytes (base64) of `path`.
pub fn payloads(path: &Path) -> Value {
    let out = Command::new(python())
        .arg(script())
        .arg("--payloads")
        .arg(path)
        .output()
        .unwrap();
    assert!(out.status.success(), "the Python reader failed: {}", stderr(&out));
    serde_json::from_slice(&out.stdout).unwrap()
}

pub const CHANNELS: [(&str, &str); 8] = [
    ("particles", "foxglove.PointCloud"),
    ("poses/true", "foxglove.PosesInFrame"),
    ("poses/estimated", "foxglove.PosesInFrame"),
    ("scene", "foxglove.SceneUpdate"),
    ("transforms", "foxglove.FrameTransforms"),
    ("errors", "swarmloc.Errors"),
    ("samples", "swarmloc.Samples"),
    ("controls", "swarmloc.Controls"),
];

pub fn check_file(dir: &Path, methods: &[&str], ticks: u64) {
    let r = read_with_python(dir);
    assert_eq!(r["indexed"], true, "{r}");
    assert_eq!(r["file_order_monotonic"], true, "{r}");
    let channels = r["channels"].as_object().unwrap();
    assert_eq!(channels.len(), CHANNELS.len() * methods.len(), "{r}");
    for m in methods {
        for (topic, schema) in CHANNELS {
            let c = &channels[&format!("/{m}/{topic}")];
            assert_eq!(c["schema"], schema, "{topic}: {c}");
            let (schema_encoding, message_encoding) = if schema.starts_with("foxglove.") {
                ("protobuf", "protobuf")
            } else {
                ("jsonschema", "json")
            };
            assert_eq!(c["schema_encoding"], schema_encoding, "{topic}: {c}");
            assert_eq!(c["message_encoding"], message_encoding, "{topic}: {c}");
            // Ticks 0..=T: one message per trace row.
            assert_eq!(c["count"], ticks + 1, "{topic}: {c}");
        }
    }
    let total = CHANNELS.len() as u64 * methods.len() as u64 * (ticks + 1);
    assert_eq!(r["statistics_count"], total, "{r}");
    assert_eq!(r["decoded"], total, "{r}");
    assert_eq!(r["schema_problems"], serde_json::json!([]), "{r}");
    assert_eq!(r["mismatches"], serde_json::json!([]), "{r}");
    // At least one value per message and agent was compared with trace.csv.
    assert!(r["checked"].as_u64().unwrap() >= total, "{r}");
}

#[test]
fn run_mcap_reads_back_with_every_channel_schema_and_tick() {
    let d = tempdir();
    let mut a = vec!["run", "--mcap", "--out"];
    let out = s(d.path());
    a.push(&out);
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    check_file(d.path(), &["proposed", "pf-only"], 12);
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
    check_file(l.path(), &["proposed"], 12);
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

#[test]
fn the_layout_names_only_topics_a_run_writes_with_keys_foxglove_reads() {
    let d = tempdir();
    let out = s(d.path());
    let mut a = vec!["run", "--mcap", "--out", &out];
    a.extend_from_slice(&SMALL);
    swarmloc_ok(&a);
    let written = payloads(&d.path().join("run.mcap"));
    let layout: Value = serde_json::from_str(&read(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/foxglove-layout.json"),
    ))
    .unwrap();
    let mut named = Vec::new();
    for (id, config) in layout["configById"].as_object().unwrap() {
        assert!(
            config.get("title").is_none(),
            "{id}: Foxglove reads `foxglovePanelTitle`"
        );
        assert!(config["foxglovePanelTitle"].is_string(), "{id} has no title");
        for (topic, settings) in config["topics"].as_object().into_iter().flatten() {
            named.push(topic.clone());
            if topic.contains("/poses/") {
                assert!(
                    settings.get("color").is_none(),
                    "{topic}: PosesInFrame takes `gradient`"
                );
                assert_eq!(settings["gradient"].as_array().map(Vec::len), Some(2), "{topic}");
            }
        }
        for p in config["paths"].as_array().into_iter().flatten() {
            let v = p["value"].as_str().unwrap();
            named.push(v[..v.find('.').unwrap()].to_string());
        }
        if let Some(t) = config["topicPath"].as_str() {
            named.push(t.to_string());
        }
    }
    assert!(named.len() >= 10, "{named:?}");
    for t in &named {
        assert!(
            written.get(t).is_some(),
            "the layout names {t}, which the run does not write"
        );
    }
}

/// Without the live view built in, `--foxglove` says which feature to build with.
#[cfg(not(feature = "foxglove"))]
#[test]
fn foxglove_without_the_feature_is_a_one_line_input_error() {
    let d = tempdir();
    let out = swarmloc(&["launch", "--foxglove", "--out", &s(d.path())]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("--features foxglove"), "{err}");
}
