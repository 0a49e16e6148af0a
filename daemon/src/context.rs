//! What the daemon's callbacks and admin tasks share: the Zenoh session and keys, the limits,
//! the registry, the counters and the clock, and the bookkeeping of admin requests in flight
//! (which the shutdown waits for, then cancels). Starting a session's threads is here too,
//! since both a create and a restore do it.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::TrySendError;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use ergodic_engine::cancel::Cancel;
use ergodic_protocol::ros::{RosKeys, check_ros_session};
use ergodic_protocol::{ErrorCode, ErrorReply, Keys, Stats};
use ergodic_session::Session;
use ergodic_viz::SinkHandle;
use zenoh::query::Query;

use crate::change_queue::Changes;
use crate::cluster::Cluster;
use crate::config::{Config, DaemonLimits, Durability, LogFailure};
use crate::error::DaemonError;
use crate::follow::Follow;
use crate::job::{Handle, Job, RosShape, Shared};
use crate::recording::Recordings;
use crate::registry::{Registry, read, unknown};
use crate::shipper::Ship;
use crate::stats::{Clock, Counters};
use crate::wire::{Publishers, declare_ros};
use crate::worker::spawn;
use crate::writer::Files;

/// How long a reference change waits before it tries a full queue again.
const CHANGE_RETRY: Duration = Duration::from_millis(1);

/// The daemon's shared state.
pub(crate) struct Context {
    pub(crate) keys: Keys,
    /// The other daemons on the network, and this one's name among them.
    pub(crate) cluster: Cluster,
    /// How long a create holds its claim on an id before it goes on (see `admin.rs`).
    pub(crate) claim_window: Duration,
    /// The ROS 2 face's keys, when it is on.
    pub(crate) ros: Option<RosKeys>,
    pub(crate) zenoh: zenoh::Session,
    /// Replaced on SIGHUP; a session keeps the limits it was made with.
    pub(crate) limits: RwLock<DaemonLimits>,
    pub(crate) registry: RwLock<Registry>,
    pub(crate) counters: Arc<Counters>,
    /// Wall clock for the records' timestamps (injected: tests use their own).
    pub(crate) clock: Arc<dyn Clock>,
    pub(crate) state_dir: PathBuf,
    pub(crate) snapshot_interval: Duration,
    /// Record every new session.
    pub(crate) record: bool,
    pub(crate) recordings: Recordings,
    pub(crate) durability: Durability,
    pub(crate) log_failure: LogFailure,
    /// States may step on the Zenoh thread that received them (`step_in_callback`).
    pub(crate) step_in_callback: bool,
    /// The daemon's start, the origin of the sessions' `busy_since`.
    pub(crate) epoch: Instant,
    pub(crate) viz: SinkHandle,
    /// False while the stored sessions are being restored: everything is `unavailable`.
    pub(crate) ready: AtomicBool,
    /// Admin requests being answered (shutdown waits for them).
    in_flight: AtomicUsize,
    /// Woken when `in_flight` drops to zero.
    idle: tokio::sync::Notify,
    /// Raised at the shutdown timeout: every create's preprocessing stops (each create holds
    /// a clone with its own time budget).
    pub(crate) cancel: Cancel,
    /// Sends this daemon's records to its standby, when one follows it.
    pub(crate) ship: Arc<Ship>,
    /// This daemon as a standby of another (`[standby]`).
    pub(crate) standby: Option<Arc<Follow>>,
}

/// Counts an admin request in flight for as long as it lives.
pub(crate) struct InFlight(pub(crate) Arc<Context>);

impl InFlight {
    /// Counts one more request.
    pub(crate) fn new(ctx: Arc<Context>) -> Self {
        ctx.in_flight.fetch_add(1, Ordering::AcqRel);
        Self(ctx)
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        if self.0.in_flight.fetch_sub(1, Ordering::AcqRel) == 1 {
            self.0.idle.notify_waiters();
        }
    }
}

impl Context {
    /// A daemon's state for `config`, on the Zenoh session and Rerun sink `run` opened, not
    /// ready yet, with no session.
    pub(crate) fn new(
        config: &Config,
        zenoh: zenoh::Session,
        clock: Arc<dyn Clock>,
        viz: SinkHandle,
    ) -> Self {
        let counters = Arc::new(Counters::default());
        let recordings = Recordings::new(
            config.state_dir.join("recordings"),
            config.recording.clone(),
            clock.clone(),
            counters.clone(),
        );
        Self {
            keys: config.keys.clone(),
            cluster: Cluster::new(&config.node),
            claim_window: config.claim_window,
            ros: config.ros2.clone(),
            zenoh,
            limits: RwLock::new(config.limits.clone()),
            registry: RwLock::new(Registry::default()),
            counters,
            clock,
            state_dir: config.state_dir.clone(),
            snapshot_interval: config.snapshot_interval,
            record: config.record,
            recordings,
            durability: config.durability,
            log_failure: config.log_failure,
            step_in_callback: config.step_in_callback,
            epoch: Instant::now(),
            viz,
            ready: AtomicBool::new(false),
            in_flight: AtomicUsize::new(0),
            idle: tokio::sync::Notify::new(),
            cancel: Cancel::new(),
            ship: Arc::new(Ship::new()),
            standby: config
                .standby
                .clone()
                .map(|s| Arc::new(Follow::new(s, &config.state_dir))),
        }
    }

