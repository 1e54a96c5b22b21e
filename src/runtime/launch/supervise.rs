//! The launcher's processes: it starts the roles from its own executable, holds the
//! barrier until every member of the swarm (started or external) has said it is ready,
//! starts the ticks, notices who exits while the swarm runs (a lost agent carries on
//! without it, any other role fails the run), and at the end stops everyone.

use crate::runtime::ipc::IxContext;
use crate::runtime::latency::mono_ns;
use crate::runtime::launch::external;
use crate::runtime::lifecycle::{WAKE_PERIOD, Woke, drain, wait};
use crate::runtime::options::{ResumeArgs, RoleArgs};
use crate::summary::{LostAgent, Restart};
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
    /// The estimator's rejection counts as of the last row.
    pub rejected: [u32; wire::REJECTION_KINDS],
}

/// Whether a crashed estimator or planner is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RestartPolicy {
    /// A crashed estimator or planner fails the run.
    Never,
    /// A crashed estimator or planner is started again: the estimator rebuilds its
    /// exact state from the input log, the planner picks up the newest belief.
    OnFailure,
}

/// How crashed roles are restarted.
#[derive(Debug, Clone, Copy)]
pub struct Restarts {
    pub policy: RestartPolicy,
    /// Restarts of one role before it is given up.
    pub max: u32,
    /// The first back-off; it doubles for each restart that made no progress.
    pub backoff: Duration,
    /// When the run started (CLOCK_MONOTONIC ns), for a restarted estimator's
    /// realtime clock; set at START.
    pub start_ns: Option<u64>,
}

