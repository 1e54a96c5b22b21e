//! Beliefs to plan on, for the criterion bench and the `plan_step` example: the
//! default scenario with one emitter or three (static, drawn over the region), warmed
//! by the closed loop (plan, move and measure every emitter, update with the planner's
//! predictions) for some ticks of seed 1.

use swarmloc_agent::{SimAgent, TrueEmitters};
use swarmloc_common::scenario::{EmitterObjective, TargetSpec};
use swarmloc_common::{Belief, BeliefView, Method, Scenario};
use swarmloc_estimator::Filter;
use swarmloc_planner::{Plan, Planner, PlannerConfig};

/// How many emitters, and the objective with several.
#[derive(Debug, Clone, Copy)]
pub struct Variant {
    pub emitters: usize,
    pub objective: EmitterObjective,
}

impl Variant {
    pub fn name(&self) -> String {
        match (self.emitters, self.objective) {
            (1, _) => "1".to_string(),
            (k, EmitterObjective::Joint) => format!("{k}-joint"),
            (k, EmitterObjective::Sum) => format!("{k}-sum"),
        }
    }

    /// From a name of [`Self::name`]'s.
    #[allow(dead_code)]
    pub fn parse(s: &str) -> Option<Self> {
        VARIANTS.into_iter().find(|v| v.name() == s)
    }
}

pub const VARIANTS: [Variant; 3] = [
    Variant {
        emitters: 1,
        objective: EmitterObjective::Joint,
    },
    Variant {
        emitters: 3,
        objective: EmitterObjective::Joint,
    },
    Variant {
        emitters: 3,
        objective: EmitterObjective::Sum,
    },
];

/// The scenario: the default with `n_p` particles (per emitter), `n_v` agents, seed 1.
pub fn scenario(variant: Variant, n_p: usize, n_v: usize) -> Scenario {
    Scenario::default_paper()
        .modified(|f| {
            f.filter.particles = n_p;
            f.agents.count = n_v;
            f.seed = 1;
            f.planner.emitters = variant.objective;
            if variant.emitters > 1 {
                f.targets = (0..variant.emitters)
                    .map(|e| TargetSpec {
                        id: format!("emitter-{e}"),
                        x_m: None,
                        y_m: None,
                        prior: Default::default(),
                        motion: Default::default(),
                        sigma_mps: None,
                        period_ticks: 1,
                        phase_ticks: 0,
                        range_m: None,
                    })
                    .collect();
            }
        })
        .expect("a valid scenario")
}

/// The belief after `ticks` ticks of the closed loop, and the planner that planned them.
pub fn warmed(variant: Variant, n_p: usize, n_v: usize, ticks: u32) -> (Belief, Planner) {
    closed_loop(variant, n_p, n_v, ticks, |planner, belief, tick| {
        planner.plan_at(belief, tick)
    })
}

/// The closed loop for `ticks` ticks, each plan made by `plan` (the planner, the
/// belief, the planned tick); the last belief and the planner.
pub fn closed_loop(
    variant: Variant,
    n_p: usize,
    n_v: usize,
    ticks: u32,
    mut plan: impl FnMut(&mut Planner, &BeliefView<'_>, u32) -> Plan,
) -> (Belief, Planner) {
    let s = scenario(variant, n_p, n_v);
    let k = s.n_emitters();
    let mut agents: Vec<SimAgent> = (0..n_v).map(|i| SimAgent::new(&s, i, 1)).collect();
    let mut truth = TrueEmitters::new(&s, 1);
    let (mut f, mut rng) = Filter::prior(&s, Method::Proposed);
    let mut planner = Planner::new(PlannerConfig::new(&s, Method::Proposed));
    let mut z = vec![None; n_v * k];
    for tick in 1..=ticks {
        let plan = plan(&mut planner, &f.belief(), tick);
        truth.advance();
        for (i, a) in agents.iter_mut().enumerate() {
            a.step_all(plan.controls[i], &truth, &mut z[i * k..(i + 1) * k]);
        }
        f.update_with(&plan.controls, &z, &mut rng, planner.predictions());
    }
    let belief = Belief {
        layout: f.belief().layout,
        data: f.belief().data.to_vec(),
    };
    (belief, planner)
}
