//! What a session's writer tells its worker about the log: which records are logged, which
//! were refused, whether the log is broken and why (the shared state of the two threads, all
//! atomics but the reason); and, with a standby in sync mode, which records the standby has
//! (the shipper's part: a command waits for both).

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use ergodic_protocol::{ErrorCode, ErrorReply};

/// How often a session whose log cannot be written asks for the snapshot that heals it.
pub(crate) const HEAL_RETRY: Duration = Duration::from_millis(250);

/// Commands the worker may hold back waiting for one fsync while it steps the next states.
pub(crate) const PIPELINE: usize = 64;

/// What the writer tells the worker about the log.
pub(crate) struct LogState {
    /// Records below this index are in the log (with `power`, on the disk) or in a snapshot.
    pub(crate) logged: AtomicU64,
    /// One past the last record the writer could not log (0: none yet).
    pub(crate) refused: AtomicU64,
    /// The log has a hole: appends are refused until a snapshot of memory is written.
    pub(crate) broken: AtomicBool,
    /// Why the last append failed.
    pub(crate) why: Mutex<String>,
    /// fdatasyncs of the log (for tests of the group commit).
    pub(crate) syncs: AtomicU64,
    /// The thread waiting for the log (the worker's, or the Zenoh thread stepping a state),
    /// woken when `logged` or `refused` moves.
    waiter: Mutex<Option<std::thread::Thread>>,
    /// Records below this index are on the standby too (moved by the shipper).
    pub(crate) replicated: AtomicU64,
    /// A command waits for its record to be on the standby (a sync standby is in step).
    pub(crate) sync: AtomicBool,
    /// Records were not handed to the shipper (its queue was full): the standby needs a copy.
    pub(crate) unshipped: AtomicBool,
}

/// Where a record is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Status {
    /// In the log (or in a snapshot).
    Logged,
    /// The writer could not log it.
    Refused,
    /// Not written yet.
    Waiting,
}

impl LogState {
    /// The state of a log whose records below `next_index` are all logged.
    pub(crate) fn new(next_index: u64) -> Self {
        Self {
            logged: AtomicU64::new(next_index),
            refused: AtomicU64::new(0),
            broken: AtomicBool::new(false),
            why: Mutex::new(String::new()),
            syncs: AtomicU64::new(0),
            waiter: Mutex::new(None),
            replicated: AtomicU64::new(0),
            sync: AtomicBool::new(false),
            unshipped: AtomicBool::new(false),
        }
    }

    /// Where record `index` is (logged means on the standby too while a sync one is in step).
    pub(crate) fn status(&self, index: u64) -> Status {
        if self.logged.load(Ordering::Acquire) > index {
            if self.sync.load(Ordering::Acquire) && self.replicated.load(Ordering::Acquire) <= index
            {
                return Status::Waiting;
            }
            Status::Logged
        } else if self.refused.load(Ordering::Acquire) > index {
            Status::Refused
        } else {
            Status::Waiting
        }
    }

    /// Whether appends are refused until a snapshot heals the log.
    pub(crate) fn broken(&self) -> bool {
        self.broken.load(Ordering::Acquire)
    }

    fn why(&self) -> String {
        self.why.lock().map(|w| w.clone()).unwrap_or_default()
    }

    /// The answer to a state (or reset) that cannot be logged.
    pub(crate) fn unavailable(&self, seq: Option<u64>) -> ErrorReply {
        let e = ErrorReply::new(
            ErrorCode::Unavailable,
            format!(
                "the log cannot be written: {}; no command is sent until a snapshot of the \
                 session has been written (send the state again later)",
                self.why()
            ),
        );
        match seq {
            Some(s) => e.with_seq(s),
            None => e,
        }
    }

    /// Makes this thread the one [`LogState::wake`] wakes (before it looks at the log again
    /// and parks).
    pub(crate) fn wait_here(&self) {
        if let Ok(mut w) = self.waiter.lock() {
            *w = Some(std::thread::current());
        }
    }

    /// Wakes the thread waiting for the log (after `logged` or `refused` moved).
    pub(crate) fn wake(&self) {
        if let Ok(w) = self.waiter.lock()
            && let Some(t) = w.as_ref()
        {
            t.unpark();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_a_sync_standby_in_step_a_record_is_logged_once_the_standby_has_it_too() {
        let log = LogState::new(0);
        log.logged.store(3, Ordering::Release);
        assert_eq!(log.status(2), Status::Logged);
        log.sync.store(true, Ordering::Release);
        assert_eq!(log.status(2), Status::Waiting);
        log.replicated.store(2, Ordering::Release);
        assert_eq!(
            (log.status(1), log.status(2)),
            (Status::Logged, Status::Waiting)
        );
        // On the standby but not yet in this daemon's log: still waiting.
        log.replicated.store(5, Ordering::Release);
        assert_eq!(
            (log.status(2), log.status(3)),
            (Status::Logged, Status::Waiting)
        );
        // Out of step: the log alone decides.
        log.replicated.store(0, Ordering::Release);
        log.sync.store(false, Ordering::Release);
        assert_eq!(log.status(2), Status::Logged);
    }
}
