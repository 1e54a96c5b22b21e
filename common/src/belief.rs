//! The belief: the filter's whole state, as one flat `[f64]` in structure-of-arrays
//! layout. The estimator updates it in place, the planner reads it in place, and the
//! multi-process runtime ships exactly this slice.
//!
//! With K emitters the belief is K emitter beliefs one after the other, emitter e's
//! starting at `e · n_p · (3 + 9 n_v)`: each its own particle set over that emitter's
//! θ, its weights and, per particle, every agent's EKF (docs/emitters.md). One
//! emitter's belief, for `n_p` particles and `n_v` agents, every block `n_p` values
//! long, block `b` starting at `b · n_p`:
//!
//! | block | content |
//! |---|---|
//! | 0 | θx of every particle (m) |
//! | 1 | θy of every particle (m) |
//! | 2 | normalized weight w of every particle |
//! | 3 + 9i + 0..3 | agent i's EKF mean μ: x (m), y (m), ψ (rad) |
//! | 3 + 9i + 3..9 | agent i's EKF covariance Σ, upper triangle: xx, xy, xψ, yy, yψ, ψψ |
//!
//! Total length `K · n_p · (3 + 9 n_v)`; with one emitter, the paper's belief. The
//! covariance is stored once per pair, so it is symmetric by construction.

use crate::models::Pose;
use nalgebra::{Matrix3, Vector2};
use serde::{Deserialize, Serialize};

/// Blocks per agent: 3 mean components and 6 covariance entries.
pub const AGENT_BLOCKS: usize = 9;
/// Blocks before the first agent's: θx, θy, w.
pub const TARGET_BLOCKS: usize = 3;

/// Offsets of the blocks of a belief with the given counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BeliefLayout {
    pub n_particles: usize,
    pub n_agents: usize,
    /// K: how many emitter beliefs follow one another (1: the paper's belief).
    pub n_emitters: usize,
}

impl BeliefLayout {
    /// One emitter's belief.
    pub fn new(n_particles: usize, n_agents: usize) -> Self {
        Self::with_emitters(n_particles, n_agents, 1)
    }

    /// `n_emitters` emitter beliefs of `n_particles` particles and `n_agents` agents.
    pub fn with_emitters(n_particles: usize, n_agents: usize, n_emitters: usize) -> Self {
        Self {
            n_particles,
            n_agents,
            n_emitters,
        }
    }

    /// Number of f64 values in the slice.
    pub fn len(&self) -> usize {
        self.n_emitters * self.emitter_len()
    }

    /// Number of f64 values in one emitter's belief.
    pub fn emitter_len(&self) -> usize {
        self.n_particles * (TARGET_BLOCKS + AGENT_BLOCKS * self.n_agents)
    }

    /// The range of emitter e's belief in the slice.
    pub fn emitter(&self, e: usize) -> std::ops::Range<usize> {
        e * self.emitter_len()..(e + 1) * self.emitter_len()
    }

