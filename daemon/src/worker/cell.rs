//! A session's worker behind a lock, so that the Zenoh callback that received a state can step
//! it itself while the worker's thread is idle: no wake-up of that thread (measured in
//! docs/BENCHMARKS.md, "Stepping in the callback"). Everything else, and every state that
//! finds a job queued before it, goes through the queue to the worker's thread, so jobs keep
//! the order they came in. So does a state that comes within [`BACKLOG_GAP`] of the session's
//! last job: states that come faster than the session steps then meet its bounded queue, which
//! drops and counts what it cannot hold, instead of backing up in Zenoh's buffers. The
//! thread's loop is here too ([`run`]); what a worker does is behind [`Steps`].

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Mutex, MutexGuard, TryLockError};
use std::time::{Duration, Instant};

use crate::job::{Job, StepInPlace};

/// A state whose callback starts within this of the end of its session's last job is taken as
/// one of a backlog (a flood, or states waiting in the network behind the last step) and goes
/// to the queue. A robot that waits for its command, or sends at its control rate while the
/// session keeps up, leaves far longer gaps; a backlog's callbacks follow each other within a
/// few microseconds.
pub(crate) const BACKLOG_GAP: Duration = Duration::from_micros(50);

/// What the cell and its thread need of a worker (a trait so that the cell's rule is tested
/// on its own).
pub(super) trait Steps {
    /// Whether a state may step on the thread that received it.
    fn may_step_here(&self) -> bool;
    /// Steps a state on this thread (a state never stops the session).
    fn step_here(&mut self, state: Job);
    /// Handles a job of the queue; true when the session stops.
    fn handle(&mut self, job: Job) -> bool;
    /// Sends the messages that wait for the log; while they wait it may take the queue's next
    /// jobs from `rx` (calling `done` after each). True when one of them stopped the session.
    fn send_waiting(&mut self, rx: &Receiver<Job>, done: &dyn Fn()) -> bool;
    /// Nothing came for a while.
    fn idle(&mut self);
    /// The queue is gone: the last things to do before the thread ends.
    fn closing(&mut self);
}

/// The worker of a running session, shared by its thread and the state callbacks.
pub(super) struct WorkerCell<W> {
    /// The worker; None once it has stopped.
    worker: Mutex<Option<W>>,
    /// Jobs handed to the thread's queue and not yet handled: a state steps in its callback
    /// only when this is zero, so it never overtakes a job that came before it.
    queued: AtomicUsize,
    /// Whether states may step in their callbacks at all (`step_in_callback`).
    enabled: bool,
    /// The origin of `last_end`.
    epoch: Instant,
    /// When the session's last job ended, in ns since `epoch` (0: none yet).
    last_end: AtomicU64,
}

impl<W: Steps> WorkerCell<W> {
    pub(super) fn new(worker: W, enabled: bool) -> Self {
        Self {
            worker: Mutex::new(Some(worker)),
            queued: AtomicUsize::new(0),
            enabled,
            epoch: Instant::now(),
            last_end: AtomicU64::new(0),
        }
    }

    fn ended(&self) {
        let ns = self.epoch.elapsed().as_nanos().max(1) as u64;
        self.last_end.store(ns, Ordering::SeqCst);
    }

    /// Whether a state whose callback started at `received` follows the last job closely.
    fn backlogged(&self, received: Instant) -> bool {
        match self.last_end.load(Ordering::SeqCst) {
            0 => false,
            ns => {
                let end = self.epoch + Duration::from_nanos(ns);
                received.saturating_duration_since(end) < BACKLOG_GAP
            }
        }
    }

    /// The worker, for its thread (inside, None once it stopped); None if a panic on the
    /// thread poisoned the lock.
    pub(super) fn lock(&self) -> Option<MutexGuard<'_, Option<W>>> {
        self.worker.lock().ok()
    }

    fn busy(&self) -> bool {
        self.queued.load(Ordering::SeqCst) != 0
    }
}

/// The worker's thread: the jobs of its queue, one at a time under the cell's lock, `idle`
/// after `interval` without one, until the session stops or the queue is gone.
pub(super) fn run<W: Steps + Send>(cell: &WorkerCell<W>, rx: &Receiver<Job>, interval: Duration) {
    loop {
        {
            let Some(mut guard) = cell.lock() else { return };
            let Some(w) = guard.as_mut() else { return };
            if w.send_waiting(rx, &|| cell.done_one()) {
                *guard = None;
                return;
            }
        }
        let job = rx.recv_timeout(interval);
        let Some(mut guard) = cell.lock() else { return };
        let Some(w) = guard.as_mut() else { return };
        match job {
            Ok(job) => {
                let stop = w.handle(job);
                cell.done_one();
                if stop {
                    *guard = None;
                    return;
                }
            }
            Err(RecvTimeoutError::Timeout) => w.idle(),
            Err(RecvTimeoutError::Disconnected) => {
                w.closing();
                *guard = None;
                return;
            }
        }
    }
}

