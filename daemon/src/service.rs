//! The Zenoh service: one subscriber for every session's states, one queryable for every
//! session's request/response steps, one for every admin request and the liveliness token.
//! The state and step callbacks only decode and hand over to the session's worker (a bounded
//! queue: when it is full the state is dropped and counted); admin requests run as tracked
//! tasks, and preprocessing runs on the blocking pool so it never stalls a session. The
//! subscriber and queryables exist before the stored sessions are restored and answer
//! `unavailable` until they are; the liveliness token is declared once everything is served.

use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::TrySendError;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use ergodic_protocol::{
    AdminOp, CreateSession, Encoding, Envelope, ErrorCode, ErrorReply, Keys, Message, SessionRef,
    SessionSummary, State, check_create, decode,
};
use ergodic_session::{Session, compute_what};
use thiserror::Error;
use tokio::sync::oneshot;
use zenoh::Wait;
use zenoh::query::Query;
use zenoh::sample::Sample;

use crate::config::{Config, ConfigError, DaemonLimits};
use crate::restore::restore;
use crate::stats::{Clock, Counters, SystemClock};
use crate::store::{SessionDir, TrainData, WhatFile, sessions_dir};
use crate::worker::{Files, Handle, Job, Shared, encode_or_internal, spawn};

/// Why the daemon could not start or stop cleanly.
#[derive(Debug, Error)]
pub enum DaemonError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The state directory is unusable.
    #[error("state directory: {0}")]
    State(String),
    /// The Rerun target cannot be opened (or this build has no Rerun).
    #[error(transparent)]
    Viz(#[from] ergodic_viz::VizError),
}

fn zerr(e: impl std::fmt::Display) -> DaemonError {
    DaemonError::Zenoh(e.to_string())
}

/// The Zenoh encoding of one of the protocol's encodings.
pub fn mime(e: Encoding) -> zenoh::bytes::Encoding {
    match e {
        Encoding::Bincode => zenoh::bytes::Encoding::from(Encoding::BINCODE_MIME),
        Encoding::Json => zenoh::bytes::Encoding::APPLICATION_JSON,
    }
}

#[derive(Default)]
struct Registry {
    sessions: HashMap<String, Handle>,
    pending: HashSet<String>,
}

struct Inner {
    keys: Keys,
    zenoh: zenoh::Session,
    limits: RwLock<DaemonLimits>,
    registry: RwLock<Registry>,
    counters: Arc<Counters>,
    clock: Arc<dyn Clock>,
    state_dir: PathBuf,
    snapshot_interval: Duration,
    record: bool,
    recordings: crate::recording::Recordings,
    durability: crate::config::Durability,
    log_failure: crate::config::LogFailure,
    epoch: Instant,
    viz: ergodic_viz::SinkHandle,
    /// False while the stored sessions are being restored: everything is `unavailable`.
    ready: AtomicBool,
    /// Admin requests being answered (shutdown waits for them).
    in_flight: AtomicUsize,
    /// Woken when `in_flight` drops to zero.
    idle: tokio::sync::Notify,
    /// Raised at the shutdown timeout: every create's preprocessing stops (each create holds
    /// a clone with its own time budget).
    cancel: ergodic_engine::cancel::Cancel,
}

/// A running daemon.
pub struct Daemon {
    inner: Arc<Inner>,
    viz: ergodic_viz::Sink,
    _states: zenoh::pubsub::Subscriber<()>,
    _steps: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
    admin: tokio::task::JoinHandle<()>,
}

/// Counts an admin request in flight for as long as it lives.
struct InFlight(Arc<Inner>);

impl InFlight {
    fn new(inner: Arc<Inner>) -> Self {
        inner.in_flight.fetch_add(1, Ordering::AcqRel);
        Self(inner)
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        if self.0.in_flight.fetch_sub(1, Ordering::AcqRel) == 1 {
            self.0.idle.notify_waiters();
        }
    }
}

// Lock poisoning only follows a panic elsewhere; the registry stays usable.
fn read<T>(l: &RwLock<T>) -> std::sync::RwLockReadGuard<'_, T> {
    l.read().unwrap_or_else(|e| e.into_inner())
}
fn write<T>(l: &RwLock<T>) -> std::sync::RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(|e| e.into_inner())
}

