//! Issue 7 at the runtime level: a lost agent, a restarted shim, hostile samples on
//! the run's own services. (Crashed estimator or planner: `launch.rs`; numerical edge
//! cases and parsers: the library unit tests.)

use crate::launch::{alive, child_pids, iceoryx2_files, run_id_of, signal, spawn_launch, wait_for_rows};
use crate::util::*;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use swarmloc::runtime::ipc::Ipc;
use swarmloc_common::wire::{self, AgentSample};

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&read(&dir.join("summary.json"))).unwrap()
}

/// SIGKILL of one agent mid-run: the estimator stops waiting for it after one sample
/// deadline, the swarm finishes every tick, the launcher names the agent and when,
/// `summary.json` marks it, and the run directory replays.
#[test]
fn a_lost_agent_costs_one_deadline_and_the_swarm_finishes_without_it() {
    let d = tempdir();
    let ticks = 2000u32;
    let t = ticks.to_string();
    let mut child = spawn_launch(
        &["--particles", "200", "--ticks", &t, "--sample-timeout-ms", "300"],
        d.path(),
    );
    wait_for_rows(d.path(), 10, &mut child);
    let run_id = run_id_of(d.path());
    let victim = read(&d.path().join("logs/pids.txt"))
        .lines()
        .find_map(|l| l.strip_suffix(" agent-1").map(|p| p.parse::<u32>().unwrap()))
        .unwrap();
    signal(victim, "-KILL");
    let out = child.wait_with_output().unwrap();
    let (stdout, err) = (String::from_utf8_lossy(&out.stdout), stderr(&out));
    assert!(out.status.success(), "{err}\n{stdout}");
    assert!(err.contains("lost agent 1") && err.contains("SIGKILL"), "{err}");
    assert!(stdout.contains("lost agent 1"), "{stdout}");

    let sum = summary(d.path());
    let lost = &sum["swarm"]["lost_agents"];
    assert_eq!(lost.as_array().unwrap().len(), 1, "{lost}");
    assert_eq!(lost[0]["agent"], 1);
    let noticed = lost[0]["noticed_after_tick"].as_u64().unwrap() as u32;
    let missing = &sum["swarm"]["missing_samples"];
    for i in [0, 2, 3] {
        assert_eq!(missing[i]["count"], 0, "agent {i}: {missing}");
    }
    // One run of missing ticks, from around the kill to the end.
    let ranges = missing[1]["ranges"].as_array().unwrap();
    assert_eq!(ranges.len(), 1, "{missing}");
    let (first, last) = (
        ranges[0][0].as_u64().unwrap() as u32,
        ranges[0][1].as_u64().unwrap() as u32,
    );
    assert_eq!(last, ticks);
    assert!(
        first >= 10 && first <= noticed + 2,
        "first missing {first}, noticed after {noticed}"
    );
    assert_eq!(missing[1]["count"].as_u64().unwrap() as u32, ticks - first + 1);
    // The estimator logged the loss once, not once per tick.
    let log = read(&d.path().join("logs/estimator.log"));
    assert_eq!(log.matches("no sample from agent 1").count(), 1, "{log}");

    // Every tick is in the trace; the lost agent's true position is unknown after it.
    let trace = read(&d.path().join("trace.csv"));
    assert_eq!(trace.lines().count() as u32, ticks + 2);
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    let x1 = header.iter().position(|h| *h == "true_x_1").unwrap();
    let err_col = header.iter().position(|h| *h == "agent_err_m").unwrap();
    let row = |t: u32| -> Vec<String> {
        trace
            .lines()
            .nth(t as usize + 1)
            .unwrap()
            .split(',')
            .map(str::to_string)
            .collect()
    };
    assert_eq!(row(ticks)[x1], "NaN");
    assert!(row(ticks)[err_col].parse::<f64>().unwrap().is_finite());
    assert_ne!(row(first - 1)[x1], "NaN");
    // The planner planned for the survivors: once agent 1 missed two ticks
    // (`wire::INACTIVE_AFTER_MISSES`) it is commanded (and predicted) straight, the
    // others are not.
    let u = |i: usize| header.iter().position(|h| *h == format!("u_{i}")).unwrap();
    assert!((first + 2..=ticks).all(|t| row(t)[u(1)] == "0"));
    assert!((first + 2..=ticks).any(|t| row(t)[u(0)] != "0"));
    // Its histograms died with it; the others' are merged.
    assert!(d.path().join("latency.json").exists());
    // The log holds what the filter used, so the whole run replays.
    let rep = swarmloc_ok(&["replay", &s(d.path())]);
    assert!(String::from_utf8_lossy(&rep.stdout).contains("match"));
    for pid in child_pids(d.path()) {
        assert!(!alive(pid), "process {pid} still alive");
    }
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
}

