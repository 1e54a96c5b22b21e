//! Seeded, portable random streams, one per (seed, role, agent index).
//!
//! Every stream is ChaCha20 keyed by the master seed, on its own ChaCha stream id
//! `role << 32 | index`, so streams never overlap and a run is reproducible on any
//! machine. Nothing in swarmloc draws from any other source.

use rand::SeedableRng;
pub use rand_chacha::ChaCha20Rng as StreamRng;

/// Who draws from a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The target's placement.
    Target,
    /// One agent's motion and sensor noise.
    Agent(usize),
    /// The estimator: the initial particles and every resampling.
    Estimator,
    /// One simulated agent's true starting pose, drawn from N(start, Σ0); drawn only
    /// when the scenario has a start covariance.
    Start(usize),
    /// Emitter e's true start, for e ≥ 1 (emitter 0's is [`Role::Target`]'s), drawn
    /// only when the scenario does not survey it.
    Emitter(usize),
    /// Emitter e's true random walk (a moving emitter's only).
    EmitterWalk(usize),
}

impl Role {
    fn stream_id(self) -> u64 {
        match self {
            Role::Target => 1 << 32,
            Role::Agent(i) => (2 << 32) | i as u64,
            Role::Estimator => 3 << 32,
            Role::Start(i) => (4 << 32) | i as u64,
            Role::Emitter(e) => (5 << 32) | e as u64,
            Role::EmitterWalk(e) => (6 << 32) | e as u64,
        }
    }
}

/// The stream of `role` under master seed `seed`.
pub fn stream(seed: u64, role: Role) -> StreamRng {
    let mut rng = StreamRng::seed_from_u64(seed);
    rng.set_stream(role.stream_id());
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_differ_by_role_and_repeat_by_seed() {
        let a: u64 = stream(7, Role::Agent(0)).random();
        let b: u64 = stream(7, Role::Agent(1)).random();
        let t: u64 = stream(7, Role::Target).random();
        assert_ne!(a, b);
        assert_ne!(a, t);
        assert_eq!(a, stream(7, Role::Agent(0)).random::<u64>());
        assert_ne!(a, stream(8, Role::Agent(0)).random::<u64>());
    }
}
