//! A restarted estimator's state, rebuilt bit for bit: the run's input log holds what
//! the filter used at every finished tick, so replaying it through the same filter
//! with the same seeded stream gives the exact filter of the estimator that died, and
//! the log's sampled ticks give its tick assembly (who was lost, whom to plan for).
//!
//! Replaying from the prior costs about 0.1 ms per tick reached, so the estimator
//! also checkpoints every [`CHECKPOINT_EVERY`] ticks: the belief after the tick, the
//! word position of its random stream and the assembly's state ([`Replayed`]), and for
//! `lookahead` its move step's state ([`MoveState`]: the inputs so far, which every
//! move reruns, and each particle's log-likelihood of them), the filter's whole state.
//! The recorder indexes the input log at the same ticks (`logs/inputs-index.bin`: where the
//! record after the tick starts). A restarted estimator starts from the newest
//! checkpoint the index has reached, reads the log's header and only the records after
//! that offset, and replays them through the same functions, so the state is the same
//! bits and what it replays is bounded by [`CHECKPOINT_EVERY`] ticks, not by the run's
//! length (for `lookahead` what it reads grows with the run, as each of its ticks' cost
//! does: the move step's history is 2 n_v values per tick).

use crate::record::inputlog::{self, Record};
use crate::runtime::estimator::assembly::Replayed;
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use swarmloc_common::belief::{AGENT_BLOCKS, Belief};
use swarmloc_common::rng::StreamRng;
use swarmloc_common::{Method, Scenario, wire};
use swarmloc_estimator::{Filter, FilterConfig, FixedBank, MoveState};
use swarmloc_planner::ActiveAgents;

/// The estimator checkpoints after every tick that is a multiple of this, and the
/// recorder indexes the input log at the same ticks.
pub const CHECKPOINT_EVERY: u32 = 64;

/// The input log's offset index, under the run directory's `logs/`.
pub const INDEX_NAME: &str = "inputs-index.bin";

/// The first bytes of a checkpoint file (format 2: with the assembly's state).
const CHECKPOINT_MAGIC: &[u8; 8] = b"SWLCKPT2";

/// Header bytes before the per-agent state: magic, tick (u32), method code (u32),
/// seed (u64), agent count (u32), value count (u64), word position (u128).
const CHECKPOINT_HEADER: usize = 8 + 4 + 4 + 8 + 4 + 8 + 16;

/// Bytes per agent after the header: last sampled tick (u32), sampled at the tick
/// (u8), ticks missed in a row (u32), the bank angle used (f64). The belief's values
/// (f64) follow, and then, for a method with a move step, its state: ticks (u64),
/// θ-independent bank (u8), moves (u64), accepted (u64), then as f64 the initial EKFs
/// (n_v · 9), the turns and the SNRs (ticks · n_v each), each particle's log L(θ) and,
/// with a θ-independent bank, its μ̄ (ticks · n_v · 3) and last states (n_v · 9).
const CHECKPOINT_PER_AGENT: usize = 4 + 1 + 4 + 8;

/// The move state's counts before its values.
const MOVE_HEADER: usize = 8 + 1 + 8 + 8;

/// The filter's state after a tick: the belief, where its random stream is, and what
/// the tick assembly derives from the ticks so far.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    pub tick: u32,
    /// `ChaCha20Rng::get_word_pos` of the estimator's stream after the tick.
    pub word_pos: u128,
    /// The belief after the tick (the filter's structure-of-arrays slice).
    pub data: Vec<f64>,
    /// The move step's state after the tick (`lookahead`; `None` without a move step).
    pub moves: Option<MoveState>,
    /// The assembly's state after the tick (`replayed.tick == tick`).
    pub replayed: Replayed,
}

/// Where the recorder writes the input log's index for a run directory `dir`.
pub fn index_path(dir: &Path) -> PathBuf {
    dir.join("logs").join(INDEX_NAME)
}