/// A stdio shim for agent 2 of run `run_id`, with its pipes.
struct Shim {
    child: Child,
    to: ChildStdin,
    from: BufReader<ChildStdout>,
}

impl Shim {
    fn start(run_id: &str, extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
            .args(["agent", "--id", "2", "--shim", "stdio", "--run-id", run_id])
            .args(extra)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let to = child.stdin.take().unwrap();
        let from = BufReader::new(child.stdout.take().unwrap());
        Self { child, to, from }
    }

    /// The next request: its tick and commanded bank angle (none at tick 0); `None`
    /// once the shim closed its stdout.
    fn request(&mut self) -> Option<(u32, Option<f64>)> {
        let mut line = String::new();
        if self.from.read_line(&mut line).unwrap() == 0 {
            return None;
        }
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        Some((v["tick"].as_u64().unwrap() as u32, v["bank_rad"].as_f64()))
    }

    fn answer(&mut self, line: &str) {
        writeln!(self.to, "{line}").unwrap();
    }
}

/// When [`be_agent2`] calls its hook at a tick: before or after the honest sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum When {
    Before,
    After,
}

/// The test process as external agent 2, with an agent's ports, answering each
/// control with the simulated agent's recording (`samples`, `poses`) until STOP;
/// `extra` is called before and after the honest sample of each tick t ≥ 1 and may
/// send more samples (or ready events, with the lifecycle). Returns the ports, still
/// open: dropping them releases them.
pub(crate) fn be_agent2(
    run_id: &str,
    samples: &ByTick,
    poses: &ByTick,
    mut extra: impl FnMut(u32, When, &dyn Fn(AgentSample), &swarmloc::runtime::lifecycle::Lifecycle),
) -> Box<dyn std::any::Any> {
    use swarmloc::runtime::lifecycle::Lifecycle;
    let mut ipc = Ipc::new(run_id, 4, "agent-2").unwrap();
    let life = Lifecycle::new(&mut ipc).unwrap();
    let controls = ipc.control_subscriber(4).unwrap();
    let sample_pub = ipc.sample_publisher(2).unwrap();
    let truth_pub = ipc.truth_publisher(2).unwrap();
    let notifier = ipc.agents_notifier().unwrap();
    let truth = |t: u32| {
        let (x, y) = &poses[&t];
        let pose = [x.parse().unwrap(), y.parse().unwrap(), 0.0];
        truth_pub.send_copy(wire::Truth::new(t, 2, pose, 0)).unwrap();
    };
    let send = |s: AgentSample| {
        sample_pub.send_copy(s).unwrap();
        notifier.notify().unwrap();
    };
    life.announce(wire::ready_id::AGENT_BASE + 2).unwrap();
    let start = std::time::Instant::now();
    let mut prior_sent = false;
    while !life.stopped() {
        life.poll().unwrap();
        if life.started() && !prior_sent {
            truth(0);
            notifier.notify().unwrap();
            prior_sent = true;
        }
        while let Some(c) = controls.receive().unwrap() {
            let t = c.payload().tick;
            extra(t, When::Before, &send, &life);
            let (u, z) = &samples[&t];
            truth(t);
            send(AgentSample::new(t, 2, u.parse().unwrap(), z.parse().unwrap(), 0));
            extra(t, When::After, &send, &life);
        }
        assert!(
            start.elapsed() < std::time::Duration::from_secs(60),
            "no STOP came"
        );
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    Box::new((sample_pub, truth_pub, notifier, controls, life, ipc))
}

/// Agent 2 itself sends every kind of bad sample besides its honest ones (the
/// service allows no second publisher, so a hostile sample can only come from the
/// agent's own process). Each is rejected and counted by reason, logged once per
/// reason, and the trace equals the all-simulated run byte for byte: the filter never
/// saw them.
#[test]
fn hostile_samples_are_rejected_counted_by_reason_and_change_nothing() {
    let (sim, shimmed) = (tempdir(), tempdir());
    let (samples, poses) = simulated_agent2(sim.path());

    let run_id = format!("hostile-{}", std::process::id());
    let launcher = launch_external(shimmed.path(), &run_id, &SMALL);
    let ports = be_agent2(&run_id, &samples, &poses, |t, when, send, _| {
        if when == When::After {
            return;
        }
        if t == 5 {
            // Before the honest sample of tick 5, while tick 5 is open.
            let ok = AgentSample::new(5, 2, 0.0, 1.0, 0);
            for bad in [
                AgentSample { version: 1, ..ok },
                AgentSample { agent_idx: 3, ..ok },
                AgentSample { agent_idx: 99, ..ok },
                AgentSample { snr: f64::NAN, ..ok },
                AgentSample {
                    bank_rad: f64::INFINITY,
                    ..ok
                },
                AgentSample { bank_rad: 1.0, ..ok },
                AgentSample { tick: 3, ..ok },
                AgentSample { tick: 6, ..ok },
            ] {
                send(bad);
            }
        }
        if t == 6 {
            // Tick 5 again, after the honest one was used.
            let (u, z) = &samples[&5];
            send(AgentSample::new(
                5,
                2,
                u.parse().unwrap(),
                z.parse::<f64>().unwrap() + 1.0,
                0,
            ));
        }
    });
    drop(ports);
    let out = launcher.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));

    assert_same_trace_and_replays(shimmed.path(), sim.path());
    let sum = summary(shimmed.path());
    let rejected = &sum["swarm"]["rejected_samples"];
    let want = serde_json::json!({
        "version": 1, "agent_index": 2, "not_finite": 2, "bank_limit": 1,
        "past_tick": 1, "future_tick": 1, "duplicate": 1
    });
    assert_eq!(*rejected, want);
    // One log line per reason, not per sample.
    let log = read(&shimmed.path().join("logs/estimator.log"));
    let lines: Vec<&str> = log.lines().filter(|l| l.contains("rejected a sample")).collect();
    assert_eq!(lines.len(), 7, "{log}");
    for r in wire::Rejection::ALL {
        assert!(
            lines.iter().any(|l| l.contains(&format!("({})", r.name()))),
            "{r:?}: {log}"
        );
    }
    assert!(sum["swarm"]["missing_samples"][2]["count"] == 0);
    assert!(iceoryx2_files(&run_id).is_empty());
}