impl<W: Steps + Send> StepInPlace for WorkerCell<W> {
    /// Steps a state here when the worker is idle, nothing is queued before it, the session
    /// was idle for [`BACKLOG_GAP`] before it came and its log allows it; otherwise the job
    /// back, for the queue.
    fn try_step(&self, job: Job) -> Result<(), Job> {
        let received = match &job {
            Job::State { arrival, .. } => arrival.received,
            _ => return Err(job),
        };
        if !self.enabled || self.busy() {
            return Err(job);
        }
        let mut guard = match self.worker.try_lock() {
            Ok(g) => g,
            Err(TryLockError::WouldBlock | TryLockError::Poisoned(_)) => return Err(job),
        };
        // Checked again under the lock: the thread takes a job off the queue before it
        // locks, and counts it done only once it has handled it.
        if self.busy() || self.backlogged(received) {
            return Err(job);
        }
        match guard.as_mut() {
            Some(w) if w.may_step_here() => {
                let stepped = catch_unwind(AssertUnwindSafe(|| w.step_here(job)));
                self.ended();
                if stepped.is_err() {
                    // Not unwound into Zenoh's callback (its link would go with it): the session
                    // stops, as it did when a step panicked on the worker's own thread.
                    tracing::error!("a step panicked: its session stops");
                    *guard = None;
                }
                Ok(())
            }
            _ => Err(job),
        }
    }

    /// A job is about to go into the thread's queue.
    fn queue_one(&self) {
        self.queued.fetch_add(1, Ordering::SeqCst);
    }

    /// A job the queue took is handled, or the queue refused it: one fewer queued, and the
    /// session was last busy now.
    fn done_one(&self) {
        self.ended();
        self.queued.fetch_sub(1, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use std::time::Instant;

    use ergodic_protocol::{Encoding, Observation, State};

    use super::*;
    use crate::job::{Arrival, Route};

    /// A worker that counts the states it was given (and panics on seq 99).
    struct Fake {
        allowed: bool,
        seqs: Vec<u64>,
    }

    impl Steps for Fake {
        fn may_step_here(&self) -> bool {
            self.allowed
        }

        fn step_here(&mut self, job: Job) {
            if let Job::State { state, .. } = job {
                assert_ne!(state.seq, 99, "a step that panics");
                self.seqs.push(state.seq);
            }
        }

        fn handle(&mut self, job: Job) -> bool {
            self.step_here(job);
            false
        }

        fn send_waiting(&mut self, _: &Receiver<Job>, _: &dyn Fn()) -> bool {
            false
        }

        fn idle(&mut self) {}

        fn closing(&mut self) {}
    }

    /// A state whose callback started at `received`.
    fn state_at(seq: u64, received: Instant) -> Job {
        Job::State {
            state: State {
                session: "s".into(),
                agent: 0,
                seq,
                stamp_ns: seq,
                observation: Observation::Point(vec![0.5]),
                velocity: None,
            },
            route: Route::Native {
                encoding: Encoding::Json,
                query: None,
            },
            arrival: Arrival {
                received,
                queued: received,
            },
        }
    }

    /// A state that comes well after the last job (by more than the backlog gap).
    fn state(seq: u64) -> Job {
        state_at(seq, Instant::now() + 10 * BACKLOG_GAP)
    }

    fn cell(allowed: bool, enabled: bool) -> WorkerCell<Fake> {
        let fake = Fake {
            allowed,
            seqs: Vec::new(),
        };
        WorkerCell::new(fake, enabled)
    }

    fn seqs(c: &WorkerCell<Fake>) -> Vec<u64> {
        c.lock().unwrap().as_ref().unwrap().seqs.clone()
    }

    #[test]
    fn a_state_steps_in_its_callback_only_with_nothing_queued_before_it_and_the_worker_free() {
        let c = cell(true, true);
        assert!(c.try_step(state(0)).is_ok());
        // A job in the queue (or taken off it and not yet handled): the state goes behind it.
        c.queue_one();
        assert!(matches!(c.try_step(state(1)), Err(Job::State { .. })));
        c.done_one();
        // The worker's thread holds it.
        {
            let _held = c.lock().unwrap();
            assert!(c.try_step(state(2)).is_err());
        }
        // Anything but a state goes to the thread.
        let (tx, _rx) = tokio::sync::oneshot::channel();
        assert!(matches!(c.try_step(Job::Reset(tx)), Err(Job::Reset(_))));
        assert!(c.try_step(state(3)).is_ok());
        assert_eq!(seqs(&c), [0, 3]);
        // Once stopped, nothing steps.
        *c.lock().unwrap() = None;
        assert!(c.try_step(state(4)).is_err());
    }

    #[test]
    fn a_step_that_panics_stops_its_session_without_unwinding_into_the_callback() {
        let c = cell(true, true);
        assert!(c.try_step(state(99)).is_ok());
        // The lock is not poisoned, and the worker is gone: the thread ends, nothing steps.
        assert!(c.lock().unwrap().is_none());
        assert!(c.try_step(state(1)).is_err());
    }

    #[test]
    fn a_state_right_behind_the_last_job_goes_to_the_queue_as_one_of_a_backlog() {
        let c = cell(true, true);
        let t = Instant::now();
        // Nothing yet: no backlog.
        assert!(c.try_step(state_at(0, t)).is_ok());
        // Its callback started before the step above ended: a flood's next state.
        assert!(c.try_step(state_at(1, t)).is_err());
        // The same after a job the thread handled.
        c.queue_one();
        let t = Instant::now();
        c.done_one();
        assert!(c.try_step(state_at(2, t)).is_err());
        assert!(c.try_step(state(3)).is_ok());
        assert_eq!(seqs(&c), [0, 3]);
    }

    #[test]
    fn a_state_goes_to_the_thread_when_the_option_is_off_or_the_worker_says_no() {
        for (allowed, enabled) in [(true, false), (false, true)] {
            let c = cell(allowed, enabled);
            assert!(c.try_step(state(0)).is_err());
            assert!(seqs(&c).is_empty());
        }
    }
}