impl Daemon {
    /// Restores every stored session, opens Zenoh and starts serving. Returns once listening.
    pub async fn start(config: &Config) -> Result<Self, DaemonError> {
        let dir = sessions_dir(&config.state_dir);
        std::fs::create_dir_all(&dir)
            .map_err(|e| DaemonError::State(format!("{}: {e}", dir.display())))?;
        let viz = ergodic_viz::Sink::start(
            &config.rerun,
            ergodic_viz::StreamOptions {
                recording_id: config.rerun_recording_id.clone(),
                ..Default::default()
            },
        )?;
        let zenoh = zenoh::open(config.zenoh_config()?).await.map_err(zerr)?;
        let counters = Arc::new(Counters::default());
        let clock: Arc<dyn Clock> = Arc::new(SystemClock);
        let recordings = crate::recording::Recordings::new(
            config.state_dir.join("recordings"),
            config.recording.clone(),
            clock.clone(),
            counters.clone(),
        );
        let inner = Arc::new(Inner {
            keys: config.keys.clone(),
            zenoh: zenoh.clone(),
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
            epoch: Instant::now(),
            viz: viz.handle(),
            ready: AtomicBool::new(false),
            in_flight: AtomicUsize::new(0),
            idle: tokio::sync::Notify::new(),
            cancel: ergodic_engine::cancel::Cancel::new(),
        });

        let i = inner.clone();
        let states = zenoh
            .declare_subscriber(inner.keys.all_states())
            .callback(move |s| i.on_state(s))
            .await
            .map_err(zerr)?;
        let i = inner.clone();
        let steps = zenoh
            .declare_queryable(inner.keys.all_steps())
            .callback(move |q| i.on_step(q))
            .await
            .map_err(zerr)?;
        let q = zenoh
            .declare_queryable(inner.keys.all_admin())
            .await
            .map_err(zerr)?;
        let i = inner.clone();
        let admin = tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                let guard = InFlight::new(i.clone());
                tokio::spawn(async move {
                    guard.0.clone().on_admin(query).await;
                    drop(guard);
                });
            }
        });
        inner.restore_all().await?;
        inner.ready.store(true, Ordering::Release);
        let token = zenoh
            .liveliness()
            .declare_token(inner.keys.liveliness())
            .await
            .map_err(zerr)?;
        tracing::info!(prefix = inner.keys.prefix(), listen = ?config.zenoh.listen, sessions = read(&inner.registry).sessions.len(), "listening");
        Ok(Self {
            inner,
            viz,
            _states: states,
            _steps: steps,
            _token: token,
            admin,
        })
    }

    /// Replaces the limits (SIGHUP); sessions already made keep theirs.
    pub fn set_limits(&self, limits: DaemonLimits) {
        *write(&self.inner.limits) = limits;
    }

    /// True unless some session has been busy with one job for longer than `stall`.
    pub fn healthy(&self, stall: Duration) -> bool {
        let now = self.inner.epoch.elapsed().as_nanos() as u64;
        read(&self.inner.registry).sessions.values().all(|h| {
            let since = h.busy_since.load(Ordering::Relaxed);
            since == 0 || now.saturating_sub(since) < stall.as_nanos() as u64
        })
    }

    /// The counters.
    pub fn stats(&self) -> ergodic_protocol::Stats {
        self.inner.stats()
    }

    /// Stops serving, waits for the admin requests in flight (a create's preprocessing is
    /// cancelled once `timeout` has passed), snapshots every session and closes Zenoh.
    pub async fn shutdown(self, timeout: Duration) -> Result<(), DaemonError> {
        let deadline = tokio::time::Instant::now() + timeout;
        self.admin.abort();
        drop(self._states);
        drop(self._steps);
        self.inner.finish_admin(deadline).await;
        let handles: Vec<(String, Handle)> = write(&self.inner.registry).sessions.drain().collect();
        let mut waits = Vec::new();
        for (id, h) in handles {
            let (tx, rx) = oneshot::channel();
            if h.tx
                .send(Job::Stop {
                    delete: false,
                    done: tx,
                })
                .is_ok()
            {
                waits.push((id, rx, h));
            }
        }
        for (id, rx, h) in waits {
            match tokio::time::timeout_at(deadline, rx).await {
                Ok(Ok(Ok(()))) => {
                    let _ = tokio::task::spawn_blocking(move || h.join()).await;
                    tracing::info!(session = id, "snapshot written, stopped");
                }
                Ok(_) => tracing::error!(session = id, "final snapshot failed"),
                Err(_) => tracing::error!(session = id, "final snapshot did not finish in time"),
            }
        }
        drop(self._token);
        let dropped = self.viz.dropped();
        // Handles in the (now stopped) sessions are gone; this flushes the recording.
        let viz = self.viz;
        let _ = tokio::task::spawn_blocking(move || viz.close()).await;
        if dropped > 0 {
            tracing::warn!(dropped, "rerun frames dropped under pressure");
        }
        self.inner.zenoh.close().await.map_err(zerr)
    }
}

