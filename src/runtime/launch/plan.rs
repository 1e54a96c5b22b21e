//! `swarmloc launch`'s command line, and the [`LaunchPlan`] it is checked into once:
//! everything after reads the plan, never the options.

use crate::args::{InputError, ScenarioArgs};
use crate::output;
use crate::runtime::cleanup::{files_with_prefix, remove_paths};
use crate::runtime::config::{RoleConfig, RunId};
use crate::runtime::options::SwarmOptions;
use anyhow::Result;
use clap::Args;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;
use swarmloc_common::{Scenario, wire};

#[derive(Debug, Clone, Args)]
pub struct LaunchArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    #[command(flatten)]
    pub swarm: SwarmOptions,
    /// Output directory (default: runs/launch-<UTC timestamp>/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run id (default: a fresh one from this process's id and the clock).
    #[arg(long)]
    pub run_id: Option<String>,
    /// How long every process has to join before the launch gives up (s).
    #[arg(long, default_value_t = 30.0)]
    pub join_timeout_s: f64,
    /// Do not start agent I: an external process (a shim, a vehicle's driver) speaks
    /// for it. The launcher prints what it must open and waits for it to join.
    /// Repeatable.
    #[arg(long, value_name = "I")]
    pub external_agent: Vec<usize>,
    /// Agents on other hosts, over Zenoh (README, "Two machines").
    #[command(flatten)]
    pub ground: crate::runtime::remote::options::GroundArgs,
    /// Pin the estimator, the planner and every agent process to CPU N (the launcher
    /// and its recorder stay free): they take turns in lockstep, and hand over faster
    /// on one core than by waking an idle one (BENCHMARKS.md, "Latency").
    #[arg(long, value_name = "N")]
    pub pin_roles: Option<usize>,
    /// What a crashed estimator or planner gets: `on-failure` starts it again (the
    /// estimator rebuilds its exact state from the input log, so the run's trace is
    /// the uninterrupted one's); `never` fails the run.
    #[arg(long, value_enum, default_value_t = RestartPolicy::OnFailure)]
    pub restart: RestartPolicy,
    /// Restarts of the estimator, and of the planner, before the run gives it up.
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub max_restarts: u32,
    /// Also write run.mcap once the run is recorded (for Foxglove; see `swarmloc export mcap`).
    #[arg(long)]
    pub mcap: bool,
    /// Serve the running swarm live to Foxglove over its WebSocket protocol on ADDR
    /// (IP:PORT, default 127.0.0.1:8765; port 0 picks a free one). No authentication:
    /// keep it on loopback and reach it through an SSH tunnel (README). Needs a build
    /// with `--features foxglove`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub foxglove: Option<String>,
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
}

/// Agents on other hosts, and the one endpoint the ground station listens on for them.
pub struct RemoteAgents {
    /// Sorted, none of them external.
    pub agents: Vec<usize>,
    pub listen: String,
    pub zenoh_config: Option<PathBuf>,
}

/// A launch, checked: everything `launch` does is decided from this.
pub struct LaunchPlan {
    role: RoleConfig,
    out: PathBuf,
    join_timeout_s: f64,
    /// Sorted, distinct, each < the agent count.
    external: Vec<usize>,
    /// Sorted, distinct, none external; with the `remote` feature only.
    remote: Option<RemoteAgents>,
    restarts: Restarts,
    mcap: bool,
    /// Where the live view listens (`--foxglove`; with the `foxglove` feature only).
    live: Option<SocketAddr>,
}

/// `--foxglove`'s ADDR: an IP address and a port.
fn parse_live_addr(addr: &str) -> Result<SocketAddr, InputError> {
    addr.parse().map_err(|_| {
        InputError(format!(
            "`--foxglove` takes IP:PORT (e.g. 127.0.0.1:8765, or 0.0.0.0:8765 for every interface), got `{addr}`"
        ))
    })
}

/// Agent indices from the command line: sorted, distinct, each < `n_v`.
fn agent_list(option: &str, given: &[usize], n_v: usize) -> Result<Vec<usize>> {
    let mut v = given.to_vec();
    v.sort_unstable();
    v.dedup();
    if let Some(&i) = v.iter().find(|&&i| i >= n_v) {
        return Err(InputError(format!("`{option}` must be < {n_v} agents, got {i}")).into());
    }
    Ok(v)
}

/// The remote agents of `args` (none external), with their endpoint checked.
fn remote_agents(args: &LaunchArgs, external: &[usize], n_v: usize) -> Result<Option<RemoteAgents>> {
    let remote = agent_list("--remote-agent", &args.ground.remote_agent, n_v)?;
    if let Some(&i) = remote.iter().find(|i| external.contains(i)) {
        return Err(InputError(format!(
            "agent {i} cannot be both `--external-agent` and `--remote-agent`"
        ))
        .into());
    }
    if remote.is_empty() {
        return Ok(None);
    }
    crate::features::require(
        crate::features::remote(),
        "remote",
        "`launch --remote-agent` (agents on other hosts over Zenoh)",
    )?;
    let r = RemoteAgents {
        agents: remote,
        listen: args.ground.listen.clone().unwrap_or_default(),
        zenoh_config: args.ground.ground_zenoh_config.clone(),
    };
    // A bad endpoint or configuration file is an input error, before anything starts.
    #[cfg(feature = "remote")]
    crate::runtime::remote::link::config(
        r.zenoh_config.as_deref(),
        crate::runtime::remote::link::End::Listen(&r.listen),
    )?;
    Ok(Some(r))
}

