//! The estimator's checkpoints ([`resume`](super::resume)): every
//! [`CHECKPOINT_EVERY`] ticks, the belief just sent, the stream after the tick, the
//! assembly's state and, for `lookahead`, the move step's history, written off the
//! tick's path on a thread of their own, one write at a time.

use crate::runtime::estimator::resume::{self, CHECKPOINT_EVERY, Checkpoint};
use anyhow::Result;
use std::path::PathBuf;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use swarmloc_common::{Method, Scenario};

/// The writer of one run's checkpoints, and what they cost the ticks that took them.
pub struct Checkpoints {
    /// Where they go; `None`: none are written.
    dir: Option<PathBuf>,
    scenario: Arc<Scenario>,
    method: Method,
    /// The write under way, if any.
    writing: Option<JoinHandle<Result<()>>>,
    written: u32,
    /// Ticks whose checkpoint was skipped because the last was still being written.
    skipped: u32,
    /// The copy of the belief and the writer's start, summed over the written ones (the
    /// write itself is the writer's).
    cost: Duration,
}

impl Checkpoints {
    pub fn new(dir: Option<PathBuf>, scenario: &Scenario, method: Method) -> Self {
        Self {
            dir,
            scenario: Arc::new(scenario.clone()),
            method,
            writing: None,
            written: 0,
            skipped: 0,
            cost: Duration::ZERO,
        }
    }

    /// Whether tick `tick` takes a checkpoint: every [`CHECKPOINT_EVERY`] ticks
    /// before the last (after it nothing is left to resume).
    pub fn due(&self, tick: u32) -> bool {
        self.dir.is_some() && tick.is_multiple_of(CHECKPOINT_EVERY) && tick < self.scenario.ticks()
    }

    /// Writes the checkpoint `take` makes, unless the last one is still being written
    /// (a loaded machine): this tick's is then skipped rather than waited for, and a
    /// restart starts from an older one.
    pub fn write(&mut self, take: impl FnOnce() -> Checkpoint) {
        let Some(dir) = self.dir.clone() else { return };
        if self.writing.as_ref().is_some_and(|w| !w.is_finished()) {
            self.skipped += 1;
            return;
        }
        let t_copy = Instant::now();
        self.join_last();
        let checkpoint = take();
        let (scenario, method) = (Arc::clone(&self.scenario), self.method);
        self.writing = Some(std::thread::spawn(move || {
            resume::write_checkpoint(&dir, &scenario, method, &checkpoint)
        }));
        self.cost += t_copy.elapsed();
        self.written += 1;
    }

    /// Waits for the write under way, if any, and logs how it failed, if it did.
    fn join_last(&mut self) {
        if let Some(w) = self.writing.take()
            && let Ok(Err(e)) = w.join()
        {
            tracing::warn!("estimator: {e:#}");
        }
    }

    /// Waits for the last write and logs what the checkpoints cost.
    pub fn finish(mut self) {
        self.join_last();
        if self.written > 0 {
            tracing::info!(
                "estimator: wrote {} checkpoint(s), {:.1} µs of the tick each on average; skipped \
                 {} (the last still being written)",
                self.written,
                self.cost.as_secs_f64() * 1e6 / f64::from(self.written),
                self.skipped
            );
        }
    }
}
