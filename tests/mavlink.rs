//! Issue 25: `swarmloc agent --shim mavlink` flies a JSBSim vehicle
//! (`scripts/vehicle/jsbsim_vehicle.py`, JSBSim + pymavlink from the test venv) as an
//! agent of a launched swarm, over real MAVLink 2 on UDP.

use crate::pyshim::python;
use crate::util::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scenario() -> String {
    s(&root().join("common/scenarios/jsbsim-c172.toml"))
}

/// A short trial of the field scenario: 300 particles, 20 ticks, seed 3.
const TRIAL: [&str; 6] = ["--particles", "300", "--ticks", "20", "--seed", "3"];

/// A UDP port free on 127.0.0.1 now.
fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Kills the child when dropped (a failing test must not leave a vehicle flying).
struct Killed(Option<Child>);

impl Killed {
    fn finish(mut self) -> Output {
        let mut c = self.0.take().unwrap();
        let _ = c.kill();
        c.wait_with_output().unwrap()
    }
}

impl Drop for Killed {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The JSBSim vehicle of agent `agent`, sending to the shim on `port`.
fn vehicle(port: u16, agent: usize, extra: &[&str]) -> Killed {
    let child = Command::new(python())
        .arg(root().join("scripts/vehicle/jsbsim_vehicle.py"))
        .args(["--scenario", &scenario(), "--agent", &agent.to_string()])
        .args(["--seed", "3", "--mavlink", &format!("udpout:127.0.0.1:{port}")])
        // Its own deadline: a vehicle left behind ends by itself.
        .args(["--exit-after-s", "300"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the vehicle starts");
    Killed(Some(child))
}

/// `swarmloc agent --id 2 --shim mavlink` on `port` (udpin), in run `run_id`.
fn shim(run_id: &str, port: u16, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(["agent", "--id", "2", "--shim", "mavlink", "--run-id", run_id])
        .args(["--mavlink", &format!("udpin:127.0.0.1:{port}")])
        .args(["--scenario", &scenario()])
        .args(TRIAL)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the shim starts")
}

/// One lockstep flight of the JSBSim vehicle as agent 2 beside three simulated
/// agents; returns the run directory's trace and the shim's stderr.
fn fly_lockstep(dir: &Path, tag: &str, tlog: Option<&Path>) -> (String, String) {
    let run_id = format!("mav-{tag}-{}", std::process::id());
    let port = free_port();
    let deadline = Instant::now() + Duration::from_secs(240);
    let mut extra = vec!["--scenario".to_string(), scenario(), "--join-timeout-s".into(), "60".into()];
    extra.extend(TRIAL.iter().map(|a| a.to_string()));
    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
    let launcher = launch_external(dir, &run_id, &extra);
    let v = vehicle(port, 2, &["--clock", "lockstep"]);
    let mut shim_extra = vec!["--mavlink-lockstep".to_string()];
    if let Some(t) = tlog {
        shim_extra.extend(["--mavlink-tlog".to_string(), s(t)]);
    }
    let shim_extra: Vec<&str> = shim_extra.iter().map(String::as_str).collect();
    let agent = shim(&run_id, port, &shim_extra);
    let (agent_out, launched) = wait_launcher_then_agent(launcher, agent);
    assert!(Instant::now() < deadline, "the flight took longer than 240 s");
    let vehicle_out = v.finish();
    let agent_err = stderr(&agent_out);
    assert!(
        launched.status.success(),
        "launch: {}\nshim: {agent_err}\nvehicle: {}",
        stderr(&launched),
        stderr(&vehicle_out)
    );
    assert!(agent_out.status.success(), "shim: {agent_err}");
    (read(&dir.join("trace.csv")), agent_err)
}

/// Per tick of `trace`, agent 2's true (x, y).
fn agent2_track(trace: &str) -> Vec<(f64, f64)> {
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (x, y) = (col("true_x_2"), col("true_y_2"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[x].parse().unwrap(), f[y].parse().unwrap())
        })
        .collect()
}

#[test]
fn a_jsbsim_vehicle_flies_agent_2_in_lockstep_and_two_flights_give_the_same_trace() {
    let (a, b, sim) = (tempdir(), tempdir(), tempdir());
    let tlog = a.path().join("agent2.tlog");
    let (first, shim_err) = fly_lockstep(a.path(), "a", Some(&tlog));
    let (second, _) = fly_lockstep(b.path(), "b", None);
    assert!(first == second, "two lockstep flights gave different traces");

    // Every tick has agent 2's sample, from the vehicle.
    let inputs = read(&a.path().join("inputs.csv"));
    let ticks: Vec<u32> = inputs
        .lines()
        .filter(|l| l.contains(",sample,2,"))
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert_eq!(ticks, (1..=20).collect::<Vec<_>>(), "{inputs}");
    swarmloc_ok(&["replay", &s(a.path())]);

    // The aircraft flew: 45 m/s for 20 s from its start, not the kinematic track of a
    // simulated agent 2 (same scenario and seed, run in-process).
    let track = agent2_track(&first);
    assert_eq!(track.len(), 21);
    assert_eq!(track[0], (500.0, -1400.0));
    let flown: f64 = track.windows(2).map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1)).sum();
    assert!((20.0 * 40.0..20.0 * 50.0).contains(&flown), "flew {flown} m in 20 s");
    let d = s(sim.path());
    let mut args = vec!["run", "--method", "proposed", "--scenario"];
    let sc = scenario();
    args.push(&sc);
    args.extend(["--out", &d]);
    args.extend(TRIAL);
    swarmloc_ok(&args);
    let kinematic = agent2_track(&read(&sim.path().join("trace.csv")));
    assert_ne!(track, kinematic);

