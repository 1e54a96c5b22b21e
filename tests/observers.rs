//! Room for observers: a run's services leave [`OBSERVERS`] node and port slots beyond
//! its processes, so probes (the iceoryx2 command-line tool, a script that opens a
//! service) lock no agent out; `swarmloc monitor` watches a run read-only; and a join
//! refused on a full service says which limit and who holds it.

use crate::faults::be_agent2;
use crate::launch::iceoryx2_files;
use crate::util::*;
use iceoryx2::prelude::*;
use std::io::BufRead;
use std::process::{Command, Stdio};
use swarmloc::runtime::ipc::{Ipc, OBSERVERS};
use swarmloc_common::wire::{self, names};

/// An observer as a probe is one: a node of its own that opens `control` (and, with
/// `lifecycle`, that service too) asking for no sizes, with a subscriber (and a
/// listener).
fn probe(run_id: &str, k: usize, lifecycle: bool) -> Result<Box<dyn std::any::Any>, String> {
    let node = observer_node(run_id, &format!("probe-{k}"))?;
    let life = if lifecycle {
        let life = node
            .service_builder(&ServiceName::new(&names::lifecycle(run_id)).unwrap())
            .event()
            .open()
            .map_err(|e| format!("{e:?}"))?;
        let listener = life.listener_builder().create().map_err(|e| format!("{e:?}"))?;
        Some((listener, life))
    } else {
        None
    };
    let control = node
        .service_builder(&ServiceName::new(&names::control(run_id)).unwrap())
        .publish_subscribe::<wire::Control>()
        .open()
        .map_err(|e| format!("{e:?}"))?;
    let sub = control
        .subscriber_builder()
        .buffer_size(4)
        .create()
        .map_err(|e| format!("{e:?}"))?;
    Ok(Box::new((sub, control, life, node)))
}

/// Eight probes hold `lifecycle` and `control` before agent 2 joins: it joins all the
/// same and the trace equals the all-simulated run byte for byte.
#[test]
fn eight_observers_on_the_runs_services_lock_no_agent_out() {
    let mut run = Agent2Run::start("probes");
    let probes: Vec<_> = (0..OBSERVERS)
        .map(|k| probe(&run.run_id, k, true).unwrap_or_else(|e| panic!("probe {k}: {e}")))
        .collect();
    let ports = be_agent2(&run.run_id, &run.samples, &run.poses, |_, _, _, _| {});
    drop(probes);
    drop(ports);
    run.assert_unchanged();
}

/// Eight probes each hold a notifier of `ready` before agent 2 joins, and one sends
/// agent 2's ready: the launcher ignores it (no ports of agent 2 are the probe's),
/// agent 2 joins all the same and the trace equals the all-simulated run byte for byte.
#[test]
fn eight_ready_notifiers_of_other_processes_lock_no_agent_out() {
    let mut run = Agent2Run::start("readies");
    let probes: Vec<_> = (0..OBSERVERS)
        .map(|k| {
            let node = observer_node(&run.run_id, &format!("notifier-{k}")).unwrap();
            let ready = node
                .service_builder(&ServiceName::new(&names::ready(&run.run_id)).unwrap())
                .event()
                .open()
                .unwrap_or_else(|e| panic!("probe {k} opens ready: {e:?}"));
            let n = ready
                .notifier_builder()
                .create()
                .unwrap_or_else(|e| panic!("probe {k}'s notifier: {e:?}"));
            (n, ready, node)
        })
        .collect();
    probes[0]
        .0
        .notify_with_custom_event_id(EventId::new(wire::ready_id::AGENT_BASE + 2))
        .unwrap();
    let ports = be_agent2(&run.run_id, &run.samples, &run.poses, |_, _, _, _| {});
    drop(probes);
    drop(ports);
    run.assert_unchanged();
}

