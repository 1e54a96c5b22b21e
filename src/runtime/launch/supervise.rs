//! The launcher's processes: it starts the roles from its own executable, holds the
//! barrier until every member of the swarm (started or external) has said it is ready,
//! starts the ticks, notices who exits while the swarm runs (a lost agent carries on
//! without it, any other role fails the run), and at the end stops everyone.

use crate::runtime::config::{Resume, RoleConfig};
use crate::runtime::ipc::{HeldServices, Ipc, IxContext, RolePort, pid_of};
use crate::runtime::latency::mono_ns;
use crate::runtime::launch::external;
use crate::runtime::launch::plan::{LaunchPlan, RestartPolicy, Restarts};
use crate::runtime::lifecycle::{RelayedReadies, WAKE_PERIOD, Woke, drain, wait};
use crate::runtime::role::Role;
use crate::summary::{LostAgent, Restart};
use anyhow::{Context, Result, bail};
use iceoryx2::identifiers::UniqueNodeId;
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

/// How the start barrier ended (its failures are errors).
enum Barrier {
    /// Every member joined and START went out.
    Started,
    /// A signal came first.
    Interrupted,
}

/// How each started process ended: `None` when it had to be killed.
pub type Statuses = Vec<(Role, Option<ExitStatus>)>;

/// The swarm's processes once stopped.
pub struct Stopped {
    pub statuses: Statuses,
    /// Agent processes that exited while the swarm ran.
    pub lost: Vec<LostAgent>,
    /// The estimator and planner restarts, in order.
    pub restarts: Vec<Restart>,
}

/// A started process of the swarm.
struct Proc {
    role: Role,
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

/// A restarted role that has not yet caught up.
struct Recovering {
    role: Role,
    /// What it is sent once it joined: RESEND (the estimator) or REPUBLISH (the planner).
    catch_up: usize,
    /// Whether its ready event came (then START and `catch_up` went out).
    joined: bool,
    noticed: Instant,
    /// The next tick to be written when it died: recovered once it is passed.
    next_tick: u32,
    /// Index into the restart list.
    entry: usize,
}

/// How often the running swarm's launcher wakes at the latest. A dead process wakes
/// nobody (its ticks just stop), so this bounds how late its exit is noticed and its
/// restart begins; it also bounds a ready event whose wake-up was missed (seen once in
/// ten restarts at tick 10 000: 100 ms more, with the wake period as the bound). Each
/// wake costs a `try_wait` per child and a look at the queues.
const EXIT_POLL: Duration = Duration::from_millis(10);

/// A member of the swarm the barrier waits for, and how to name it when it is missing.
struct Member {
    role: Role,
    name: String,
    /// Who speaks for it.
    kind: Kind,
    /// The process that joined for it last (the holder of its ports).
    joined_pid: Option<u32>,
}

/// What the ground station's Zenoh refused so far, as one clause (`None`: nothing, or
/// no `remote` feature).
fn link_refusals() -> Option<String> {
    #[cfg(feature = "remote")]
    {
        crate::runtime::remote::refusal::summary(true)
    }
    #[cfg(not(feature = "remote"))]
    {
        None
    }
}

/// One warning for each kind of link the ground station's Zenoh refused, when it is
/// first seen (a remote agent with a wrong password, without the CA, or on `tcp/`
/// against a `tls/` listener).
fn warn_link_refusals() {
    #[cfg(feature = "remote")]
    for (kind, seen) in crate::runtime::remote::refusal::take_new() {
        if kind.at_listener() {
            tracing::warn!(
                "swarmloc launch: refused a remote agent's link: {} [Zenoh: {}]",
                kind.explain(),
                seen.last
            );
        }
    }
}

/// Who speaks for a member of the swarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// A process this launcher started.
    Started,
    /// A process on this host the launcher did not start (`--external-agent`).
    External,
    /// The launcher's own bridge, for an agent on another host (`--remote-agent`).
    Remote,
}

/// What the holders of a role's ports say about a `ready` event for it.
enum Verdict {
    /// The process holding every port of the role: its ready is believed.
    Joined(u32),
    /// Not (yet) proven, with the reason.
    Unproven(String),
    /// Another live process holds a slot of the role: it can never join while that
    /// process lives.
    Taken(String),
}

