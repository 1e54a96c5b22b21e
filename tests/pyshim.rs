//! Issue 5: the Python shim (`scripts/shim/agent_shim.py`) speaks for an agent through
//! iceoryx2 directly and is indistinguishable on the wire from a simulated agent.
//!
//! The interpreter is the venv `target/pyshim-venv` with `iceoryx2==0.10.0` (and the
//! MCAP tests' `mcap==1.6.0` and `mcap-protobuf-support==0.6.0`); `.ci/run` creates it, and if it is missing the first
//! test to need it does (network needed for pip).
//! A failure to create it fails the test: it is never skipped.

use crate::util::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

const SMALL: [&str; 6] = ["--particles", "300", "--ticks", "20", "--seed", "8"];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn script() -> PathBuf {
    root().join("scripts/shim/agent_shim.py")
}

fn run_logged(cmd: &mut Command, what: &str) -> Result<Output, String> {
    let out = cmd
        .output()
        .map_err(|e| format!("{what}: cannot start {:?}: {e}", cmd.get_program()))?;
    if out.status.success() {
        Ok(out)
    } else {
        Err(format!(
            "{what} failed ({}):\n{}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ))
    }
}

/// What the test venv holds: the shim's iceoryx2, the independent MCAP reader of the
/// MCAP tests, and the MAVLink tests' JSBSim vehicle with pymavlink.
const PACKAGES: [&str; 7] = [
    "iceoryx2==0.10.0",
    "mcap==1.6.0",
    "mcap-protobuf-support==0.6.0",
    "eclipse-zenoh==1.10.2",
    // The MAVLink tests' vehicle (scripts/vehicle/) and its log decoder.
    "jsbsim==1.3.3",
    "pymavlink==2.4.50",
    // pymavlink's serial links (the vehicle's end of the pseudo-terminal pair).
    "pyserial==3.5",
];

/// Whether `python` has every package of [`PACKAGES`] at its version.
fn has_packages(python: &Path) -> bool {
    let check = PACKAGES
        .iter()
        .map(|p| {
            let (name, version) = p.split_once("==").expect("pinned");
            // The distributions `eclipse-zenoh` and `mcap-protobuf-support` are the
            // modules `zenoh` and `mcap_protobuf`.
            let module = match name {
                "eclipse-zenoh" => "zenoh",
                "mcap-protobuf-support" => "mcap_protobuf",
                "pyserial" => "serial",
                other => other,
            };
            format!("import {module}; assert m.version('{name}') == '{version}'")
        })
        .collect::<Vec<_>>()
        .join("; ");
    Command::new(python)
        .args(["-c", &format!("import importlib.metadata as m; {check}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Creates the venv (or completes a broken one); a file lock keeps concurrent test
/// runs from building it twice.
fn make_venv() -> Result<PathBuf, String> {
    let venv = root().join("target/pyshim-venv");
    let python = venv.join("bin/python");
    std::fs::create_dir_all(root().join("target")).map_err(|e| e.to_string())?;
    let lock = std::fs::File::create(root().join("target/pyshim-venv.lock")).map_err(|e| e.to_string())?;
    lock.lock()
        .map_err(|e| format!("cannot lock target/pyshim-venv.lock: {e}"))?;
    if has_packages(&python) {
        return Ok(python);
    }
    if !python.exists() {
        run_logged(
            Command::new("python3").args(["-m", "venv", &s(&venv)]),
            "python3 -m venv target/pyshim-venv",
        )?;
    }
    run_logged(
        Command::new(&python)
            .args(["-m", "pip", "install", "-q"])
            .args(PACKAGES),
        &format!("pip install {} into target/pyshim-venv", PACKAGES.join(" ")),
    )?;
    if !has_packages(&python) {
        return Err(format!(
            "{} does not import {} after pip install",
            s(&python),
            PACKAGES.join(" and ")
        ));
    }
    Ok(python)
}

/// The venv's interpreter (made on first use); panics (fails the test) if it cannot be
/// made. The MCAP tests read files with its `mcap` package.
pub fn python() -> PathBuf {
    static PYTHON: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match PYTHON.get_or_init(make_venv) {
        Ok(p) => p.clone(),
        Err(e) => panic!("the test venv is not available: {e}"),
    }
}

fn files_of_run(run_id: &str) -> Vec<PathBuf> {
    let prefix = format!("swl_{run_id}_");
    let mut out = Vec::new();
    fn walk(dir: &Path, prefix: &str, depth: u32, out: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(e.path());
            } else if depth < 4 && e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&e.path(), prefix, depth + 1, out);
            }
        }
    }
    for d in ["/dev/shm", "/tmp/iceoryx2"] {
        walk(Path::new(d), &prefix, 0, &mut out);
    }
    out
}

#[test]
fn the_python_shim_replaying_the_recording_reproduces_the_trace_byte_for_byte() {
    let python = python();
    let (sim, shimmed) = (tempdir(), tempdir());
    let (samples, poses) = simulated_agent2(sim.path());
    let replay = replay_csv(sim.path(), &samples, &poses);

    let run_id = format!("pyshim-{}", std::process::id());
    let launcher = launch_external(shimmed.path(), &run_id, &SMALL);
    let shim = Command::new(&python)
        .arg(script())
        .args(["--run-id", &run_id, "--id", "2", "--agents", "4", "--ticks", "20"])
        .args(["--replay", &s(&replay)])
        .output()
        .unwrap();
    let shim_err = stderr(&shim);
    let out = launcher.wait_with_output().unwrap();
    assert!(
        shim.status.success(),
        "the shim failed: {shim_err}\nthe launcher: {}",
        stderr(&out)
    );
    assert!(shim_err.contains("agent-2: stopped after tick 20"), "{shim_err}");
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        read(&shimmed.path().join("trace.csv")),
        read(&sim.path().join("trace.csv"))
    );
    // The samples on the wire were the recorded doubles.
    assert_eq!(
        read(&shimmed.path().join("inputs.csv")),
        read(&sim.path().join("inputs.csv"))
    );
    swarmloc_ok(&["replay", &s(shimmed.path())]);
    // The shim deleted its node: nothing of the run is left once the launcher is done.
    let left = files_of_run(&run_id);
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn a_malformed_replay_line_ends_the_python_shim_before_it_joins_naming_the_line() {
    let python = python();
    let dir = tempdir();
    let replay = dir.path().join("bad.csv");
    std::fs::write(&replay, "tick,bank_rad,snr\n1,0.1,2.5\n2,0.1,fast\n3,0.1,2.5\n").unwrap();
    let run_id = format!("pyshim-bad-{}", std::process::id());
    let out = Command::new(&python)
        .arg(script())
        .args(["--run-id", &run_id, "--id", "2", "--agents", "4"])
        .args(["--replay", &s(&replay)])
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(
        err,
        format!(
            "agent-2: {}:3: `snr` 'fast' is not a number: '2,0.1,fast'\n",
            s(&replay)
        )
    );
    // It never touched iceoryx2.
    assert!(files_of_run(&run_id).is_empty());
}

#[test]
fn the_python_shim_without_a_swarm_fails_in_one_line_and_creates_no_service() {
    let python = python();
    let dir = tempdir();
    let replay = dir.path().join("ok.csv");
    std::fs::write(&replay, "1,0.1,2.5\n").unwrap();
    let run_id = format!("pyshim-none-{}", std::process::id());
    let out = Command::new(&python)
        .arg(script())
        .args(["--run-id", &run_id, "--id", "0", "--agents", "4"])
        .args(["--replay", &s(&replay)])
        .output()
        .unwrap();
    let err = stderr(&out);
    // Opened, not created: the lifecycle service is the launcher's.
    let left = files_of_run(&run_id);
    for f in &left {
        let _ = std::fs::remove_file(f);
    }
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.starts_with(&format!(
            "agent-0: failed to open the event service swarmloc/{run_id}/lifecycle:"
        )) && err.lines().count() == 1,
        "{err}"
    );
    // Only iceoryx2's per-prefix management file (the library never removes it; the
    // launcher does for a real run) may remain; no service, no node.
    assert!(
        left.iter().all(|f| f.to_string_lossy().ends_with(".global_mgmt")),
        "{left:?}"
    );
}

/// The Python shim killed mid-run and started again rejoins at the tick of the first
/// control it sees (as the Rust one does, `faults.rs`): the ticks it missed are one run
/// of missing samples, and it is used again after.
#[test]
fn a_restarted_python_shim_rejoins_the_running_swarm() {
    let python = python();
    let d = tempdir();
    // Long enough that the swarm, not waiting for the killed shim, is still running when
    // the second one has started Python and imported iceoryx2 on a loaded machine.
    let ticks = 5000u32;
    let replay = d.path().join("steady.csv");
    let mut csv = String::from("tick,bank_rad,snr\n");
    for t in 1..=ticks {
        csv.push_str(&format!("{t},0,1.5\n"));
    }
    std::fs::write(&replay, csv).unwrap();
    let run_id = format!("pyshim-rejoin-{}", std::process::id());
    let out_dir = d.path().join("run");
    let t = ticks.to_string();
    let args = ["--particles", "200", "--ticks", &t, "--sample-timeout-ms", "200"];
    let launcher = launch_external(&out_dir, &run_id, &args);
    let shim = || {
        Command::new(&python)
            .arg(script())
            .args(["--run-id", &run_id, "--id", "2", "--agents", "4", "--ticks", &t])
            .args(["--replay", &s(&replay)])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut first = shim();
    // Let it answer some ticks, then kill it.
    let start = std::time::Instant::now();
    while std::fs::read_to_string(out_dir.join("trace.csv")).map_or(0, |t| t.lines().count()) < 30 {
        assert!(
            start.elapsed() < std::time::Duration::from_secs(60),
            "no progress"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    first.kill().unwrap();
    first.wait().unwrap();
    let (second, out) = wait_launcher_then_agent(launcher, shim());
    let second_err = stderr(&second);
    assert!(second.status.success(), "{second_err}");
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        second_err.contains("joining the running swarm at tick"),
        "{second_err}"
    );

    let sum: serde_json::Value = serde_json::from_str(&read(&out_dir.join("summary.json"))).unwrap();
    let m = &sum["swarm"]["missing_samples"][2];
    let ranges = m["ranges"].as_array().unwrap();
    assert_eq!(ranges.len(), 1, "{m}");
    assert!(
        ranges[0][1].as_u64().unwrap() < u64::from(ticks) * 4 / 5,
        "rejoined late or never: {m}"
    );
    swarmloc_ok(&["replay", &s(&out_dir)]);
    assert!(files_of_run(&run_id).is_empty(), "{:?}", files_of_run(&run_id));
}