    /// The layout of one emitter's belief (what [`BeliefView::emitter`] views).
    pub fn one_emitter(&self) -> Self {
        Self::new(self.n_particles, self.n_agents)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The range of block `b` of a one-emitter belief (of emitter 0's otherwise: views
    /// of several emitters read through [`BeliefView::emitter`]).
    #[inline]
    pub fn block(&self, b: usize) -> std::ops::Range<usize> {
        debug_assert_eq!(self.n_emitters, 1, "a block of one emitter's belief");
        b * self.n_particles..(b + 1) * self.n_particles
    }

    /// The first block of agent `i`.
    #[inline]
    pub fn agent_base(&self, i: usize) -> usize {
        TARGET_BLOCKS + AGENT_BLOCKS * i
    }
}

/// The estimates a trace row reads, from any belief: each emitter's θ̂ = Σ w θ and
/// each agent's position, its mixture mean Σ w μ (with several emitters, the mean of
/// the emitter beliefs' mixture means, in emitter order).
#[derive(Debug, Clone, PartialEq)]
pub struct Estimates {
    pub targets: Vec<Vector2<f64>>,
    pub agents: Vec<Vector2<f64>>,
}

#[inline]
fn sym(s: [f64; 6]) -> Matrix3<f64> {
    Matrix3::new(s[0], s[1], s[2], s[1], s[3], s[4], s[2], s[4], s[5])
}

/// One agent's EKF state as its nine blocks store it: μ, then Σ's upper triangle.
#[inline]
pub fn pack_agent(mu: &Pose, sigma: &Matrix3<f64>) -> [f64; AGENT_BLOCKS] {
    [
        mu.x,
        mu.y,
        mu.z,
        sigma[(0, 0)],
        sigma[(0, 1)],
        sigma[(0, 2)],
        sigma[(1, 1)],
        sigma[(1, 2)],
        sigma[(2, 2)],
    ]
}

/// The inverse of [`pack_agent`].
#[inline]
pub fn unpack_agent(v: &[f64; AGENT_BLOCKS]) -> (Pose, Matrix3<f64>) {
    (
        Pose::new(v[0], v[1], v[2]),
        sym([v[3], v[4], v[5], v[6], v[7], v[8]]),
    )
}

/// A read-only view of a belief slice.
#[derive(Debug, Clone, Copy)]
pub struct BeliefView<'a> {
    pub layout: BeliefLayout,
    pub data: &'a [f64],
}

impl<'a> BeliefView<'a> {
    /// Wraps `data`; `None` when its length does not match the layout.
    pub fn new(layout: BeliefLayout, data: &'a [f64]) -> Option<Self> {
        (data.len() == layout.len()).then_some(Self { layout, data })
    }

    /// Emitter e's belief.
    #[inline]
    pub fn emitter(&self, e: usize) -> BeliefView<'a> {
        BeliefView {
            layout: self.layout.one_emitter(),
            data: &self.data[self.layout.emitter(e)],
        }
    }

    /// Every emitter's belief, in index order.
    pub fn emitters(&self) -> impl ExactSizeIterator<Item = BeliefView<'a>> + '_ {
        (0..self.layout.n_emitters).map(|e| self.emitter(e))
    }

    /// Each emitter's θ̂ and each agent's position estimate ([`Estimates`]); with one
    /// emitter, exactly [`Self::position_estimates`]'s values.
    pub fn estimates(&self) -> Estimates {
        let targets = self.emitters().map(|b| b.target_mean()).collect();
        let n_e = self.layout.n_emitters;
        let agents = (0..self.layout.n_agents)
            .map(|i| {
                if n_e == 1 {
                    return self.agent_mean(i).xy();
                }
                let sum = self
                    .emitters()
                    .fold(Vector2::zeros(), |acc, b| acc + b.agent_mean(i).xy());
                sum / n_e as f64
            })
            .collect();
        Estimates { targets, agents }
    }