/// A stranger (any process of the same user) tries to publish as agent 2 while the
/// real agent, a stdio shim, runs: iceoryx2 refuses its publisher, naming the process
/// that holds the slot, and the trace equals the all-simulated run byte for byte.
#[test]
fn a_second_live_publisher_for_an_agent_is_refused_and_changes_nothing() {
    let (sim, shimmed) = (tempdir(), tempdir());
    let (samples, poses) = simulated_agent2(sim.path());
    let run_id = format!("stranger-{}", std::process::id());
    let launcher = launch_external(shimmed.path(), &run_id, &SMALL);
    let mut shim = Shim::start(&run_id, &SMALL);
    let mut stranger = Ipc::new(&run_id, 4, "stranger").unwrap();
    let mut refused = None;
    while let Some((t, _)) = shim.request() {
        let answer = recorded_answer(t, &samples, &poses);
        if t == 3 {
            // The shim's ports exist (it answered tick 0): a second publisher now.
            let Err(e) = stranger.sample_publisher(2) else {
                panic!("a second publisher was accepted")
            };
            let pid = shim.child.id();
            assert!(
                e.to_string()
                    .contains(&format!("already has its one publisher, alive (pid {pid})")),
                "{e:#}"
            );
            assert!(stranger.truth_publisher(2).is_err());
            refused = Some(e);
        }
        shim.answer(&answer);
    }
    assert!(refused.is_some(), "the shim never asked for tick 3");
    assert!(shim.child.wait().unwrap().success());
    drop(stranger);
    let out = launcher.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        read(&shimmed.path().join("trace.csv")),
        read(&sim.path().join("trace.csv"))
    );
    let sum = summary(shimmed.path());
    assert!(
        sum["swarm"]["rejected_samples"]
            .as_object()
            .unwrap()
            .values()
            .all(|v| v == 0)
    );
    assert!(iceoryx2_files(&run_id).is_empty());
}