/// A restarted role that has not yet caught up.
struct Recovering {
    role: String,
    ready_id: usize,
    /// Whether its ready event came (then START and the resend request went out).
    joined: bool,
    noticed: Instant,
    /// The next tick to be written when it died: recovered once it is passed.
    next_tick: u32,
    /// Index into the restart list.
    entry: usize,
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
    restarts: Restarts,
    /// Every restart, in order.
    pub restarted: Vec<Restart>,
    recovering: Vec<Recovering>,
    /// How to start each role again: its argv (after the executable).
    argv: Vec<(String, Vec<String>)>,
    /// The run directory (the restarted estimator reads its input log).
    out: PathBuf,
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
    pub fn new(
        run_id: &str,
        n_v: usize,
        external: &[usize],
        out: &Path,
        join_timeout_s: f64,
        restarts: Restarts,
    ) -> Self {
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
            logs: out.join("logs"),
            join_timeout_s,
            lost: Vec::new(),
            restarts,
            restarted: Vec::new(),
            recovering: Vec::new(),
            argv: Vec::new(),
            out: out.to_path_buf(),
        }
    }

    /// Names the member with `ready_id` as `name` when the barrier reports it missing.
    pub fn name_member(&mut self, ready_id: usize, name: String) {
        if let Some(m) = self.members.iter_mut().find(|m| m.0 == ready_id) {
            m.1 = name;
        }
    }

    /// Starts the estimator, the planner and every agent that is not external, each
    /// with its log under `logs/`, and lists them in `logs/pids.txt`.
    pub fn spawn_all(&mut self, role: &RoleArgs, n_v: usize, external: &[usize]) -> Result<()> {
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
        for (name, agent, mut argv) in list {
            argv.extend(common.iter().cloned());
            let child = self.spawn(&name, &argv, false)?;
            self.argv.push((name.clone(), argv));
            self.procs.push(Proc {
                role: name,
                agent,
                child,
                status: None,
            });
        }
        Ok(())
    }

    /// Starts `role` with `argv`, its output into `logs/<role>.log` (appended to when
    /// `again`), and lists it in `logs/pids.txt`.
    fn spawn(&self, role: &str, argv: &[String], again: bool) -> Result<Child> {
        let exe = std::env::current_exe().context("failed to find this executable")?;
        let log_path = self.logs.join(format!("{role}.log"));
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(again)
            .write(true)
            .truncate(!again)
            .open(&log_path)
            .with_context(|| format!("failed to create {}", log_path.display()))?;
        let child = Command::new(&exe)
            .args(argv)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("failed to start the {role} process"))?;
        let pids = self.logs.join("pids.txt");
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&pids)
            .with_context(|| format!("failed to write {}", pids.display()))?;
        std::io::Write::write_all(&mut f, format!("{} {role}\n", child.id()).as_bytes())
            .with_context(|| format!("failed to write {}", pids.display()))?;
        Ok(child)
    }

    /// Starts crashed role `k` again, if the policy allows: the estimator with what it
    /// needs to rebuild its state. An error when the role is given up.
    fn restart(&mut self, k: usize, status: ExitStatus, progress: &Progress) -> Result<()> {
        let role = self.procs[k].role.clone();
        let count = self.restarted.iter().filter(|r| r.role == role).count() as u32;
        if self.restarts.policy == RestartPolicy::Never {
            bail!("the {role} process exited early ({status}); not restarted (`--restart never`)");
        }
        if count >= self.restarts.max {
            bail!(
                "the {role} process exited again ({status}) and was given up after {count} restarts \
                 (`--max-restarts`); trace.csv holds every tick up to {}",
                progress.next_tick.saturating_sub(1)
            );
        }
        // Back off only while restarts make no progress (a crash loop).
        let stalled = self
            .restarted
            .iter()
            .rev()
            .take_while(|r| r.role == role && r.recovery_ms.is_none())
            .count() as u32;
        std::thread::sleep(self.restarts.backoff * 2u32.saturating_pow(stalled.min(6)));
        let mut argv = self
            .argv
            .iter()
            .find(|(r, _)| *r == role)
            .map(|(_, a)| a.clone())
            .unwrap_or_default();
        if role == "estimator" {
            let resume = ResumeArgs {
                resume_from: Some(self.out.clone()),
                resume_rejected: progress.rejected.to_vec(),
                resume_start_ns: self.restarts.start_ns,
            };
            argv.extend(resume.to_args());
        }
        let ready_id = if role == "estimator" {
            wire::ready_id::ESTIMATOR
        } else {
            wire::ready_id::PLANNER
        };
        eprintln!(
            "swarmloc launch: the {role} process exited ({status}) after tick {}; restarting it ({} of at most {})",
            progress.next_tick.saturating_sub(1),
            count + 1,
            self.restarts.max
        );
        let child = self.spawn(&role, &argv, true)?;
        self.procs[k] = Proc {
            role: role.clone(),
            agent: None,
            child,
            status: None,
        };
        self.restarted.push(Restart {
            role: role.clone(),
            exit: status.to_string(),
            after_tick: progress.next_tick.saturating_sub(1),
            recovery_ms: None,
        });
        self.recovering.push(Recovering {
            role,
            ready_id,
            joined: false,
            noticed: Instant::now(),
            next_tick: progress.next_tick,
            entry: self.restarted.len() - 1,
        });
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
                for k in 0..self.procs.len() {
                    let p = &mut self.procs[k];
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
                    if p.agent.is_none() && started {
                        // The estimator or the planner: record what came (a dead
                        // estimator's last estimates are in), then start it again.
                        let progress = record(&[])?;
                        self.restart(k, s, &progress)?;
                        continue;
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
                            rejoined_after_tick: None,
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
                    for id in ids {
                        if let Some(r) = self.recovering.iter_mut().find(|r| r.ready_id == id && !r.joined) {
                            // A restarted role joined: START again (running processes
                            // ignore it), and what it needs to catch up.
                            r.joined = true;
                            let ask = if r.role == "estimator" {
                                wire::lifecycle::RESEND
                            } else {
                                wire::lifecycle::REPUBLISH
                            };
                            for id in [wire::lifecycle::START, ask] {
                                lifecycle
                                    .notify_with_custom_event_id(EventId::new(id))
                                    .ix("failed to notify a restart")?;
                            }
                        } else if let Some(m) = self.members.iter().find(|m| m.0 == id) {
                            // A restarted external agent announces itself again.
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
                        self.restarts.start_ns = Some(mono_ns());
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
                let progress = record(&[])?;
                // A restarted role has recovered once it joined and a row past the one
                // it died at is written (a row can come before it joins: the dead
                // planner's last control may still close a tick).
                let restarted = &mut self.restarted;
                self.recovering.retain(|r| {
                    if r.joined && progress.next_tick > r.next_tick {
                        restarted[r.entry].recovery_ms = Some(r.noticed.elapsed().as_secs_f64() * 1e3);
                        false
                    } else {
                        true
                    }
                });
                if progress.done {
                    return Ok(Outcome::Complete);
                }
            }
        })();
        r.unwrap_or_else(Outcome::Failed)
    }

    /// Stop: tells everyone, gives them a moment, then kills whoever is left.
    pub fn stop(
        self,
        lifecycle: &Notifier<ipc::Service>,
    ) -> Result<(Statuses, Vec<LostAgent>, Vec<Restart>)> {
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
        Ok((statuses, self.lost, self.restarted))
    }
}