    #[inline]
    pub fn block(&self, b: usize) -> &'a [f64] {
        &self.data[self.layout.block(b)]
    }
    pub fn theta_x(&self) -> &'a [f64] {
        self.block(0)
    }
    pub fn theta_y(&self) -> &'a [f64] {
        self.block(1)
    }
    pub fn weights(&self) -> &'a [f64] {
        self.block(2)
    }

    /// Particle k's target hypothesis.
    #[inline]
    pub fn theta(&self, k: usize) -> Vector2<f64> {
        Vector2::new(self.theta_x()[k], self.theta_y()[k])
    }

    /// Agent i's EKF mean under particle k.
    #[inline]
    pub fn mu(&self, i: usize, k: usize) -> Pose {
        debug_assert_eq!(self.layout.n_emitters, 1, "a mean of one emitter's belief");
        let b = self.layout.agent_base(i);
        let n = self.layout.n_particles;
        Pose::new(
            self.data[b * n + k],
            self.data[(b + 1) * n + k],
            self.data[(b + 2) * n + k],
        )
    }

    /// Agent i's EKF covariance under particle k.
    #[inline]
    pub fn sigma(&self, i: usize, k: usize) -> Matrix3<f64> {
        debug_assert_eq!(self.layout.n_emitters, 1, "a covariance of one emitter's belief");
        let b = self.layout.agent_base(i) + 3;
        let n = self.layout.n_particles;
        sym(std::array::from_fn(|c| self.data[(b + c) * n + k]))
    }

    /// Weighted mean target θ̂ = Σ w θ, summed in particle order.
    pub fn target_mean(&self) -> Vector2<f64> {
        let w = self.weights();
        let (tx, ty) = (self.theta_x(), self.theta_y());
        (0..w.len()).fold(Vector2::zeros(), |acc, k| acc + Vector2::new(tx[k], ty[k]) * w[k])
    }

    /// Weighted target covariance Σ w (θ − θ̂)(θ − θ̂)ᵀ.
    pub fn target_cov(&self) -> nalgebra::Matrix2<f64> {
        let m = self.target_mean();
        let w = self.weights();
        (0..w.len()).fold(nalgebra::Matrix2::zeros(), |acc, k| {
            let d = self.theta(k) - m;
            acc + d * d.transpose() * w[k]
        })
    }

    /// Agent i's mixture mean x̂ = Σ w μ alone (the same value as in
    /// [`Self::agent_moments`], without the covariance's cost).
    pub fn agent_mean(&self, i: usize) -> Pose {
        let w = self.weights();
        (0..w.len()).fold(Pose::zeros(), |acc, k| acc + self.mu(i, k) * w[k])
    }

    /// Agent i's mixture mean x̂ = Σ w μ and covariance Σ w (Σ + (μ − x̂)(μ − x̂)ᵀ).
    pub fn agent_moments(&self, i: usize) -> (Pose, Matrix3<f64>) {
        let w = self.weights();
        let mean = self.agent_mean(i);
        let cov = (0..w.len()).fold(Matrix3::zeros(), |acc, k| {
            let d = self.mu(i, k) - mean;
            acc + (self.sigma(i, k) + d * d.transpose()) * w[k]
        });
        (mean, cov)
    }

    /// The estimates a trace row reads: θ̂ and every agent's mixture-mean position
    /// (position only). `run` reads them from its filter, the estimator process ships
    /// exactly these values to the recorder.
    pub fn position_estimates(&self) -> (Vector2<f64>, Vec<Vector2<f64>>) {
        let agents = (0..self.layout.n_agents)
            .map(|i| self.agent_mean(i).xy())
            .collect();
        (self.target_mean(), agents)
    }

    /// N_eff = 1 / Σ w².
    pub fn n_eff(&self) -> f64 {
        1.0 / self.weights().iter().map(|w| w * w).sum::<f64>()
    }
}

/// An owned belief.
#[derive(Debug, Clone, PartialEq)]
pub struct Belief {
    pub layout: BeliefLayout,
    pub data: Vec<f64>,
}

impl Belief {
    pub fn zeros(layout: BeliefLayout) -> Self {
        Self {
            layout,
            data: vec![0.0; layout.len()],
        }
    }

    pub fn view(&self) -> BeliefView<'_> {
        BeliefView {
            layout: self.layout,
            data: &self.data,
        }
    }

    /// Sets agent i's mean and covariance under particle k (upper triangle of `sigma`)
    /// in emitter 0's belief.
    pub fn set_agent(&mut self, i: usize, k: usize, mu: &Pose, sigma: &Matrix3<f64>) {
        self.set_agent_of(0, i, k, mu, sigma);
    }

    /// [`Self::set_agent`] in emitter e's belief.
    pub fn set_agent_of(&mut self, e: usize, i: usize, k: usize, mu: &Pose, sigma: &Matrix3<f64>) {
        let b = self.layout.agent_base(i);
        let n = self.layout.n_particles;
        let base = self.layout.emitter(e).start;
        for (c, v) in pack_agent(mu, sigma).into_iter().enumerate() {
            self.data[base + (b + c) * n + k] = v;
        }
    }
}

