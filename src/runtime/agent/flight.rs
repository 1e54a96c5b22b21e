//! The loop of every agent process, simulated or a shim: per control of tick t, fly
//! the tick with the [`Vehicle`], then publish its true pose and its sample {t, I,
//! applied bank angle, SNR} and notify. A control that skips ticks (a planner behind
//! under `--pace realtime`) is preceded by steps that hold the last command, so the
//! true world still moves one step per tick.

use crate::args::InputError;
use crate::runtime::ipc::{Ipc, IxContext, Pub, Sub};
use crate::runtime::latency::{Probe, mono_ns};
use crate::runtime::lifecycle::{self, AdaptiveWait, Ending, Lifecycle, WAKE_PERIOD, Woke, drain};
use crate::runtime::options::RoleArgs;
use anyhow::Result;
use clap::Args;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::ipc;
use swarmloc_common::Scenario;
use swarmloc_common::wire::{self, AgentSample, Control, Truth};

#[derive(Debug, Clone, Args)]
pub struct AgentArgs {
    /// This agent's index (0-based).
    #[arg(long)]
    pub id: usize,
    /// Speak for the agent through a driver instead of simulating it (see
    /// `runtime::agent::stdio`).
    #[arg(long, value_enum)]
    pub shim: Option<ShimKind>,
    #[command(flatten)]
    pub role: RoleArgs,
}

/// What every agent process opens, simulated or a shim: the same ports with the same
/// sizes, so the estimator cannot tell them apart.
pub struct AgentPorts {
    pub scenario: Scenario,
    pub i: usize,
    pub name: String,
    /// Keeps the node alive as long as its ports.
    pub _ipc: Ipc,
    pub life: Lifecycle,
    pub control_sub: Sub<Control>,
    pub control_listener: Listener<ipc::Service>,
    pub sample_pub: Pub<AgentSample>,
    pub truth_pub: Pub<Truth>,
    pub notifier: Notifier<ipc::Service>,
}

impl AgentPorts {
    pub fn open(args: &AgentArgs) -> Result<Self> {
        let scenario = args.role.load()?;
        args.role.pin()?;
        let n_v = scenario.n_agents();
        let i = args.id;
        if i >= n_v {
            return Err(InputError(format!("`--id` must be < {n_v} agents, got {i}")).into());
        }
        let name = format!("agent-{i}");
        let mut ipc = Ipc::new(&args.role.run_id, n_v, &name)?;
        let life = Lifecycle::new(&mut ipc)?;
        let control_sub = ipc.control_subscriber(4)?;
        let control_listener = ipc.control_listener()?;
        let sample_pub = ipc.sample_publisher(i)?;
        let truth_pub = ipc.truth_publisher(i)?;
        let notifier = ipc.agents_notifier()?;
        Ok(Self {
            scenario,
            i,
            name,
            _ipc: ipc,
            life,
            control_sub,
            control_listener,
            sample_pub,
            truth_pub,
            notifier,
        })
    }
}

/// Which driver speaks for an agent instead of the simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ShimKind {
    /// JSON lines on stdin/stdout.
    Stdio,
}

/// What a vehicle did in one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The bank angle applied during the tick (rad).
    pub applied_bank_rad: f64,
    /// The SNR measured at the pose reached at the end of the tick.
    pub snr: f64,
    /// The true pose then (x, y, ψ), or `None` when unknown.
    pub true_pose: Option<[f64; 3]>,
}

/// What flies agent i: the simulation, or a driver speaking for a vehicle.
pub trait Vehicle {
    /// The true pose before any command (x, y, ψ), or `None` when unknown.
    fn start(&mut self) -> Result<Option<[f64; 3]>>;
    /// Flies `tick` with the commanded `bank`.
    fn step(&mut self, tick: u32, bank: f64) -> Result<Step>;
    /// Whether a process started into a running swarm joins at the first control it
    /// sees (a restarted driver), rather than flying from tick 0.
    fn joins_running_swarms(&self) -> bool;
}

