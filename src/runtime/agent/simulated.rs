//! `swarmloc agent --id I`: one simulated UAV. Per tick it steps the true dynamics
//! plus noise with its command and measures the SNR at the new pose, drawing from the
//! same seeded streams as `swarmloc run`.

use crate::runtime::agent::flight::{AgentArgs, AgentPorts, Step, Vehicle, fly};
use anyhow::Result;
use swarmloc_agent::{SimAgent, true_target};

/// The simulated UAV.
struct Simulated {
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

/// Flies agent `--id` in simulation.
pub fn run(args: &AgentArgs) -> Result<()> {
    let ports = AgentPorts::open(args)?;
    let scenario = &ports.scenario;
    let mut sim = Simulated {
        agent: SimAgent::new(scenario, ports.i, scenario.seed),
        target: true_target(scenario, scenario.seed),
    };
    fly(args, ports, &mut sim)
}
