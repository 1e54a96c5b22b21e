//! A restarted estimator's state, rebuilt bit for bit: the run's input log holds what
//! the filter used at every finished tick, so replaying it through the same filter
//! with the same seeded stream gives the exact filter of the estimator that died, and
//! the log's sampled ticks give its tick assembly (who was lost, whom to plan for).
//!
//! Replaying from the prior costs about 0.1 ms per tick reached, so the estimator
//! also checkpoints every [`CHECKPOINT_EVERY`] ticks: the belief after the tick and
//! the word position of its random stream, the filter's whole state for the methods
//! without a move step (`proposed`, `pf-only`; `lookahead`'s move step keeps the whole
//! history, so it replays from the prior). A restarted estimator starts from the
//! newest checkpoint the input log has reached and replays only the ticks after it,
//! through the same functions, so the state is the same bits.

use crate::record::inputlog::{self, Record};
use crate::runtime::estimator::assembly::Replayed;
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use swarmloc_common::belief::Belief;
use swarmloc_common::rng::StreamRng;
use swarmloc_common::{Method, Scenario, wire};
use swarmloc_estimator::{Filter, FilterConfig};
use swarmloc_planner::ActiveAgents;

/// The estimator checkpoints after every tick that is a multiple of this.
pub const CHECKPOINT_EVERY: u32 = 256;

/// The first bytes of a checkpoint file (format 1).
const CHECKPOINT_MAGIC: &[u8; 8] = b"SWLCKPT1";

/// Header bytes before the belief's values: magic, tick (u32), method code (u32),
/// seed (u64), agent count (u32), value count (u64), word position (u128).
const CHECKPOINT_HEADER: usize = 8 + 4 + 4 + 8 + 4 + 8 + 16;

/// The filter's state after a tick: the belief and where its random stream is.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    pub tick: u32,
    /// `ChaCha20Rng::get_word_pos` of the estimator's stream after the tick.
    pub word_pos: u128,
    /// The belief after the tick (the filter's structure-of-arrays slice).
    pub data: Vec<f64>,
}

/// Whether the filter of `method` is its belief and its stream alone (no move step).
pub fn checkpoints(scenario: &Scenario, method: Method) -> bool {
    FilterConfig::new(scenario, method).move_step.is_none()
}

/// The two files checkpoints alternate between, under the run directory's `logs/`:
/// one the input log has reached is there even while the newer one is written, or
/// while the recorder is behind the estimator.
fn checkpoint_path(dir: &Path, tick: u32) -> PathBuf {
    dir.join("logs").join(format!(
        "estimator-checkpoint-{}.bin",
        (tick / CHECKPOINT_EVERY) % 2
    ))
}

