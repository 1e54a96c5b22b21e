//! The starts agents report (the wire's `AgentStart`, docs/wire.md "The start
//! message"), taken in once, before tick 0: an agent that reports its own start (a
//! MAVLink vehicle already flying when the swarm starts) holds a publisher on its
//! start service before it says ready, so at START the services' publishers say whose
//! start to wait for. Each such agent's first valid start replaces its scenario start
//! in the prior; every other agent keeps the scenario's, bit for bit.

use crate::runtime::ipc::{IxContext, StartPorts};
use anyhow::{Result, bail};
use std::time::{Duration, Instant};

/// How long after START the estimator waits for the starts it expects: a vehicle's
/// first fix can take the shim's `--mavlink-timeout-s` (10 s by default) to come.
pub const START_TIMEOUT: Duration = Duration::from_secs(30);

/// How often the wait looks again (each start also wakes it: the agent notifies
/// `agents/event` after its start and its tick-0 true pose).
pub const START_POLL: Duration = Duration::from_millis(10);

/// A start an agent reported: its index and its pose (x, y, ψ).
pub type Reported = (usize, [f64; 3]);

/// The wait for the reported starts, begun at START.
#[derive(Debug, Default)]
pub struct StartWait {
    /// Per agent: `None` when it reports no start, else its start once in.
    wanted: Option<Vec<Option<Option<[f64; 3]>>>>,
    deadline: Option<Instant>,
}

impl StartWait {
    /// Takes in the starts that came; the reported starts (agent, pose) once every
    /// expected one is in, `None` while one is still awaited, an error naming the
    /// agents still missing after [`START_TIMEOUT`].
    pub fn poll(
        &mut self,
        ports: &StartPorts,
        n_agents: usize,
        now: Instant,
    ) -> Result<Option<Vec<Reported>>> {
        let wanted = self
            .wanted
            .get_or_insert_with(|| ports.reporting().into_iter().map(|r| r.then_some(None)).collect());
        let deadline = *self.deadline.get_or_insert(now + START_TIMEOUT);
        for (i, w) in wanted.iter_mut().enumerate() {
            let Some(slot) = w else { continue };
            while let Some(s) = ports.subscriber(i).receive().ix("failed to receive a start")? {
                match s.payload().validate(i, n_agents) {
                    Err(e) => tracing::warn!("estimator: rejected a start of agent {i}: {e}"),
                    Ok(()) if slot.is_none() => {
                        *slot = Some(s.payload().pose);
                        let [x, y, psi] = s.payload().pose;
                        tracing::info!(
                            "estimator: agent {i} reported its start (x, y, psi) = ({x}, {y}, {psi}): its prior"
                        );
                    }
                    Ok(()) => {}
                }
            }
        }
        let missing: Vec<String> = wanted
            .iter()
            .enumerate()
            .filter(|(_, w)| matches!(w, Some(None)))
            .map(|(i, _)| i.to_string())
            .collect();
        if missing.is_empty() {
            return Ok(Some(
                wanted
                    .iter()
                    .enumerate()
                    .filter_map(|(i, w)| w.flatten().map(|p| (i, p)))
                    .collect(),
            ));
        }
        if now >= deadline {
            bail!(
                "agent(s) {} hold a start port (they report their own start) but sent no valid start \
                 within {} s of the start",
                missing.join(", "),
                START_TIMEOUT.as_secs()
            );
        }
        Ok(None)
    }
}
