//! A restarted estimator's state, rebuilt bit for bit: the run's input log holds what
//! the filter used at every finished tick, so replaying it through the same filter
//! with the same seeded stream gives the exact filter of the estimator that died, and
//! the log's sampled ticks give its tick assembly (who was lost, whom to plan for).

use crate::record::inputlog::{self, Record};
use crate::runtime::estimator::assembly::Replayed;
use anyhow::{Result, bail};
use std::path::Path;
use swarmloc_common::rng::StreamRng;
use swarmloc_common::{Method, Scenario};
use swarmloc_estimator::Filter;
use swarmloc_planner::ActiveAgents;

/// The filter, its stream and the assembly state after the last tick of the input log
/// in `dir` (written by the launcher's recorder for `scenario` and `method`).
pub fn rebuild(scenario: &Scenario, method: Method, dir: &Path) -> Result<(Filter, StreamRng, Replayed)> {
    let n_v = scenario.n_agents();
    let records = inputlog::read(dir)?;
    let mut header = false;
    let (mut filter, mut rng) = Filter::prior(scenario, method);
    let mut r = Replayed {
        tick: 0,
        last_sampled: vec![0; n_v],
        sampled_at_last: vec![true; n_v],
        controls: vec![0.0; n_v],
        active: Some(ActiveAgents::new(n_v)),
    };
    for rec in &records {
        match rec {
            Record::Header {
                method: m,
                seed,
                n_agents,
                ..
            } => {
                if *m != method || *seed != scenario.seed || *n_agents as usize != n_v {
                    bail!(
                        "the input log in {} is of {m}, seed {seed}, {n_agents} agents, not this run's \
                         {method}, seed {}, {n_v} agents",
                        dir.display(),
                        scenario.seed
                    );
                }
                header = true;
            }
            Record::Tick(t) => {
                if !header || t.method != method || t.tick != r.tick + 1 {
                    bail!(
                        "the input log in {} is out of sequence at tick {} (after tick {})",
                        dir.display(),
                        t.tick,
                        r.tick
                    );
                }
                let (controls, samples) = t.filter_inputs(n_v);
                filter.update(&controls, &samples, &mut rng);
                r.tick = t.tick;
                for (i, z) in samples.iter().enumerate() {
                    r.sampled_at_last[i] = z.is_some();
                    if z.is_some() {
                        r.last_sampled[i] = t.tick;
                    }
                }
                if let Some(a) = &mut r.active {
                    a.update(samples.iter().map(Option::is_some));
                }
                r.controls = controls;
            }
        }
    }
    if !header {
        bail!("the input log in {} has no header", dir.display());
    }
    Ok((filter, rng, r))
}
