//! A session's worker behind a lock, so that the Zenoh callback that received a state can step
//! it itself while the worker's thread is idle: no wake-up of that thread (measured in
//! docs/BENCHMARKS.md, "Stepping in the callback"). Everything else, and every state that
//! finds a job queued before it, goes through the queue to the worker's thread, so jobs keep
//! the order they came in.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, TryLockError};

use super::Worker;
use crate::job::Job;
use crate::stats::Counters;

/// What the cell needs of a worker (a trait so that the cell's rule is tested on its own).
pub(crate) trait Steps {
    /// Whether a state may step on the thread that received it.
    fn may_step_here(&self) -> bool;
    /// Steps a state on this thread (a state never stops the session).
    fn step_here(&mut self, state: Job);
}

impl Steps for Worker {
    fn may_step_here(&self) -> bool {
        self.steps_in_callback()
    }

    fn step_here(&mut self, state: Job) {
        Counters::bump(&self.shared.counters.in_callback);
        self.run_job(state);
    }
}

/// The worker of a running session, shared by its thread and the state callbacks.
pub(crate) struct WorkerCell<W = Worker> {
    /// The worker; None once it has stopped.
    worker: Mutex<Option<W>>,
    /// Jobs handed to the thread's queue and not yet handled: a state steps in its callback
    /// only when this is zero, so it never overtakes a job that came before it.
    queued: AtomicUsize,
    /// Whether states may step in their callbacks at all (`step_in_callback`).
    enabled: bool,
}

impl<W: Steps> WorkerCell<W> {
    pub(super) fn new(worker: W, enabled: bool) -> Self {
        Self {
            worker: Mutex::new(Some(worker)),
            queued: AtomicUsize::new(0),
            enabled,
        }
    }

    /// A job is about to go into the thread's queue.
    pub(crate) fn queue_one(&self) {
        self.queued.fetch_add(1, Ordering::SeqCst);
    }

    /// A job the queue took (or refused) is done with.
    pub(crate) fn done_one(&self) {
        self.queued.fetch_sub(1, Ordering::SeqCst);
    }

    /// The worker, for its thread (None once it stopped, or if a step panicked).
    pub(super) fn lock(&self) -> Option<MutexGuard<'_, Option<W>>> {
        self.worker.lock().ok()
    }

    /// Steps a state here when the worker is idle, nothing is queued before it and the
    /// session's log allows it; otherwise the job back, for the queue.
    // The job comes back for the queue; boxing it would allocate per step.
    #[allow(clippy::result_large_err)]
    pub(crate) fn try_step(&self, job: Job) -> Result<(), Job> {
        if !self.enabled || !matches!(job, Job::State { .. }) || self.busy() {
            return Err(job);
        }
        let mut guard = match self.worker.try_lock() {
            Ok(g) => g,
            Err(TryLockError::WouldBlock | TryLockError::Poisoned(_)) => return Err(job),
        };
        // Checked again under the lock: the thread takes a job off the queue before it
        // locks, and counts it done only once it has handled it.
        if self.busy() {
            return Err(job);
        }
        match guard.as_mut() {
            Some(w) if w.may_step_here() => {
                w.step_here(job);
                Ok(())
            }
            _ => Err(job),
        }
    }

    fn busy(&self) -> bool {
        self.queued.load(Ordering::SeqCst) != 0
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use std::time::Instant;

    use ergodic_protocol::{Encoding, Observation, State};

    use super::*;
    use crate::job::{Arrival, Route};

    /// A worker that counts the states it was given.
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
                self.seqs.push(state.seq);
            }
        }
    }

    fn state(seq: u64) -> Job {
        let now = Instant::now();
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
                received: now,
                queued: now,
            },
        }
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
    fn a_state_goes_to_the_thread_when_the_option_is_off_or_the_worker_says_no() {
        for (allowed, enabled) in [(true, false), (false, true)] {
            let c = cell(allowed, enabled);
            assert!(c.try_step(state(0)).is_err());
            assert!(seqs(&c).is_empty());
        }
    }
}
