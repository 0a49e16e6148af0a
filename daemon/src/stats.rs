//! The daemon's counters (atomics, shared by every thread) and its clock, a trait so that
//! [`crate::run`] takes it as an argument and a test can set the time its records carry.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use ergodic_protocol::Stats;

/// Counters, all monotone.
#[derive(Debug, Default)]
pub struct Counters {
    /// States accepted.
    pub states: AtomicU64,
    /// Commands sent.
    pub commands: AtomicU64,
    /// Inputs refused, all reasons.
    pub rejected: AtomicU64,
    /// Inputs that did not decode.
    pub malformed: AtomicU64,
    /// States dropped because a queue was full.
    pub dropped: AtomicU64,
    /// States answered as retries.
    pub retries: AtomicU64,
    /// Commands sent whose state could not be logged (degraded mode).
    pub unlogged: AtomicU64,
    /// Closed recording files deleted by the retention.
    pub recordings_pruned: AtomicU64,
}

impl Counters {
    /// Adds one to a counter.
    pub fn bump(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// The counters as a message.
    pub fn snapshot(&self, sessions: usize) -> Stats {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        Stats {
            sessions: sessions as u64,
            states: get(&self.states),
            commands: get(&self.commands),
            rejected: get(&self.rejected),
            malformed: get(&self.malformed),
            dropped: get(&self.dropped),
            retries: get(&self.retries),
            unlogged: get(&self.unlogged),
            recordings_pruned: get(&self.recordings_pruned),
        }
    }
}

/// Wall-clock time for timestamps in logs and recordings; never read by control code.
pub trait Clock: Send + Sync {
    /// Nanoseconds since the Unix epoch.
    fn now_ns(&self) -> u64;
}

/// The system clock.
#[derive(Debug, Default, Clone, Copy)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now_ns(&self) -> u64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64)
    }
}
