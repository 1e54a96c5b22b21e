//! `run.mcap`: a finished run as an indexed, uncompressed MCAP file for Foxglove, the
//! channels and messages of [`super::messages`]. Methods are interleaved tick by tick
//! (every method's tick t, then every method's tick t + 1), so log time never runs
//! backwards in file order.
//!
//! The file is written with the `mcap` crate (the one Foxglove's SDK writes through)
//! rather than the SDK's own writer, which stamps channels in the order messages are
//! first logged and compresses by default: this one adds every channel up front, in a
//! fixed order, and reads no clock, so the same run directory gives the same bytes.

use crate::record::messages::{self, CHANNELS, Frame};
use anyhow::{Context, Result};
use mcap::records::MessageHeader;
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use swarmloc_common::Method;

/// The file name a run directory gets.
pub const FILE_NAME: &str = "run.mcap";

/// Writes frames into an MCAP file.
pub struct McapWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// Per method (in the order added), the channel ids of [`CHANNELS`].
    channels: Vec<(Method, [u16; CHANNELS.len()])>,
    sequence: u32,
    dt_s: f64,
    /// The last log time written, to keep the file in time order.
    last_ns: u64,
}

impl McapWriter<BufWriter<std::fs::File>> {
    /// Creates `path` with the channels of `methods`.
    pub fn create(path: &Path, dt_s: f64, methods: &[Method]) -> Result<Self> {
        let file =
            std::fs::File::create(path).with_context(|| format!("failed to create {}", path.display()))?;
        Self::new(BufWriter::new(file), dt_s, methods)
    }
}

impl<W: Write + Seek> McapWriter<W> {
    /// An indexed, uncompressed MCAP writer on `w` with the channels of `methods`;
    /// tick t is stamped t · `dt_s`.
    pub fn new(w: W, dt_s: f64, methods: &[Method]) -> Result<Self> {
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(w)
            .context("failed to start the MCAP file")?;
        let mut schemas: BTreeMap<&str, u16> = BTreeMap::new();
        let mut channels = Vec::new();
        for &method in methods {
            let mut ids = [0; CHANNELS.len()];
            for (id, c) in ids.iter_mut().zip(&CHANNELS) {
                let schema_id = match schemas.get(c.schema) {
                    Some(&s) => s,
                    None => {
                        let s = c.schema_spec();
                        let s = writer.add_schema(&s.name, &s.encoding, &s.data)?;
                        schemas.insert(c.schema, s);
                        s
                    }
                };
                *id = writer.add_channel(
                    schema_id,
                    &c.topic_of(method),
                    c.message_encoding(),
                    &BTreeMap::new(),
                )?;
            }
            channels.push((method, ids));
        }
        Ok(Self {
            writer,
            channels,
            sequence: 0,
            dt_s,
            last_ns: 0,
        })
    }

    /// Writes one message per channel for `f`; frames must come in time order.
    pub fn write(&mut self, f: &Frame<'_>) -> Result<()> {
        let t_ns = messages::log_time_ns(f.tick, self.dt_s);
        self.write_encoded(f.method, t_ns, &messages::encode(f, t_ns))
    }

    /// Writes the messages `encoded` ([`messages::encode`]) of `method` at `t_ns`.
    pub fn write_encoded(
        &mut self,
        method: Method,
        t_ns: u64,
        encoded: &[Vec<u8>; CHANNELS.len()],
    ) -> Result<()> {
        anyhow::ensure!(
            t_ns >= self.last_ns,
            "MCAP messages out of time order ({t_ns} ns after {} ns)",
            self.last_ns
        );
        self.last_ns = t_ns;
        let ids = self
            .channels
            .iter()
            .find(|(m, _)| *m == method)
            .map(|(_, c)| *c)
            .with_context(|| format!("the MCAP file has no channels of {method}"))?;
        for (&channel_id, data) in ids.iter().zip(encoded) {
            self.writer.write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                data,
            )?;
            self.sequence += 1;
        }
        Ok(())
    }

    /// Writes the summary and index and returns the sink.
    pub fn finish(mut self) -> Result<W> {
        self.writer.finish().context("failed to finish the MCAP file")?;
        Ok(self.writer.into_inner())
    }
}
