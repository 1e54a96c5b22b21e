//! `swarmloc bench ipc` in a quick mode: the JSON is complete and consistent, and no
//! shared-memory file is left behind.

use crate::util::*;
use std::process::{Command, Stdio};

#[test]
fn bench_ipc_quick_mode_reports_every_size_with_ordered_percentiles() {
    let d = tempdir();
    let out = d.path().display().to_string();
    let child = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args([
            "bench",
            "ipc",
            "--sizes",
            "64,65536,2000000",
            "--iterations",
            "30",
            "--json",
            "--out",
            &out,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let output = child.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let printed: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let written: serde_json::Value = serde_json::from_str(&read(&d.path().join("ipc.json"))).unwrap();
    assert_eq!(printed, written);
    let sizes = written["sizes"].as_array().unwrap();
    let bytes: Vec<u64> = sizes.iter().map(|s| s["bytes"].as_u64().unwrap()).collect();
    assert_eq!(bytes, vec![64, 65536, 2000000]);
    for s in sizes {
        // Above 1 MiB: a tenth of the iterations, at least 20.
        let expect = if s["bytes"].as_u64().unwrap() > 1 << 20 {
            20
        } else {
            30
        };
        for t in ["iceoryx2", "socket"] {
            let l = &s[t];
            assert_eq!(l["count"].as_u64().unwrap(), expect, "{t} at {}", s["bytes"]);
            let v: Vec<f64> = ["min_us", "p50_us", "p99_us", "max_us"]
                .iter()
                .map(|k| l[k].as_f64().unwrap())
                .collect();
            assert!(v[0] > 0.0 && v.windows(2).all(|w| w[0] <= w[1]), "{t}: {v:?}");
        }
        assert!(s["ratio_p50"].as_f64().unwrap() > 0.0);
    }
    for f in ["ipc.png", "ipc.svg"] {
        assert!(std::fs::metadata(d.path().join(f)).unwrap().len() > 10_000, "{f}");
    }
    assert_axis_labels_distinct(&read(&d.path().join("ipc.svg")), "ipc.svg");
    // Its iceoryx2 prefix names the bench process: nothing of it may remain.
    let prefix = format!("swarmloc-ipcbench-{pid}-");
    assert_none_left(&prefix);
}

#[test]
fn bench_ipc_rejects_bad_sizes() {
    for args in [
        vec!["bench", "ipc", "--sizes", "0"],
        vec!["bench", "ipc", "--iterations", "0"],
    ] {
        let out = swarmloc(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
    }
}

/// `swarmloc bench latency` in a quick mode: every hop and stage is in latency.json
/// with the exact count of messages or ticks, and ordered, positive percentiles.
#[test]
fn bench_latency_quick_mode_counts_every_message_of_every_hop() {
    let d = tempdir();
    let out = d.path().join("run");
    let out_s = out.display().to_string();
    let (agents, ticks) = (4u64, 60u64);
    let output = swarmloc_ok(&[
        "bench",
        "latency",
        "--agents",
        "4",
        "--particles",
        "300",
        "--ticks",
        "60",
        "--json",
        "--out",
        &out_s,
    ]);
    let printed: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let written: serde_json::Value = serde_json::from_str(&read(&out.join("latency.json"))).unwrap();
    assert_eq!(printed, written);
    // Samples of ticks 1..=T from every agent; beliefs of ticks 0..T-1 (nobody plans on
    // the last one, so it is not sent); controls of ticks 1..=T, each read by every
    // agent; one filter update, planning step, period and overhead per tick.
    let expect = [
        ("hops", "sample", ticks * agents),
        ("hops", "belief", ticks),
        ("hops", "control", ticks * agents),
        ("compute", "filter_update", ticks),
        ("compute", "planning_step", ticks),
        // The runtime's own stages: statistics of ticks 1..=T, sends of beliefs 0..T-1.
        ("compute", "estimates", ticks),
        ("compute", "belief_publish", ticks),
        // The prediction ahead from each belief sent (0..T-1), beside the planning.
        ("compute", "filter_predict", ticks),
        ("tick", "period", ticks),
        ("tick", "runtime_overhead", ticks),
    ];
    for (group, name, count) in expect {
        let s = &written[group][name];
        assert_eq!(s["count"].as_u64(), Some(count), "{group}.{name}: {s}");
        let v: Vec<f64> = ["min_us", "p50_us", "p90_us", "p99_us", "p999_us", "max_us"]
            .iter()
            .map(|k| s[k].as_f64().unwrap())
            .collect();
        assert!(
            v[0] > 0.0 && v.windows(2).all(|w| w[0] <= w[1]),
            "{group}.{name}: {v:?}"
        );
    }
    assert_eq!(written["future_stamps"].as_u64(), Some(0));
    // The in-process trial of the same scenario, in the same invocation: one period
    // per tick, and the ratios of the swarm's periods to its.
    let inp = &written["in_process"];
    assert_eq!(inp["period"]["count"].as_u64(), Some(ticks), "{inp}");
    for (ratio, q) in [("ratio_p50", "p50_us"), ("ratio_p99", "p99_us")] {
        let r = inp[ratio].as_f64().unwrap();
        let expect = written["tick"]["period"][q].as_f64().unwrap() / inp["period"][q].as_f64().unwrap();
        assert!(r > 0.0 && (r - expect).abs() < 1e-12, "{ratio}: {r} vs {expect}");
    }
    for f in ["latency.png", "latency.svg"] {
        assert!(std::fs::metadata(out.join(f)).unwrap().len() > 10_000, "{f}");
    }
    assert_axis_labels_distinct(&read(&out.join("latency.svg")), "latency.svg");
    // The launcher removed its iceoryx2 files.
    let run_id = read(&out.join("run-id"));
    let prefix = swarmloc_common::wire::iceoryx2_prefix(run_id.trim());
    assert_none_left(&prefix);
}

#[test]
fn bench_latency_rejects_zero_agents() {
    let out = swarmloc(&["bench", "latency", "--agents", "0"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
}

/// No entry named with `prefix` in shared memory, in the run's iceoryx2 root path
/// (`wire::ICEORYX2_ROOT`) and its services, or in the library's old root path.
fn assert_none_left(prefix: &str) {
    let root = std::path::Path::new(swarmloc_common::wire::ICEORYX2_ROOT);
    let dirs = [
        std::path::PathBuf::from("/dev/shm"),
        root.to_path_buf(),
        root.join("services"),
        std::path::PathBuf::from("/tmp/iceoryx2"),
    ];
    for dir in dirs {
        for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            assert!(
                !name.starts_with(prefix),
                "{}/{name} was left behind",
                dir.display()
            );
        }
    }
}
