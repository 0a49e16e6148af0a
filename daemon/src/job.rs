//! What the rest of the daemon hands a running session: its jobs ([`Job`], through a bounded
//! queue), what it shares with the session's threads ([`Shared`]), and the [`Handle`] the
//! registry keeps of it.

use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::sync::mpsc::SyncSender;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ergodic_protocol::ros::Header;
use ergodic_protocol::{Encoding, ErrorReply, SessionInfo, State};
use ergodic_viz::SinkHandle;
use tokio::sync::oneshot;
use zenoh::query::Query;

use crate::config::{Durability, LogFailure};
use crate::stats::{Clock, Counters};

/// A reply to an admin request.
pub(crate) type Ack = oneshot::Sender<Result<(), ErrorReply>>;

/// Work for a session's worker. (States dominate and are moved, not boxed: no allocation
/// per step for the queue.)
#[allow(clippy::large_enum_variant)]
pub(crate) enum Job {
    /// A state, from the `state` subscription, the `step` queryable or the ROS 2 face.
    State {
        /// The decoded state.
        state: State,
        /// Where its answer goes.
        route: Route,
        /// When its callback started and when it was queued (for the stage timers).
        arrival: Arrival,
    },
    /// Describe the session.
    Info(oneshot::Sender<SessionInfo>),
    /// Reset W(t).
    Reset(Ack),
    /// Swap in a reference change prepared off this thread (answered once it is logged).
    Change(Box<ergodic_session::Prepared>, Ack),
    /// Write a snapshot now.
    Snapshot(Ack),
    /// Stop: a final snapshot, or the files deleted.
    Stop {
        /// Delete the session's files instead of snapshotting.
        delete: bool,
        /// Answered when the writer is done.
        done: Ack,
    },
}

/// Where a state's answers (its command, or a refusal) go.
pub(crate) enum Route {
    /// A native client: in the encoding the state came in, as the reply to `query` (a
    /// request/response step) or, without one, published on the session's `command` key.
    Native {
        /// The state's encoding.
        encoding: Encoding,
        /// The query to answer.
        query: Option<Query>,
    },
    /// The ROS 2 face: published in CDR on the session's ROS keys, with the state's header
    /// (frame and stamp) echoed.
    Ros(Header),
}

impl Route {
    /// The query to answer, if any.
    pub(crate) fn into_query(self) -> Option<Query> {
        match self {
            Route::Native { query, .. } => query,
            Route::Ros(_) => None,
        }
    }
}

/// When a state reached the daemon (its Zenoh callback's start) and when it was queued.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Arrival {
    /// The callback's start.
    pub(crate) received: Instant,
    /// Handed to the queue.
    pub(crate) queued: Instant,
}

/// What the worker shares with the rest of the daemon.
pub(crate) struct Shared {
    /// Counters.
    pub(crate) counters: Arc<Counters>,
    /// Wall clock, for records.
    pub(crate) clock: Arc<dyn Clock>,
    /// Time between snapshots while stepping.
    pub(crate) snapshot_interval: Duration,
    /// Zero when idle, else when the current job started (ns since `epoch`).
    pub(crate) busy_since: Arc<AtomicU64>,
    /// Steps since the last reset (for listings).
    pub(crate) steps: Arc<AtomicU64>,
    /// The daemon's start, the origin of `busy_since`.
    pub(crate) epoch: Instant,
    /// The Rerun sink (frames are built only when it is on).
    pub(crate) viz: SinkHandle,
    /// What a record survives before its command is sent.
    pub(crate) durability: Durability,
    /// What the session does while its log cannot be written.
    pub(crate) log_failure: LogFailure,
    /// States may step on the Zenoh thread that received them (`step_in_callback`).
    pub(crate) step_in_callback: bool,
    /// The shipper of the daemon's records to its standby.
    pub(crate) ship: Arc<crate::shipper::Ship>,
    /// The session is a standby's copy, taken over: the states its agents missed are counted.
    pub(crate) taken_over: bool,
}

/// What a session's ROS 2 face carries, from its dimension and orientation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum RosShape {
    /// A pose session: `PoseStamped`.
    Pose,
    /// A 3D point session: `PointStamped`.
    Point,
    /// Any other session: not served on the ROS 2 face.
    Unsupported,
}