/// After STOP the launcher waits for an external agent to release its ports before it
/// removes the run's files (so the agent's exit finds its files in place), and exits
/// once it has.
#[test]
fn stop_waits_for_an_external_agent_to_release_its_ports() {
    let (sim, d) = (tempdir(), tempdir());
    let (samples, poses) = simulated_agent2(sim.path());
    let run_id = format!("grace-{}", std::process::id());
    let mut launcher = launch_external(d.path(), &run_id, &SMALL);
    let ports = be_agent2(&run_id, &samples, &poses, |_, _, _, _| {});
    // STOP seen; the ports stay open 300 ms longer (within the launcher's 1 s grace).
    std::thread::sleep(std::time::Duration::from_millis(300));
    assert!(
        launcher.try_wait().unwrap().is_none(),
        "the launcher left while an external node was alive"
    );
    assert!(!iceoryx2_files(&run_id).is_empty(), "the run's files went first");
    drop(ports);
    let out = launcher.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(!stderr(&out).contains("still hold ports"), "{}", stderr(&out));
    assert_eq!(
        read(&d.path().join("trace.csv")),
        read(&sim.path().join("trace.csv"))
    );
    assert!(iceoryx2_files(&run_id).is_empty());
}

#[test]
fn a_restarted_shim_rejoins_and_its_missed_ticks_count_as_missing() {
    let d = tempdir();
    let run_id = format!("rejoin-{}", std::process::id());
    let ticks = 1500u32;
    let t = ticks.to_string();
    let args = ["--particles", "200", "--ticks", &t, "--sample-timeout-ms", "200"];
    let launcher = launch_external(d.path(), &run_id, &args);
    // Answers with the commanded angle and a fixed SNR; no true pose.
    let answer = |t: u32, u: Option<f64>| match u {
        None => format!("{{\"tick\":{t}}}"),
        Some(u) => format!("{{\"tick\":{t},\"bank_rad\":{u},\"snr\":1.5}}"),
    };
    let mut first = Shim::start(&run_id, &args);
    loop {
        let (t, u) = first.request().expect("the first shim asks up to tick 8");
        if t == 8 {
            break;
        }
        first.answer(&answer(t, u));
    }
    // The driver dies with tick 8 unanswered.
    first.child.kill().unwrap();
    first.child.wait().unwrap();
    let mut second = Shim::start(&run_id, &args);
    let mut asked = Vec::new();
    while let Some((t, u)) = second.request() {
        asked.push(t);
        second.answer(&answer(t, u));
    }
    let shim_log = {
        let mut e = String::new();
        std::io::Read::read_to_string(&mut second.child.stderr.take().unwrap(), &mut e).unwrap();
        e
    };
    assert!(second.child.wait().unwrap().success(), "{shim_log}");
    let out = launcher.wait_with_output().unwrap();
    let err = stderr(&out);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("joined the running swarm"), "{err}");
    assert!(
        shim_log.contains("joining the running swarm at tick"),
        "{shim_log}"
    );
    // The second shim was asked for the ticks from its joining on, once each, in order.
    assert!(
        asked[0] > 8 && asked.windows(2).all(|w| w[1] == w[0] + 1),
        "{asked:?}"
    );
    assert_eq!(*asked.last().unwrap(), ticks);

    let sum = summary(d.path());
    let m = &sum["swarm"]["missing_samples"][2];
    let ranges = m["ranges"].as_array().unwrap();
    assert_eq!(ranges.len(), 1, "{m}");
    let (from, to) = (ranges[0][0].as_u64().unwrap(), ranges[0][1].as_u64().unwrap());
    assert_eq!(from, 8);
    // Back from the tick it joined at or later (while nobody waited for it the swarm ran
    // ahead, so its first answers may be late), and well before the end.
    assert!(
        to + 1 >= asked[0] as u64 && to < ticks as u64 / 2,
        "{m}, joined at {}",
        asked[0]
    );
    assert_eq!(m["count"].as_u64().unwrap(), to - from + 1);
    assert!(sum["swarm"]["lost_agents"].as_array().unwrap().is_empty());
    let log = read(&d.path().join("logs/estimator.log"));
    assert!(log.contains("agent 2 is back"), "{log}");
    swarmloc_ok(&["replay", &s(d.path())]);
    assert!(iceoryx2_files(&run_id).is_empty());
}

