//! The filter's state in shared memory: the estimator holds belief t − 1 where it sent
//! it (the sample its own subscription to the belief service received) and writes
//! belief t into a loan of the belief service, which it then sends; the belief is never
//! copied on a tick's path.
//!
//! - After each belief it sends, the estimator loans the next one at once and
//!   initializes it ([`Stepper::carry_over`]: the target blocks from belief t − 1,
//!   which the update keeps, zeros for the rest; safe Rust can only hand out an
//!   initialized loan). This happens while the planner plans and the agents fly, off
//!   the tick's path, and is measured as the `belief_prepare` stage. Under `--pace
//!   realtime` the update does it instead: a tick is long there, and the estimator
//!   must look for samples right after a send, so that a sample late for its deadline
//!   counts as missing as it did before.
//! - A tick's update reads belief t − 1 from the held sample and writes belief t into
//!   that loan ([`Stepper::step_into`], the arithmetic of `swarmloc run`'s in-place
//!   update, so the same bits). When the filter resamples, the resampled belief is
//!   gathered from it into a second loan ([`Stepper::gather_from`]), as `run` gathers
//!   into its second buffer, and the first goes back unsent.
//! - Before its first belief goes out (the prior, or the filter a restarted estimator
//!   rebuilt from the input log) the filter has its own buffers, which that one send
//!   copies; then they are freed. A belief sent again (for a restarted planner, or by
//!   a restarted estimator) is copied from the held sample: not on a tick's path.
//!
//! The samples this needs are counted in [`crate::runtime::ipc::BELIEF_SAMPLES`].

use crate::runtime::ipc::{BeliefPub, BeliefSub, IxContext};
use crate::runtime::latency::mono_ns;
use anyhow::{Result, anyhow};
use iceoryx2::prelude::ipc;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use std::time::{Duration, Instant};
use swarmloc_common::rng::StreamRng;
use swarmloc_common::wire::BeliefHeader;
use swarmloc_common::{BeliefLayout, BeliefView};
use swarmloc_estimator::{Filter, Stepper, UpdateReport};

type Held = Sample<ipc::Service, [f64], BeliefHeader>;
type Loan = SampleMut<ipc::Service, [f64], BeliefHeader>;

/// Where the filter's state is.
enum State {
    /// Before the first belief is sent: the filter's own buffers.
    Own(Filter),
    /// Belief t − 1 as sent, and the loan prepared for belief t.
    Shared {
        stepper: Stepper,
        prev: Held,
        next: Option<Loan>,
    },
}

/// The filter and its belief in the belief service's shared memory.
pub struct SharedBelief {
    layout: BeliefLayout,
    publisher: BeliefPub,
    own: BeliefSub,
    /// `None` only inside [`Self::settle`].
    state: Option<State>,
    /// Belief t, updated and not yet sent.
    pending: Option<Loan>,
    /// Whether [`Self::prepare`] loans the next belief at once (`--pace asap`) or the
    /// update does (`--pace realtime`: the estimator then looks for samples right
    /// after a send, so a sample late for a short tick's deadline is late as before).
    early: bool,
}

impl SharedBelief {
    /// Starts from `filter` (the prior or a rebuilt filter), sending through
    /// `publisher` and reading its own beliefs back through `own`; the next belief's
    /// loan is prepared right after a send if `early`, else in the update.
    pub fn new(filter: Filter, publisher: BeliefPub, own: BeliefSub, early: bool) -> Self {
        Self {
            layout: filter.layout(),
            publisher,
            own,
            state: Some(State::Own(filter)),
            pending: None,
            early,
        }
    }

