//! `swarmloc score`: the MI score of every joint action of a belief file.

use crate::args::{InputError, ScenarioArgs};
use anyhow::Result;
use clap::{Args, ValueEnum};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;
use swarmloc_common::belief::Belief;
use swarmloc_common::belief::BeliefJson;
use swarmloc_common::{Method, Scenario};
use swarmloc_planner::{Evaluator, Planner, PlannerConfig, joint_action, select_argmax};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EvaluatorChoice {
    Fast,
    Reference,
}

#[derive(Debug, Clone, Args)]
pub struct ScoreArgs {
    /// Belief JSON file (format swarmloc-belief/1); it defines the particle and agent counts.
    #[arg(long, value_name = "FILE")]
    pub belief: PathBuf,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    #[arg(long, value_enum, default_value_t = EvaluatorChoice::Fast)]
    pub evaluator: EvaluatorChoice,
}

#[derive(Debug, Serialize)]
struct ScoreOutput {
    actions: Vec<Vec<f64>>,
    scores: Vec<f64>,
    best: usize,
    elapsed_us: f64,
}

/// `score`'s options, validated: the belief file read and parsed, and the scenario
/// with the belief's particle and agent counts.
pub struct ScoreConfig {
    belief: Belief,
    scenario: Scenario,
    evaluator: Evaluator,
}

impl ScoreConfig {
    /// Reads and validates the belief file and the scenario once.
    pub fn from_args(args: &ScoreArgs) -> Result<Self> {
        let text = std::fs::read_to_string(&args.belief)
            .map_err(|e| InputError(format!("cannot read belief file {}: {e}", args.belief.display())))?;
        let (_, belief) =
            BeliefJson::parse(&text).map_err(|e| InputError(format!("{}: {e}", args.belief.display())))?;
        let mut scenario_args = args.scenario.clone();
        scenario_args.base.agents = Some(belief.layout.n_agents);
        scenario_args.base.particles = Some(belief.layout.n_particles);
        let scenario = scenario_args.load()?;
        if scenario.n_emitters() != 1 {
            return Err(InputError(format!(
                "scenario: a belief file holds one emitter, the scenario has {}",
                scenario.n_emitters()
            ))
            .into());
        }
        let evaluator = match args.evaluator {
            EvaluatorChoice::Fast => Evaluator::Fast,
            EvaluatorChoice::Reference => Evaluator::Reference,
        };
        Ok(Self {
            belief,
            scenario,
            evaluator,
        })
    }
}

pub fn run(cfg: &ScoreConfig) -> Result<()> {
    let (belief, evaluator) = (&cfg.belief, cfg.evaluator);
    // The scenario's noise level sets P in Σ̄ = F Σ Fᵀ + P (level 0: PF-only).
    let mut planner = Planner::new(PlannerConfig::new(&cfg.scenario, Method::Proposed));
    let view = belief.view();
    let start = Instant::now();
    let scores = planner
        .score_all(&view, evaluator)
        .map_err(|e| InputError(e.to_string()))?
        .to_vec();
    let best = select_argmax(&scores);
    let elapsed_us = start.elapsed().as_secs_f64() * 1e6;
    let actions = planner.config().actions.clone();
    let n_v = belief.layout.n_agents;
    let out = ScoreOutput {
        actions: (0..scores.len() as u64)
            .map(|j| {
                joint_action(j, actions.len(), n_v)
                    .into_iter()
                    .map(|a| actions[a])
                    .collect()
            })
            .collect(),
        scores,
        best,
        elapsed_us,
    };
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
