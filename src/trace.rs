//! A trace row, `trace.csv`'s unit: built in one place from the same f64 values by
//! `swarmloc run` (from its filter and simulated agents) and by the launcher's recorder
//! (from what arrived on the wire), so both write the same bytes.

use nalgebra::Vector2;
use std::fmt::Write as _;
use swarmloc_common::Method;

/// What one tick of one method left behind; tick 0 is the prior, before any command.
#[derive(Debug, Clone, PartialEq)]
pub struct TickRecord {
    pub tick: u32,
    pub method: Method,
    /// ‖θ̂ − θ‖ (m); with several emitters, the mean over emitters.
    pub target_err_m: f64,
    /// Mean over agents of ‖x̂_i − x_i‖, position only (m).
    pub agent_err_m: f64,
    /// θ̂ (emitter 0's with several).
    pub target_est: Vector2<f64>,
    /// N_eff after the weight update, before resampling (the smallest emitter's).
    pub n_eff: f64,
    /// Whether it resampled (any emitter).
    pub resampled: bool,
    /// Bank angle applied this tick, per agent (0 at tick 0).
    pub controls: Vec<f64>,
    /// The SNR each agent measured this tick of each emitter, agent-major (`i · K + e`;
    /// `None` at tick 0 or when missing).
    pub samples: Vec<Option<f64>>,
    /// Mixture-mean position estimate per agent.
    pub agent_est: Vec<Vector2<f64>>,
    /// True position per agent.
    pub agent_true: Vec<Vector2<f64>>,
    /// Per emitter (every emitter, in order).
    pub emitters: Vec<EmitterRow>,
}

/// One emitter's part of a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmitterRow {
    pub est: Vector2<f64>,
    pub truth: Vector2<f64>,
    /// ‖θ̂_e − θ_e‖ (m).
    pub err_m: f64,
    pub n_eff: f64,
    pub resampled: bool,
    /// Its PCRB along the truth (m; NaN where none is computed: the runtime, a trial
    /// without the bound). Not a `trace.csv` column.
    pub pcrb_m: f64,
}

/// What the filter's belief says after a tick: the estimates a row reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimates {
    /// θ̂ per emitter.
    pub targets: Vec<Vector2<f64>>,
    /// Mixture-mean position estimate per agent.
    pub agent_est: Vec<Vector2<f64>>,
    /// Per emitter: N_eff after the weight update, before resampling, and whether it
    /// resampled.
    pub n_eff: Vec<f64>,
    pub resampled: Vec<bool>,
}

/// The truth the errors are measured against: every emitter's position and every
/// agent's (NaN where unknown: a lost agent, a shim without true poses).
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub targets: Vec<Vector2<f64>>,
    pub agents: Vec<Vector2<f64>>,
}

/// The one place a [`TickRecord`] is built: `swarmloc run` calls it with the filter's
/// belief and the simulated world, the launcher's recorder with what arrived on the
/// wire.
pub fn tick_record(
    tick: u32,
    method: Method,
    estimates: Estimates,
    truth: Truth,
    controls: &[f64],
) -> TickRecord {
    let Estimates {
        targets,
        agent_est,
        n_eff,
        resampled,
    } = estimates;
    let agent_true = truth.agents;
    // Over the agents whose true position is known (all of them in a simulation; a
    // lost agent or a shim without true poses is NaN), so NaN only when none is.
    let known = agent_true
        .iter()
        .filter(|t| t.iter().all(|v| v.is_finite()))
        .count();
    let agent_err_m = agent_est
        .iter()
        .zip(&agent_true)
        .filter(|(_, t)| t.iter().all(|v| v.is_finite()))
        .map(|(e, t)| (e - t).norm())
        .sum::<f64>()
        / known as f64;
    let emitters: Vec<EmitterRow> = (0..targets.len())
        .map(|e| EmitterRow {
            est: targets[e],
            truth: truth.targets[e],
            err_m: (targets[e] - truth.targets[e]).norm(),
            n_eff: n_eff[e],
            resampled: resampled[e],
            pcrb_m: f64::NAN,
        })
        .collect();
    let (target_err_m, n_eff, resampled) = match emitters.as_slice() {
        [one] => (one.err_m, one.n_eff, one.resampled),
        all => (
            all.iter().map(|e| e.err_m).sum::<f64>() / all.len() as f64,
            all.iter().map(|e| e.n_eff).fold(f64::INFINITY, f64::min),
            all.iter().any(|e| e.resampled),
        ),
    };
    TickRecord {
        tick,
        method,
        target_err_m,
        agent_err_m,
        target_est: targets[0],
        n_eff,
        resampled,
        controls: controls.to_vec(),
        samples: vec![None; agent_true.len() * targets.len()],
        agent_est,
        agent_true,
        emitters,
    }
}