impl RosShape {
    /// The shape of a session of `dims` dimensions, with or without an orientation.
    pub(crate) fn of(dims: u32, orientation: bool) -> Self {
        match (orientation, dims) {
            (true, _) => Self::Pose,
            (false, 3) => Self::Point,
            _ => Self::Unsupported,
        }
    }
}

/// A running session: its job queue and threads.
pub(crate) struct Handle {
    /// The job queue.
    pub(crate) tx: SyncSender<Job>,
    /// Dimension.
    pub(crate) dims: u32,
    /// What its ROS 2 face takes (`Unsupported` when the face is off).
    pub(crate) shape: RosShape,
    /// Steps since the last reset.
    pub(crate) steps: Arc<AtomicU64>,
    /// Zero when idle, else when the current job started.
    pub(crate) busy_since: Arc<AtomicU64>,
    /// The worker and the writer (which owns the snapshotter).
    pub(crate) threads: Vec<JoinHandle<()>>,
    /// Its reference changes, applied one at a time.
    pub(crate) changes: crate::change_queue::Changes,
    /// The worker, for a state's callback to step it while it is idle (None in some tests).
    pub(crate) cell: Option<Arc<dyn StepInPlace>>,
}

/// What the state callbacks and the queue see of a session's worker
/// (`daemon/src/worker/cell.rs`).
pub(crate) trait StepInPlace: Send + Sync {
    /// Steps a state on the calling thread if the worker is idle; otherwise the job back.
    // The job comes back for the queue; boxing it would allocate per step.
    #[allow(clippy::result_large_err)]
    fn try_step(&self, job: Job) -> Result<(), Job>;
    /// A job is about to go into the worker's queue.
    fn queue_one(&self);
    /// A job the queue took is handled, or the queue refused it.
    fn done_one(&self);
}

impl Handle {
    /// Hands `job` to the worker's queue, waiting while the queue is full (a stop waits behind
    /// the states already queued). It counts as queued, so that no state steps in its callback
    /// ahead of it. False if the worker is gone.
    pub(crate) fn send_waiting(
        tx: &SyncSender<Job>,
        cell: Option<&Arc<dyn StepInPlace>>,
        job: Job,
    ) -> bool {
        Self::counted(cell, || tx.send(job).map_err(drop)).is_ok()
    }

    /// Runs `send`, a hand-off to the worker's queue, counted as queued in `cell` unless it
    /// fails (every job into the queue goes through here).
    pub(crate) fn counted<E>(
        cell: Option<&Arc<dyn StepInPlace>>,
        send: impl FnOnce() -> Result<(), E>,
    ) -> Result<(), E> {
        if let Some(c) = cell {
            c.queue_one();
        }
        send().inspect_err(|_| {
            if let Some(c) = cell {
                c.done_one();
            }
        })
    }

    /// Waits for the threads to end.
    pub(crate) fn join(self) {
        for t in self.threads {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use std::sync::atomic::{AtomicI64, Ordering};
    use std::sync::mpsc::sync_channel;

    use super::*;

    /// Counts what is queued for it.
    #[derive(Default)]
    struct Count(AtomicI64);

    impl StepInPlace for Count {
        fn try_step(&self, job: Job) -> Result<(), Job> {
            Err(job)
        }

        fn queue_one(&self) {
            self.0.fetch_add(1, Ordering::SeqCst);
        }

        fn done_one(&self) {
            self.0.fetch_sub(1, Ordering::SeqCst);
        }
    }

    fn stop() -> Job {
        Job::Stop {
            delete: false,
            done: oneshot::channel().0,
        }
    }

    #[test]
    fn a_stop_counts_as_queued_so_no_state_steps_ahead_of_it_and_not_once_refused() {
        let count = Arc::new(Count::default());
        let cell: Arc<dyn StepInPlace> = count.clone();
        let (tx, rx) = sync_channel(1);
        assert!(Handle::send_waiting(&tx, Some(&cell), stop()));
        assert_eq!(count.0.load(Ordering::SeqCst), 1);
        assert!(matches!(rx.try_recv(), Ok(Job::Stop { .. })));
        drop(rx);
        // The worker is gone: refused, and no longer counted.
        assert!(!Handle::send_waiting(&tx, Some(&cell), stop()));
        assert_eq!(count.0.load(Ordering::SeqCst), 1);
    }
}