/// The private resident memory (heap and stacks: `RssAnon`, kB) of a live process,
/// from /proc. The shared-memory pages of the run's services count in `VmRSS` as they
/// are first touched, which a busy machine drives deeper into the buffers; that is
/// bounded by the services' sizes and is not what a leak grows.
fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("RssAnon:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// The short soak: every process's private memory is flat after warm-up. Between
/// 25 % and 95 % of a 20 000-tick run no process grows by more than 96 kB of `RssAnon`:
/// anything kept per tick, even 16 bytes, exceeds it (a planted leak in the estimator
/// grew by 220 kB), while what the runtime bounds stays below it (0 kB for the
/// roles, 4-36 kB for the launcher in a loaded parallel test run). `scripts/soak.sh`
/// is the long version (BENCHMARKS.md, "Soak").
#[test]
fn a_short_soak_keeps_every_processs_memory_flat() {
    let d = tempdir();
    let ticks = 20_000usize;
    let t = ticks.to_string();
    let mut child = spawn_launch(&["--particles", "200", "--ticks", &t], d.path());
    let launcher = child.id();
    let rss_all = |d: &Path| -> Vec<(u32, u64)> {
        std::iter::once(launcher)
            .chain(child_pids(d))
            .map(|p| (p, rss_kb(p).expect("every process of the swarm is alive mid-run")))
            .collect()
    };
    wait_for_rows(d.path(), ticks / 4, &mut child);
    let warm = rss_all(d.path());
    wait_for_rows(d.path(), ticks * 9 / 10, &mut child);
    let late = rss_all(d.path());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let growth: Vec<u64> = warm
        .iter()
        .zip(&late)
        .map(|((_, a), (_, b))| b.saturating_sub(*a))
        .collect();
    eprintln!("soak growth per process (kB): {growth:?}");
    for ((pid, a), (_, b)) in warm.iter().zip(&late) {
        assert!(
            b.saturating_sub(*a) <= 96,
            "process {pid} grew from {a} kB to {b} kB"
        );
    }
}

/// An external agent that only ever sends samples with the wrong protocol version or
/// another agent's index: each is rejected with a logged reason (once per reason), the
/// estimator stops waiting for it after one deadline, and the swarm finishes without
/// its measurements; the launch then fails, naming the agent that never sent one
/// valid sample (its trace and summary are written).
#[test]
fn a_shim_speaking_the_wrong_protocol_is_rejected_and_the_swarm_carries_on_without_it() {
    use swarmloc::runtime::lifecycle::Lifecycle;
    let d = tempdir();
    let run_id = format!("badshim-{}", std::process::id());
    let ticks = 40u32;
    let t = ticks.to_string();
    let args = ["--particles", "200", "--ticks", &t, "--sample-timeout-ms", "100"];
    let launcher = launch_external(d.path(), &run_id, &args);
    // The test is agent 2: the ports of an agent, but every sample is wrong.
    let mut ipc = Ipc::new(&run_id, 4, "agent-2").unwrap();
    let life = Lifecycle::new(&mut ipc).unwrap();
    let controls = ipc.control_subscriber(4).unwrap();
    let samples = ipc.sample_publisher(2).unwrap();
    let truths = ipc.truth_publisher(2).unwrap();
    let notifier = ipc.agents_notifier().unwrap();
    life.announce(wire::ready_id::AGENT_BASE + 2).unwrap();
    let (mut wrong_version, mut wrong_index) = (0u32, 0u32);
    let start = std::time::Instant::now();
    while !life.stopped() {
        life.poll().unwrap();
        while let Some(c) = controls.receive().unwrap() {
            let tick = c.payload().tick;
            let s = if tick % 2 == 0 {
                wrong_version += 1;
                AgentSample {
                    version: wire::PROTOCOL_VERSION + 1,
                    ..AgentSample::new(tick, 2, 0.0, 1.0, 0)
                }
            } else {
                wrong_index += 1;
                AgentSample::new(tick, 3, 0.0, 1.0, 0)
            };
            samples.send_copy(s).unwrap();
            notifier.notify().unwrap();
        }
        assert!(
            start.elapsed() < std::time::Duration::from_secs(60),
            "no STOP came"
        );
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    drop((samples, truths, notifier, controls, life, ipc));
    let out = launcher.wait_with_output().unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!(
            "external agent 2 never sent a valid sample in {ticks} ticks"
        )),
        "{err}"
    );
    assert_eq!(
        read(&d.path().join("trace.csv")).lines().count() as u32,
        ticks + 2
    );

    let sum = summary(d.path());
    let r = &sum["swarm"]["rejected_samples"];
    let (v, i) = (r["version"].as_u64().unwrap(), r["agent_index"].as_u64().unwrap());
    assert!(
        v >= 1 && v <= u64::from(wrong_version),
        "{r}, sent {wrong_version}"
    );
    assert!(i >= 1 && i <= u64::from(wrong_index), "{r}, sent {wrong_index}");
    assert_eq!(
        sum["swarm"]["missing_samples"][2]["count"].as_u64(),
        Some(u64::from(ticks))
    );
    let log = read(&d.path().join("logs/estimator.log"));
    assert_eq!(log.matches("rejected a sample").count(), 2, "{log}");
    assert!(
        log.contains("(version)") && log.contains("(agent_index)"),
        "{log}"
    );
    assert_eq!(log.matches("no sample from agent 2").count(), 1, "{log}");
    assert!(iceoryx2_files(&run_id).is_empty());
}

