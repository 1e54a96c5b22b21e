//! The input log of a run: every control and every agent sample, per tick, which is
//! all the estimator and the planner consumed, and the starts agents reported (the
//! wire's `AgentStart`, the prior of those agents in place of the scenario's). Two
//! forms in the run directory: `inputs.bin` (a sequence of bincode-2 records: a
//! header per method, then a start record per reported start, then one record per
//! tick, appended as they happen) and `inputs.csv` (the same, readable).
//!
//! The binary form goes through [`crate::record::codec`], the one module that names
//! bincode.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use swarmloc_common::Method;

/// Version of the record layout below.
pub const FORMAT: u32 = 1;
pub const BIN_NAME: &str = "inputs.bin";
pub const CSV_NAME: &str = "inputs.csv";

/// One agent's sample: the bank angle it applied and the SNR it measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub agent: u32,
    pub bank_rad: f64,
    pub snr: f64,
}

/// What one tick of one method consumed: the commanded controls (all NaN for a tick
/// the planner skipped under realtime pace) and, per agent, the
/// bank angle the filter predicted with and the SNR it used. A launched swarm logs
/// every agent each tick, with a NaN SNR where the filter had no sample of it (it
/// predicted with `bank_rad` and skipped the measurement update); an absent agent
/// means the same with the commanded control.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickInputs {
    pub method: Method,
    pub tick: u32,
    pub controls: Vec<f64>,
    pub samples: Vec<Sample>,
}

impl TickInputs {
    /// What the filter updated with at this tick, for `n_v` agents: per agent the bank
    /// angle it predicted with (what the agent applied, or its command if it sent
    /// nothing) and the SNR it used (none where the log has NaN or no sample).
    pub fn filter_inputs(&self, n_v: usize) -> (Vec<f64>, Vec<Option<f64>>) {
        let mut applied = self.controls.clone();
        applied.resize(n_v, f64::NAN);
        let mut samples = vec![None; n_v];
        for s in self.samples.iter().filter(|s| (s.agent as usize) < n_v) {
            applied[s.agent as usize] = s.bank_rad;
            samples[s.agent as usize] = (!s.snr.is_nan()).then_some(s.snr);
        }
        (applied, samples)
    }
}