/// How a request's payload decodes: its encoding (for the reply) and the message.
fn decode_payload(
    payload: Option<&zenoh::bytes::ZBytes>,
    encoding: Option<&zenoh::bytes::Encoding>,
) -> (Encoding, Result<Message, ErrorReply>) {
    let Some(enc) = encoding.and_then(|e| Encoding::from_mime(&e.to_string())) else {
        return (
            Encoding::Json,
            Err(ErrorReply::new(
                ErrorCode::Malformed,
                format!(
                    "encoding {:?} is not {} or {}",
                    encoding.map(|e| e.to_string()),
                    Encoding::JSON_MIME,
                    Encoding::BINCODE_MIME
                ),
            )),
        );
    };
    let bytes = payload.map(|p| p.to_bytes()).unwrap_or_default();
    let msg = decode(&bytes, enc)
        .map(|Envelope { message, .. }| message)
        .map_err(|e| ErrorReply::from(&e));
    (enc, msg)
}

impl Inner {
    /// Waits until no admin request is in flight; at `deadline` cancels the preprocessing of
    /// any create still running (it then fails at once) and waits for it to return.
    async fn finish_admin(&self, deadline: tokio::time::Instant) {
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
        if tokio::time::timeout_at(deadline, &mut idle).await.is_err() {
            let n = self.in_flight.load(Ordering::Acquire);
            tracing::warn!(
                requests = n,
                "admin requests still running at the shutdown timeout: cancelled"
            );
            self.cancel.cancel();
            // A cancelled preprocessing returns within its next check, a fraction of a second.
            if tokio::time::timeout(Duration::from_secs(5), &mut idle)
                .await
                .is_err()
            {
                tracing::error!("admin requests did not end after their cancellation");
            }
        }
    }

    /// Refuses everything while the stored sessions are being restored.
    fn unready(&self) -> Option<ErrorReply> {
        (!self.ready.load(Ordering::Acquire)).then(|| {
            ErrorReply::new(
                ErrorCode::Unavailable,
                "the daemon is restoring its sessions: try again (its liveliness token appears \
                 once it is ready)",
            )
        })
    }

    fn stats(&self) -> ergodic_protocol::Stats {
        self.counters.snapshot(read(&self.registry).sessions.len())
    }

    fn count_refusal(&self, e: &ErrorReply) {
        Counters::bump(&self.counters.rejected);
        if matches!(e.code, ErrorCode::Malformed | ErrorCode::UnsupportedVersion) {
            Counters::bump(&self.counters.malformed);
        }
    }

    /// Checks a state's key and envelope; the session it names, if it is a valid id.
    fn state_of(
        &self,
        key: &str,
        leaf: &str,
        msg: Result<Message, ErrorReply>,
    ) -> (Option<String>, Result<State, ErrorReply>) {
        let session = self.keys.session_of(key, leaf).map(str::to_string);
        let r = msg.and_then(|m| match m {
            Message::State(s) if Some(&s.session) == session.as_ref() => Ok(s),
            Message::State(s) => Err(ErrorReply::new(
                ErrorCode::WrongKey,
                format!("state for session {:?} sent on key {key}", s.session),
            )
            .with_field("session")
            .with_seq(s.seq)),
            _ => Err(ErrorReply::new(
                ErrorCode::WrongKey,
                format!("only states are accepted on {key}"),
            )),
        });
        (session, r)
    }