    // The telemetry log: pymavlink's mavlogdump decodes every message the shim wrote.
    let wrote: u64 = shim_err
        .split("wrote ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("the shim did not say what it logged: {shim_err}"));
    let dump = Command::new(python())
        .arg(python().parent().unwrap().join("mavlogdump.py"))
        .arg(&tlog)
        .output()
        .unwrap();
    assert!(dump.status.success(), "{}", stderr(&dump));
    let text = String::from_utf8_lossy(&dump.stdout);
    let decoded: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(!text.contains("BAD_DATA"), "{text}");
    assert_eq!(decoded.len() as u64, wrote, "mavlogdump decoded {} of {wrote}", decoded.len());
    for kind in ["HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "SET_ATTITUDE_TARGET", "ATTITUDE", "LOCAL_POSITION_NED", "NAMED_VALUE_FLOAT"] {
        assert!(text.contains(&format!("{kind} {{")), "no {kind} in the tlog");
    }
}

#[test]
fn without_a_heartbeat_the_mavlink_shim_fails_naming_the_address() {
    let port = free_port();
    let run_id = format!("mav-nohb-{}", std::process::id());
    let started = Instant::now();
    let out = shim(&run_id, port, &["--mavlink-timeout-s", "1"]).wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains(&format!(
            "agent-2: no HEARTBEAT from a vehicle at udpin:127.0.0.1:{port} within 1 s"
        )),
        "{err}"
    );
    // Within the timeout, give or take a loaded machine; never the 10 s default.
    assert!(started.elapsed() < Duration::from_secs(9), "{:?}", started.elapsed());
}

#[test]
fn a_vehicle_that_refuses_guided_is_a_clear_error() {
    let port = free_port();
    let run_id = format!("mav-refuse-{}", std::process::id());
    let _v = vehicle(port, 2, &["--clock", "lockstep", "--refuse-guided"]);
    let out = shim(&run_id, port, &["--mavlink-timeout-s", "30"]).wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains(&format!(
            "agent-2: the vehicle at udpin:127.0.0.1:{port} refused GUIDED (MAV_CMD_DO_SET_MODE, custom mode 15): MAV_RESULT_DENIED"
        )),
        "{err}"
    );
}

#[test]
fn the_mavlink_options_are_checked() {
    for (args, want) in [
        (vec!["--shim", "mavlink"], "`--shim mavlink` needs `--mavlink ADDR`"),
        (vec!["--shim", "mavlink", "--mavlink", "udp:1.2.3.4:5"], "`--mavlink` must be udpin:HOST:PORT"),
        (vec!["--mavlink", "udpin:0.0.0.0:14550"], "add `--shim mavlink`"),
        (
            vec!["--shim", "mavlink", "--mavlink", "udpin:0.0.0.0:1", "--mavlink-snr-name", "MUCHTOOLONG"],
            "1 to 10 ASCII",
        ),
    ] {
        let mut a = vec!["agent", "--id", "2", "--run-id", "mav-bad"];
        a.extend(args);
        let out = swarmloc(&a);
        assert_eq!(out.status.code(), Some(2), "{a:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(want), "{a:?}: {}", stderr(&out));
    }
}