/// The methods a log holds, in the order of their headers; an error (naming the file
/// in `dir`) when it has none.
pub fn methods(records: &[Record], dir: &Path) -> Result<Vec<Method>> {
    let methods: Vec<Method> = records
        .iter()
        .filter_map(|r| match r {
            Record::Header { method, .. } => Some(*method),
            Record::Tick(_) | Record::Start { .. } => None,
        })
        .collect();
    if methods.is_empty() {
        bail!("{}: no header record", dir.join(BIN_NAME).display());
    }
    Ok(methods)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Record {
    Header {
        format: u32,
        method: Method,
        seed: u64,
        n_agents: u32,
    },
    Tick(TickInputs),
    /// Agent `agent` reported its own start (x, y, ψ): the prior of its EKFs instead
    /// of the scenario's start. Written before the first tick, only when an agent
    /// reported one (a log without starts has the bytes it always had).
    Start {
        method: Method,
        agent: u32,
        pose: [f64; 3],
    },
}

/// `scenario` with the starts that `records` of `method` hold: the scenario the
/// estimator built its prior from ([`swarmloc_common::Scenario::with_start`]).
pub fn effective_scenario(
    scenario: &swarmloc_common::Scenario,
    records: &[Record],
    method: Method,
) -> swarmloc_common::Scenario {
    let mut s = scenario.clone();
    for r in records {
        if let Record::Start {
            method: m,
            agent,
            pose,
        } = r
            && *m == method
            && (*agent as usize) < s.n_agents()
        {
            s = s.with_start(*agent as usize, &swarmloc_common::Pose::from(*pose));
        }
    }
    s
}

mod codec {
    use super::Record;

    /// No record of a sane run is near this; it bounds what a corrupted file can
    /// make the decoder allocate.
    const MAX_RECORD_BYTES: usize = 1 << 20;

    pub fn encode(r: &Record) -> Vec<u8> {
        crate::record::codec::encode(r)
    }

    /// Decodes one record from the front of `bytes`: the record and its length.
    pub fn decode(bytes: &[u8]) -> Result<(Record, usize), String> {
        crate::record::codec::decode::<Record, MAX_RECORD_BYTES>(bytes)
    }
}

/// Appends records to `inputs.bin` and `inputs.csv`, flushing both after each tick.
pub struct LogWriter {
    bin: std::io::BufWriter<std::fs::File>,
    csv: std::io::BufWriter<std::fs::File>,
    /// Bytes of `inputs.bin` written so far.
    offset: u64,
    /// The offset index ([`LogWriter::with_index`]), and its tick step.
    index: Option<(std::io::BufWriter<std::fs::File>, u32)>,
}

/// The offset index of an input log: after every `every`-th tick's record is in
/// `inputs.bin` (flushed), the byte offset where the next record starts, as a
/// little-endian `u64`; entry k (from 0) is for tick (k + 1) · `every`. A reader seeks
/// there instead of decoding the log from its start ([`read_tail`]).
pub const INDEX_ENTRY: u64 = 8;

impl LogWriter {
    pub fn create(dir: &Path) -> Result<Self> {
        let open = |name: &str| -> Result<std::io::BufWriter<std::fs::File>> {
            let p = dir.join(name);
            Ok(std::io::BufWriter::new(
                std::fs::File::create(&p).with_context(|| format!("failed to create {}", p.display()))?,
            ))
        };
        let mut w = Self {
            bin: open(BIN_NAME)?,
            csv: open(CSV_NAME)?,
            offset: 0,
            index: None,
        };
        writeln!(w.csv, "method,tick,kind,agent,bank_rad,snr")?;
        Ok(w)
    }

    /// Also writes the offset index of the log into `path`, one entry every `every`
    /// ticks ([`INDEX_ENTRY`]).
    pub fn with_index(mut self, path: &Path, every: u32) -> Result<Self> {
        let f =
            std::fs::File::create(path).with_context(|| format!("failed to create {}", path.display()))?;
        self.index = Some((std::io::BufWriter::new(f), every.max(1)));
        Ok(self)
    }

    pub fn write(&mut self, r: &Record) -> Result<()> {
        let bytes = codec::encode(r);
        self.bin.write_all(&bytes).context("failed to write inputs.bin")?;
        self.offset += bytes.len() as u64;
        if let Record::Start { method, agent, pose } = r {
            // One row per coordinate, the value in the fifth column.
            for (kind, v) in ["start_x_m", "start_y_m", "start_heading_rad"].iter().zip(pose) {
                writeln!(self.csv, "{method},0,{kind},{agent},{v},")?;
            }
        }
        if let Record::Tick(t) = r {
            for (i, u) in t.controls.iter().enumerate() {
                writeln!(self.csv, "{},{},control,{i},{u},", t.method, t.tick)?;
            }
            for s in &t.samples {
                writeln!(
                    self.csv,
                    "{},{},sample,{},{},{}",
                    t.method, t.tick, s.agent, s.bank_rad, s.snr
                )?;
            }
            self.bin.flush().context("failed to flush inputs.bin")?;
            self.csv.flush().context("failed to flush inputs.csv")?;
            // The entry goes in once the record is in the file: an entry is never
            // ahead of the log.
            if let Some((index, every)) = &mut self.index
                && t.tick.is_multiple_of(*every)
            {
                index
                    .write_all(&self.offset.to_le_bytes())
                    .and_then(|()| index.flush())
                    .context("failed to write the input log's index")?;
            }
        }
        Ok(())
    }
}

/// The offset in `inputs.bin` where the record after tick `tick` starts, from the
/// index in `index` written every `every` ticks; `None` when the index has no entry
/// for it yet (or `tick` is not a multiple of `every`).
pub fn indexed_offset(index: &Path, every: u32, tick: u32) -> Option<u64> {
    use std::io::{Read, Seek, SeekFrom};
    if every == 0 || tick == 0 || !tick.is_multiple_of(every) {
        return None;
    }
    let at = u64::from(tick / every - 1) * INDEX_ENTRY;
    let mut f = std::fs::File::open(index).ok()?;
    f.seek(SeekFrom::Start(at)).ok()?;
    let mut b = [0u8; INDEX_ENTRY as usize];
    f.read_exact(&mut b).ok()?;
    Some(u64::from_le_bytes(b))
}

/// The first record of `inputs.bin` in `dir` (its header), read without the rest.
pub fn read_first(dir: &Path) -> Result<Record> {
    use std::io::Read;
    let p = dir.join(BIN_NAME);
    let mut bytes = Vec::new();
    std::fs::File::open(&p)
        .and_then(|f| f.take(4096).read_to_end(&mut bytes))
        .with_context(|| format!("cannot read {}", p.display()))?;
    let (r, _) =
        codec::decode(&bytes).map_err(|e| anyhow::anyhow!("inputs.bin: bad record at byte 0: {e}"))?;
    if let Record::Header { format, .. } = &r
        && *format != FORMAT
    {
        bail!("inputs.bin: format {format} at byte 0, this swarmloc reads format {FORMAT}");
    }
    Ok(r)
}

/// Every record of `inputs.bin` in `dir` from byte `offset` on (the start of a record,
/// from [`indexed_offset`]), read without what comes before it; and how many bytes
/// that was. An error names the offset where decoding failed.
pub fn read_tail(dir: &Path, offset: u64) -> Result<(Vec<Record>, usize)> {
    use std::io::{Read, Seek, SeekFrom};
    let p = dir.join(BIN_NAME);
    let mut bytes = Vec::new();
    std::fs::File::open(&p)
        .and_then(|mut f| {
            f.seek(SeekFrom::Start(offset))?;
            f.read_to_end(&mut bytes)
        })
        .with_context(|| format!("cannot read {}", p.display()))?;
    let records = decode_all(&bytes).map_err(|e| anyhow::anyhow!("{e:#} (after byte {offset})"))?;
    Ok((records, bytes.len()))
}

/// Every record of `bytes`; an error names the byte offset where decoding failed.
pub fn decode_all(bytes: &[u8]) -> Result<Vec<Record>> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let (r, n) = codec::decode(&bytes[at..])
            .map_err(|e| anyhow::anyhow!("inputs.bin: bad record at byte {at}: {e}"))?;
        if let Record::Header { format, .. } = &r
            && *format != FORMAT
        {
            bail!("inputs.bin: format {format} at byte {at}, this swarmloc reads format {FORMAT}");
        }
        out.push(r);
        at += n;
    }
    Ok(out)
}

