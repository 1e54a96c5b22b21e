//! The workspace's shape, read from `cargo metadata`: which crates can reach iceoryx2,
//! and what each of the binary's cargo features pulls in.

use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// The workspace's packages by name, from `cargo metadata --no-deps`.
pub(crate) fn workspace() -> BTreeMap<String, Value> {
    let out = Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let meta: Value = serde_json::from_slice(&out.stdout).unwrap();
    meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["name"].as_str().unwrap().to_string(), p.clone()))
        .collect()
}

/// Every crate that a normal (non-dev, non-build) build of `root` with its default
/// features compiles directly or through a workspace crate, with the features each
/// workspace crate is built with: optional dependencies count only when a feature
/// turns them on.
fn normal_closure(ws: &BTreeMap<String, Value>, root: &str) -> BTreeSet<String> {
    closure_with(ws, root, &[])
}

/// As [`normal_closure`], with `features` of `root` turned on besides its defaults.
fn closure_with(ws: &BTreeMap<String, Value>, root: &str, features: &[&str]) -> BTreeSet<String> {
    let mut reached = BTreeSet::new();
    // (package, features asked of it); a package is revisited when asked for more.
    let mut asked_of_root = BTreeSet::from(["default".to_string()]);
    asked_of_root.extend(features.iter().map(|f| f.to_string()));
    let mut todo = vec![(root.to_string(), asked_of_root)];
    let mut asked: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    while let Some((name, want)) = todo.pop() {
        let have = asked.entry(name.clone()).or_default();
        if !reached.insert(name.clone()) && want.is_subset(have) {
            continue;
        }
        have.extend(want.iter().cloned());
        let Some(pkg) = ws.get(&name) else { continue };
        let table = pkg["features"].as_object().unwrap();
        // Expand features into enabled optional deps and features of deps.
        let (mut on, mut dep_features) = (BTreeSet::new(), BTreeMap::<String, BTreeSet<String>>::new());
        let mut stack: Vec<String> = have.iter().cloned().collect();
        let mut seen = BTreeSet::new();
        while let Some(f) = stack.pop() {
            if !seen.insert(f.clone()) {
                continue;
            }
            for item in table.get(&f).and_then(Value::as_array).into_iter().flatten() {
                let item = item.as_str().unwrap();
                if let Some(d) = item.strip_prefix("dep:") {
                    on.insert(d.to_string());
                } else if let Some((d, feat)) = item.split_once('/') {
                    let d = d.trim_end_matches('?');
                    if !item.contains("?/") {
                        on.insert(d.to_string());
                    }
                    dep_features
                        .entry(d.to_string())
                        .or_default()
                        .insert(feat.to_string());
                } else {
                    stack.push(item.to_string());
                }
            }
        }
        for dep in pkg["dependencies"].as_array().unwrap() {
            if !dep["kind"].is_null() {
                continue; // dev or build
            }
            let d = dep["name"].as_str().unwrap().to_string();
            let key = dep["rename"].as_str().unwrap_or(&d).to_string();
            if dep["optional"].as_bool().unwrap() && !on.contains(&key) {
                continue;
            }
            let mut feats: BTreeSet<String> = dep["features"]
                .as_array()
                .unwrap()
                .iter()
                .map(|f| f.as_str().unwrap().to_string())
                .collect();
            if dep["uses_default_features"].as_bool().unwrap() {
                feats.insert("default".into());
            }
            feats.extend(dep_features.get(&key).cloned().unwrap_or_default());
            todo.push((d, feats));
        }
    }
    reached
}

fn reaches_iceoryx2(ws: &BTreeMap<String, Value>, root: &str) -> bool {
    normal_closure(ws, root).iter().any(|n| n.starts_with("iceoryx2"))
}

/// The filter, planner and agent libraries stay free of IPC: no iceoryx2 in their
/// normal dependency tree (the wire types are behind `common`'s `wire` feature).
#[test]
fn the_maths_crates_build_without_iceoryx2() {
    let ws = workspace();
    // The check can see iceoryx2 where it is: the binary, and common with `wire`.
    assert!(reaches_iceoryx2(&ws, "swarmloc"));
    for krate in [
        "swarmloc-estimator",
        "swarmloc-planner",
        "swarmloc-agent",
        "swarmloc-common",
    ] {
        assert!(ws.contains_key(krate), "{krate} is a workspace member");
        assert!(
            !reaches_iceoryx2(&ws, krate),
            "{krate} compiles iceoryx2: {:?}",
            normal_closure(&ws, krate)
        );
    }
}

