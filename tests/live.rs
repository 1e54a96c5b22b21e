//! Issue 23: `launch --foxglove`, watched by a client that is not ours: Foxglove's
//! `@foxglove/ws-protocol` (npm, with `ws`), installed from `tests/js/package-lock.json`
//! into `target/npm-live` on first use (`.ci/run` does it first; after that no network
//! is needed). The client subscribes to every channel; every message it gets must be
//! byte for byte the MCAP file's message of the same topic and log time. A client that
//! subscribes and then stops reading must not hold the swarm up.

use crate::mcap::{CHANNELS, SMALL, check_file, payloads};
use crate::util::*;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `target/npm-live` with the client's packages (installed once, under a file lock).
fn node_modules() -> PathBuf {
    static DIR: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let made = DIR.get_or_init(|| {
        let dir = root().join("target/npm-live");
        std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
        let lock = std::fs::File::create(root().join("target/npm-live.lock")).map_err(|e| e.to_string())?;
        lock.lock()
            .map_err(|e| format!("cannot lock target/npm-live.lock: {e}"))?;
        let installed = dir.join("node_modules/@foxglove/ws-protocol/package.json");
        if installed.exists() && dir.join("node_modules/ws/package.json").exists() {
            return Ok(dir);
        }
        for f in ["package.json", "package-lock.json"] {
            std::fs::copy(root().join("tests/js").join(f), dir.join(f)).map_err(|e| e.to_string())?;
        }
        let out = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund", "--prefix"])
            .arg(&dir)
            .output()
            .map_err(|e| format!("cannot run npm: {e}"))?;
        if !out.status.success() {
            return Err(format!("npm ci into target/npm-live failed: {}", stderr(&out)));
        }
        Ok(dir)
    });
    match made {
        Ok(d) => d.clone(),
        Err(e) => panic!("the live test's npm client is not available: {e}"),
    }
}

/// Kills what it holds when dropped (a failed assertion leaves no process behind).
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `launch --foxglove 127.0.0.1:0` with `extra`; returns it and the URL it
/// printed. Its stderr is drained into a file so it never blocks.
fn launch_live(dir: &Path, extra: &[&str]) -> (Killed, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(["launch", "--foxglove", "127.0.0.1:0", "--out"])
        .arg(dir)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let err = child.stderr.take().unwrap();
    let log = dir.with_extension("launch-stderr");
    std::thread::spawn(move || {
        let mut file = std::fs::File::create(log).unwrap();
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            if let Some(i) = line.find("ws://") {
                let _ = tx.send(line[i..].split_whitespace().next().unwrap().to_string());
            }
            let _ = writeln!(file, "{line}");
        }
    });
    let child = Killed(child);
    let url = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the launcher prints the live view's URL");
    (child, url)
}

/// Starts the npm client in `mode` and waits until it has subscribed.
fn client(url: &str, out: &Path, mode: &str) -> Killed {
    let mut c = Command::new("node")
        .arg(root().join("tests/js/live_client.js"))
        .args([url, &out.display().to_string(), mode])
        .env("NODE_PATH", node_modules().join("node_modules"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(c.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), format!("subscribed {}", CHANNELS.len()), "{line}");
    Killed(c)
}

/// Waits for `c` to exit, at most `limit`; true if it did.
fn wait_for(c: &mut Killed, limit: Duration) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if c.0.try_wait().unwrap().is_some() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// What the client wrote: per topic, per log time, the bytes (base64).
fn received(path: &Path) -> BTreeMap<String, BTreeMap<String, String>> {
    let mut got: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    for line in read(path).lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        let topic = v["topic"].as_str().unwrap().to_string();
        let t = v["t"].as_str().unwrap().to_string();
        let b = v["b64"].as_str().unwrap().to_string();
        assert!(
            got.entry(topic).or_default().insert(t, b).is_none(),
            "a message twice: {line}"
        );
    }
    got
}

fn summary_live(dir: &Path) -> Value {
    let s: Value = serde_json::from_str(&read(&dir.join("summary.json"))).unwrap();
    s["swarm"]["live_view"].clone()
}