/// What the launcher can see of who holds a role's ports: the services it keeps open
/// ([`HeldServices`]) and the run's node list; and, for the remote agents (whose ports
/// the launcher's own bridge holds, so any local process's ready event for them would
/// pass the port check), the ready events the bridge itself relayed.
pub struct Proof<'a> {
    pub held: &'a HeldServices,
    pub ipc: &'a Ipc,
    pub relayed: &'a RelayedReadies,
}

/// Whether process `pid` is alive.
fn alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

impl Proof<'_> {
    /// The live processes that hold `port`: pid and node.
    fn holders(&self, port: RolePort) -> Vec<(u32, UniqueNodeId)> {
        self.held
            .holders(port)
            .into_iter()
            .filter_map(|id| pid_of(&id).map(|p| (p, id)))
            .filter(|(p, _)| alive(*p))
            .collect()
    }
}

/// A port of `role` as named in messages.
fn port_name(port: RolePort) -> String {
    match port {
        RolePort::Sample(_) => "sample slot".into(),
        RolePort::Truth(_) => "true-pose slot".into(),
        RolePort::Control => "control publisher".into(),
        RolePort::Estimate => "estimate publisher".into(),
        RolePort::ControlSubscriber => "control subscription".into(),
    }
}

/// The one-publisher ports whose holder is the process of `role`.
fn role_ports(role: Role) -> Vec<RolePort> {
    match role {
        Role::Estimator => vec![RolePort::Estimate],
        Role::Planner => vec![RolePort::Control],
        Role::Agent(i) => vec![RolePort::Sample(i), RolePort::Truth(i)],
    }
}

/// The members of a swarm and its started processes.
pub struct Supervisor {
    members: Vec<Member>,
    procs: Vec<Proc>,
    /// What every started process is started with.
    cfg: RoleConfig,
    logs: PathBuf,
    join_timeout_s: f64,
    /// Agent processes that exited while the swarm ran.
    lost: Vec<LostAgent>,
    restarts: Restarts,
    /// When the run started (CLOCK_MONOTONIC ns), for a restarted estimator's
    /// realtime clock; set at START.
    start_ns: Option<u64>,
    /// Every restart, in order, with the role restarted.
    restarted: Vec<(Role, Restart)>,
    recovering: Vec<Recovering>,
    /// The run directory (the restarted estimator reads its input log).
    out: PathBuf,
}

/// Whether the process of `role` is one of the `lost` agents (its exit status is
/// reported as a loss, not as a failure of the run).
pub fn is_lost(lost: &[LostAgent], role: Role) -> bool {
    role.agent().is_some_and(|i| lost.iter().any(|l| l.agent == i))
}

/// The last lines of a log, for error messages.
fn log_tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(5)..].join("\n    ")
}

impl Supervisor {
    /// The swarm of `plan`: its external agents are spoken for by processes the
    /// launcher does not start, its remote agents by its bridge to another host.
    pub fn new(plan: &LaunchPlan) -> Self {
        let cfg = plan.role();
        let n_v = cfg.scenario().n_agents();
        let mut members: Vec<Member> = Role::CORE
            .iter()
            .map(|&role| Member {
                role,
                name: role.to_string(),
                kind: Kind::Started,
                joined_pid: None,
            })
            .collect();
        let remote = plan.remote();
        for agent_idx in 0..n_v {
            let (name, kind) = match remote {
                Some(r) if r.agents.contains(&agent_idx) => {
                    (external::remote_waited_for(agent_idx, &r.listen), Kind::Remote)
                }
                _ if plan.external().contains(&agent_idx) => (
                    external::waited_for(cfg.run_id().as_str(), agent_idx),
                    Kind::External,
                ),
                _ => (Role::Agent(agent_idx).to_string(), Kind::Started),
            };
            members.push(Member {
                role: Role::Agent(agent_idx),
                name,
                kind,
                joined_pid: None,
            });
        }
        Self {
            members,
            procs: Vec::with_capacity(n_v + 2),
            cfg: cfg.clone(),
            logs: plan.logs(),
            join_timeout_s: plan.join_timeout_s(),
            lost: Vec::new(),
            restarts: plan.restarts(),
            start_ns: None,
            restarted: Vec::new(),
            recovering: Vec::new(),
            out: plan.out().to_path_buf(),
        }
    }

    /// Names `role` as `name` when the barrier reports it missing.
    pub fn name_member(&mut self, role: Role, name: String) {
        if let Some(m) = self.members.iter_mut().find(|m| m.role == role) {
            m.name = name;
        }
    }

    /// Whether START went out.
    pub fn started(&self) -> bool {
        self.start_ns.is_some()
    }

