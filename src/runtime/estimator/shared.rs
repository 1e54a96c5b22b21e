//! The filter's state in shared memory: the estimator holds belief t − 1 where it sent
//! it (the sample its own subscription to the belief service received) and writes
//! belief t into a loan of the belief service, which it then sends; the belief is never
//! copied on a tick's path, and written once per tick.
//!
//! - A tick's update loans an uninitialized sample, reads belief t − 1 from the held
//!   sample and writes every value of belief t into the loan
//!   ([`Stepper::step_into`], the arithmetic of `swarmloc run`'s in-place update, so
//!   the same bits; [`written_once`], the workspace's one `unsafe`, then marks the loan
//!   initialized). When the filter resamples, the resampled belief is gathered from it
//!   into a second loan ([`Stepper::gather_from`], written value by value through
//!   iceoryx2's safe `write_from_fn`), as `run` gathers into its second buffer, and
//!   the first goes back unsent.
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
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use std::mem::MaybeUninit;
use std::time::{Duration, Instant};
use swarmloc_common::models::Ahead;
use swarmloc_common::rng::StreamRng;
use swarmloc_common::wire::BeliefHeader;
use swarmloc_common::{BeliefLayout, BeliefView};
use swarmloc_estimator::{Filter, Stepper, UpdateReport};

type Held = Sample<ipc::Service, [f64], BeliefHeader>;
type Loan = SampleMut<ipc::Service, [f64], BeliefHeader>;
type UninitLoan = SampleMutUninit<ipc::Service, [MaybeUninit<f64>], BeliefHeader>;

/// Where the filter's state is.
enum State {
    /// Before the first belief is sent: the filter's own buffers.
    Own(Filter),
    /// Belief t − 1 as sent.
    Shared { stepper: Stepper, prev: Held },
}

/// The filter and its belief in the belief service's shared memory.
pub struct SharedBelief {
    layout: BeliefLayout,
    publisher: BeliefPub,
    own: BeliefSub,
    /// `None` only inside [`Self::take_back`].
    state: Option<State>,
    /// Belief t, updated and not yet sent.
    pending: Option<Loan>,
    /// [`Stepper::predict`] of the held belief t − 1, when made ([`Self::predict`]):
    /// the next update takes those parts of its EKF predictions from it.
    ahead: Vec<Ahead>,
    predicted: bool,
}

impl SharedBelief {
    /// Starts from `filter` (the prior or a rebuilt filter), sending through
    /// `publisher` and reading its own beliefs back through `own`.
    pub fn new(filter: Filter, publisher: BeliefPub, own: BeliefSub) -> Self {
        Self {
            layout: filter.layout(),
            publisher,
            own,
            state: Some(State::Own(filter)),
            pending: None,
            ahead: Vec::new(),
            predicted: false,
        }
    }

    /// Makes the bank-independent transcendental parts of the next update's EKF
    /// predictions from the belief just sent (the estimator calls it while the planner
    /// plans on that belief and the agents fly, off the tick's path); the next
    /// [`Self::update`] takes them, the same bits as without. Returns whether there was
    /// a sent belief to predict from (not before the first send, nor with an update
    /// pending).
    pub fn predict(&mut self) -> bool {
        let Some(State::Shared { stepper, prev }) = &self.state else {
            return false;
        };
        if self.pending.is_some() || !predicts_ahead(self.layout) {
            return false;
        }
        stepper.predict(prev.payload(), &mut self.ahead);
        self.predicted = true;
        true
    }

    /// Replaces the filter before its first belief went out: the prior, rebuilt once
    /// the starts that agents reported are in (docs/wire.md, "The start message").
    pub fn replace_prior(&mut self, filter: Filter) -> Result<()> {
        match &mut self.state {
            Some(State::Own(f)) if self.pending.is_none() && filter.layout() == self.layout => {
                *f = filter;
                Ok(())
            }
            _ => Err(anyhow!(
                "the prior can be replaced only before the first belief is sent"
            )),
        }
    }

