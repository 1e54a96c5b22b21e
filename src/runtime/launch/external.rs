//! What `swarmloc launch --external-agent I` tells the process that speaks for agent
//! I: everything it must open, from [`swarmloc_common::wire`], so it can join the run
//! and be indistinguishable from a simulated agent. The contract is `docs/wire.md`.

use crate::runtime::config::RoleConfig;
use crate::runtime::ipc::{RECORDER_TOPIC_BUFFER, SAMPLE_BUFFER};
use crate::runtime::role::Role;
use swarmloc_common::wire::{self, AgentSample, Control, Truth, names, type_names};

/// How long the launcher waits after STOP for external agents to release their ports
/// before it removes the run's files: an agent still in a service when its files go
/// gets iceoryx2 warnings about removed storage on its way out.
pub const EXTERNAL_GRACE: std::time::Duration = std::time::Duration::from_secs(1);

/// How the barrier names an external agent that has not joined: the agent and the
/// event it waits for.
pub fn waited_for(run_id: &str, i: usize) -> String {
    format!(
        "external agent {i} (no ready event {} on {})",
        Role::Agent(i).ready_id(),
        names::ready(run_id)
    )
}

/// How the barrier names a remote agent that has not joined.
pub fn remote_waited_for(i: usize, listen: &str) -> String {
    format!("remote agent {i} (no link on {listen})")
}

/// The instructions printed for remote agent `i`: the command to run on its host.
pub fn remote_instructions(cfg: &RoleConfig, i: usize, listen: &str, join_timeout_s: f64) -> String {
    let mut cmd = format!(
        "swarmloc agent --id {i} --connect {listen} --run-id {}",
        cfg.run_id()
    );
    for a in cfg.scenario_argv() {
        cmd.push(' ');
        cmd.push_str(a);
    }
    format!(
        "remote agent {i}: join run {} over Zenoh within {join_timeout_s} s; on its host run\n  {cmd}\n  \
         (add `--shim stdio` for a driver behind a pipe, `--zenoh-config FILE` for TLS and a password)",
        cfg.run_id()
    )
}

/// The instructions printed for external agent `i`.
pub fn instructions(cfg: &RoleConfig, i: usize, join_timeout_s: f64) -> String {
    let run_id = cfg.run_id().as_str();
    let scenario = cfg.scenario();
    let mut s = String::new();
    let mut line = |l: String| {
        s.push_str(&l);
        s.push('\n');
    };
    line(format!(
        "external agent {i}: join run {run_id} within {join_timeout_s} s (protocol version {})",
        wire::PROTOCOL_VERSION
    ));
    let n = scenario.n_agents();
    line(format!(
        "  iceoryx2 config.global.prefix = {:?}, config.global.root-path = {:?}; every service \
         below exists now, created for {n} agents; open them asking for no sizes (or for the \
         ones in docs/wire.md)",
        wire::iceoryx2_prefix(run_id),
        wire::ICEORYX2_ROOT
    ));
    line(format!(
        "  pub-sub user header: () on every service but the belief; bank angles within \
         ±u_max = atan(V²/(g·r_min)) = {} rad",
        scenario.max_bank_rad()
    ));
    line(format!(
        "  subscribe {}: pub-sub {} ({} B)",
        names::control(run_id),
        type_names::CONTROL,
        std::mem::size_of::<Control>()
    ));
    line(format!("  listen    {}: event", names::control_event(run_id)));
    line(format!(
        "  listen    {}: event (id {} start, {} stop)",
        names::lifecycle(run_id),
        wire::lifecycle::START,
        wire::lifecycle::STOP
    ));
    line(format!(
        "  publish   {}: pub-sub {} ({} B), agent_idx {i}; its only publisher (subscriber buffer {SAMPLE_BUFFER})",
        names::sample(run_id, i),
        type_names::AGENT_SAMPLE,
        std::mem::size_of::<AgentSample>()
    ));
    line(format!(
        "  publish   {}: pub-sub {} ({} B), agent_idx {i}; its only publisher (subscriber buffer {RECORDER_TOPIC_BUFFER}); ψ unused, any finite value",
        names::truth(run_id, i),
        type_names::TRUTH,
        std::mem::size_of::<Truth>()
    ));
    line(format!(
        "  notify    {}: event id 0, after each tick's sample and true pose",
        names::agents_event(run_id)
    ));
    line(format!(
        "  notify    {}: event id {} once every port above exists",
        names::ready(run_id),
        Role::Agent(i).ready_id()
    ));
    let mut cmd = format!("swarmloc agent --id {i} --shim stdio --run-id {run_id}");
    for a in cfg.scenario_argv() {
        cmd.push(' ');
        cmd.push_str(a);
    }
    line(format!("  or, for a driver behind a pipe: {cmd}"));
    line(format!(
        "  or, for an autopilot over MAVLink (docs/mavlink.md): {}",
        cmd.replacen("--shim stdio", "--shim mavlink --mavlink ADDR", 1)
    ));
    line(format!(
        "  after STOP, release every port within {} s (the launcher then removes the run's files)",
        EXTERNAL_GRACE.as_secs_f64()
    ));
    line("  layouts, sizes and the tick sequence: docs/wire.md".to_string());
    s.trim_end().to_string()
}