impl LaunchPlan {
    /// `swarmloc launch`'s command line, checked before any work.
    pub fn from_args(args: &LaunchArgs) -> Result<Self> {
        let run_id = match &args.run_id {
            Some(id) => RunId::parse(id)?,
            None => RunId::fresh(),
        };
        let role = RoleConfig::new(run_id, &args.scenario, &args.swarm, args.pin_roles)?;
        let scenario = role.scenario();
        if !(args.join_timeout_s.is_finite() && args.join_timeout_s > 0.0) {
            return Err(InputError(format!(
                "`--join-timeout-s` must be > 0, got {}",
                args.join_timeout_s
            ))
            .into());
        }
        let live = match &args.foxglove {
            None => None,
            Some(addr) => {
                crate::features::require(
                    crate::features::foxglove(),
                    "foxglove",
                    "`launch --foxglove` (the live view)",
                )?;
                Some(parse_live_addr(addr)?)
            }
        };
        let n_v = scenario.n_agents();
        let external = agent_list("--external-agent", &args.external_agent, n_v)?;
        let remote = remote_agents(args, &external, n_v)?;
        // The estimator's filter and the planner, and the belief samples in /dev/shm.
        let shm = crate::resources::SHM_BELIEFS * crate::resources::belief_bytes(scenario);
        crate::resources::check_fits(scenario, 1, shm, "`launch`")?;
        claim_run_id(role.run_id())?;
        let out = args
            .out
            .clone()
            .unwrap_or_else(|| output::fresh_run_dir(Path::new("runs"), "launch-"));
        let role = role.with_latency_dir(out.join("latency"));
        let role = role.with_checkpoint_dir(out.to_path_buf());
        Ok(Self {
            role,
            out,
            join_timeout_s: args.join_timeout_s,
            external,
            remote,
            restarts: Restarts {
                policy: args.restart,
                max: args.max_restarts,
                backoff: Duration::from_millis(20),
            },
            mcap: args.mcap,
            live,
        })
    }

    /// What every process of the swarm is started with.
    pub fn role(&self) -> &RoleConfig {
        &self.role
    }

    pub fn scenario(&self) -> &Scenario {
        self.role.scenario()
    }

    /// The run directory.
    pub fn out(&self) -> &Path {
        &self.out
    }

    /// The run directory's `logs/`.
    pub fn logs(&self) -> PathBuf {
        self.out.join("logs")
    }

    /// How long every member has to join (s).
    pub fn join_timeout_s(&self) -> f64 {
        self.join_timeout_s
    }

    /// The agents spoken for by external processes: sorted, distinct.
    pub fn external(&self) -> &[usize] {
        &self.external
    }

    /// The agents on other hosts, if any.
    pub fn remote(&self) -> Option<&RemoteAgents> {
        self.remote.as_ref()
    }

    /// The remote agents' indices (none without `--remote-agent`).
    pub fn remote_agents(&self) -> &[usize] {
        self.remote.as_ref().map_or(&[], |r| &r.agents)
    }

    /// Every agent this launcher does not start, external and remote: sorted.
    pub fn not_started(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .external
            .iter()
            .chain(self.remote_agents())
            .copied()
            .collect();
        v.sort_unstable();
        v
    }

    pub fn restarts(&self) -> Restarts {
        self.restarts
    }

    /// Whether run.mcap is written after the run.
    pub fn mcap(&self) -> bool {
        self.mcap
    }

    /// Where the live view listens, if it runs.
    pub fn live(&self) -> Option<SocketAddr> {
        self.live
    }
}

/// Makes sure no live process holds run id `run_id`: its iceoryx2 files, if any, are
/// then what a dead run left behind (a launch that failed, a killed launcher), and are
/// removed with a one-line note. A live process in the run is an input error naming it.
fn claim_run_id(run_id: &RunId) -> Result<()> {
    let prefix = wire::iceoryx2_prefix(run_id.as_str());
    let leftovers = files_with_prefix(&prefix);
    if leftovers.is_empty() {
        return Ok(());
    }
    let live = crate::runtime::ipc::live_nodes(run_id.as_str())?;
    if !live.is_empty() {
        return Err(InputError(format!(
            "run id {run_id} is in use by a live process: {} (iceoryx2 files with prefix {prefix} exist)",
            live.join(", ")
        ))
        .into());
    }
    let n = remove_paths(&leftovers);
    tracing::warn!(
        "swarmloc launch: run id {run_id}: removed {n} iceoryx2 files of a dead run (no live process held them)"
    );
    Ok(())
}