/// Whether the filter of `method` has a move step, whose state a checkpoint holds.
fn has_moves(scenario: &Scenario, method: Method) -> bool {
    FilterConfig::new(scenario, method).move_step.is_some()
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

/// Removes the checkpoints an earlier run left in `dir` (a reused output directory):
/// a restarted estimator of this run must never find one of another run.
pub fn remove_checkpoints(dir: &Path) {
    for t in [0, CHECKPOINT_EVERY] {
        let p = checkpoint_path(dir, t);
        let _ = std::fs::remove_file(p.with_extension("tmp"));
        let _ = std::fs::remove_file(p);
    }
}

/// Writes `cp` of a run of `scenario` and `method` into `dir` (a temporary file renamed
/// over the older checkpoint of its pair, so a crash mid-write leaves the old one).
pub fn write_checkpoint(dir: &Path, scenario: &Scenario, method: Method, cp: &Checkpoint) -> Result<()> {
    let path = checkpoint_path(dir, cp.tick);
    let n_v = scenario.n_agents();
    let r = &cp.replayed;
    let missed = r.active.as_ref().map(|a| a.missed().to_vec());
    if r.tick != cp.tick
        || r.last_sampled.len() != n_v
        || r.sampled_at_last.len() != n_v
        || r.controls.len() != n_v
        || missed.as_ref().is_none_or(|m| m.len() != n_v)
        || cp.moves.is_some() != has_moves(scenario, method)
    {
        bail!(
            "a checkpoint of tick {} with an assembly state of another shape",
            cp.tick
        );
    }
    let missed = missed.unwrap_or_default();
    let mut bytes = Vec::with_capacity(CHECKPOINT_HEADER + n_v * CHECKPOINT_PER_AGENT + 8 * cp.data.len());
    bytes.extend_from_slice(CHECKPOINT_MAGIC);
    bytes.extend_from_slice(&cp.tick.to_le_bytes());
    bytes.extend_from_slice(&wire::method_code(method).to_le_bytes());
    bytes.extend_from_slice(&scenario.seed().to_le_bytes());
    bytes.extend_from_slice(&(scenario.n_agents() as u32).to_le_bytes());
    bytes.extend_from_slice(&(cp.data.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&cp.word_pos.to_le_bytes());
    for (i, m) in missed.iter().enumerate() {
        bytes.extend_from_slice(&r.last_sampled[i].to_le_bytes());
        bytes.push(u8::from(r.sampled_at_last[i]));
        bytes.extend_from_slice(&m.to_le_bytes());
        bytes.extend_from_slice(&r.controls[i].to_le_bytes());
    }
    for v in &cp.data {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    if let Some(m) = &cp.moves {
        write_moves(&mut bytes, m, n_v);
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
    if code != wire::method_code(method)
        || seed != scenario.seed()
        || n_agents as usize != scenario.n_agents()
    {
        return Err(format!(
            "of method code {code}, seed {seed}, {n_agents} agents, not this run's"
        ));
    }
    let n_v = n_agents as usize;
    let values_at = CHECKPOINT_HEADER + n_v * CHECKPOINT_PER_AGENT;
    let moves_at = values_at + 8 * len;
    let with_moves = has_moves(scenario, method);
    if n_values != len as u64 || bytes.len() < moves_at || (!with_moves && bytes.len() != moves_at) {
        return Err(format!(
            "of {n_values} values in {} bytes, expected {len}",
            bytes.len()
        ));
    }
    let mut r = Replayed::start(n_v);
    let mut missed = vec![0; n_v];
    r.tick = tick;
    for (i, m) in missed.iter_mut().enumerate() {
        let o = CHECKPOINT_HEADER + i * CHECKPOINT_PER_AGENT;
        r.last_sampled[i] = u32_at(o);
        r.sampled_at_last[i] = match bytes[o + 4] {
            0 => false,
            1 => true,
            b => return Err(format!("with a flag of {b} for agent {i}")),
        };
        *m = u32_at(o + 5);
        r.controls[i] = f64::from_le_bytes(bytes[o + 9..o + 17].try_into().expect("8 bytes"));
        if r.last_sampled[i] > tick || !r.controls[i].is_finite() {
            return Err(format!("with an assembly state for agent {i} that no run has"));
        }
    }
    r.active = Some(ActiveAgents::from_missed(missed));
    let data = f64s(&bytes[values_at..moves_at]);
    if data.iter().any(|v| !v.is_finite()) {
        return Err("with a value that is not finite".into());
    }
    let n_p = len / (swarmloc_common::belief::TARGET_BLOCKS + AGENT_BLOCKS * n_v);
    let moves = if with_moves {
        Some(read_moves(&bytes[moves_at..], n_v, n_p, tick)?)
    } else {
        None
    };
    Ok(Checkpoint {
        tick,
        word_pos,
        data,
        moves,
        replayed: r,
    })
}

/// Little-endian f64s.
fn f64s(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

/// Appends the move state `m` of `n_v` agents (the layout under [`CHECKPOINT_PER_AGENT`]).
fn write_moves(bytes: &mut Vec<u8>, m: &MoveState, n_v: usize) {
    let ticks = m.turns.len() / n_v.max(1);
    bytes.extend_from_slice(&(ticks as u64).to_le_bytes());
    bytes.push(u8::from(m.fixed.is_some()));
    bytes.extend_from_slice(&m.moves.to_le_bytes());
    bytes.extend_from_slice(&m.accepted.to_le_bytes());
    let mut put = |v: &f64| bytes.extend_from_slice(&v.to_le_bytes());
    m.initial.iter().flatten().for_each(&mut put);
    m.turns.iter().for_each(&mut put);
    m.z.iter().for_each(&mut put);
    m.cum_loglik.iter().for_each(&mut put);
    if let Some(f) = &m.fixed {
        f.mu_bar.iter().flatten().for_each(&mut put);
        f.last.iter().flatten().for_each(&mut put);
    }
}

/// The move state in `bytes` (all of them) of `n_v` agents and `n_p` particles after
/// `tick` ticks; why not if the bytes are not one.
fn read_moves(bytes: &[u8], n_v: usize, n_p: usize, tick: u32) -> Result<MoveState, String> {
    if bytes.len() < MOVE_HEADER {
        return Err("without its move step's state".into());
    }
    let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().expect("8 bytes"));
    let (ticks, fixed, moves, accepted) = (u64_at(0), bytes[8], u64_at(9), u64_at(17));
    if ticks != u64::from(tick) || fixed > 1 {
        return Err(format!(
            "with a move state of {ticks} ticks (flag {fixed}) at tick {tick}"
        ));
    }
    let inputs = tick as usize * n_v;
    let fixed_len = if fixed == 1 {
        3 * inputs + AGENT_BLOCKS * n_v
    } else {
        0
    };
    let want = AGENT_BLOCKS * n_v + 2 * inputs + n_p + fixed_len;
    if bytes.len() != MOVE_HEADER + 8 * want {
        return Err(format!(
            "with a move state of {} bytes, expected {}",
            bytes.len(),
            MOVE_HEADER + 8 * want
        ));
    }
    let v = f64s(&bytes[MOVE_HEADER..]);
    let blocks = |v: &[f64]| -> Vec<[f64; AGENT_BLOCKS]> {
        v.chunks_exact(AGENT_BLOCKS)
            .map(|c| c.try_into().expect("a whole block"))
            .collect()
    };
    let (initial, rest) = v.split_at(AGENT_BLOCKS * n_v);
    let (turns, rest) = rest.split_at(inputs);
    let (z, rest) = rest.split_at(inputs);
    let (cum_loglik, rest) = rest.split_at(n_p);
    // NaN is a missing sample in `z`; every other value is a number (a log-likelihood
    // may be −∞).
    if initial.iter().chain(turns).chain(rest).any(|x| !x.is_finite())
        || cum_loglik.iter().any(|x| x.is_nan())
    {
        return Err("with a move state value that is not finite".into());
    }
    let fixed = (fixed == 1).then(|| {
        let (mu_bar, last) = rest.split_at(3 * inputs);
        FixedBank {
            mu_bar: mu_bar
                .chunks_exact(3)
                .map(|c| c.try_into().expect("three values"))
                .collect(),
            last: blocks(last),
        }
    });
    Ok(MoveState {
        initial: blocks(initial),
        turns: turns.to_vec(),
        z: z.to_vec(),
        // One emitter's: no cross terms (several emitters are not checkpointed yet).
        cross: Vec::new(),
        cross_from: Vec::new(),
        fixed,
        cum_loglik: cum_loglik.to_vec(),
        moves,
        accepted,
    })
}

/// The newest checkpoint in `dir` of this run that the input log's index has reached,
/// with the offset of the log's record after it; unusable files are logged and passed
/// over (the log is then replayed from further back).
fn newest_checkpoint(
    dir: &Path,
    scenario: &Scenario,
    method: Method,
    len: usize,
) -> Option<(Checkpoint, u64)> {
    let index = index_path(dir);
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
        .filter_map(|cp| {
            let at = inputlog::indexed_offset(&index, CHECKPOINT_EVERY, cp.tick)?;
            Some((cp, at))
        })
        .max_by_key(|(cp, _)| cp.tick)
}

/// Where a rebuild's replay of the input log starts: the filter and its stream, the
/// log's records to replay through them, and the assembly state they start from.
struct ReplayFrom {
    filter: Filter,
    rng: StreamRng,
    records: Vec<Record>,
    replayed: Replayed,
    /// With a checkpoint: its tick, and where the log was read from after it and how
    /// many bytes.
    checkpoint: Option<(u32, u64, usize)>,
}

/// The filter, its stream and the assembly state after the last tick of the input log
/// in `dir` (written by the launcher's recorder for `scenario` and `method`).
pub fn rebuild(scenario: &Scenario, method: Method, dir: &Path) -> Result<(Filter, StreamRng, Replayed)> {
    // The prior's layout (and, with a checkpoint, nothing else: its belief replaces it).
    let (filter, rng) = Filter::prior(scenario, method);
    // Start from the newest checkpoint the log's index has reached, if there is one:
    // then only the log's header and its records after the checkpoint are read.
    let mut from = match newest_checkpoint(dir, scenario, method, filter.layout().len()) {
        Some((cp, at)) => from_checkpoint(scenario, method, dir, (cp, at), (filter, rng))?,
        None => {
            // No checkpoint: the prior of the estimator that died, with the starts
            // agents reported (they are in the log), and every tick after it.
            let records = inputlog::read(dir)?;
            let (filter, rng) =
                Filter::prior(&inputlog::effective_scenario(scenario, &records, method), method);
            ReplayFrom {
                filter,
                rng,
                records,
                replayed: Replayed::start(scenario.n_agents()),
                checkpoint: None,
            }
        }
    };
    replay_log(scenario, method, dir, &mut from)?;
    if let Some((first, at, bytes)) = from.checkpoint {
        tracing::info!(
            "estimator: resumed from the checkpoint of tick {first}, replayed {} tick(s) of the input log \
             (read from byte {at}: {bytes} bytes)",
            from.replayed.tick.saturating_sub(first)
        );
    }
    Ok((from.filter, from.rng, from.replayed))
}

/// The replay from checkpoint `cp`, whose next record is at byte `at` of the log:
/// the checkpoint's belief, move state and stream position in `prior`'s filter and
/// stream, and the log's header and its records after the checkpoint.
fn from_checkpoint(
    scenario: &Scenario,
    method: Method,
    dir: &Path,
    (cp, at): (Checkpoint, u64),
    prior: (Filter, StreamRng),
) -> Result<ReplayFrom> {
    let (mut records, bytes) = inputlog::read_tail(dir, at)?;
    if let Some(Record::Tick(t)) = records.first()
        && t.tick != cp.tick + 1
    {
        bail!(
            "the input log in {} has tick {} at byte {at}, where its index puts the record after tick {}",
            dir.display(),
            t.tick,
            cp.tick
        );
    }
    records.insert(0, inputlog::read_first(dir)?);
    let (filter, mut rng) = prior;
    let layout = filter.layout();
    let mut filter = Filter::from_belief(
        FilterConfig::new(scenario, method),
        Belief {
            layout,
            data: cp.data,
        },
    );
    if let Some(m) = cp.moves {
        filter
            .restore_move_state(m)
            .map_err(|e| anyhow::anyhow!("the checkpoint of tick {} has {e}", cp.tick))?;
    }
    rng.set_word_pos(cp.word_pos);
    Ok(ReplayFrom {
        filter,
        rng,
        records,
        replayed: cp.replayed,
        checkpoint: Some((cp.tick, at, bytes)),
    })
}

/// Replays `from`'s records through its filter: the header must be this run's, the
/// ticks in sequence.
fn replay_log(scenario: &Scenario, method: Method, dir: &Path, from: &mut ReplayFrom) -> Result<()> {
    let n_v = scenario.n_agents();
    let mut header = false;
    for record in &from.records {
        match record {
            Record::Header {
                method: m,
                seed,
                n_agents,
                ..
            } => {
                if *m != method || *seed != scenario.seed() || *n_agents as usize != n_v {
                    bail!(
                        "the input log in {} is of {m}, seed {seed}, {n_agents} agents, not this run's \
                         {method}, seed {}, {n_v} agents",
                        dir.display(),
                        scenario.seed()
                    );
                }
                header = true;
            }
            Record::Tick(t) => {
                if !header || t.method != method || t.tick != from.replayed.tick + 1 {
                    bail!(
                        "the input log in {} is out of sequence at tick {} (after tick {})",
                        dir.display(),
                        t.tick,
                        from.replayed.tick
                    );
                }
                let (controls, samples) = t.filter_inputs(n_v);
                from.filter.update(&controls, &samples, &mut from.rng);
                from.replayed.advance(t.tick, &controls, &samples);
            }
            // Taken into the prior above (a checkpoint's belief holds it already).
            Record::Start { .. } => {}
        }
    }
    if !header {
        bail!("the input log in {} has no header", dir.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::inputlog::{LogWriter, Sample, TickInputs};

    fn scenario() -> Scenario {
        Scenario::default_paper()
            .modified(|f| f.filter.particles = 200)
            .unwrap()
    }

    /// Per tick: the controls, and agent 1 silent at some ticks and from tick 150 on.
    fn inputs(t: u32) -> (Vec<f64>, Vec<Option<f64>>) {
        let controls = vec![0.02, -0.03 + 0.0001 * f64::from(t % 9), 0.0, 0.033];
        let z = (0..4)
            .map(|i| {
                (!(i == 1 && (t % 11 == 4 || t >= 150))).then(|| 3.0 + f64::from((t * 7 + i) % 13) * 0.25)
            })
            .collect();
        (controls, z)
    }

    /// An input log in `dir` indexed every [`CHECKPOINT_EVERY`] ticks, with its header.
    fn indexed_log(dir: &Path, s: &Scenario, method: Method) -> LogWriter {
        std::fs::create_dir(dir.join("logs")).unwrap();
        let mut log = LogWriter::create(dir)
            .unwrap()
            .with_index(&index_path(dir), CHECKPOINT_EVERY)
            .unwrap();
        log.write(&Record::Header {
            format: inputlog::FORMAT,
            method,
            seed: s.seed(),
            n_agents: 4,
        })
        .unwrap();
        log
    }

    /// Tick `t`'s record: each agent applied its control; a silent one's SNR is NaN.
    fn tick_record(method: Method, t: u32, controls: &[f64], z: &[Option<f64>]) -> Record {
        Record::Tick(TickInputs {
            method,
            tick: t,
            controls: controls.to_vec(),
            samples: (0..z.len())
                .map(|i| Sample {
                    agent: i as u32,
                    bank_rad: controls[i],
                    snr: z[i].unwrap_or(f64::NAN),
                })
                .collect(),
        })
    }

    /// Issue 26, item 9: a restarted estimator reads only the log's header and its
    /// records after the newest indexed checkpoint, and reaches the uninterrupted
    /// filter, stream and assembly state bit for bit. The log before the checkpoint is
    /// overwritten with garbage here: reading it would fail.
    #[test]
    fn a_rebuild_reads_only_the_log_after_its_checkpoint_and_gives_the_same_bits() {
        rebuilds_from_its_checkpoint(&scenario(), Method::Proposed, 2 * CHECKPOINT_EVERY + 29);
    }

    /// The same for `lookahead`, whose checkpoint holds its move step's state: the
    /// rebuilt filter then goes on as the uninterrupted one (moves included) bit for
    /// bit, with a θ-dependent EKF bank (the defaults) and a θ-independent one (noise 0).
    #[test]
    fn a_lookahead_rebuild_from_its_checkpoint_goes_on_with_the_same_bits() {
        let s = scenario().modified(|f| f.filter.particles = 60).unwrap();
        rebuilds_from_its_checkpoint(&s, Method::Lookahead, CHECKPOINT_EVERY + 21);
        let quiet = s.at_noise_level(0.0).unwrap();
        rebuilds_from_its_checkpoint(&quiet, Method::Lookahead, CHECKPOINT_EVERY + 21);
    }

    /// Runs `last` ticks with checkpoints, rebuilds from the newest, checks it equals
    /// the uninterrupted filter and that both go on to the same bits for 12 more ticks.
    fn rebuilds_from_its_checkpoint(s: &Scenario, method: Method, last: u32) {
        let s = s.clone();
        let d = tempfile::tempdir().unwrap();
        let mut log = indexed_log(d.path(), &s, method);
        let (mut filter, mut rng) = Filter::prior(&s, method);
        let mut derived = Replayed::start(4);
        for t in 1..=last {
            let (controls, z) = inputs(t);
            filter.update(&controls, &z, &mut rng);
            derived.advance(t, &controls, &z);
            log.write(&tick_record(method, t, &controls, &z)).unwrap();
            if t.is_multiple_of(CHECKPOINT_EVERY) {
                let cp = Checkpoint {
                    tick: t,
                    word_pos: rng.get_word_pos(),
                    data: filter.belief().data.to_vec(),
                    moves: filter.move_state(),
                    replayed: derived.clone(),
                };
                write_checkpoint(d.path(), &s, method, &cp).unwrap();
            }
        }
        drop(log);
        // Garbage over every record between the header and the checkpoint's offset.
        let newest = last / CHECKPOINT_EVERY * CHECKPOINT_EVERY;
        let at = inputlog::indexed_offset(&index_path(d.path()), CHECKPOINT_EVERY, newest).unwrap();
        let bin = d.path().join(inputlog::BIN_NAME);
        let mut bytes = std::fs::read(&bin).unwrap();
        let header_len = inputlog::encode_all(&[inputlog::read_first(d.path()).unwrap()]).len();
        bytes[header_len..at as usize].fill(0xff);
        std::fs::write(&bin, &bytes).unwrap();
        assert!(
            inputlog::read(d.path()).is_err(),
            "the garbage must make a full read fail"
        );

        let (mut rebuilt, mut rebuilt_rng, r) = rebuild(&s, method, d.path()).unwrap();
        assert_eq!(bits(&rebuilt), bits(&filter));
        assert_eq!(rebuilt_rng.get_word_pos(), rng.get_word_pos());
        assert_eq!(r, derived);
        assert_eq!(r.tick, last);
        // Debug text: bit-exact for floats (shortest round trip), NaN equal to NaN.
        let text = |f: &Filter| format!("{:?}", f.move_state());
        assert!(text(&rebuilt) == text(&filter), "the move states differ");
        if last >= 150 {
            assert!(!r.sampled_at_last[1] && r.last_sampled[1] < 150);
        }
        for t in last + 1..=last + 12 {
            let (controls, z) = inputs(t);
            filter.update(&controls, &z, &mut rng);
            rebuilt.update(&controls, &z, &mut rebuilt_rng);
            assert_eq!(bits(&rebuilt), bits(&filter), "tick {t}");
        }
        assert_eq!(rebuilt.move_counts(), filter.move_counts());
        if method == Method::Lookahead {
            assert!(filter.move_counts().0 > 0, "no move ran: the test shows nothing");
        }
    }

    /// A checkpoint the index has not reached (the recorder is behind) is passed over
    /// for the older one; without any, the log is replayed from the start.
    #[test]
    fn a_checkpoint_past_the_indexed_log_is_not_used() {
        let s = scenario();
        let method = Method::PfOnly;
        let d = tempfile::tempdir().unwrap();
        let mut log = indexed_log(d.path(), &s, method);
        let (mut filter, mut rng) = Filter::prior(&s, method);
        let mut derived = Replayed::start(4);
        let mut reference = None;
        for t in 1..=2 * CHECKPOINT_EVERY {
            let (controls, z) = inputs(t);
            filter.update(&controls, &z, &mut rng);
            derived.advance(t, &controls, &z);
            if t.is_multiple_of(CHECKPOINT_EVERY) {
                let cp = Checkpoint {
                    tick: t,
                    word_pos: rng.get_word_pos(),
                    data: filter.belief().data.to_vec(),
                    moves: filter.move_state(),
                    replayed: derived.clone(),
                };
                write_checkpoint(d.path(), &s, method, &cp).unwrap();
            }
            // The recorder stops 10 ticks short of the second checkpoint.
            if t <= 2 * CHECKPOINT_EVERY - 10 {
                log.write(&tick_record(method, t, &controls, &z)).unwrap();
                reference = Some((filter.belief().data.to_vec(), rng.get_word_pos(), derived.clone()));
            }
        }
        drop(log);
        let (data, pos, r_ref) = reference.unwrap();
        let (rebuilt, rebuilt_rng, r) = rebuild(&s, method, d.path()).unwrap();
        assert_eq!(rebuilt.belief().data, data);
        assert_eq!(rebuilt_rng.get_word_pos(), pos);
        assert_eq!(r, r_ref);
        // Without the index, from the prior: the same.
        std::fs::remove_file(index_path(d.path())).unwrap();
        let (rebuilt, _, r) = rebuild(&s, method, d.path()).unwrap();
        assert_eq!(rebuilt.belief().data, data);
        assert_eq!(r, r_ref);
    }

    /// The belief's values, as bits.
    fn bits(f: &Filter) -> Vec<u64> {
        f.belief().data.iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn a_restarted_estimator_builds_its_prior_from_the_logged_start() {
        let s = Scenario::default_paper()
            .modified(|f| f.filter.particles = 50)
            .unwrap();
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
            seed: s.seed(),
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
