//! `swarmloc agent --id I`: one simulated UAV. Per tick it steps the true dynamics
//! plus noise with its command and measures the SNR at the new pose, drawing from the
//! same seeded streams as `swarmloc run`.

use crate::runtime::agent::flight::{Step, Vehicle};
use anyhow::Result;
use swarmloc_agent::{SimAgent, true_emitter_start};
use swarmloc_common::Scenario;

/// The simulated UAV.
pub struct Simulated {
    agent: SimAgent,
    target: nalgebra::Vector2<f64>,
}

impl Vehicle for Simulated {
    fn start(&mut self) -> Result<Option<[f64; 3]>> {
        let p = self.agent.pose;
        Ok(Some([p.x, p.y, p.z]))
    }

    fn step(&mut self, _tick: u32, bank: f64) -> Result<Step> {
        let snr = self.agent.step(bank, &self.target);
        let p = self.agent.pose;
        Ok(Step {
            applied_bank_rad: bank,
            snr,
            true_pose: Some([p.x, p.y, p.z]),
        })
    }

    fn joins_running_swarms(&self) -> bool {
        false
    }
}

/// Agent `i` of `scenario` in simulation, on the same seeded streams as `swarmloc run`.
pub fn vehicle(scenario: &Scenario, i: usize) -> Simulated {
    Simulated {
        agent: SimAgent::new(scenario, i, scenario.seed()),
        target: true_emitter_start(scenario, 0, scenario.seed()),
    }
}