/// The tag of the belief JSON format.
pub const BELIEF_JSON_FORMAT: &str = "swarmloc-belief/1";

/// Errors reading a belief file.
#[derive(Debug, thiserror::Error)]
pub enum BeliefJsonError {
    /// Occurs when the text is not JSON of the belief's shape.
    #[error("belief: {0}")]
    Json(String),
    /// Occurs when a field has the wrong length, a non-finite value or a bad value.
    #[error("belief: `{field}` {problem}")]
    Invalid { field: &'static str, problem: String },
}

/// The belief file: `{"format": "swarmloc-belief/1", "tick": t, "particles": [[x, y], …],
/// "weights": [w, …], "agent_means": [[[x, y, ψ] per agent] per particle],
/// "agent_covs": [[[9 numbers, row-major] per agent] per particle]}`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeliefJson {
    pub format: String,
    pub tick: u64,
    pub particles: Vec<[f64; 2]>,
    pub weights: Vec<f64>,
    pub agent_means: Vec<Vec<[f64; 3]>>,
    pub agent_covs: Vec<Vec<[f64; 9]>>,
}

impl BeliefJson {
    pub fn from_belief(b: &BeliefView<'_>, tick: u64) -> Self {
        let (n_p, n_v) = (b.layout.n_particles, b.layout.n_agents);
        Self {
            format: BELIEF_JSON_FORMAT.to_string(),
            tick,
            particles: (0..n_p).map(|k| [b.theta_x()[k], b.theta_y()[k]]).collect(),
            weights: b.weights().to_vec(),
            agent_means: (0..n_p)
                .map(|k| (0..n_v).map(|i| b.mu(i, k).into()).collect())
                .collect(),
            agent_covs: (0..n_p)
                .map(|k| {
                    (0..n_v)
                        .map(|i| std::array::from_fn(|c| b.sigma(i, k)[(c / 3, c % 3)]))
                        .collect()
                })
                .collect(),
        }
    }

    /// Parses and checks a belief file; returns the tick and the belief.
    pub fn parse(text: &str) -> Result<(u64, Belief), BeliefJsonError> {
        let j: BeliefJson = serde_json::from_str(text)
            .map_err(|e| BeliefJsonError::Json(e.to_string().replace('\n', "\\n").replace('\r', "\\r")))?;
        j.into_belief()
    }