/// Agent 2's process sends the ready events of the estimator, the planner and agent 1
/// mid-run: none of them holds those roles' ports, so none is believed; each is one
/// warning line, and nothing else changes.
#[test]
fn ready_events_from_the_wrong_process_are_ignored_with_one_warning_each() {
    let mut run = Agent2Run::start("wrongready");
    let ports = be_agent2(&run.run_id, &run.samples, &run.poses, |t, when, _, life| {
        if t == 5 && when == When::After {
            for id in [0, 1, wire::ready_id::AGENT_BASE + 1] {
                life.announce(id).unwrap();
            }
        }
    });
    drop(ports);
    let err = run.assert_unchanged();
    assert!(!err.contains("joined the running swarm"), "{err}");
    let ignored: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("ignored a ready event"))
        .collect();
    assert_eq!(ignored.len(), 3, "{err}");
    for who in ["the estimator (id 0)", "the planner (id 1)", "agent-1 (id 3)"] {
        assert!(ignored.iter().any(|l| l.contains(who)), "{who}: {err}");
    }
}

/// A stranger takes agent 2's sample slot before the real agent and sends agent 2's
/// ready event: it is not believed (the stranger holds none of agent 2's other ports),
/// the real agent is refused the slot, naming the stranger, and the launch fails at
/// its join timeout naming agent 2 and the stranger; the swarm never starts, and the
/// launch leaves nothing behind.
#[test]
fn a_stranger_holding_an_agents_slot_fails_the_launch_naming_the_agent_and_the_holder() {
    let d = tempdir();
    let out_dir = d.path().join("run");
    let run_id = format!("slot-{}", std::process::id());
    let mut args = SMALL.to_vec();
    args.extend(["--join-timeout-s", "3"]);
    let launcher = launch_external(&out_dir, &run_id, &args);
    let mut stranger = Ipc::new(&run_id, 4, "stranger").unwrap();
    let slot = stranger.sample_publisher(2).unwrap();
    // Its ready event; the notifier goes (the real agent needs one of the n + 2).
    let ready = stranger.ready_notifier().unwrap();
    ready
        .notify_with_custom_event_id(iceoryx2::prelude::EventId::new(wire::ready_id::AGENT_BASE + 2))
        .unwrap();
    drop(ready);
    let real = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(["agent", "--id", "2", "--shim", "stdio", "--run-id", &run_id])
        .args(SMALL)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let me = std::process::id();
    assert!(!real.status.success());
    assert!(
        stderr(&real).contains(&format!("already has its one publisher, alive (pid {me})")),
        "{}",
        stderr(&real)
    );
    let out = launcher.wait_with_output().unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("ignored a ready event for external agent 2 (id 4)"),
        "{err}"
    );
    let error = err.lines().find(|l| l.starts_with("swarmloc: error")).unwrap();
    assert!(error.contains("missing: external agent 2"), "{error}");
    assert!(
        error.contains(&format!(
            "its sample slot is held by pid {me} (node \"stranger\")"
        )),
        "{error}"
    );
    assert!(!err.contains("joined the running swarm"), "{err}");
    assert!(!out_dir.exists(), "the launch left its output directory behind");
    drop((slot, stranger));
    assert!(iceoryx2_files(&run_id).is_empty());
}