/// The columns of `trace.csv`: today's for the agents and, for a scenario beyond the
/// paper's one static emitter (several emitters, or one that moves), per emitter its
/// estimate, truth, error and N_eff.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Columns {
    pub n_agents: usize,
    /// `Some(K)`: the per-emitter columns of K emitters.
    pub emitters: Option<usize>,
}

impl Columns {
    /// The columns of a trace of `scenario`.
    pub fn of(scenario: &swarmloc_common::Scenario) -> Self {
        let beyond = scenario.n_emitters() > 1 || scenario.emitters().iter().any(|e| !e.is_static());
        Self {
            n_agents: scenario.n_agents(),
            emitters: beyond.then(|| scenario.n_emitters()),
        }
    }

    /// The paper's columns for `n_agents` agents.
    pub fn paper(n_agents: usize) -> Self {
        Self {
            n_agents,
            emitters: None,
        }
    }
}

/// The header of `trace.csv` with these columns.
pub fn trace_header(columns: Columns) -> String {
    let mut h = String::from("tick,method,target_err_m,agent_err_m,target_x,target_y,n_eff,resampled");
    for i in 0..columns.n_agents {
        write!(h, ",u_{i},est_x_{i},est_y_{i},true_x_{i},true_y_{i}").unwrap();
    }
    for e in 0..columns.emitters.unwrap_or(0) {
        write!(
            h,
            ",err_m_e{e},est_x_e{e},est_y_e{e},true_x_e{e},true_y_e{e},n_eff_e{e}"
        )
        .unwrap();
    }
    h
}

/// One `trace.csv` row with these columns. Floats use Rust's shortest round-trip form,
/// so the text is lossless and identical wherever the numbers are.
pub fn trace_row(r: &TickRecord, columns: Columns) -> String {
    let mut s = format!(
        "{},{},{},{},{},{},{},{}",
        r.tick,
        r.method,
        r.target_err_m,
        r.agent_err_m,
        r.target_est.x,
        r.target_est.y,
        r.n_eff,
        u8::from(r.resampled)
    );
    for i in 0..r.agent_est.len() {
        let (e, t) = (r.agent_est[i], r.agent_true[i]);
        write!(s, ",{},{},{},{},{}", r.controls[i], e.x, e.y, t.x, t.y).unwrap();
    }
    if columns.emitters.is_some() {
        for e in &r.emitters {
            write!(
                s,
                ",{},{},{},{},{},{}",
                e.err_m, e.est.x, e.est.y, e.truth.x, e.truth.y, e.n_eff
            )
            .unwrap();
        }
    }
    s
}

/// The whole trace of methods that ran side by side: per tick, one row per method in
/// the order given.
pub fn trace_csv(methods: &[&[TickRecord]], columns: Columns) -> String {
    let mut out = trace_header(columns);
    out.push('\n');
    let ticks = methods.first().map_or(0, |r| r.len());
    for t in 0..ticks {
        for records in methods {
            out.push_str(&trace_row(&records[t], columns));
            out.push('\n');
        }
    }
    out
}
