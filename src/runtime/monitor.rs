//! `swarmloc monitor RUN_ID`: a read-only observer of a running swarm on this host. It
//! prints, a few times a second, the newest tick the estimator closed, the agents
//! without a sample at it, the samples rejected since the last line by reason, how old
//! that estimate was when the monitor read it (the estimator → monitor hop plus up to
//! one `--interval-ms` of polling), and the filter update's time.
//!
//! It opens one service, `estimate`, as a subscriber: no agent opens that service, so
//! a monitor never takes a node or port slot an agent needs; the estimator and the
//! recorder keep theirs, since the service leaves [`OBSERVERS`] subscribers and nodes
//! for observers beyond them. It sends nothing and stops when the launcher's node is
//! gone.

use crate::args::InputError;
use crate::runtime::config::RunId;
use crate::runtime::ipc::{IxContext, MONITOR_NODE, OBSERVERS, quiet_iceoryx2, run_config};
use crate::runtime::latency::mono_ns;
use anyhow::{Result, anyhow};
use clap::Args;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use std::time::{Duration, Instant};
use swarmloc_common::wire::{self, EstimateSummary, Rejection, names};

#[derive(Debug, Clone, Args)]
pub struct MonitorArgs {
    /// The run to watch (the launcher prints it; `run-id` in its output directory).
    pub run_id: String,
    /// How often a line is printed (ms).
    #[arg(long, default_value_t = 250)]
    pub interval_ms: u64,
    /// How long to wait for the run to appear (s).
    #[arg(long, default_value_t = 10.0)]
    pub wait_s: f64,
}

/// Whether the launcher of the run with `config` has a live node.
fn launcher_alive(config: &Config) -> Result<bool> {
    let mut alive = false;
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(v) = &state
            && v.details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == "launcher")
        {
            alive = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    })
    .ix("failed to list the run's nodes")?;
    Ok(alive)
}

/// What the monitor prints about the newest estimate since the last line.
fn line(e: &EstimateSummary, last_rejected: &[u32; wire::REJECTION_KINDS], now_ns: u64) -> String {
    let n = e.n_agents as usize;
    let missing: Vec<String> = (0..n)
        .filter(|&i| e.tick > 0 && e.sampled & (1 << i) == 0)
        .map(|i| i.to_string())
        .collect();
    let rejected: Vec<String> = Rejection::ALL
        .iter()
        .filter_map(|&r| {
            let d = e.rejected[r as usize].saturating_sub(last_rejected[r as usize]);
            (d > 0).then(|| format!("{d} {}", r.name()))
        })
        .collect();
    format!(
        "tick {}: n_eff {:.1}, target ({:.1}, {:.1}) m, no sample from [{}], rejected since last line: {}, \
         estimate {:.0} µs old, filter update {:.0} µs",
        e.tick,
        e.n_eff,
        e.target_mean[0],
        e.target_mean[1],
        missing.join(", "),
        if rejected.is_empty() {
            "none".to_string()
        } else {
            rejected.join(", ")
        },
        now_ns.saturating_sub(e.stamp_ns) as f64 / 1e3,
        e.update_ns as f64 / 1e3,
    )
}

pub fn run(args: &MonitorArgs) -> Result<()> {
    let run_id = RunId::parse(&args.run_id)?;
    if args.interval_ms == 0 {
        return Err(InputError("`--interval-ms` must be > 0, got 0".into()).into());
    }
    if !(args.wait_s.is_finite() && args.wait_s >= 0.0) {
        return Err(InputError(format!("`--wait-s` must be ≥ 0, got {}", args.wait_s)).into());
    }
    quiet_iceoryx2();
    let config = run_config(run_id.as_str())?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(MONITOR_NODE).ix("invalid node name")?)
        .config(&config)
        .create::<ipc::Service>()
        .ix("failed to create the iceoryx2 node")?;
    let name = names::estimate(run_id.as_str());
    let service_name = ServiceName::new(&name).ix("invalid service name")?;
    let deadline = Instant::now() + Duration::from_secs_f64(args.wait_s);
    let service = loop {
        match node
            .service_builder(&service_name)
            .publish_subscribe::<EstimateSummary>()
            .open()
        {
            Ok(s) => break s,
            Err(PublishSubscribeOpenError::DoesNotExist) if Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(PublishSubscribeOpenError::DoesNotExist) => {
                return Err(anyhow!(
                    "no run {run_id} on this host within {} s (no service {name})",
                    args.wait_s
                ));
            }
            Err(e) => {
                return Err(anyhow::Error::new(e).context(format!(
                    "failed to open {name} (a run leaves room for {OBSERVERS} observers)"
                )));
            }
        }
    };
    let sub = service.subscriber_builder().create().map_err(|e| {
        anyhow!("failed to subscribe to {name} (a run leaves room for {OBSERVERS} observers): {e:?}")
    })?;
    println!("swarmloc monitor: watching run {run_id} (read-only: {name})");
    let interval = Duration::from_millis(args.interval_ms);
    let mut last_rejected = [0u32; wire::REJECTION_KINDS];
    let mut last_tick = None;
    loop {
        let mut newest: Option<EstimateSummary> = None;
        while let Some(s) = sub.receive().ix("failed to receive an estimate")? {
            let e = *s.payload();
            if e.validate(e.n_agents as usize).is_ok() {
                newest = Some(e);
            }
        }
        if let Some(e) = newest {
            println!("{}", line(&e, &last_rejected, mono_ns()));
            last_rejected = e.rejected;
            last_tick = Some(e.tick);
        }
        std::io::Write::flush(&mut std::io::stdout()).ok();
        if !launcher_alive(&config)? {
            match last_tick {
                Some(t) => println!("swarmloc monitor: run {run_id} ended after tick {t}"),
                None => println!("swarmloc monitor: run {run_id} ended"),
            }
            return Ok(());
        }
        if node.wait(interval).is_err() {
            return Ok(());
        }
    }
}