/// The agent's loop, the same for every vehicle: per control of tick t, fly it and
/// publish the true pose and the sample of t, then notify.
pub fn fly(args: &AgentArgs, ports: AgentPorts, vehicle: &mut dyn Vehicle) -> Result<()> {
    let AgentPorts {
        scenario,
        i,
        name,
        _ipc,
        life,
        control_sub,
        control_listener,
        sample_pub,
        truth_pub,
        notifier,
    } = ports;
    let n_v = scenario.n_agents();
    let publish_truth = |tick: u32, pose: Option<[f64; 3]>| -> Result<()> {
        let t = match pose {
            Some(p) => Truth::new(tick, i, p, mono_ns()),
            None => Truth::unknown(tick, i, mono_ns()),
        };
        truth_pub.send_copy(t).ix("failed to publish the true pose")?;
        Ok(())
    };

    let waitset = lifecycle::waitset()?;
    let _guards = lifecycle::attach_all(&waitset, &[&life.listener, &control_listener])?;
    life.announce(wire::ready_id::AGENT_BASE + i)?;

    let mut tick = 0u32;
    // The bank angle commanded last (0 before the first control).
    let mut held = 0.0;
    // The sample of the last tick flown: sent again when a restarted estimator joins.
    let mut last_sample: Option<AgentSample> = None;
    // Whether the true pose of tick 0 is out.
    let mut prior_sent = false;
    let mut probe = Probe::new(args.role.latency_dir.as_deref(), &name);
    let mut waiter = AdaptiveWait::new(args.role.swarm.adaptive_wait, args.role.swarm.spin);
    let ending = loop {
        if waiter.wait(&waitset, WAKE_PERIOD)? == Woke::Terminate {
            break Ending::Terminated;
        }
        life.poll()?;
        if life.stopped() {
            break Ending::Stopped;
        }
        if life.started() && !prior_sent {
            publish_truth(0, vehicle.start()?)?;
            notifier.notify().ix("failed to notify")?;
            prior_sent = true;
        }
        if life.take_resend()
            && let Some(s) = last_sample
        {
            sample_pub
                .send_copy(AgentSample {
                    stamp_ns: mono_ns(),
                    ..s
                })
                .ix("failed to publish the sample")?;
            notifier.notify().ix("failed to notify")?;
        }
        drain(&control_listener)?;
        while let Some(sample) = control_sub.receive().ix("failed to receive a control")? {
            let c = sample.payload();
            probe.hop("control", c.stamp_ns);
            if tick > 0 && c.tick == tick {
                // The control just flown, again: a restarted planner replanned the
                // belief it was given. Nothing to do.
                continue;
            }
            if let Err(e) = c.validate(tick + 1, n_v) {
                eprintln!("{name}: rejected a control: {e}");
                continue;
            }
            if c.tick > scenario.ticks {
                eprintln!(
                    "{name}: rejected a control for tick {} (the last is {})",
                    c.tick, scenario.ticks
                );
                continue;
            }
            if !prior_sent && !life.started() && c.tick > 1 && vehicle.joins_running_swarms() {
                // No start seen and a control past tick 1: this process was
                // (re)started into a running swarm. It joins at this tick; the ticks
                // before are the estimator's missing samples, not this vehicle's.
                eprintln!("{name}: joining the running swarm at tick {}", c.tick);
                tick = c.tick - 1;
                held = c.bank_rad[i];
                prior_sent = true;
            }
            if !prior_sent {
                // The launcher notifies one process after another: the start can reach
                // this agent after the first control, which implies it.
                publish_truth(0, vehicle.start()?)?;
                prior_sent = true;
            }
            // Ticks the planner skipped (it fell behind under `--pace realtime`) are
            // flown with the command held from before, one step per tick.
            while tick < c.tick {
                let bank = if tick + 1 == c.tick { c.bank_rad[i] } else { held };
                let step = vehicle.step(tick + 1, bank)?;
                tick += 1;
                held = bank;
                publish_truth(tick, step.true_pose)?;
                let s = AgentSample::new(tick, i, step.applied_bank_rad, step.snr, mono_ns());
                sample_pub.send_copy(s).ix("failed to publish the sample")?;
                last_sample = Some(s);
            }
            notifier.notify().ix("failed to notify")?;
        }
    };
    lifecycle::finish(&name, ending, tick, &probe, ("tick", tick), &[])
}
