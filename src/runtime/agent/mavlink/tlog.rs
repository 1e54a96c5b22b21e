//! The telemetry log (`.tlog`) that Mission Planner and MAVProxy write: per message,
//! the UNIX time in microseconds as an 8-byte big-endian integer, then the MAVLink
//! packet. Both directions go into one file, in the order they were sent or decoded.

use ::mavlink::MavHeader;
use ::mavlink::dialects::common::MavMessage;
use anyhow::{Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

pub struct Tlog {
    path: PathBuf,
    /// The file, the messages written, and whether it is closed.
    inner: Mutex<(std::io::BufWriter<std::fs::File>, u64, bool)>,
}

impl Tlog {
    pub fn create(path: &Path) -> Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create the telemetry log {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            inner: Mutex::new((std::io::BufWriter::new(file), 0, false)),
        })
    }

    /// Appends one message, encoded as MAVLink 2 with `header`. A failed write is
    /// logged once per message and does not stop the link.
    pub fn write(&self, header: MavHeader, msg: &MavMessage) {
        let mut packet = Vec::with_capacity(300);
        let us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        packet.extend_from_slice(&us.to_be_bytes());
        if ::mavlink::write_v2_msg(&mut packet, header, msg).is_err() {
            return;
        }
        let mut g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        if g.2 {
            return;
        }
        match g.0.write_all(&packet) {
            Ok(()) => g.1 += 1,
            Err(e) => tracing::warn!("cannot write the telemetry log {}: {e}", self.path.display()),
        }
    }

    /// Flushes and closes the file (later messages are not written); returns how many
    /// messages it holds.
    pub fn finish(&self) -> u64 {
        let mut g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        g.2 = true;
        if let Err(e) = g.0.flush() {
            tracing::warn!("cannot write the telemetry log {}: {e}", self.path.display());
        }
        g.1
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}
