//! The launcher's processes: it starts the roles from its own executable, holds the
//! barrier until every member of the swarm (started or external) has said it is ready,
//! starts the ticks, notices who exits while the swarm runs (a lost agent carries on
//! without it, any other role fails the run), and at the end stops everyone.

use crate::output;
use crate::runtime::ipc::IxContext;
use crate::runtime::launch::external;
use crate::runtime::lifecycle::{WAKE_PERIOD, Woke, drain, wait};
use crate::runtime::options::RoleArgs;
use crate::summary::LostAgent;
use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use swarmloc_common::wire;

/// How the swarm's run ended.
pub enum Outcome {
    Complete,
    Interrupted,
    Failed(anyhow::Error),
}

/// How each started process ended: `None` when it had to be killed.
pub type Statuses = Vec<(String, Option<ExitStatus>)>;

/// A started process of the swarm.
struct Proc {
    role: String,
    /// The agent index of an agent process.
    agent: Option<usize>,
    child: Child,
    status: Option<ExitStatus>,
}

impl Proc {
    fn poll(&mut self) -> Result<Option<ExitStatus>> {
        if self.status.is_none() {
            self.status = self
                .child
                .try_wait()
                .with_context(|| format!("failed to poll {}", self.role))?;
        }
        Ok(self.status)
    }
}

/// What the recording part of the loop says after each wake-up.
pub struct Progress {
    /// Every row is written: the run is complete.
    pub done: bool,
    /// The next tick whose row is to be written.
    pub next_tick: u32,
}

/// The members of a swarm and its started processes.
pub struct Supervisor {
    /// The ready ids the barrier waits for, with how to name each one that is missing.
    members: Vec<(usize, String)>,
    procs: Vec<Proc>,
    logs: PathBuf,
    join_timeout_s: f64,
    /// Agent processes that exited while the swarm ran.
    pub lost: Vec<LostAgent>,
}

/// Whether the process named `role` is one of the `lost` agents (its exit status is
/// reported as a loss, not as a failure of the run).
pub fn is_lost(lost: &[LostAgent], role: &str) -> bool {
    lost.iter().any(|l| role == format!("agent-{}", l.agent))
}

/// The last lines of a log, for error messages.
fn log_tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(5)..].join("\n    ")
}

impl Supervisor {
    /// The swarm of `n_v` agents, of which `external` are spoken for by processes the
    /// launcher does not start.
    pub fn new(run_id: &str, n_v: usize, external: &[usize], logs: &Path, join_timeout_s: f64) -> Self {
        let mut members: Vec<(usize, String)> = vec![
            (wire::ready_id::ESTIMATOR, "estimator".into()),
            (wire::ready_id::PLANNER, "planner".into()),
        ];
        for i in 0..n_v {
            let name = if external.contains(&i) {
                external::waited_for(run_id, i)
            } else {
                format!("agent-{i}")
            };
            members.push((wire::ready_id::AGENT_BASE + i, name));
        }
        Self {
            members,
            procs: Vec::with_capacity(n_v + 2),
            logs: logs.to_path_buf(),
            join_timeout_s,
            lost: Vec::new(),
        }
    }