/// Resumes a stopped process when dropped (a failing test must not leave it stopped).
struct Resume(u32);

impl Drop for Resume {
    fn drop(&mut self) {
        let _ = Command::new("kill").args(["-CONT", &self.0.to_string()]).status();
    }
}

/// The flood: right after tick 10 closed, before control 11 exists (the planner is
/// held with SIGSTOP, so it cannot be published), agent 2 sends three samples for tick
/// 11. Tick 11 is not open until its control is: each is a future tick, and the real
/// sample of tick 11, after the control, is the one the filter uses. The trace equals
/// the all-simulated run byte for byte.
#[test]
fn samples_sent_before_their_ticks_control_are_future_ticks_and_change_nothing() {
    let (sim, d) = (tempdir(), tempdir());
    let (samples, poses) = simulated_agent2(sim.path());
    let run_id = format!("flood-{}", std::process::id());
    let launcher = launch_external(d.path(), &run_id, &SMALL);
    let mut held: Option<Resume> = None;
    let wait_for = |what: &str, ok: &dyn Fn() -> bool| {
        let start = std::time::Instant::now();
        // A guard against a hang (the old gate never logs the rejection), not a timing
        // assertion: the trace comparison below is the verdict.
        while !ok() && start.elapsed() < std::time::Duration::from_secs(10) {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        if !ok() {
            eprintln!("gave up waiting for {what}");
        }
    };
    let ports = be_agent2(&run_id, &samples, &poses, |t, when, send, _| match (t, when) {
        (10, When::Before) => {
            let pids = read(&d.path().join("logs/pids.txt"));
            let planner = pids
                .lines()
                .find(|l| l.ends_with(" planner"))
                .and_then(|l| l.split(' ').next())
                .unwrap()
                .parse()
                .unwrap();
            crate::launch::signal(planner, "-STOP");
            held = Some(Resume(planner));
        }
        (10, When::After) => {
            // Header and ticks 0..=10: tick 10 closed.
            wait_for("the row of tick 10", &|| {
                std::fs::read_to_string(d.path().join("trace.csv")).is_ok_and(|t| t.lines().count() >= 12)
            });
            for snr in [1.0, 2.0, 3.0] {
                send(AgentSample::new(11, 2, 0.0, snr, 0));
            }
            wait_for("the estimator's rejection", &|| {
                std::fs::read_to_string(d.path().join("logs/estimator.log"))
                    .is_ok_and(|l| l.contains("(future_tick): tick 11"))
            });
            held = None;
        }
        _ => {}
    });
    drop(held);
    drop(ports);
    let out = launcher.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_same_trace_and_replays(d.path(), sim.path());
    let sum = summary(d.path());
    let rejected = &sum["swarm"]["rejected_samples"];
    assert_eq!(rejected["future_tick"], 3, "{rejected}");
    assert_eq!(rejected["duplicate"], 0, "{rejected}");
    assert_eq!(sum["swarm"]["missing_samples"][2]["count"], 0);
    assert!(iceoryx2_files(&run_id).is_empty());
}

/// Issue 26 (noticed): a driver slower than the swarm that misses one deadline. Under
/// `--pace asap` the swarm stops waiting for it and closes ticks faster than it can
/// fly the ones it missed (it flies each, without samples, to rejoin at the current
/// tick), so it never rejoins: asap assumes its agents keep up, and a dead agent must
/// cost one deadline (docs/wire.md, "The sample deadline"). Under `--pace realtime`,
/// the pace for a vehicle that can fall behind, the same driver catches up and
/// rejoins: its missing samples stop long before the run's end.
#[test]
fn a_slow_driver_that_missed_a_deadline_rejoins_under_realtime_pace() {
    let d = tempdir();
    let run_id = format!("slowdrv-{}", std::process::id());
    let args = [
        "--particles",
        "100",
        "--ticks",
        "150",
        "--seed",
        "4",
        "--pace",
        "realtime",
        "--time-scale",
        "25",
    ];
    let launcher = launch_external(d.path(), &run_id, &args);
    let mut shim = Shim::start(&run_id, &args);
    while let Some((t, u)) = shim.request() {
        // 10 ms a tick (of 40), and one stall of 200 ms at tick 5.
        std::thread::sleep(std::time::Duration::from_millis(if t == 5 { 200 } else { 10 }));
        shim.answer(&match u {
            None => format!("{{\"tick\":{t}}}"),
            Some(u) => format!("{{\"tick\":{t},\"bank_rad\":{u},\"snr\":1.5}}"),
        });
    }
    let _ = wait_at_most(shim.child, std::time::Duration::from_secs(60), "the shim");
    let out = wait_at_most(launcher, std::time::Duration::from_secs(120), "the launcher");
    assert!(out.status.success(), "{}", stderr(&out));
    let sum = summary(d.path());
    let m = &sum["swarm"]["missing_samples"][2];
    let ranges = m["ranges"].as_array().unwrap();
    assert!(
        ranges.first().is_some_and(|r| r[0].as_u64().unwrap() <= 6),
        "the stall misses tick 5 or 6: {m}"
    );
    // Back well before the end: most ticks have its sample.
    assert!(m["count"].as_u64().unwrap() < 75, "it never caught up: {m}");
    let log = read(&d.path().join("logs/estimator.log"));
    assert!(log.contains("agent 2 is back"), "{log}");
    assert!(iceoryx2_files(&run_id).is_empty());
}