    /// Waits until no admin request is in flight; at `cancel_at` cancels the preprocessing of
    /// any create still running (it then fails at once) and waits for it to return, until
    /// `give_up_at`.
    pub(crate) async fn finish_admin(
        &self,
        cancel_at: tokio::time::Instant,
        give_up_at: tokio::time::Instant,
    ) {
        let idle = async {
            loop {
                // Registered before the count is read, so a request ending in between wakes it.
                let notified = self.idle.notified();
                tokio::pin!(notified);
                notified.as_mut().enable();
                if self.in_flight.load(Ordering::Acquire) == 0 {
                    return;
                }
                notified.await;
            }
        };
        tokio::pin!(idle);
        if tokio::time::timeout_at(cancel_at, &mut idle).await.is_err() {
            let n = self.in_flight.load(Ordering::Acquire);
            tracing::warn!(
                requests = n,
                "admin requests still running at the shutdown timeout: cancelled"
            );
            self.cancel.cancel();
            // A cancelled preprocessing returns within its next check, a fraction of a second.
            if tokio::time::timeout_at(give_up_at, &mut idle)
                .await
                .is_err()
            {
                tracing::error!("admin requests did not end after their cancellation");
            }
        }
    }

    /// True while the stored sessions are being restored.
    pub(crate) fn restoring(&self) -> bool {
        !self.ready.load(Ordering::Acquire)
    }

    /// Refuses everything while the stored sessions are being restored.
    pub(crate) fn unready(&self) -> Option<ErrorReply> {
        self.restoring().then(|| {
            ErrorReply::new(
                ErrorCode::Unavailable,
                "the daemon is restoring its sessions: try again (its liveliness token appears \
                 once it is ready)",
            )
        })
    }

    /// A refusal as this daemon sends it for `session`: `unknown_session` for a session whose
    /// owner is down becomes `unavailable`, naming that daemon (the session is back when it
    /// restarts; a robot tries again rather than gives up).
    pub(crate) fn unless_owner_down(&self, e: ErrorReply, session: Option<&str>) -> ErrorReply {
        if e.code != ErrorCode::UnknownSession {
            return e;
        }
        let down = session.and_then(|s| Some((s, self.cluster.gone_owner(s)?)));
        owner_down(e, down.as_ref().map(|(s, node)| (*s, node.as_str())))
    }

    /// The counters, and how many sessions run.
    pub(crate) fn stats(&self) -> Stats {
        let mut stats = self.counters.snapshot(read(&self.registry).sessions.len());
        stats.node = self.cluster.node().to_string();
        self.ship.stats(&mut stats.standby);
        if let Some(f) = &self.standby {
            f.stats(&mut stats.standby);
        }
        stats
    }

    /// Whether this daemon answers a request about `session` (`None`: a request that names
    /// none it could read): when it holds the session, or when no daemon owns it and this one
    /// is the first live node by name; while it restores, when the session is one it is
    /// restoring (its token is declared) or when it is alone on the network. Every other
    /// daemon stays silent, so a client gets one answer however many daemons share the
    /// network.
    pub(crate) fn answers_for(&self, session: Option<&str>) -> bool {
        if self.restoring() {
            return self.cluster.others().is_empty()
                || session.is_some_and(|s| read(&self.registry).tokens.contains_key(s));
        }
        session.is_some_and(|s| read(&self.registry).holds(s))
            || self.cluster.answers_unowned(session)
    }

    /// Counts a refused input (and a malformed one as such).
    pub(crate) fn count_refusal(&self, e: &ErrorReply) {
        Counters::bump(&self.counters.rejected);
        if matches!(e.code, ErrorCode::Malformed | ErrorCode::UnsupportedVersion) {
            Counters::bump(&self.counters.malformed);
        }
    }

    /// Hands `job` to `session`'s worker (see [`Registry::enqueue`]).
    // The error hands the query back for the refusal; boxing it would allocate per step.
    #[allow(clippy::result_large_err)]
    pub(crate) fn enqueue(
        &self,
        session: &str,
        job: Job,
    ) -> Result<(), (ErrorReply, Option<Query>)> {
        // A state steps here, on the callback's thread, when its worker is idle.
        let cell = match job {
            Job::State { .. } => read(&self.registry).cell(session),
            _ => None,
        };
        let job = match cell {
            Some(c) => match c.try_step(job) {
                Ok(()) => return Ok(()),
                Err(job) => job,
            },
            None => job,
        };
        read(&self.registry).enqueue(session, job, &self.counters)
    }

    /// Hands an admin request's job to `session`'s worker.
    pub(crate) fn enqueue_admin(&self, session: &str, job: Job) -> Result<(), ErrorReply> {
        self.enqueue(session, job).map_err(|(e, _)| e)
    }