    /// Starts the estimator, the planner and every agent that is not external, each
    /// with its log under `logs/`, and writes `logs/pids.txt`.
    pub fn spawn_all(&mut self, role: &RoleArgs, n_v: usize, external: &[usize]) -> Result<()> {
        let exe = std::env::current_exe().context("failed to find this executable")?;
        let mut common = vec!["--run-id".to_string(), role.run_id.clone()];
        common.extend(role.swarm.to_args());
        common.extend(role.scenario.to_args());
        if let Some(cpu) = role.cpu {
            common.extend(["--cpu".into(), cpu.to_string()]);
        }
        if let Some(d) = &role.latency_dir {
            common.extend(["--latency-dir".into(), d.display().to_string()]);
        }
        let mut list: Vec<(String, Option<usize>, Vec<String>)> = vec![
            ("estimator".into(), None, vec!["estimator".into()]),
            ("planner".into(), None, vec!["planner".into()]),
        ];
        for i in (0..n_v).filter(|i| !external.contains(i)) {
            list.push((
                format!("agent-{i}"),
                Some(i),
                vec!["agent".into(), "--id".into(), i.to_string()],
            ));
        }
        let mut pids = String::new();
        for (name, agent, mut argv) in list {
            argv.extend(common.iter().cloned());
            let log_path = self.logs.join(format!("{name}.log"));
            let log = std::fs::File::create(&log_path)
                .with_context(|| format!("failed to create {}", log_path.display()))?;
            let child = Command::new(&exe)
                .args(&argv)
                .stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log)
                .spawn()
                .with_context(|| format!("failed to start the {name} process"))?;
            pids.push_str(&format!("{} {name}\n", child.id()));
            self.procs.push(Proc {
                role: name,
                agent,
                child,
                status: None,
            });
        }
        output::write_file(&self.logs, "pids.txt", &pids)?;
        Ok(())
    }

    /// The barrier, the start and the loop until the run is complete: after every
    /// wake-up `record` is called with the agents whose process just exited, and says
    /// how far the record is.
    pub fn drive(
        &mut self,
        waitset: &WaitSet<ipc::Service>,
        lifecycle: &Notifier<ipc::Service>,
        ready: &Listener<ipc::Service>,
        mut record: impl FnMut(&[usize]) -> Result<Progress>,
    ) -> Outcome {
        let r = (|| -> Result<Outcome> {
            let mut joined = vec![false; self.members.len()];
            let join_deadline = Instant::now() + Duration::from_secs_f64(self.join_timeout_s);
            let mut started = false;
            loop {
                if wait(waitset, WAKE_PERIOD, false)? == Woke::Terminate {
                    return Ok(Outcome::Interrupted);
                }
                for p in self.procs.iter_mut() {
                    let known = p.status.is_some();
                    let Some(s) = p.poll()? else { continue };
                    if known {
                        continue;
                    }
                    // Ctrl-C in a terminal reaches the whole process group: a child
                    // may exit on it before this process sees its own signal.
                    if wait(waitset, Duration::ZERO, false)? == Woke::Terminate {
                        return Ok(Outcome::Interrupted);
                    }
                    if let (Some(i), true) = (p.agent, started) {
                        // A lost UAV: the estimator stops waiting for it after one
                        // sample deadline, and the swarm carries on.
                        let after = record(&[i])?.next_tick.saturating_sub(1);
                        eprintln!(
                            "swarmloc launch: lost agent {i}: its process exited after tick {after} ({s}); \
                             the swarm carries on without it"
                        );
                        self.lost.push(LostAgent {
                            agent: i,
                            exit: s.to_string(),
                            noticed_after_tick: after,
                        });
                        continue;
                    }
                    let tail = log_tail(&self.logs.join(format!("{}.log", p.role)));
                    let tail = if tail.is_empty() {
                        String::new()
                    } else {
                        format!(":\n    {tail}")
                    };
                    return Err(anyhow!("the {} process exited early ({s}){tail}", p.role));
                }
                let ids = drain(ready)?;
                if started {
                    // A restarted external agent announces itself again.
                    for id in ids {
                        if let Some(m) = self.members.iter().find(|m| m.0 == id) {
                            eprintln!("swarmloc launch: {} joined the running swarm", m.1);
                        }
                    }
                } else {
                    for id in ids {
                        if let Some(k) = self.members.iter().position(|m| m.0 == id) {
                            joined[k] = true;
                        }
                    }
                    if joined.iter().all(|&j| j) {
                        lifecycle
                            .notify_with_custom_event_id(EventId::new(wire::lifecycle::START))
                            .ix("failed to start the swarm")?;
                        started = true;
                    } else if Instant::now() >= join_deadline {
                        let missing: Vec<&str> = self
                            .members
                            .iter()
                            .zip(&joined)
                            .filter(|(_, j)| !**j)
                            .map(|(m, _)| m.1.as_str())
                            .collect();
                        bail!(
                            "not every process joined within {} s; missing: {}",
                            self.join_timeout_s,
                            missing.join(", ")
                        );
                    }
                    continue;
                }
                if record(&[])?.done {
                    return Ok(Outcome::Complete);
                }
            }
        })();
        r.unwrap_or_else(Outcome::Failed)
    }

    /// Stop: tells everyone, gives them a moment, then kills whoever is left.
    pub fn stop(self, lifecycle: &Notifier<ipc::Service>) -> Result<(Statuses, Vec<LostAgent>)> {
        let mut procs = self.procs;
        let _ = lifecycle.notify_with_custom_event_id(EventId::new(wire::lifecycle::STOP));
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let mut all = true;
            for p in procs.iter_mut() {
                all &= p.poll()?.is_some();
            }
            if all || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let mut statuses = Vec::new();
        for mut p in procs {
            if p.poll()?.is_none() {
                let _ = p.child.kill();
                let _ = p.child.wait();
                statuses.push((p.role, None));
            } else {
                statuses.push((p.role, p.status));
            }
        }
        Ok((statuses, self.lost))
    }
}
