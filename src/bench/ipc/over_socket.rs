//! The socket column of `bench ipc`: a ping as a bincode frame behind its length.

use crate::record::codec;
use anyhow::{Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;

/// The most bytes a socket frame may claim.
pub(super) const MAX_FRAME: usize = 64 << 20;

#[derive(Debug, Serialize, Deserialize)]
pub(super) struct Frame {
    pub(super) seq: u64,
    pub(super) turnaround_ns: u64,
    pub(super) payload: Vec<f64>,
}

pub(super) fn write_frame(stream: &mut UnixStream, buf: &mut Vec<u8>, frame: &Frame) -> Result<()> {
    buf.clear();
    codec::encode_into(frame, buf);
    stream.write_all(&(buf.len() as u64).to_le_bytes())?;
    stream.write_all(buf)?;
    Ok(())
}

pub(super) fn read_frame(stream: &mut UnixStream, buf: &mut Vec<u8>) -> Result<Frame> {
    let mut len = [0u8; 8];
    stream.read_exact(&mut len)?;
    let len = u64::from_le_bytes(len) as usize;
    if len > MAX_FRAME {
        bail!("a socket frame claims {len} bytes");
    }
    buf.resize(len, 0);
    stream.read_exact(buf)?;
    let (frame, _) = codec::decode::<Frame, MAX_FRAME>(buf).map_err(|e| anyhow!("bad socket frame: {e}"))?;
    Ok(frame)
}