    fn into_belief(self) -> Result<(u64, Belief), BeliefJsonError> {
        let bad = |field, problem: String| BeliefJsonError::Invalid { field, problem };
        if self.format != BELIEF_JSON_FORMAT {
            return Err(bad(
                "format",
                format!("must be \"{BELIEF_JSON_FORMAT}\", got {:?}", self.format),
            ));
        }
        let n_p = self.particles.len();
        if n_p == 0 {
            return Err(bad("particles", "must not be empty".into()));
        }
        if self.weights.len() != n_p {
            return Err(bad(
                "weights",
                format!("has {} entries for {n_p} particles", self.weights.len()),
            ));
        }
        if self.agent_means.len() != n_p {
            return Err(bad(
                "agent_means",
                format!("has {} entries for {n_p} particles", self.agent_means.len()),
            ));
        }
        if self.agent_covs.len() != n_p {
            return Err(bad(
                "agent_covs",
                format!("has {} entries for {n_p} particles", self.agent_covs.len()),
            ));
        }
        let n_v = self.agent_means[0].len();
        if n_v == 0 || n_v > crate::scenario::MAX_AGENTS {
            return Err(bad(
                "agent_means",
                format!(
                    "must have 1..={} agents per particle, got {n_v}",
                    crate::scenario::MAX_AGENTS
                ),
            ));
        }
        if let Some(k) =
            (0..n_p).find(|&k| self.agent_means[k].len() != n_v || self.agent_covs[k].len() != n_v)
        {
            return Err(bad(
                "agent_covs",
                format!("particle {k} does not have {n_v} agents in both agent_means and agent_covs"),
            ));
        }
        let all_finite = self
            .particles
            .iter()
            .flatten()
            .chain(&self.weights)
            .chain(self.agent_means.iter().flatten().flatten())
            .chain(self.agent_covs.iter().flatten().flatten())
            .all(|v| v.is_finite());
        if !all_finite {
            return Err(bad(
                "particles",
                "or another array holds a non-finite number".into(),
            ));
        }
        if let Some(w) = self.weights.iter().find(|w| **w < 0.0) {
            return Err(bad("weights", format!("must be >= 0, got {w}")));
        }
        let sum: f64 = self.weights.iter().sum();
        if (sum - 1.0).abs() > 1e-6 {
            return Err(bad("weights", format!("must sum to 1, got {sum}")));
        }
        let mut b = Belief::zeros(BeliefLayout::new(n_p, n_v));
        for k in 0..n_p {
            b.data[k] = self.particles[k][0];
            b.data[n_p + k] = self.particles[k][1];
            b.data[2 * n_p + k] = self.weights[k];
            for i in 0..n_v {
                let c = Matrix3::from_row_slice(&self.agent_covs[k][i]);
                if (c - c.transpose()).abs().max() > 1e-9 * (1.0 + c.abs().max()) {
                    return Err(bad(
                        "agent_covs",
                        format!("particle {k} agent {i} is not symmetric"),
                    ));
                }
                b.set_agent(i, k, &Pose::from(self.agent_means[k][i]), &c);
            }
        }
        Ok((self.tick, b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_belief() -> Belief {
        let mut b = Belief::zeros(BeliefLayout::new(3, 2));
        for k in 0..3 {
            b.data[k] = k as f64;
            b.data[3 + k] = -(k as f64);
            b.data[6 + k] = [0.2, 0.3, 0.5][k];
            for i in 0..2 {
                let s = Matrix3::new(1.0, 0.1, 0.2, 0.1, 2.0, 0.3, 0.2, 0.3, 3.0) * (k + i + 1) as f64;
                b.set_agent(i, k, &Pose::new(i as f64, k as f64, 0.5), &s);
            }
        }
        b
    }

    #[test]
    fn belief_json_round_trips_exactly() {
        let b = sample_belief();
        let text = serde_json::to_string(&BeliefJson::from_belief(&b.view(), 9)).unwrap();
        let (tick, back) = BeliefJson::parse(&text).unwrap();
        assert_eq!((tick, back), (9, b));
    }

    #[test]
    fn malformed_belief_files_name_the_field() {
        let b = sample_belief();
        let mut j = BeliefJson::from_belief(&b.view(), 0);
        j.weights.pop();
        let e = BeliefJson::parse(&serde_json::to_string(&j).unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("weights"), "{e}");
        let e = BeliefJson::parse("{\"format\": 3}").unwrap_err().to_string();
        assert!(e.starts_with("belief:") && !e.contains('\n'), "{e}");
    }

    proptest::proptest! {
        /// Arbitrary bytes are an error or a belief, never a panic.
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..300)) {
            let _ = BeliefJson::parse(&String::from_utf8_lossy(&bytes));
        }

        /// A valid file with one character changed is an error or a belief, never a panic.
        #[test]
        fn a_corrupted_belief_file_never_panics(pos in 0usize..2000, c in proptest::char::any()) {
            let text = serde_json::to_string(&BeliefJson::from_belief(&sample_belief().view(), 1)).unwrap();
            let mut chars: Vec<char> = text.chars().collect();
            let i = pos % chars.len();
            chars[i] = c;
            let corrupted: String = chars.into_iter().collect();
            if let Err(e) = BeliefJson::parse(&corrupted) {
                proptest::prop_assert!(!e.to_string().contains('\n'));
            }
        }
    }

    #[test]
    fn agent_moments_mix_means_and_covariances() {
        let b = sample_belief();
        let (m, c) = b.view().agent_moments(0);
        assert!((m.y - (0.3 + 1.0)).abs() < 1e-12);
        assert!((c - c.transpose()).abs().max() < 1e-12);
    }
}