    /// The filter's move-step state (`lookahead`), for a checkpoint.
    pub fn move_state(&self) -> Option<swarmloc_estimator::MoveState> {
        match &self.state {
            Some(State::Own(f)) => f.move_state(),
            Some(State::Shared { stepper, .. }) => stepper.move_state(),
            None => None,
        }
    }

    /// Belief t once updated, else the last belief sent (or the filter's own).
    pub fn view(&self) -> BeliefView<'_> {
        let data = match (&self.pending, &self.state) {
            (Some(p), _) => p.payload(),
            (None, Some(State::Shared { prev, .. })) => prev.payload(),
            (None, Some(State::Own(f))) => return f.belief(),
            (None, None) => unreachable!("the state is taken only inside `take_back`"),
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
        let (stepper, prev) = match &mut self.state {
            Some(State::Shared { stepper, prev }) => (stepper, prev),
            Some(State::Own(filter)) => return Ok(filter.update(controls, samples, rng)),
            None => unreachable!("the state is taken only inside `take_back`"),
        };
        let loan = self
            .publisher
            .loan_slice_uninit(self.layout.len())
            .ix("failed to loan a belief")?;
        let ahead = std::mem::take(&mut self.predicted).then_some(self.ahead.as_slice());
        let (next, rep) = written_once(loan, self.layout, |out| {
            stepper.step_into(prev.payload(), out, controls, samples, rng, ahead)
        });
        self.pending = Some(if rep.resampled {
            let mut gathered = self
                .publisher
                .loan_slice_uninit(self.layout.len())
                .ix("failed to loan a belief")?
                .write_from_fn(stepper.gather_from(next.payload()));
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
    /// took (the copy too, when there was one). Call [`Self::take_back`] next, once
    /// the planner has been woken.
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
    /// subscription received it (a receive, no copy).
    pub fn take_back(&mut self) -> Result<()> {
        self.predicted = false;
        let stepper = match self.state.take() {
            Some(State::Own(filter)) => filter.into_stepper(),
            Some(State::Shared { stepper, prev }) => {
                // Its one borrowed slot is needed for the sample just sent.
                drop(prev);
                stepper
            }
            None => unreachable!("the state is taken only inside `take_back`"),
        };
        let prev = self
            .own
            .receive()
            .ix("failed to receive the estimator's own belief")?
            .ok_or_else(|| anyhow!("the estimator did not receive the belief it sent"))?;
        self.state = Some(State::Shared { stepper, prev });
        Ok(())
    }
}

/// The largest belief the estimator predicts ahead for ([`SharedBelief::predict`]).
///
/// The prediction ahead saves the update its `sin_cos` and `atan2` at the price of one
/// more pass over belief t − 1, beside the planner's. While the belief stays in cache
/// that pays: `cargo bench -p swarmloc-estimator --bench filter -- step_into` (4
/// agents, 2 000 particles, 0.6 MB) gives the update 105 µs with it against 149 µs
/// without, for 57 µs of prediction off the tick's path. At 100 000 particles (31 MB)
/// the update is bound by memory, not by those functions: 9.27 ms with it against
/// 8.81 ms without, plus 4.0 ms of prediction competing with the planner for memory
/// (BENCHMARKS.md, issue 27). 4 MiB is about what this machine's two 1 MiB L2 caches
/// and a share of its L3 hold: the defaults and 16 agents × 2 000 particles (2.4 MB)
/// predict, 64 agents × 2 000 (9.3 MB) and 4 × 100 000 do not.
pub const AHEAD_MAX_BYTES: usize = 4 << 20;

/// Whether a belief of `layout` is predicted ahead ([`AHEAD_MAX_BYTES`]).
pub fn predicts_ahead(layout: BeliefLayout) -> bool {
    layout.len() * std::mem::size_of::<f64>() <= AHEAD_MAX_BYTES
}

/// The bit pattern an uninitialized loan holds in test and debug builds: a signalling
/// NaN that no arithmetic produces (results are quiet NaNs) and no belief holds.
#[cfg(any(test, debug_assertions))]
const SENTINEL: u64 = 0x7ff4_5e17_1e1d_dead;

/// The first value of `values` that still holds [`SENTINEL`]: its block of `layout`
/// and its index.
#[cfg(any(test, debug_assertions))]
fn unwritten(values: &[f64], layout: BeliefLayout) -> Option<(usize, usize)> {
    let i = values.iter().position(|v| v.to_bits() == SENTINEL)?;
    Some((i / layout.n_particles, i))
}

/// The belief of a tick written once into an uninitialized loan: `write` (the update,
/// [`Stepper::step_into`]) writes every value through `MaybeUninit::write`, then the
/// loan is marked initialized. The one `unsafe` of the workspace.
///
/// In test and debug builds the loan is first filled with [`SENTINEL`] and checked
/// afterwards: a value `write` left alone panics naming its block (tested for every
/// branch of the update in this module's tests, and run on every tick of every debug
/// swarm in the test suite).
#[allow(unsafe_code)]
fn written_once<R>(
    mut loan: UninitLoan,
    layout: BeliefLayout,
    write: impl FnOnce(&mut [MaybeUninit<f64>]) -> R,
) -> (Loan, R) {
    assert_eq!(
        loan.payload().len(),
        layout.len(),
        "a loan of the belief's length"
    );
    #[cfg(any(test, debug_assertions))]
    for v in loan.payload_mut() {
        v.write(f64::from_bits(SENTINEL));
    }
    let r = write(loan.payload_mut());
    // SAFETY: `assume_init` needs every element of the loan initialized. The loan has
    // exactly `layout.len()` elements (asserted above) and, outside test and debug
    // builds, its one caller passes `Stepper::step_into`, which writes every index of
    // a buffer of that length once, whatever the tick: θx and θy copied from belief
    // t − 1; for each of the n_v agents (a lost agent or one with a missing or
    // non-finite sample only predicts, but is written all the same) its nine blocks
    // for every particle, in `ekf_step_agent`'s loop over all n_p; and the n_p
    // weights, from the normalized weights or, when none is finite, belief t − 1's;
    // a resampling tick draws the ancestors after these writes and gathers into
    // another loan. Writes go through `MaybeUninit::write` (`Slot`), and nothing reads
    // the loan before this point. In test and debug builds every element was also
    // initialized with the sentinel before `write`, and the check below proves no
    // element was left unwritten.
    let loan = unsafe { loan.assume_init() };
    #[cfg(any(test, debug_assertions))]
    if let Some((block, i)) = unwritten(loan.payload(), layout) {
        panic!("the update left block {block} of the belief unwritten (value {i})");
    }
    (loan, r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::ipc::Ipc;
    use swarmloc_common::{Method, Scenario};

    /// A run's belief service of its own, removed at the end.
    struct Run {
        ipc: Ipc,
        prefix: String,
    }

    impl Run {
        fn new(tag: &str, n_v: usize) -> Self {
            let run_id = format!("{}-test{tag}", std::process::id());
            Self {
                ipc: Ipc::new(&run_id, n_v, "estimator").unwrap(),
                prefix: swarmloc_common::wire::iceoryx2_prefix(&run_id),
            }
        }
    }

    impl Drop for Run {
        fn drop(&mut self) {
            crate::runtime::cleanup::remove_prefix(&self.prefix);
        }
    }

    fn scenario() -> Scenario {
        Scenario::default_paper()
            .modified(|f| f.filter.particles = 300)
            .unwrap()
    }

    fn header(tick: u32) -> BeliefHeader {
        BeliefHeader {
            version: swarmloc_common::wire::PROTOCOL_VERSION,
            tick,
            n_agents: 4,
            method: 0,
            n_particles: 300,
            stamp_ns: 0,
            active: 0b1111,
        }
    }

    /// Every branch of the update through the shared-memory path, each loan checked by
    /// [`written_once`] (which panics on a sentinel left): ticks that resample and
    /// ticks that do not, missing samples, non-finite samples, an agent lost for good
    /// from tick 20, a tick with no sample at all; and the beliefs are the in-place
    /// filter's bits, with and without the prediction ahead ([`SharedBelief::predict`]).
    #[test]
    fn every_branch_of_the_update_writes_every_value_of_the_loan() {
        for method in [Method::Proposed, Method::PfOnly] {
            let s = scenario();
            let mut run = Run::new(&format!("-branches-{}", method.name()), 4);
            let (filter, mut rng) = Filter::prior(&s, method);
            let (mut reference, mut ref_rng) = (filter.clone(), rng.clone());
            let (publisher, _) = run.ipc.belief_publisher(filter.layout().len()).unwrap();
            let own = run.ipc.belief_self_subscriber().unwrap();
            let mut shared = SharedBelief::new(filter, publisher, own);
            shared.send(header(0)).unwrap();
            shared.take_back().unwrap();
            let (mut resampled, mut kept) = (0, 0);
            for t in 1..=60u32 {
                let controls = [0.02, -0.03, 0.0, 0.033];
                let z: Vec<Option<f64>> = (0..4)
                    .map(|i| match (t % 7, i) {
                        _ if t == 33 => None,
                        _ if i == 3 && t >= 20 => None,
                        (3, 1) => None,
                        (5, 2) => Some(f64::NAN),
                        (6, 0) => Some(f64::INFINITY),
                        _ => Some(2.0 + ((t as f64 * 1.7 + i as f64).sin() + 1.0) * 1.5),
                    })
                    .collect();
                let rep = shared.update(&controls, &z, &mut rng).unwrap();
                let want = reference.update(&controls, &z, &mut ref_rng);
                assert_eq!(rep, want, "tick {t}");
                if rep.resampled {
                    resampled += 1;
                } else {
                    kept += 1;
                }
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(shared.view().data),
                    bits(reference.belief().data),
                    "tick {t}"
                );
                shared.send(header(t)).unwrap();
                shared.take_back().unwrap();
                // Every other update takes the prediction ahead, the same bits.
                if t % 2 == 1 {
                    assert!(shared.predict(), "tick {t}: a sent belief to predict from");
                }
            }
            assert!(
                resampled > 3 && kept > 3,
                "{resampled} resampling and {kept} other ticks"
            );
        }
    }

    /// The check has teeth: an update that skips any one block of the belief (here the
    /// update written into a buffer of its own and copied into the loan but for that
    /// block) is caught, naming the block.
    #[test]
    fn an_update_that_skips_one_block_is_caught() {
        let s = scenario();
        let mut run = Run::new("-skip", 4);
        let (filter, mut rng) = Filter::prior(&s, Method::Proposed);
        let layout = filter.layout();
        let prev = filter.belief().data.to_vec();
        let mut stepper = filter.into_stepper();
        let (publisher, _) = run.ipc.belief_publisher(layout.len()).unwrap();
        let n_p = layout.n_particles;
        let z = [Some(3.0), None, Some(f64::NAN), Some(4.0)];
        for skip in 0..layout.len() / n_p {
            let loan = publisher.loan_slice_uninit(layout.len()).unwrap();
            let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                written_once(loan, layout, |out| {
                    let mut full = vec![0.0; layout.len()];
                    let rep = stepper.step_into(&prev, &mut full, &[0.0; 4], &z, &mut rng, None);
                    for (i, (o, v)) in out.iter_mut().zip(&full).enumerate() {
                        if i / n_p != skip {
                            o.write(*v);
                        }
                    }
                    rep
                })
            }));
            let message = caught.expect_err("a skipped block must be caught");
            let text = message.downcast_ref::<String>().cloned().unwrap_or_default();
            assert!(
                text.contains(&format!("block {skip} of the belief unwritten")),
                "skipping block {skip}: {text}"
            );
        }
        // And the same update without a skip passes.
        let loan = publisher.loan_slice_uninit(layout.len()).unwrap();
        let (loan, _) = written_once(loan, layout, |out| {
            stepper.step_into(&prev, out, &[0.0; 4], &z, &mut rng, None)
        });
        assert_eq!(unwritten(loan.payload(), layout), None);
    }
}