#[test]
fn a_foxglove_client_gets_the_mcap_files_bytes_tick_by_tick() {
    let d = tempdir();
    let dir = d.path().join("run");
    let mut extra = vec![
        "--mcap",
        "--pace",
        "realtime",
        "--time-scale",
        "10",
        "--ticks",
        "30",
    ];
    extra.extend_from_slice(&SMALL[..2]);
    extra.extend_from_slice(&SMALL[4..]);
    let (mut launcher, url) = launch_live(&dir, &extra);
    let got_path = d.path().join("got.jsonl");
    let mut c = client(&url, &got_path, "read");
    assert!(
        wait_for(&mut launcher, Duration::from_secs(120)),
        "the launch did not finish"
    );
    assert!(launcher.0.wait().unwrap().success(), "the launch failed");
    // The server closed the connection when the launch ended.
    assert!(
        wait_for(&mut c, Duration::from_secs(30)),
        "the client did not see the close"
    );
    check_file(&dir, &["proposed"], 30);
    let file = payloads(&dir.join("run.mcap"));
    let got = received(&got_path);
    assert_eq!(got.len(), CHANNELS.len(), "{:?}", got.keys());
    let mut ticks = BTreeSet::new();
    for (topic, messages) in &got {
        for (t, bytes) in messages {
            let want = file[topic][t].as_str();
            assert_eq!(
                Some(bytes.as_str()),
                want,
                "{topic} at {t} ns differs from run.mcap"
            );
            ticks.insert(t.clone());
        }
    }
    // Every tick the client saw came on every channel (but maybe the first, seen as the
    // subscriptions took effect, and the last, as the server stopped).
    let inner: Vec<&String> = ticks.iter().skip(1).collect();
    let inner = &inner[..inner.len().saturating_sub(1)];
    for t in inner {
        for (topic, messages) in &got {
            assert!(messages.contains_key(*t), "{topic} lacks tick {t} ns");
        }
    }
    assert!(
        inner.len() >= 5,
        "the client saw only {} whole ticks",
        inner.len()
    );
    let live = summary_live(&dir);
    assert_eq!(live["clients"], 1, "{live}");
    let served = live["ticks_served"].as_u64().unwrap();
    assert_eq!(served + live["ticks_skipped"].as_u64().unwrap(), 31, "{live}");
    assert!(served as usize >= inner.len(), "{live}");
}

#[test]
fn a_client_that_stops_reading_costs_the_swarm_nothing() {
    let d = tempdir();
    let dir = d.path().join("run");
    // 20 000 particles: 320 KB a tick of point cloud, far beyond the socket buffers and
    // the server's backlog for the client.
    let (mut launcher, url) = launch_live(
        &dir,
        &[
            "--pace",
            "realtime",
            "--time-scale",
            "20",
            "--ticks",
            "100",
            "--particles",
            "20000",
        ],
    );
    let got_path = d.path().join("got.jsonl");
    let mut c = client(&url, &got_path, "stuck");
    // The launch finishes although the client reads nothing.
    assert!(
        wait_for(&mut launcher, Duration::from_secs(300)),
        "the launch did not finish"
    );
    assert!(launcher.0.wait().unwrap().success(), "the launch failed");
    let live = summary_live(&dir);
    assert_eq!(live["clients"], 1, "{live}");
    let served = live["ticks_served"].as_u64().unwrap();
    assert_eq!(served + live["ticks_skipped"].as_u64().unwrap(), 101, "{live}");
    // Now the client reads what reached it: with 50 or more ticks served (16 MB of
    // point clouds, beyond its unread socket and the server's backlog of 16 ticks),
    // less than was served: the rest was dropped. A publisher starved by a loaded
    // machine serves fewer ticks, and then nothing needs dropping.
    drop(c.0.stdin.take());
    assert!(
        wait_for(&mut c, Duration::from_secs(60)),
        "the client did not finish"
    );
    let got: usize = received(&got_path).values().map(BTreeMap::len).sum();
    if served >= 50 {
        assert!(
            (got as u64) < served * CHANNELS.len() as u64,
            "a stuck client got all {got} messages: nothing was dropped ({live})"
        );
    } else {
        eprintln!("the publisher served only {served} ticks: the drop check needs 50 ({live})");
    }
}