    /// Belief t once updated, else the last belief sent (or the filter's own).
    pub fn view(&self) -> BeliefView<'_> {
        let data = match (&self.pending, &self.state) {
            (Some(p), _) => p.payload(),
            (None, Some(State::Shared { prev, .. })) => prev.payload(),
            (None, Some(State::Own(f))) => return f.belief(),
            (None, None) => unreachable!("a state outside settle"),
        };
        BeliefView {
            layout: self.layout,
            data,
        }
    }

    /// One tick of the filter (see `Filter::update`): belief t becomes the view,
    /// to be sent with [`Self::send`] or, at the last tick, dropped by [`Self::discard`].
    pub fn update(
        &mut self,
        controls: &[f64],
        samples: &[Option<f64>],
        rng: &mut StreamRng,
    ) -> Result<UpdateReport> {
        // A second tick before the first was sent does not happen; if it did, the
        // unsent update would be lost, so send or discard first.
        debug_assert!(self.pending.is_none(), "belief t sent before t + 1");
        let (stepper, prev, next) = match &mut self.state {
            Some(State::Shared { stepper, prev, next }) => (stepper, prev, next),
            Some(State::Own(filter)) => return Ok(filter.update(controls, samples, rng)),
            None => unreachable!("a state outside settle"),
        };
        let mut next = match next.take() {
            Some(n) => n,
            None => loan(&self.publisher, self.layout, stepper.carry_over(prev.payload()))?,
        };
        let rep = stepper.step_into(prev.payload(), next.payload_mut(), controls, samples, rng);
        self.pending = Some(if rep.resampled {
            let mut gathered = loan(&self.publisher, self.layout, stepper.gather_from(next.payload()))?;
            stepper.after_resample(gathered.payload_mut(), rng);
            gathered
        } else {
            next
        });
        Ok(rep)
    }

    /// At the last tick nobody plans on belief t: it is dropped unsent.
    pub fn discard(&mut self) {
        self.pending = None;
    }

    /// Sends belief t (or, when there is no unsent update, the last belief again)
    /// with `header`, stamped after the sample is ready; returns how long the send
    /// took (the copy too, when there was one). Call [`Self::prepare`] next, once the
    /// planner has been woken.
    pub fn send(&mut self, mut header: BeliefHeader) -> Result<Duration> {
        let t_send = Instant::now();
        let mut s = match self.pending.take() {
            Some(s) => s,
            None => {
                let from = self.view().data;
                self.publisher
                    .loan_slice_uninit(self.layout.len())
                    .ix("failed to loan a belief")?
                    .write_from_slice(from)
            }
        };
        header.stamp_ns = mono_ns();
        *s.user_header_mut() = header;
        s.send().ix("failed to publish the belief")?;
        Ok(t_send.elapsed())
    }

    /// After a send: belief t − 1 becomes the sample just sent, as the estimator's own
    /// subscription received it, and the loan of the next belief is prepared. Returns
    /// how long that took (off the tick's path: the planner is at work meanwhile).
    pub fn prepare(&mut self) -> Result<Duration> {
        let t_prepare = Instant::now();
        let (stepper, next) = match self.state.take() {
            Some(State::Own(filter)) => (filter.into_stepper(), None),
            Some(State::Shared { stepper, prev, next }) => {
                // Its one borrowed slot is needed for the sample just sent.
                drop(prev);
                (stepper, next)
            }
            None => unreachable!("a state outside settle"),
        };
        let prev = self
            .own
            .receive()
            .ix("failed to receive the estimator's own belief")?
            .ok_or_else(|| anyhow!("the estimator did not receive the belief it sent"))?;
        let next = match next {
            // Prepared from a belief with the same target blocks (a belief sent again).
            Some(n) => Some(n),
            None if self.early => Some(loan(
                &self.publisher,
                self.layout,
                stepper.carry_over(prev.payload()),
            )?),
            None => None,
        };
        self.state = Some(State::Shared { stepper, prev, next });
        Ok(t_prepare.elapsed())
    }
}

/// A loan of a belief, written value by value in index order by `init`.
fn loan(publisher: &BeliefPub, layout: BeliefLayout, init: impl FnMut(usize) -> f64) -> Result<Loan> {
    Ok(publisher
        .loan_slice_uninit(layout.len())
        .ix("failed to loan a belief")?
        .write_from_fn(init))
}
