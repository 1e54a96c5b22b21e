//! Issue 26, item 8: every external shim notices a launcher that is gone without STOP
//! (SIGKILLed here) and exits with a clear message and a non-zero status, instead of
//! waiting for ever: the stdio shim and the Python iceoryx2 shim through the run's
//! node list, the Zenoh agent and the Python Zenoh shim through a ground station that
//! refuses connections once its link closed. Each test has its own deadline (the
//! seconds the shim took are printed, not asserted) and removes the run's files.

use crate::launch::{iceoryx2_files, wait_for_rows};
use crate::util::*;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_swarmloc");

/// A run that lasts minutes unless stopped: 3 000 ticks at 20 ticks per second.
const LONG: [&str; 10] = [
    "--particles",
    "100",
    "--ticks",
    "3000",
    "--seed",
    "2",
    "--pace",
    "realtime",
    "--time-scale",
    "20",
];

/// Removes what a killed launcher left of run `run_id`.
fn remove_run_files(run_id: &str) {
    for f in iceoryx2_files(run_id) {
        let _ = std::fs::remove_file(&f).or_else(|_| std::fs::remove_dir_all(&f));
    }
}

/// Kills `launcher` (SIGKILL: no STOP), then waits for the shim, which must end on
/// its own with a non-zero status and `want` in its stderr.
fn kill_launcher_and_expect(mut launcher: Child, shim: Child, want: &str, what: &str) -> String {
    launcher.kill().unwrap();
    let killed = Instant::now();
    let _ = launcher.wait();
    let out = wait_at_most(shim, Duration::from_secs(30), what);
    let took = killed.elapsed();
    let err = stderr(&out);
    eprintln!(
        "{what} ended {:.2} s after its launcher was killed",
        took.as_secs_f64()
    );
    assert!(!out.status.success(), "{what} exited 0: {err}");
    assert!(err.contains(want), "{what}: {err}");
    err
}

/// Agent 2's replay file for the Python shims: tick 0 without a sample, then straight
/// flight with a made-up SNR for `ticks` ticks.
fn straight_replay(dir: &Path, ticks: u32) -> std::path::PathBuf {
    let mut csv = String::from("tick,bank_rad,snr\n0,,\n");
    for t in 1..=ticks {
        csv.push_str(&format!("{t},0,1\n"));
    }
    let p = dir.join("agent2.csv");
    std::fs::write(&p, csv).unwrap();
    p
}

/// Answers a stdio shim's requests with straight flight until its stdout closes;
/// returns how many it answered.
fn answer_straight(shim: &mut Child) -> std::thread::JoinHandle<u32> {
    let mut to = shim.stdin.take().unwrap();
    let from = BufReader::new(shim.stdout.take().unwrap());
    std::thread::spawn(move || {
        let mut n = 0;
        for line in from.lines().map_while(Result::ok) {
            let req: serde_json::Value = serde_json::from_str(&line).unwrap();
            let t = req["tick"].as_u64().unwrap();
            let answer = if t == 0 {
                "{\"tick\":0}".to_string()
            } else {
                format!("{{\"tick\":{t},\"bank_rad\":0,\"snr\":1}}")
            };
            if writeln!(to, "{answer}").is_err() {
                break;
            }
            n += 1;
        }
        n
    })
}

#[test]
fn a_stdio_shim_exits_with_an_error_when_its_launcher_is_killed() {
    let d = tempdir();
    let run_id = format!("live-stdio-{}", std::process::id());
    let mut launcher = launch_external(d.path(), &run_id, &LONG);
    let mut shim = Command::new(BIN)
        .args(["agent", "--id", "2", "--shim", "stdio", "--run-id", &run_id])
        .args(LONG)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let answered = answer_straight(&mut shim);
    wait_for_rows(d.path(), 3, &mut launcher);
    kill_launcher_and_expect(launcher, shim, "is gone", "the stdio shim");
    assert!(answered.join().unwrap() >= 3);
    remove_run_files(&run_id);
}

#[test]
fn the_python_shim_exits_with_an_error_when_its_launcher_is_killed() {
    let python = crate::pyshim::python();
    let d = tempdir();
    let run_id = format!("live-py-{}", std::process::id());
    let replay = straight_replay(d.path(), 3000);
    let mut launcher = launch_external(d.path(), &run_id, &LONG);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/shim/agent_shim.py");
    let shim = Command::new(&python)
        .arg(&script)
        .args([
            "--run-id", &run_id, "--id", "2", "--agents", "4", "--ticks", "3000",
        ])
        .args(["--replay", &s(&replay)])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_rows(d.path(), 3, &mut launcher);
    kill_launcher_and_expect(launcher, shim, "is gone", "the Python shim");
    remove_run_files(&run_id);
}