    /// How a member is named in a log line: `the estimator`, `agent-1`,
    /// `external agent 2`, `remote agent 3`.
    fn label(&self, k: usize) -> String {
        let m = &self.members[k];
        match (m.kind, m.role) {
            (Kind::External, Role::Agent(i)) => format!("external agent {i}"),
            (Kind::Remote, Role::Agent(i)) => format!("remote agent {i}"),
            (_, Role::Agent(_)) => m.role.to_string(),
            _ => format!("the {}", m.role),
        }
    }

    /// The pid of the live process this launcher started for `role`.
    fn started_pid(&self, role: Role) -> Option<u32> {
        self.procs
            .iter()
            .find(|p| p.role == role && p.status.is_none())
            .map(|p| p.child.id())
    }

    /// Who holds the ports of member `k`: its ready is believed only from the process
    /// that holds them all (the one the launcher started, this process's bridge for a
    /// remote agent, or for an external agent one process with its sample and
    /// true-pose slots and a control subscription).
    fn judge(&self, k: usize, proof: &Proof) -> Verdict {
        let m = &self.members[k];
        let expected = match m.kind {
            Kind::Started => match self.started_pid(m.role) {
                Some(p) => Some(p),
                None => return Verdict::Unproven("its process is not running".into()),
            },
            Kind::Remote => Some(std::process::id()),
            Kind::External => None,
        };
        let mut pid = expected;
        let mut first: Option<(RolePort, UniqueNodeId)> = None;
        for port in role_ports(m.role) {
            let holders = proof.holders(port);
            let mine = |p: u32| pid.is_none_or(|q| q == p);
            if let Some((_, who)) = holders.iter().find(|(p, _)| !mine(*p)) {
                let whose = match (expected, pid) {
                    (Some(e), _) => format!("not by its process (pid {e})"),
                    (None, Some(q)) => format!("while another of its slots is held by pid {q}"),
                    (None, None) => String::new(),
                };
                return Verdict::Taken(format!(
                    "its {} is taken by {}, {whose}",
                    port_name(port),
                    proof.ipc.describe(who)
                ));
            }
            match holders.first() {
                Some((p, id)) => {
                    pid = Some(*p);
                    first.get_or_insert((port, *id));
                }
                None => {
                    return Verdict::Unproven(match (expected, first) {
                        (Some(e), _) => {
                            format!("its process (pid {e}) does not hold its {} yet", port_name(port))
                        }
                        (None, Some((held, id))) => format!(
                            "its {} is held by {}, which does not hold its {}",
                            port_name(held),
                            proof.ipc.describe(&id),
                            port_name(port)
                        ),
                        (None, None) => format!("no process holds its {}", port_name(port)),
                    });
                }
            }
        }
        let Some(pid) = pid else {
            return Verdict::Unproven("no process holds its ports".into());
        };
        if m.kind == Kind::External
            && !proof
                .holders(RolePort::ControlSubscriber)
                .iter()
                .any(|(p, _)| *p == pid)
        {
            let who = proof
                .holders(role_ports(m.role)[0])
                .first()
                .map_or_else(|| format!("pid {pid}"), |(_, w)| proof.ipc.describe(w));
            return Verdict::Unproven(format!(
                "its slots are held by {who}, which has no control subscription"
            ));
        }
        Verdict::Joined(pid)
    }

    /// Starts the estimator, the planner and every agent not in `not_started`, each
    /// with its log under `logs/`, and lists them in `logs/pids.txt`.
    pub fn spawn_all(&mut self, not_started: &[usize]) -> Result<()> {
        let n_v = self.cfg.scenario().n_agents();
        let agents = (0..n_v).filter(|i| !not_started.contains(i)).map(Role::Agent);
        for role in Role::CORE.into_iter().chain(agents) {
            let child = self.spawn(role, &self.cfg.child_command(role, None), false)?;
            self.procs.push(Proc {
                role,
                child,
                status: None,
            });
        }
        Ok(())
    }

