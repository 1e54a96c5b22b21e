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
    /// ‖θ̂ − θ‖ (m).
    pub target_err_m: f64,
    /// Mean over agents of ‖x̂_i − x_i‖, position only (m).
    pub agent_err_m: f64,
    pub target_est: Vector2<f64>,
    /// N_eff after the weight update, before resampling.
    pub n_eff: f64,
    pub resampled: bool,
    /// Bank angle applied this tick, per agent (0 at tick 0).
    pub controls: Vec<f64>,
    /// The SNR each agent measured this tick (`None` at tick 0 or when missing).
    pub samples: Vec<Option<f64>>,
    /// Mixture-mean position estimate per agent.
    pub agent_est: Vec<Vector2<f64>>,
    /// True position per agent.
    pub agent_true: Vec<Vector2<f64>>,
}

/// What the filter's belief says after a tick: the estimates a row reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimates {
    pub target_est: Vector2<f64>,
    /// Mixture-mean position estimate per agent.
    pub agent_est: Vec<Vector2<f64>>,
    /// N_eff after the weight update, before resampling.
    pub n_eff: f64,
    pub resampled: bool,
}

/// The one place a [`TickRecord`] is built: `swarmloc run` calls it with the filter's
/// belief and the simulated agents, the launcher's recorder with what arrived on the
/// wire. `target` and `agent_true` are the truth the errors are measured against.
pub fn tick_record(
    tick: u32,
    method: Method,
    estimates: Estimates,
    agent_true: Vec<Vector2<f64>>,
    target: &Vector2<f64>,
    controls: &[f64],
) -> TickRecord {
    let Estimates {
        target_est,
        agent_est,
        n_eff,
        resampled,
    } = estimates;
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
    TickRecord {
        tick,
        method,
        target_err_m: (target_est - target).norm(),
        agent_err_m,
        target_est,
        n_eff,
        resampled,
        controls: controls.to_vec(),
        samples: vec![None; agent_true.len()],
        agent_est,
        agent_true,
    }
}

/// The header of `trace.csv` for `n_agents` agents.
pub fn trace_header(n_agents: usize) -> String {
    let mut h = String::from("tick,method,target_err_m,agent_err_m,target_x,target_y,n_eff,resampled");
    for i in 0..n_agents {
        write!(h, ",u_{i},est_x_{i},est_y_{i},true_x_{i},true_y_{i}").unwrap();
    }
    h
}

/// One `trace.csv` row. Floats use Rust's shortest round-trip form, so the text is
/// lossless and identical wherever the numbers are.
pub fn trace_row(r: &TickRecord) -> String {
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
    s
}

/// The whole trace of methods that ran side by side: per tick, one row per method in
/// the order given.
pub fn trace_csv(methods: &[&[TickRecord]]) -> String {
    let n_agents = methods.first().map_or(0, |r| r[0].agent_est.len());
    let mut out = trace_header(n_agents);
    out.push('\n');
    let ticks = methods.first().map_or(0, |r| r.len());
    for t in 0..ticks {
        for records in methods {
            out.push_str(&trace_row(&records[t]));
            out.push('\n');
        }
    }
    out
}