/// Probes fill `control` until it refuses one (whichever of the run's processes they
/// lock out); agent 2 then cannot join, and its error names the limit (max_nodes, 15
/// for 4 agents) and the processes holding the slots.
#[test]
fn a_join_refused_on_a_full_service_names_the_limit_and_its_holders() {
    let d = tempdir();
    let run_id = format!("full-{}", std::process::id());
    let mut args = SMALL.to_vec();
    // Long enough for the probes on a loaded machine: a launcher that gave up first
    // removes the run, and agent 2 would then make a new, empty service.
    args.extend(["--join-timeout-s", "10"]);
    let launcher = launch_external(d.path(), &run_id, &args);
    let mut probes = Vec::new();
    let refused = loop {
        match probe(&run_id, probes.len(), false) {
            Ok(p) => probes.push(p),
            Err(e) => break e,
        }
        assert!(probes.len() <= 15, "control took more than its 15 nodes");
    };
    assert!(
        refused.contains("Exceeds"),
        "probe {} refused on no limit: {refused}",
        probes.len()
    );
    assert!(probes.len() >= OBSERVERS, "{} probes", probes.len());
    let mut agent = Ipc::new(&run_id, 4, "agent-2").unwrap();
    let Err(e) = agent.control_subscriber(4) else {
        panic!("agent 2 joined a full service")
    };
    let e = format!("{e:#}");
    assert!(
        e.contains(&format!("failed to open the service {}", names::control(&run_id))),
        "{e}"
    );
    assert!(
        e.contains("its limit of 15 nodes (max_nodes: the run's processes and 8 observers) is reached"),
        "{e}"
    );
    assert!(
        e.contains(&format!("pid {} (node \"probe-0\")", std::process::id())),
        "{e}"
    );
    assert!(e.contains("(node \"launcher\")"), "{e}");
    drop(agent);
    drop(probes);
    let out = launcher.wait_with_output().unwrap();
    assert!(!out.status.success());
    assert!(iceoryx2_files(&run_id).is_empty());
}

/// `swarmloc monitor` watches a run from before agent 2 joins to its end: it prints
/// the ticks as they close, takes no slot an agent needs (agent 2 joins after it) and
/// changes nothing (the trace equals the all-simulated run byte for byte); it ends
/// with the run.
#[test]
fn the_monitor_watches_a_run_live_and_takes_no_agents_slot() {
    let mut run = Agent2Run::start("monitor");
    let run_id = run.run_id.clone();
    let mut monitor = Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(["monitor", &run_id, "--interval-ms", "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(monitor.stdout.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    assert!(first.contains(&format!("watching run {run_id}")), "{first}");
    let reader = std::thread::spawn(move || lines.map(Result::unwrap).collect::<Vec<String>>());
    let ports = be_agent2(&run_id, &run.samples, &run.poses, |_, _, _, _| {});
    drop(ports);
    let err = run.assert_unchanged();
    assert!(!err.contains("still hold ports"), "{err}");
    // The monitor ends with the run (a guard against a hang, not a timing assertion).
    let start = std::time::Instant::now();
    while monitor.try_wait().unwrap().is_none() {
        if start.elapsed() > std::time::Duration::from_secs(30) {
            let _ = monitor.kill();
            panic!("the monitor outlived the run");
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    assert!(monitor.wait().unwrap().success());
    let printed = reader.join().unwrap();
    let ticks: Vec<u32> = printed
        .iter()
        .filter_map(|l| l.strip_prefix("tick ")?.split(':').next()?.parse().ok())
        .collect();
    assert!(!ticks.is_empty(), "{printed:?}");
    assert!(ticks.windows(2).all(|w| w[0] < w[1]), "{printed:?}");
    assert!(
        printed.last().unwrap().contains(&format!("run {run_id} ended")),
        "{printed:?}"
    );
}

/// An observer of `estimate` that stops reading (a suspended monitor, a probe that only
/// subscribes) fills its queue of one at once: the estimator waits only for the
/// recorder, so this observer loses estimates and the run is unchanged.
#[test]
fn an_observer_that_stops_reading_estimates_stalls_nothing() {
    let mut run = Agent2Run::start("stalled");
    let run_id = run.run_id.clone();
    let node = observer_node(&run_id, "stalled-observer").unwrap();
    let estimate = node
        .service_builder(&ServiceName::new(&names::estimate(&run_id)).unwrap())
        .publish_subscribe::<wire::EstimateSummary>()
        .enable_safe_overflow(false)
        .open()
        .unwrap();
    let unread = estimate.subscriber_builder().buffer_size(1).create().unwrap();
    // The launcher's deadline (`launch_external`'s join timeout and the asap pace's
    // timeout) ends a stalled run; the test then fails on its status.
    let ports = be_agent2(&run_id, &run.samples, &run.poses, |_, _, _, _| {});
    drop(ports);
    // The observer stays until the launcher ended; the run's files are checked after.
    let launcher = run.launcher.take().unwrap();
    let out = wait_at_most(launcher, std::time::Duration::from_secs(120), "the launcher");
    assert!(out.status.success(), "{}", stderr(&out));
    drop((unread, estimate, node));
    assert_eq!(
        read(&run.dir.path().join("trace.csv")),
        read(&run.sim.path().join("trace.csv"))
    );
    assert!(iceoryx2_files(&run_id).is_empty());
}