    /// Starts `role` with `argv`, its output into `logs/<role>.log` (appended to when
    /// `again`), and lists it in `logs/pids.txt`.
    fn spawn(&self, role: Role, argv: &[String], again: bool) -> Result<Child> {
        let exe = std::env::current_exe().context("failed to find this executable")?;
        let log_path = self.logs.join(role.log_file());
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(again)
            .write(true)
            .truncate(!again)
            .open(&log_path)
            .with_context(|| format!("failed to create {}", log_path.display()))?;
        let child = Command::new(&exe)
            .args(argv)
            .env(
                crate::runtime::ipc::LAUNCHER_PID_VAR,
                std::process::id().to_string(),
            )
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

    /// Starts crashed process `k` (the estimator or the planner) again, if the policy
    /// allows: the estimator with what it needs to rebuild its state. An error when
    /// the role is given up.
    fn restart(&mut self, k: usize, status: ExitStatus, progress: &Progress) -> Result<()> {
        let noticed = Instant::now();
        let role = self.procs[k].role;
        let (resume, catch_up) = match role {
            Role::Estimator => (
                Some(Resume {
                    from: self.out.clone(),
                    rejected: progress.rejected,
                    start_ns: self.start_ns,
                }),
                wire::lifecycle::RESEND,
            ),
            Role::Planner => (None, wire::lifecycle::REPUBLISH),
            Role::Agent(i) => bail!("agent {i}'s process is not restarted by the launcher"),
        };
        let count = self.restarted.iter().filter(|(r, _)| *r == role).count() as u32;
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
        // Back off only while restarts make no progress (a crash loop): a first restart
        // starts at once, the next without a recovery between waits the backoff,
        // doubling each time.
        let stalled = self
            .restarted
            .iter()
            .rev()
            .take_while(|(r, e)| *r == role && e.recovery_ms.is_none())
            .count() as u32;
        if stalled > 0 {
            std::thread::sleep(self.restarts.backoff * 2u32.saturating_pow((stalled - 1).min(6)));
        }
        tracing::warn!(
            "swarmloc launch: the {role} process exited ({status}) after tick {}; restarting it ({} of at most {})",
            progress.next_tick.saturating_sub(1),
            count + 1,
            self.restarts.max
        );
        let argv = self.cfg.child_command(role, resume.as_ref());
        let child = self.spawn(role, &argv, true)?;
        self.procs[k] = Proc {
            role,
            child,
            status: None,
        };
        self.restarted.push((
            role,
            Restart {
                role: role.to_string(),
                exit: status.to_string(),
                after_tick: progress.next_tick.saturating_sub(1),
                joined_ms: None,
                recovery_ms: None,
            },
        ));
        self.recovering.push(Recovering {
            role,
            catch_up,
            joined: false,
            noticed,
            next_tick: progress.next_tick,
            entry: self.restarted.len() - 1,
        });
        Ok(())
    }

    /// The processes that exited since the last call, with their exit status.
    fn newly_exited(&mut self) -> Result<Vec<(usize, ExitStatus)>> {
        let mut exited = Vec::new();
        for (k, p) in self.procs.iter_mut().enumerate() {
            let known = p.status.is_some();
            if let Some(s) = p.poll()?
                && !known
            {
                exited.push((k, s));
            }
        }
        Ok(exited)
    }

    /// The barrier, the start and the loop until the run is complete: after every
    /// wake-up of the running swarm `record` is called with the agents whose process
    /// just exited, and says how far the record is.
    pub fn drive(
        &mut self,
        waitset: &WaitSet<ipc::Service>,
        lifecycle: &Notifier<ipc::Service>,
        ready: &Listener<ipc::Service>,
        proof: &Proof,
        record: impl FnMut(&[usize]) -> Result<Progress>,
    ) -> Outcome {
        match self.barrier(waitset, lifecycle, ready, proof) {
            Ok(Barrier::Started) => self
                .running(waitset, lifecycle, ready, proof, record)
                .unwrap_or_else(Outcome::Failed),
            Ok(Barrier::Interrupted) => Outcome::Interrupted,
            Err(e) => Outcome::Failed(e),
        }
    }

    /// Waits until every member has joined, then sends START. Any process that exits
    /// before is an error naming it, with the end of its log; so is a slot of a member
    /// that another live process holds. A ready event is believed only from the
    /// process that holds the member's ports ([`Self::judge`]); any other is ignored
    /// with a one-line warning.
    fn barrier(
        &mut self,
        waitset: &WaitSet<ipc::Service>,
        lifecycle: &Notifier<ipc::Service>,
        ready: &Listener<ipc::Service>,
        proof: &Proof,
    ) -> Result<Barrier> {
        let mut joined = vec![false; self.members.len()];
        let join_deadline = Instant::now() + Duration::from_secs_f64(self.join_timeout_s);
        loop {
            if wait(waitset, WAKE_PERIOD, false)? == Woke::Terminate {
                return Ok(Barrier::Interrupted);
            }
            warn_link_refusals();
            // A slot taken by another process: the member can never join.
            for (k, _) in joined.iter().enumerate().filter(|(_, j)| !**j) {
                if let Verdict::Taken(why) = self.judge(k, proof) {
                    bail!("{} cannot join: {why}", self.label(k));
                }
            }
            if let Some(why) = self.exited_early()? {
                // Ctrl-C in a terminal reaches the whole process group: a child may
                // exit on it before this process sees its own signal.
                if wait(waitset, Duration::ZERO, false)? == Woke::Terminate {
                    return Ok(Barrier::Interrupted);
                }
                bail!("{why}");
            }
            for id in drain(ready)? {
                self.ready_before_start(id, proof, &mut joined);
            }
            if joined.iter().all(|&j| j) {
                lifecycle
                    .notify_with_custom_event_id(EventId::new(wire::lifecycle::START))
                    .ix("failed to start the swarm")?;
                self.start_ns = Some(mono_ns());
                return Ok(Barrier::Started);
            }
            if Instant::now() >= join_deadline {
                bail!(
                    "not every process joined within {} s; missing: {}",
                    self.join_timeout_s,
                    self.missing(&joined, proof).join(", ")
                );
            }
        }
    }

    /// What to say of the first process that exited before the start, if one did:
    /// its exit and the end of its log.
    fn exited_early(&mut self) -> Result<Option<String>> {
        let Some(&(k, s)) = self.newly_exited()?.first() else {
            return Ok(None);
        };
        let role = self.procs[k].role;
        let tail = log_tail(&self.logs.join(role.log_file()));
        let tail = if tail.is_empty() {
            String::new()
        } else {
            format!(":\n    {tail}")
        };
        Ok(Some(format!("the {role} process exited early ({s}){tail}")))
    }

    /// A ready event before the start: the member it names has joined if its ports
    /// prove it ([`Self::judge`]); any other is ignored with a one-line warning.
    fn ready_before_start(&mut self, id: usize, proof: &Proof, joined: &mut [bool]) {
        let Some(k) = self.members.iter().position(|m| m.role.ready_id() == id) else {
            tracing::warn!("swarmloc launch: ignored a ready event with id {id}: no member has it");
            return;
        };
        if let (Kind::Remote, Role::Agent(i)) = (self.members[k].kind, self.members[k].role)
            && !proof.relayed.take(i)
        {
            tracing::warn!(
                "swarmloc launch: ignored a ready event for {} (id {id}): the bridge did not relay it (no \
                 link of remote agent {i} came up over Zenoh; another process on this host sent it)",
                self.label(k)
            );
            return;
        }
        match self.judge(k, proof) {
            Verdict::Joined(pid) => {
                joined[k] = true;
                self.members[k].joined_pid = Some(pid);
            }
            Verdict::Unproven(why) | Verdict::Taken(why) => tracing::warn!(
                "swarmloc launch: ignored a ready event for {} (id {id}): {why}",
                self.label(k)
            ),
        }
    }

    /// The members not `joined` at the join deadline, each with why if it can be said.
    fn missing(&self, joined: &[bool], proof: &Proof) -> Vec<String> {
        self.members
            .iter()
            .zip(joined)
            .enumerate()
            .filter(|(_, (_, j))| !**j)
            .map(|(k, (m, _))| match self.judge(k, proof) {
                Verdict::Unproven(why) if m.kind != Kind::Started && why.contains(" held by ") => {
                    format!("{}; {why}", m.name)
                }
                _ if m.kind == Kind::Remote => match link_refusals() {
                    Some(r) => format!("{}; the ground station refused links there: {r}", m.name),
                    None => m.name.clone(),
                },
                _ => m.name.clone(),
            })
            .collect()
    }

    /// The running swarm, until every row is recorded: a crashed estimator or planner
    /// is restarted, an agent whose process exits is lost and the swarm carries on.
    fn running(
        &mut self,
        waitset: &WaitSet<ipc::Service>,
        lifecycle: &Notifier<ipc::Service>,
        ready: &Listener<ipc::Service>,
        proof: &Proof,
        mut record: impl FnMut(&[usize]) -> Result<Progress>,
    ) -> Result<Outcome> {
        loop {
            if wait(waitset, EXIT_POLL, false)? == Woke::Terminate {
                return Ok(Outcome::Interrupted);
            }
            for (k, s) in self.newly_exited()? {
                // As in the barrier: a signal may reach a child first.
                if wait(waitset, Duration::ZERO, false)? == Woke::Terminate {
                    return Ok(Outcome::Interrupted);
                }
                match self.procs[k].role {
                    Role::Agent(i) => {
                        // A lost UAV: the estimator stops waiting for it after one
                        // sample deadline, and the swarm carries on.
                        let after = record(&[i])?.next_tick.saturating_sub(1);
                        tracing::warn!(
                            "swarmloc launch: lost agent {i}: its process exited after tick {after} ({s}); \
                             the swarm carries on without it"
                        );
                        self.lost.push(LostAgent {
                            agent: i,
                            exit: s.to_string(),
                            noticed_after_tick: after,
                            rejoined_after_tick: None,
                        });
                    }
                    Role::Estimator | Role::Planner => {
                        // Record what came (a dead estimator's last estimates are
                        // in), then start it again.
                        let progress = record(&[])?;
                        self.restart(k, s, &progress)?;
                        // Clean up the dead node's ports while the new process starts:
                        // its node's creation would do it first thing (waiting for
                        // this one instead), some 10 ms later, on the recovery's path.
                        proof.ipc.node.try_cleanup_dead_nodes();
                    }
                }
            }
            warn_link_refusals();
            for id in drain(ready)? {
                self.ready_while_running(id, lifecycle, proof)?;
            }
            let progress = record(&[])?;
            // A restarted role has recovered once it joined and a row past the one it
            // died at is written (a row can come before it joins: the dead planner's
            // last control may still close a tick).
            let restarted = &mut self.restarted;
            self.recovering.retain(|r| {
                if r.joined && progress.next_tick > r.next_tick {
                    restarted[r.entry].1.recovery_ms = Some(r.noticed.elapsed().as_secs_f64() * 1e3);
                    false
                } else {
                    true
                }
            });
            if progress.done {
                return Ok(Outcome::Complete);
            }
        }
    }

    /// A ready event while the swarm runs. Believed from a restarted role's new
    /// process (START again, which running processes ignore, and what it needs to
    /// catch up), from a new process of an external agent, and from the bridge for a
    /// remote agent whose link came back; any other is ignored with a one-line warning.
    fn ready_while_running(
        &mut self,
        id: usize,
        lifecycle: &Notifier<ipc::Service>,
        proof: &Proof,
    ) -> Result<()> {
        let Some(k) = self.members.iter().position(|m| m.role.ready_id() == id) else {
            tracing::warn!("swarmloc launch: ignored a ready event with id {id}: no member has it");
            return Ok(());
        };
        let role = self.members[k].role;
        let verdict = self.judge(k, proof);
        let label = self.label(k);
        let ignore = |why: &str| {
            tracing::warn!("swarmloc launch: ignored a ready event for {label} (id {id}): {why}");
        };
        let pid = match verdict {
            Verdict::Joined(pid) => pid,
            Verdict::Unproven(why) | Verdict::Taken(why) => {
                ignore(&why);
                return Ok(());
            }
        };
        if let Some(r) = self.recovering.iter_mut().find(|r| r.role == role && !r.joined) {
            r.joined = true;
            self.restarted[r.entry].1.joined_ms = Some(r.noticed.elapsed().as_secs_f64() * 1e3);
            self.members[k].joined_pid = Some(pid);
            for id in [wire::lifecycle::START, r.catch_up] {
                lifecycle
                    .notify_with_custom_event_id(EventId::new(id))
                    .ix("failed to notify a restart")?;
            }
            return Ok(());
        }
        match self.members[k].kind {
            Kind::External if self.members[k].joined_pid != Some(pid) => {
                self.members[k].joined_pid = Some(pid);
                tracing::info!("swarmloc launch: {label} joined the running swarm (pid {pid})");
            }
            // The bridge relays a remote agent's link each time it comes up.
            Kind::Remote => {}
            _ => ignore(&format!("pid {pid} joined for it already and runs")),
        }
        Ok(())
    }

    /// Stop: tells everyone, gives them a moment, then kills whoever is left.
    pub fn stop(self, lifecycle: &Notifier<ipc::Service>) -> Result<Stopped> {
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
        Ok(Stopped {
            statuses,
            lost: self.lost,
            restarts: self.restarted.into_iter().map(|(_, r)| r).collect(),
        })
    }
}