    // The error hands the query back for the refusal; boxing it would allocate per step.
    #[allow(clippy::result_large_err)]
    fn enqueue(&self, session: &str, job: Job) -> Result<(), (ErrorReply, Option<Query>)> {
        let reg = read(&self.registry);
        let Some(h) = reg.sessions.get(session) else {
            let reply = match job {
                Job::State { reply, .. } => reply,
                _ => None,
            };
            return Err((
                ErrorReply::new(ErrorCode::UnknownSession, format!("no session {session:?}"))
                    .with_field("session"),
                reply,
            ));
        };
        match h.tx.try_send(job) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(job) | TrySendError::Disconnected(job)) => {
                Counters::bump(&self.counters.dropped);
                let reply = match job {
                    Job::State { reply, .. } => reply,
                    _ => None,
                };
                Err((
                    ErrorReply::new(
                        ErrorCode::Unavailable,
                        format!("session {session:?} has a full queue: state dropped"),
                    ),
                    reply,
                ))
            }
        }
    }

    fn on_state(&self, sample: Sample) {
        let (encoding, msg) = decode_payload(Some(sample.payload()), Some(sample.encoding()));
        let key = sample.key_expr().as_str();
        let refusal = match self.unready() {
            Some(e) => e,
            None => {
                let (_, state) = self.state_of(key, "state", msg);
                let result = state.and_then(|state| {
                    let id = state.session.clone();
                    let seq = state.seq;
                    self.enqueue(
                        &id,
                        Job::State {
                            state,
                            encoding,
                            reply: None,
                        },
                    )
                    .map_err(|(e, _)| e.with_seq(seq))
                });
                match result {
                    Ok(()) => return,
                    // A flood of full-queue drops is counted (in `dropped`), not answered one
                    // by one.
                    Err(e) if e.code == ErrorCode::Unavailable => return,
                    Err(e) => e,
                }
            }
        };
        self.count_refusal(&refusal);
        // On the command key beside the state key, whether or not its chunk is a valid session
        // id: whoever published the state listens there.
        if let Some(chunk) = self.keys.chunk_of(key, "state") {
            let bytes = encode_or_internal(Message::Error(refusal), encoding);
            let _ = self
                .zenoh
                .put(self.keys.command(chunk), bytes)
                .encoding(mime(encoding))
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .wait();
        }
    }

    fn on_step(&self, query: Query) {
        let (encoding, msg) = decode_payload(query.payload(), query.encoding());
        if let Some(e) = self.unready() {
            self.count_refusal(&e);
            reply(&query, Message::Error(e), encoding);
            return;
        }
        let key = query.key_expr().as_str().to_string();
        let (_, state) = self.state_of(&key, "step", msg);
        let refused = match state {
            Ok(state) => {
                let id = state.session.clone();
                let seq = state.seq;
                match self.enqueue(
                    &id,
                    Job::State {
                        state,
                        encoding,
                        reply: Some(query),
                    },
                ) {
                    Ok(()) => return,
                    Err((e, Some(q))) => (e.with_seq(seq), q),
                    Err((_, None)) => return,
                }
            }
            Err(e) => (e, query),
        };
        let (e, query) = refused;
        if e.code != ErrorCode::Unavailable {
            self.count_refusal(&e);
        }
        reply(&query, Message::Error(e), encoding);
    }

    async fn on_admin(self: Arc<Self>, query: Query) {
        let (encoding, msg) = decode_payload(query.payload(), query.encoding());
        let key = query.key_expr().as_str();
        let op = self.keys.admin_op_of(key);
        let answer = match (self.unready(), op) {
            (Some(e), _) => Err(e),
            (None, None) => Err(ErrorReply::new(
                ErrorCode::WrongKey,
                format!(
                    "{key} is not an admin request: the admin keys are {}/admin/<op>, op one of {}",
                    self.keys.prefix(),
                    AdminOp::ALL.map(AdminOp::name).join(", ")
                ),
            )),
            (None, Some(op)) => match msg {
                Ok(m) => self.clone().admin(op, m).await,
                Err(e) => Err(e),
            },
        };
        let message = match answer {
            Ok(m) => m,
            Err(e) => {
                self.count_refusal(&e);
                tracing::info!(op = op.map_or("?", AdminOp::name), code = ?e.code, "refused: {}", e.message);
                Message::Error(e)
            }
        };
        reply(&query, message, encoding);
    }

    async fn admin(self: Arc<Self>, op: AdminOp, msg: Message) -> Result<Message, ErrorReply> {
        let wrong = |m: &Message| {
            ErrorReply::new(
                ErrorCode::WrongKey,
                format!("{} is not a request on {}", short(m), self.keys.admin(op)),
            )
        };
        match (op, msg) {
            (AdminOp::Create, Message::CreateSession(req)) => self.create(req).await,
            (AdminOp::Info, Message::Info(r)) => {
                let (tx, rx) = oneshot::channel();
                self.enqueue_admin(&r.session, Job::Info(tx))?;
                rx.await
                    .map(Message::SessionInfo)
                    .map_err(|_| gone(&r.session))
            }
            (AdminOp::List, Message::List) => {
                let reg = read(&self.registry);
                let mut list: Vec<SessionSummary> = reg
                    .sessions
                    .iter()
                    .map(|(id, h)| SessionSummary {
                        session: id.clone(),
                        dims: h.dims,
                        steps: h.steps.load(Ordering::Relaxed),
                    })
                    .collect();
                list.sort_by(|a, b| a.session.cmp(&b.session));
                Ok(Message::Sessions(list))
            }
            (AdminOp::Reset, Message::Reset(r)) => {
                let (tx, rx) = oneshot::channel();
                self.enqueue_admin(&r.session, Job::Reset(tx))?;
                done(rx, r).await
            }
            (AdminOp::Snapshot, Message::Snapshot(r)) => {
                let (tx, rx) = oneshot::channel();
                self.enqueue_admin(&r.session, Job::Snapshot(tx))?;
                done(rx, r).await
            }
            (AdminOp::Delete, Message::Delete(r)) => {
                let h = write(&self.registry).sessions.remove(&r.session);
                let Some(h) = h else {
                    return Err(unknown(&r.session));
                };
                let (tx, rx) = oneshot::channel();
                // Blocking send: a delete waits behind the states already queued.
                let tx2 = h.tx.clone();
                let job = Job::Stop {
                    delete: true,
                    done: tx,
                };
                tokio::task::spawn_blocking(move || tx2.send(job).map_err(|_| ()))
                    .await
                    .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))?
                    .map_err(|_| gone(&r.session))?;
                let res = done(rx, r.clone()).await;
                tokio::task::spawn_blocking(move || h.join()).await.ok();
                tracing::info!(session = r.session, "deleted");
                res
            }
            (AdminOp::Stats, Message::GetStats) => Ok(Message::Stats(self.stats())),
            (_, m) => Err(wrong(&m)),
        }
    }

    fn enqueue_admin(&self, session: &str, job: Job) -> Result<(), ErrorReply> {
        self.enqueue(session, job).map_err(|(e, _)| e)
    }

    async fn create(self: Arc<Self>, req: CreateSession) -> Result<Message, ErrorReply> {
        let limits = read(&self.limits).clone();
        let checked = check_create(&req, &limits.request)?;
        let id = checked.session.clone();
        {
            let mut reg = write(&self.registry);
            if reg.sessions.contains_key(&id) || reg.pending.contains(&id) {
                return Err(ErrorReply::new(
                    ErrorCode::SessionExists,
                    format!("session {id:?} exists: delete it first or pick another id"),
                )
                .with_field("session"));
            }
            if reg.sessions.len() + reg.pending.len() >= limits.max_sessions {
                return Err(ErrorReply::new(
                    ErrorCode::TooLarge,
                    format!(
                        "this daemon holds its limit of {} sessions",
                        limits.max_sessions
                    ),
                ));
            }
            reg.pending.insert(id.clone());
        }
        let result = self
            .clone()
            .build(checked, req, limits.queue_depth, limits.max_preprocess)
            .await;
        let mut reg = write(&self.registry);
        reg.pending.remove(&id);
        let (handle, info) = result?;
        reg.sessions.insert(id.clone(), handle);
        tracing::info!(
            session = id,
            dims = info.dims,
            what_ranks = ?info.what_ranks,
            preprocess_ms = info.preprocess_us / 1000,
            "created"
        );
        Ok(Message::SessionInfo(info))
    }

    async fn build(
        self: Arc<Self>,
        checked: ergodic_protocol::CheckedCreate,
        req: CreateSession,
        queue_depth: usize,
        budget: Duration,
    ) -> Result<(Handle, ergodic_protocol::SessionInfo), ErrorReply> {
        let this = self.clone();
        // The shutdown's flag, with this create's own time budget.
        let cancel = self.cancel.with_timeout(budget);
        let built = tokio::task::spawn_blocking(move || -> Result<_, ErrorReply> {
            let (what, preprocess_us) = compute_what(&checked, &cancel)?;
            let mut file = WhatFile {
                what: TrainData::of(&what),
                preprocess_us,
                recording: None,
            };
            let session = Session::new(checked, req.clone(), what, preprocess_us)?;
            let dir = SessionDir::new(&this.state_dir, session.id());
            let internal = |e: String| ErrorReply::new(ErrorCode::Internal, e);
            let rec_file = match this.record {
                true => Some(
                    this.recordings
                        .create(&req)
                        .map_err(|e| internal(e.to_string()))?,
                ),
                false => None,
            };
            file.recording = rec_file.as_ref().map(|r| r.first_part());
            dir.create(&req, &file)
                .map_err(|e| internal(e.to_string()))?;
            let wal = dir.open_wal(0).map_err(|e| internal(e.to_string()))?;
            Ok((
                session,
                Files {
                    dir,
                    wal,
                    recording: rec_file,
                },
            ))
        })
        .await
        .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))??;
        let (session, files) = built;
        let info = session.info();
        let handle = self
            .launch(session, files, queue_depth)
            .await
            .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))?;
        Ok((handle, info))
    }

    async fn launch(
        &self,
        session: Session,
        files: Files,
        queue_depth: usize,
    ) -> Result<Handle, DaemonError> {
        let publisher = self
            .zenoh
            .declare_publisher(self.keys.command(session.id()))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .express(true)
            .await
            .map_err(zerr)?;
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
        };
        spawn(session, files, publisher, shared, queue_depth)
            .map_err(|e| DaemonError::State(format!("cannot start a session thread: {e}")))
    }

    async fn restore_all(&self) -> Result<(), DaemonError> {
        let dir = sessions_dir(&self.state_dir);
        let entries = std::fs::read_dir(&dir)
            .map_err(|e| DaemonError::State(format!("{}: {e}", dir.display())))?;
        let limits = read(&self.limits).clone();
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') && name.ends_with(".creating") {
                // A create that a crash interrupted: it was never answered, so it never was.
                let _ = std::fs::remove_dir_all(entry.path());
                tracing::info!(dir = name, "removed an unfinished create");
                continue;
            }
            if name.starts_with('.') || !entry.path().is_dir() {
                continue;
            }
            let path = entry.path();
            let req_limits = limits.request.clone();
            let recordings = self.recordings.clone();
            let restored = tokio::task::spawn_blocking(move || {
                restore(SessionDir::at(path), &req_limits, &recordings)
            })
            .await
            .map_err(|e| DaemonError::State(e.to_string()))?;
            match restored {
                Ok(r) => {
                    let id = r.session.id().to_string();
                    let next = r.session.next_index();
                    let handle = self.launch(r.session, r.files, limits.queue_depth).await?;
                    tracing::info!(
                        session = id,
                        replayed = r.replayed,
                        records = next,
                        "restored"
                    );
                    write(&self.registry).sessions.insert(id, handle);
                }
                // The files are kept as they are for a person to look at.
                Err(e) => tracing::error!(session = name, "not restored: {e}"),
            }
        }
        Ok(())
    }
}

fn reply(query: &Query, message: Message, encoding: Encoding) {
    let bytes = encode_or_internal(message, encoding);
    if let Err(e) = query
        .reply(query.key_expr().clone(), bytes)
        .encoding(mime(encoding))
        .wait()
    {
        tracing::debug!("cannot reply: {e}");
    }
}

fn short(m: &Message) -> String {
    let s = format!("{m:?}");
    s.split(['(', ' ', '{']).next().unwrap_or("").to_string()
}

fn unknown(session: &str) -> ErrorReply {
    ErrorReply::new(ErrorCode::UnknownSession, format!("no session {session:?}"))
        .with_field("session")
}

fn gone(session: &str) -> ErrorReply {
    ErrorReply::new(
        ErrorCode::Unavailable,
        format!("session {session:?} stopped while answering"),
    )
}

async fn done(
    rx: oneshot::Receiver<Result<(), ErrorReply>>,
    r: SessionRef,
) -> Result<Message, ErrorReply> {
    match rx.await {
        Ok(Ok(())) => Ok(Message::Done(r)),
        Ok(Err(e)) => Err(e),
        Err(_) => Err(gone(&r.session)),
    }
}