/// Reads `inputs.bin` of a run directory.
pub fn read(dir: &Path) -> Result<Vec<Record>> {
    let p = dir.join(BIN_NAME);
    let bytes = std::fs::read(&p).with_context(|| format!("cannot read {}", p.display()))?;
    decode_all(&bytes)
}

/// The encoded bytes of records, for tests and tools.
pub fn encode_all(records: &[Record]) -> Vec<u8> {
    records.iter().flat_map(codec::encode).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample_records() -> Vec<Record> {
        vec![
            Record::Header {
                format: FORMAT,
                method: Method::Proposed,
                seed: 7,
                n_agents: 2,
            },
            Record::Tick(TickInputs {
                method: Method::Proposed,
                tick: 1,
                controls: vec![0.01, -0.03],
                samples: vec![
                    Sample {
                        agent: 0,
                        bank_rad: 0.01,
                        snr: 4.5,
                    },
                    Sample {
                        agent: 1,
                        bank_rad: -0.03,
                        snr: 2.25,
                    },
                ],
            }),
        ]
    }

    #[test]
    fn records_round_trip_through_the_binary_form() {
        let mut r = sample_records();
        assert_eq!(decode_all(&encode_all(&r)).unwrap(), r);
        r.insert(
            1,
            Record::Start {
                method: Method::Proposed,
                agent: 1,
                pose: [300.0, -1200.5, 1.25],
            },
        );
        assert_eq!(decode_all(&encode_all(&r)).unwrap(), r);
    }

    #[test]
    fn a_start_record_moves_that_agents_prior_for_its_method_only() {
        let mut r = sample_records();
        r.push(Record::Start {
            method: Method::Proposed,
            agent: 1,
            pose: [3.0, -4.0, 0.5],
        });
        let s = swarmloc_common::Scenario::default_paper();
        let moved = effective_scenario(&s, &r, Method::Proposed).initial_poses();
        assert_eq!(moved[1], swarmloc_common::Pose::new(3.0, -4.0, 0.5));
        assert_eq!(moved[0], s.initial_poses()[0]);
        assert_eq!(effective_scenario(&s, &r, Method::PfOnly), s);
    }

    #[test]
    fn a_truncated_log_is_an_error_naming_the_offset() {
        let bytes = encode_all(&sample_records());
        let e = decode_all(&bytes[..bytes.len() - 3]).unwrap_err().to_string();
        assert!(e.contains("bad record at byte"), "{e}");
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_are_an_error_or_records_never_a_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
            let _ = decode_all(&bytes);
        }
    }
}