fn is_zenoh(name: &str) -> bool {
    name == "zenoh" || name.starts_with("zenoh-")
}

/// Zenoh, the remote agents' link, is the binary's alone and only with its `remote`
/// feature: the default build, the maths crates and `common` do not reach it.
#[test]
fn zenoh_is_compiled_only_by_the_binarys_remote_feature() {
    let ws = workspace();
    let features = ws["swarmloc"]["features"].as_object().unwrap();
    assert!(
        features["default"].as_array().unwrap().is_empty(),
        "the default build turns on no feature: {features:?}"
    );
    assert_eq!(features["remote"], serde_json::json!(["dep:zenoh"]));
    let default = normal_closure(&ws, "swarmloc");
    assert!(
        !default.iter().any(|n| is_zenoh(n)),
        "the default build compiles zenoh"
    );
    let remote = closure_with(&ws, "swarmloc", &["remote"]);
    assert!(remote.iter().any(|n| is_zenoh(n)), "`remote` compiles zenoh");
    // `remote` adds Zenoh and nothing else of the workspace.
    let added: BTreeSet<&String> = remote.difference(&default).collect();
    assert!(added.iter().all(|n| is_zenoh(n)), "`remote` adds {added:?}");
    for krate in [
        "swarmloc-estimator",
        "swarmloc-planner",
        "swarmloc-agent",
        "swarmloc-common",
    ] {
        assert!(
            !normal_closure(&ws, krate).iter().any(|n| is_zenoh(n)),
            "{krate} compiles zenoh"
        );
    }
}

/// Foxglove's SDK: its message types in every build (the recordings), without its
/// default features; its WebSocket server and tokio only with the `foxglove` feature.
#[test]
fn the_live_views_server_is_compiled_only_by_the_foxglove_feature() {
    let ws = workspace();
    let features = ws["swarmloc"]["features"].as_object().unwrap();
    assert_eq!(
        features["foxglove"],
        serde_json::json!(["foxglove/websocket", "dep:tokio", "rustix/process"])
    );
    let sdk = ws["swarmloc"]["dependencies"]
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["name"] == "foxglove" && d["kind"].is_null())
        .expect("the binary depends on the SDK");
    assert_eq!(sdk["uses_default_features"], false, "{sdk}");
    assert_eq!(sdk["features"], serde_json::json!([]), "{sdk}");
    let default = normal_closure(&ws, "swarmloc");
    assert!(
        default.contains("foxglove") && !default.contains("tokio"),
        "{default:?}"
    );
    let live = closure_with(&ws, "swarmloc", &["foxglove"]);
    let added: BTreeSet<&String> = live.difference(&default).collect();
    assert_eq!(added.into_iter().collect::<Vec<_>>(), ["tokio"]);
}

/// The MAVLink crate is the binary's alone, only with its `mavlink` feature, without
/// its default features and with only the dialect and transports the shim uses.
#[test]
fn mavlink_is_compiled_only_by_the_binarys_mavlink_feature() {
    let ws = workspace();
    let features = ws["swarmloc"]["features"].as_object().unwrap();
    assert_eq!(features["mavlink"], serde_json::json!(["dep:mavlink"]));
    let dep = ws["swarmloc"]["dependencies"]
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["name"] == "mavlink")
        .expect("the binary depends on mavlink");
    assert_eq!(dep["optional"], true, "{dep}");
    assert_eq!(dep["uses_default_features"], false, "{dep}");
    assert_eq!(
        dep["features"],
        serde_json::json!([
            "std",
            "dialect-common",
            "transport-udp",
            "transport-tcp",
            "transport-direct-serial"
        ]),
        "{dep}"
    );
    let is_mavlink = |n: &String| n.starts_with("mavlink");
    let default = normal_closure(&ws, "swarmloc");
    assert!(
        !default.iter().any(is_mavlink),
        "the default build compiles mavlink"
    );
    let with = closure_with(&ws, "swarmloc", &["mavlink"]);
    assert!(with.iter().any(is_mavlink), "`mavlink` compiles mavlink");
    for krate in [
        "swarmloc-estimator",
        "swarmloc-planner",
        "swarmloc-agent",
        "swarmloc-common",
    ] {
        assert!(
            !normal_closure(&ws, krate).iter().any(is_mavlink),
            "{krate} compiles mavlink"
        );
    }
}