    /// Hands a reference change to the worker of `stop`'s session (never to a later session
    /// of its id), retrying while its queue is full: a change took seconds to prepare, and a
    /// moment's burst of states must not refuse it. Gives up, answered `unavailable`, once
    /// `budget` (its token, `stop` with the change's deadline) stops: at the session's delete,
    /// the shutdown, or the deadline with the queue still full.
    // A full queue hands the job back to retry (as `Registry::enqueue`'s refusal does).
    #[allow(clippy::result_large_err)]
    pub(crate) async fn enqueue_change(
        &self,
        session: &str,
        stop: &Cancel,
        budget: &Cancel,
        mut job: Job,
    ) -> Result<(), ErrorReply> {
        loop {
            {
                let registry = read(&self.registry);
                let h = registry
                    .sessions
                    .get(session)
                    .filter(|h| h.changes.is_of(stop));
                let Some(h) = h.filter(|_| !stop.is_cancelled()) else {
                    return Err(crate::change_queue::stopped(session));
                };
                match Handle::counted(h.cell.as_ref(), || h.tx.try_send(job)) {
                    Ok(()) => return Ok(()),
                    Err(TrySendError::Full(j)) => job = j,
                    Err(TrySendError::Disconnected(_)) => {
                        return Err(crate::change_queue::stopped(session));
                    }
                }
            }
            if budget.check().is_err() {
                return Err(match stop.is_cancelled() {
                    true => crate::change_queue::stopped(session),
                    false => ErrorReply::new(
                        ErrorCode::Unavailable,
                        format!(
                            "session {session:?} kept a full queue until the change's time \
                             budget (limits.max_preprocess_s) ran out: nothing changed, try again"
                        ),
                    ),
                });
            }
            tokio::time::sleep(CHANGE_RETRY).await;
        }
    }

    /// What the ROS 2 face takes for `session` (refused if it does not exist).
    pub(crate) fn ros_shape(&self, session: &str) -> Result<RosShape, ErrorReply> {
        read(&self.registry)
            .sessions
            .get(session)
            .map(|h| h.shape)
            .ok_or_else(|| unknown(session))
    }

    /// With the ROS 2 face on, a new session's id must be a ROS 2 name (it is a topic's
    /// token): refused otherwise, rather than served on native keys only.
    pub(crate) fn check_ros_id(&self, id: &str) -> Result<(), ErrorReply> {
        match &self.ros {
            Some(_) => check_ros_session(id).map_err(|e| {
                ErrorReply::new(
                    ErrorCode::InvalidSpec,
                    format!("{e} ([ros2] is enabled, so the id is a ROS 2 topic name's token)"),
                )
                .with_field("session")
            }),
            None => Ok(()),
        }
    }

    /// Declares the session's publishers (the ROS 2 face's too, when it is on and serves the
    /// session) and starts its threads.
    pub(crate) async fn launch(
        &self,
        session: Session,
        files: Files,
        queue_depth: usize,
        changes: Changes,
        taken_over: bool,
    ) -> Result<Handle, DaemonError> {
        let command = self
            .zenoh
            .declare_publisher(self.keys.command(session.id()))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .express(true)
            .await
            .map_err(DaemonError::Zenoh)?;
        let dims = session.request().spec.domain.lower.len() as u32;
        let mut shape = RosShape::of(dims, session.request().orientation.is_some());
        let ros = match &self.ros {
            Some(keys) if shape != RosShape::Unsupported => {
                if let Err(e) = check_ros_session(session.id()) {
                    // Only a session stored before the face was turned on can get here.
                    tracing::warn!(session = session.id(), "no ROS 2 face: {e}");
                    shape = RosShape::Unsupported;
                    None
                } else {
                    Some(declare_ros(&self.zenoh, keys, session.id()).await?)
                }
            }
            _ => None,
        };
        let publishers = Publishers { command, ros };
        let shared = Shared {
            counters: self.counters.clone(),
            clock: self.clock.clone(),
            snapshot_interval: self.snapshot_interval,
            busy_since: Arc::new(AtomicU64::new(0)),
            steps: Arc::new(AtomicU64::new(0)),
            epoch: self.epoch,
            viz: self.viz.clone(),
            durability: self.durability,
            log_failure: self.log_failure,
            step_in_callback: self.step_in_callback,
            ship: self.ship.clone(),
            taken_over,
        };
        spawn(
            session,
            files,
            publishers,
            shape,
            shared,
            queue_depth,
            changes,
        )
        .map_err(DaemonError::Thread)
    }
}

/// `e` as sent for a session whose owner `down` says is down (`(session, node)`, looked up
/// by the caller): `unknown_session` becomes `unavailable`, naming that daemon.
pub(crate) fn owner_down(e: ErrorReply, down: Option<(&str, &str)>) -> ErrorReply {
    match down {
        Some((s, node)) if e.code == ErrorCode::UnknownSession => ErrorReply {
            code: ErrorCode::Unavailable,
            message: format!(
                "session {s:?} is on node {node:?}, which is down: try again (the session is \
                 back once that daemon restarts)"
            ),
            ..e
        },
        _ => e,
    }
}