/// A shim started for a run no launcher runs says so and exits 1 at once.
#[test]
fn a_stdio_shim_without_a_launcher_says_so() {
    let shim = Command::new(BIN)
        .args([
            "agent",
            "--id",
            "2",
            "--shim",
            "stdio",
            "--run-id",
            "nobody-runs-this",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_at_most(shim, Duration::from_secs(30), "a shim without a launcher");
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("no launcher runs the run nobody-runs-this"),
        "{}",
        stderr(&out)
    );
    remove_run_files("nobody-runs-this");
}

/// A process that a launcher started, but that joins only after that launcher died
/// (killed while the process was starting), does not join the run another launcher now
/// holds under the same run id: it would take a slot of a run it was not started for
/// (seen as `launch::a_run_id_is_in_use_only_while_a_live_process_holds_it` failing
/// under load, "its estimate publisher is taken by" the dead launcher's estimator).
#[test]
fn a_process_whose_launcher_died_before_it_joined_stays_out_of_the_next_run() {
    let d = tempdir();
    let run_id = format!("orphan-{}", std::process::id());
    let mut launcher = launch_external(d.path(), &run_id, &["--ticks", "5", "--particles", "100"]);
    // Agent 2, as a launcher that is not its parent (so: gone) would have started it.
    let orphan = Command::new(BIN)
        .args([
            "agent",
            "--id",
            "2",
            "--run-id",
            &run_id,
            "--ticks",
            "5",
            "--particles",
            "100",
        ])
        .env("SWARMLOC_LAUNCHER_PID", launcher.id().to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_at_most(orphan, Duration::from_secs(30), "the orphaned agent");
    let err = stderr(&out);
    assert!(!out.status.success(), "the orphan joined: {err}");
    assert!(
        err.contains(&format!(
            "the launcher (pid {}) that started this process is gone",
            launcher.id()
        )),
        "{err}"
    );
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        launcher.try_wait().unwrap().is_none(),
        "the launcher is still waiting for its agent 2"
    );
    launcher.kill().unwrap();
    launcher.wait().unwrap();
    remove_run_files(&run_id);
}

#[cfg(feature = "remote")]
mod over_zenoh {
    use super::*;

    /// A ground station for remote agent 2 on `ep` (loopback), a long run.
    fn ground(dir: &Path, run_id: &str, ep: &str) -> Child {
        Command::new(BIN)
            .args(["launch", "--out", &s(dir), "--run-id", run_id])
            .args(["--remote-agent", "2", "--listen", ep])
            .args(LONG)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    }

    #[test]
    fn a_zenoh_agent_exits_with_an_error_when_its_ground_station_is_killed() {
        let d = tempdir();
        let ep = format!("tcp/127.0.0.1:{}", 45000 + std::process::id() % 5000);
        let run_id = format!("live-zn-{}", std::process::id());
        let mut launcher = ground(d.path(), &run_id, &ep);
        let agent = Command::new(BIN)
            .args(["agent", "--id", "2", "--connect", &ep, "--run-id", &run_id])
            .args(["--link-timeout-s", "120"])
            .args(LONG)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        wait_for_rows(d.path(), 3, &mut launcher);
        kill_launcher_and_expect(launcher, agent, "is gone", "the Zenoh agent");
        remove_run_files(&run_id);
    }

    #[test]
    fn the_python_zenoh_shim_exits_with_an_error_when_its_ground_station_is_killed() {
        let python = crate::pyshim::python();
        let d = tempdir();
        let ep = format!("tcp/127.0.0.1:{}", 50000 + std::process::id() % 5000);
        let run_id = format!("live-zy-{}", std::process::id());
        let replay = straight_replay(d.path(), 3000);
        let mut launcher = ground(d.path(), &run_id, &ep);
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/shim/agent_shim_zenoh.py");
        let shim = Command::new(&python)
            .arg(&script)
            .args([
                "--run-id", &run_id, "--id", "2", "--agents", "4", "--ticks", "3000",
            ])
            .args([
                "--connect",
                &ep,
                "--replay",
                &s(&replay),
                "--link-timeout-s",
                "120",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        wait_for_rows(d.path(), 3, &mut launcher);
        kill_launcher_and_expect(launcher, shim, "is gone", "the Python Zenoh shim");
        remove_run_files(&run_id);
    }
}