/// Writes `cp` of a run of `scenario` and `method` into `dir` (a temporary file renamed
/// over the older checkpoint of its pair, so a crash mid-write leaves the old one).
pub fn write_checkpoint(dir: &Path, scenario: &Scenario, method: Method, cp: &Checkpoint) -> Result<()> {
    let path = checkpoint_path(dir, cp.tick);
    let mut bytes = Vec::with_capacity(CHECKPOINT_HEADER + 8 * cp.data.len());
    bytes.extend_from_slice(CHECKPOINT_MAGIC);
    bytes.extend_from_slice(&cp.tick.to_le_bytes());
    bytes.extend_from_slice(&wire::method_code(method).to_le_bytes());
    bytes.extend_from_slice(&scenario.seed.to_le_bytes());
    bytes.extend_from_slice(&(scenario.n_agents() as u32).to_le_bytes());
    bytes.extend_from_slice(&(cp.data.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&cp.word_pos.to_le_bytes());
    for v in &cp.data {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let tmp = path.with_extension("tmp");
    std::fs::create_dir_all(path.parent().unwrap_or(dir))
        .with_context(|| format!("failed to create {}", dir.display()))?;
    std::fs::write(&tmp, &bytes).with_context(|| format!("failed to write {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("failed to write {}", path.display()))
}

/// The checkpoint in `path`, if it is one of this run (`scenario`, `method`, `len`
/// values); why not otherwise.
fn read_checkpoint(
    path: &Path,
    scenario: &Scenario,
    method: Method,
    len: usize,
) -> Result<Checkpoint, String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    if bytes.len() < CHECKPOINT_HEADER || &bytes[..8] != CHECKPOINT_MAGIC {
        return Err("not a checkpoint of this format".into());
    }
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
    let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().expect("8 bytes"));
    let (tick, code, seed, n_agents) = (u32_at(8), u32_at(12), u64_at(16), u32_at(24));
    let n_values = u64_at(28);
    let word_pos = u128::from_le_bytes(bytes[36..52].try_into().expect("16 bytes"));
    if code != wire::method_code(method) || seed != scenario.seed || n_agents as usize != scenario.n_agents()
    {
        return Err(format!(
            "of method code {code}, seed {seed}, {n_agents} agents, not this run's"
        ));
    }
    if n_values != len as u64 || bytes.len() != CHECKPOINT_HEADER + 8 * len {
        return Err(format!(
            "of {n_values} values in {} bytes, expected {len}",
            bytes.len()
        ));
    }
    let data: Vec<f64> = bytes[CHECKPOINT_HEADER..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect();
    if data.iter().any(|v| !v.is_finite()) {
        return Err("with a value that is not finite".into());
    }
    Ok(Checkpoint { tick, word_pos, data })
}

/// The newest checkpoint in `dir` of this run at or before `last` (the input log's
/// last tick); unusable files are logged and passed over (the log is replayed).
fn newest_checkpoint(
    dir: &Path,
    scenario: &Scenario,
    method: Method,
    len: usize,
    last: u32,
) -> Option<Checkpoint> {
    [0, CHECKPOINT_EVERY]
        .into_iter()
        .filter_map(|t| {
            let path = checkpoint_path(dir, t);
            if !path.exists() {
                return None;
            }
            match read_checkpoint(&path, scenario, method, len) {
                Ok(cp) => Some(cp),
                Err(e) => {
                    tracing::warn!("estimator: ignoring the checkpoint {}: {e}", path.display());
                    None
                }
            }
        })
        .filter(|cp| cp.tick >= 1 && cp.tick <= last)
        .max_by_key(|cp| cp.tick)
}

/// The filter, its stream and the assembly state after the last tick of the input log
/// in `dir` (written by the launcher's recorder for `scenario` and `method`).
pub fn rebuild(scenario: &Scenario, method: Method, dir: &Path) -> Result<(Filter, StreamRng, Replayed)> {
    let n_v = scenario.n_agents();
    let records = inputlog::read(dir)?;
    let mut header = false;
    // The prior of the estimator that died: the starts agents reported are in the log.
    let (mut filter, mut rng) =
        Filter::prior(&inputlog::effective_scenario(scenario, &records, method), method);
    // Start from the newest checkpoint the log has reached, if there is one.
    let last = records
        .iter()
        .filter_map(|r| match r {
            Record::Tick(t) => Some(t.tick),
            Record::Header { .. } | Record::Start { .. } => None,
        })
        .max()
        .unwrap_or(0);
    let checkpoint = checkpoints(scenario, method)
        .then(|| newest_checkpoint(dir, scenario, method, filter.layout().len(), last))
        .flatten();
    let from = checkpoint.as_ref().map_or(0, |cp| cp.tick);
    if let Some(cp) = checkpoint {
        let layout = filter.layout();
        filter = Filter::from_belief(
            FilterConfig::new(scenario, method),
            Belief {
                layout,
                data: cp.data,
            },
        );
        rng.set_word_pos(cp.word_pos);
    }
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
                // Ticks up to the checkpoint are in its belief already.
                if t.tick > from {
                    filter.update(&controls, &samples, &mut rng);
                }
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
            // Taken into the prior above.
            Record::Start { .. } => {}
        }
    }
    if !header {
        bail!("the input log in {} has no header", dir.display());
    }
    if from > 0 {
        tracing::info!(
            "estimator: resumed from the checkpoint of tick {from}, replayed {} tick(s) of the input log",
            r.tick.saturating_sub(from)
        );
    }
    Ok((filter, rng, r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::inputlog::{LogWriter, Sample, TickInputs};

    /// The belief's values, as bits.
    fn bits(f: &Filter) -> Vec<u64> {
        f.belief().data.iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn a_restarted_estimator_builds_its_prior_from_the_logged_start() {
        let mut s = Scenario::default_paper();
        s.filter.particles = 50;
        let method = Method::Proposed;
        let start = [3.0, -4.0, 0.5];
        let tick = TickInputs {
            method,
            tick: 1,
            controls: vec![0.01, -0.01, 0.0, 0.02],
            samples: (0..4)
                .map(|i| Sample {
                    agent: i,
                    bank_rad: 0.0,
                    snr: 2.5 + f64::from(i),
                })
                .collect(),
        };
        let d = tempfile::tempdir().unwrap();
        let mut log = LogWriter::create(d.path()).unwrap();
        log.write(&Record::Header {
            format: inputlog::FORMAT,
            method,
            seed: s.seed,
            n_agents: 4,
        })
        .unwrap();
        log.write(&Record::Start {
            method,
            agent: 2,
            pose: start,
        })
        .unwrap();
        log.write(&Record::Tick(tick.clone())).unwrap();
        drop(log);
        let (rebuilt, _, rep) = rebuild(&s, method, d.path()).unwrap();
        assert_eq!(rep.tick, 1);
        // What the estimator that died did: the prior with agent 2's start, one update.
        let (mut want, mut rng) =
            Filter::prior(&s.with_start(2, &swarmloc_common::Pose::from(start)), method);
        let (controls, samples) = tick.filter_inputs(4);
        want.update(&controls, &samples, &mut rng);
        assert_eq!(bits(&rebuilt), bits(&want));
        // Not the scenario's prior.
        let (mut plain, mut rng) = Filter::prior(&s, method);
        plain.update(&controls, &samples, &mut rng);
        assert_ne!(bits(&rebuilt), bits(&plain));
    }
}
