//! Each session runs on three threads of its own. The *worker* validates a state, hands its
//! log record to the *writer*, steps the controller while the writer appends the record to
//! the write-ahead log, and sends the command once the record is in the log (the writer is
//! normally done long before the step is), so a command a robot has seen is always in the
//! log and the worker never touches the disk. Snapshots are taken by the worker (a copy of
//! Y(t)); the writer starts a new log file at the snapshot's index and hands the snapshot to
//! the *snapshotter*, which does its fsyncs, so appends never queue behind them (under heavy
//! disk load commands waited 0.34-0.42 s for them, `scripts/latency-under-disk-load.sh`).
//! Recordings are written by the writer. Every queue is bounded.
//!
//! **Durability.** With `durability = "process"` a record counts as logged once it is in
//! the kernel (it survives `kill -9`, not a power cut). With `"power"` the writer group-
//! commits: it writes every append already queued, one fdatasync, then marks them all logged;
//! meanwhile the worker steps the states that arrive (their commands wait in order behind
//! the ones being synced), so states arriving during an fsync share the next one. A new log
//! file's directory entry is fsynced before a record in it can be logged.
//!
//! **A log that cannot be written** (a full disk, an I/O error). The worker applies a state
//! before its append completes, so when an append (or its fsync) fails the session in memory
//! is ahead of the log. The writer cuts the file back to its last logged record and refuses
//! every later append: the log has a hole, and only a snapshot of the session's memory
//! closes it. The worker asks for one (at most every [`HEAL_RETRY`]) while the log is broken;
//! the writer waits for it, and once it is written the new log file, which starts at the
//! snapshot's index, takes appends again. With `log_failure = "refuse"` (the default) the
//! state whose record failed is answered `unavailable`, and so is every state (retries of
//! it included) and reset until that snapshot is written; nothing is applied meanwhile.
//! So every command sent is in the log or in a snapshot, and a restore after `kill -9` is
//! bit-identical for each of them; the failed state becomes durable with the snapshot and
//! its retry then gets its command. With `"continue"` commands are sent all the same,
//! counted in `stats.unlogged` and the session's `info`; a crash before the snapshot loses
//! them. The writer logs the failure once per episode, and the recovery.

use std::collections::VecDeque;
use std::fs::File;
use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ergodic_protocol::recording::RecordLine;
use ergodic_protocol::{Encoding, Envelope, ErrorCode, ErrorReply, Message, SessionInfo, State};
use tokio::sync::oneshot;
use zenoh::Wait;
use zenoh::query::Query;

use ergodic_engine::control::Controller;
use ergodic_session::record;
use ergodic_session::{Seen, Session};
use ergodic_viz::{Frame, SinkHandle};

use crate::config::{Durability, LogFailure};
use crate::stats::{Clock, Counters};
use crate::store::{SessionDir, SnapshotFile, TrainData, WalRecord, frame};

/// A reply to an admin request.
pub type Ack = oneshot::Sender<Result<(), ErrorReply>>;

/// Work for a session's worker. (States dominate and are moved, not boxed: no allocation
/// per step for the queue.)
#[allow(clippy::large_enum_variant)]
pub enum Job {
    /// A state, from the `state` subscription (`reply` None) or the `step` queryable.
    State {
        /// The decoded state.
        state: State,
        /// The encoding it came in (the answer uses the same).
        encoding: Encoding,
        /// The query to answer, for request/response steps.
        reply: Option<Query>,
    },
    /// Describe the session.
    Info(oneshot::Sender<SessionInfo>),
    /// Reset W(t).
    Reset(Ack),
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

/// Where a message goes.
enum Out {
    /// Published on the session's `command` key.
    Publish(Vec<u8>, Encoding),
    /// The reply to a `step` query.
    Reply(Query, Vec<u8>, Encoding),
}

enum ToWriter {
    /// A log record; `logged` becomes `index + 1` once it is written.
    Append {
        index: u64,
        frame: Vec<u8>,
        ack: Option<Ack>,
    },
    /// Record `index`'s recording line.
    Record(u64, Vec<u8>),
    Snapshot {
        snap: Box<SnapshotFile>,
        ack: Option<Ack>,
    },
    Stop {
        delete: bool,
        ack: Ack,
    },
}

/// What the worker shares with the rest of the daemon.
pub struct Shared {
    /// Counters.
    pub counters: Arc<Counters>,
    /// Wall clock, for records.
    pub clock: Arc<dyn Clock>,
    /// Time between snapshots while stepping.
    pub snapshot_interval: Duration,
    /// Zero when idle, else when the current job started (ns since `epoch`).
    pub busy_since: Arc<AtomicU64>,
    /// Steps since the last reset (for listings).
    pub steps: Arc<AtomicU64>,
    /// The daemon's start, the origin of `busy_since`.
    pub epoch: Instant,
    /// The Rerun sink (frames are built only when it is on).
    pub viz: SinkHandle,
    /// What a record survives before its command is sent.
    pub durability: Durability,
    /// What the session does while its log cannot be written.
    pub log_failure: LogFailure,
}

/// How often a session whose log cannot be written asks for the snapshot that heals it.
pub const HEAL_RETRY: Duration = Duration::from_millis(250);

/// Commands the worker may hold back waiting for one fsync while it steps the next states.
const PIPELINE: usize = 64;

/// How long the worker sleeps between looks at the log (the writer wakes it sooner).
const PARK: Duration = Duration::from_micros(500);

/// What the writer tells the worker about the log.
struct LogState {
    /// Records below this index are in the log (with `power`, on the disk) or in a snapshot.
    logged: AtomicU64,
    /// One past the last record the writer could not log (0: none yet).
    refused: AtomicU64,
    /// The log has a hole: appends are refused until a snapshot of memory is written.
    broken: AtomicBool,
    /// Why the last append failed.
    why: Mutex<String>,
    /// fdatasyncs of the log (for tests of the group commit).
    syncs: AtomicU64,
    /// The worker, woken when `logged` or `refused` moves.
    worker: OnceLock<std::thread::Thread>,
}

/// Where a record is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    Logged,
    Refused,
    Waiting,
}

impl LogState {
    fn new(next_index: u64) -> Self {
        Self {
            logged: AtomicU64::new(next_index),
            refused: AtomicU64::new(0),
            broken: AtomicBool::new(false),
            why: Mutex::new(String::new()),
            syncs: AtomicU64::new(0),
            worker: OnceLock::new(),
        }
    }

    fn status(&self, index: u64) -> Status {
        if self.logged.load(Ordering::Acquire) > index {
            Status::Logged
        } else if self.refused.load(Ordering::Acquire) > index {
            Status::Refused
        } else {
            Status::Waiting
        }
    }

    fn broken(&self) -> bool {
        self.broken.load(Ordering::Acquire)
    }

    fn why(&self) -> String {
        self.why.lock().map(|w| w.clone()).unwrap_or_default()
    }

    /// The answer to a state (or reset) that cannot be logged.
    fn unavailable(&self, seq: Option<u64>) -> ErrorReply {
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

    fn wake(&self) {
        if let Some(t) = self.worker.get() {
            t.unpark();
        }
    }
}

/// A message that waits for the log: behind a command whose record is being written, or a
/// command itself.
struct Pending {
    /// The record that must be logged first (a command's own); None for other messages.
    needs: Option<u64>,
    /// The state's seq (for a refusal).
    seq: Option<u64>,
    bytes: Vec<u8>,
    encoding: Encoding,
    reply: Option<Query>,
}

/// Spins a little, then sleeps until the writer wakes this thread (or [`PARK`] passes).
fn pause(tries: &mut u32) {
    *tries += 1;
    if *tries < 64 {
        std::thread::yield_now();
    } else {
        std::thread::park_timeout(PARK);
    }
}

/// Coverage images are refreshed at most this often.
const COVERAGE_PERIOD: Duration = Duration::from_millis(250);

/// A running session: its job queue and threads.
pub struct Handle {
    /// The job queue.
    pub tx: SyncSender<Job>,
    /// Dimension.
    pub dims: u32,
    /// Steps since the last reset.
    pub steps: Arc<AtomicU64>,
    /// Zero when idle, else when the current job started.
    pub busy_since: Arc<AtomicU64>,
    threads: Vec<JoinHandle<()>>,
}

impl Handle {
    /// Waits for the threads to end.
    pub fn join(self) {
        for t in self.threads {
            let _ = t.join();
        }
    }
}

/// The files a running session writes.
pub struct Files {
    /// The session's directory.
    pub dir: SessionDir,
    /// The open log file.
    pub wal: File,
    /// The recording, if the session is recorded.
    pub recording: Option<crate::recording::Recorder>,
}

/// Starts a session's worker and writer.
pub fn spawn(
    session: Session,
    files: Files,
    publisher: zenoh::pubsub::Publisher<'static>,
    shared: Shared,
    queue_depth: usize,
) -> std::io::Result<Handle> {
    let (tx, rx) = sync_channel(queue_depth);
    let (wtx, wrx) = sync_channel(1024);
    let dims = session.request().spec.domain.lower.len() as u32;
    let steps = shared.steps.clone();
    let busy_since = shared.busy_since.clone();
    steps.store(session.steps(), Ordering::Relaxed);
    let recording = files.recording.is_some();
    let name = session.id().to_string();
    let log = Arc::new(LogState::new(session.next_index()));
    let writer = start_writer(
        &name,
        files,
        wrx,
        log.clone(),
        (shared.durability, shared.log_failure),
        session.next_index(),
        write_snapshot,
    )?;
    let pipeline = shared.durability == Durability::Power;
    let refuse = shared.log_failure == LogFailure::Refuse;
    let worker = std::thread::Builder::new()
        .name(format!("step-{name}"))
        .spawn(move || {
            let w = Worker {
                session,
                shared,
                writer: wtx,
                publisher,
                log,
                pending: VecDeque::with_capacity(PIPELINE + 1),
                pipeline,
                refuse,
                unlogged: 0,
                last_heal: None,
                last_snapshot: Instant::now(),
                last_coverage: Instant::now(),
                dirty: false,
                recording,
            };
            w.show_session();
            w.run(rx)
        })?;
    Ok(Handle {
        tx,
        dims,
        steps,
        busy_since,
        threads: vec![worker, writer],
    })
}

struct Worker {
    session: Session,
    shared: Shared,
    writer: SyncSender<ToWriter>,
    publisher: zenoh::pubsub::Publisher<'static>,
    /// What the writer has logged, refused, and why.
    log: Arc<LogState>,
    /// Messages waiting for the log, in the order they were made.
    pending: VecDeque<Pending>,
    /// Step the next states while commands wait for their fsync (`durability = "power"`).
    pipeline: bool,
    /// Refuse states while the log cannot be written (`log_failure = "refuse"`).
    refuse: bool,
    /// Commands sent whose record could not be logged (this daemon's run).
    unlogged: u64,
    /// When the last snapshot to heal a broken log was asked for.
    last_heal: Option<Instant>,
    last_snapshot: Instant,
    last_coverage: Instant,
    dirty: bool,
    recording: bool,
}

impl Worker {
    fn show_session(&self) {
        if self.shared.viz.enabled() {
            self.shared.viz.send(Frame::Session {
                session: self.session.id().to_string(),
                dt: self.session.dt(),
                what: self.session.controller().what().clone(),
            });
        }
    }

    /// Sends the step (and, a few times a second, the coverage) to the Rerun sink.
    fn show_step(&mut self, index: u64, point: &[f64], cmd: &ergodic_protocol::Command) {
        let viz = &self.shared.viz;
        if !viz.enabled() {
            return;
        }
        let ctrl = self.session.controller();
        let steps = ctrl.steps();
        viz.send(Frame::Step {
            session: self.session.id().to_string(),
            index,
            steps,
            point: point.to_vec(),
            next: cmd.next.clone(),
            metric: cmd.metric,
            compute_us: cmd.compute_us,
            w_rank: ctrl.w_ranks().into_iter().max().unwrap_or(1),
        });
        if self.last_coverage.elapsed() >= COVERAGE_PERIOD {
            self.last_coverage = Instant::now();
            viz.send(Frame::Coverage {
                session: self.session.id().to_string(),
                index,
                steps,
                y: ctrl.y(),
            });
        }
    }

    /// Sends the waiting messages whose records are logged (or refused), in order; false
    /// while some still wait.
    fn flush(&mut self) -> bool {
        while let Some(p) = self.pending.front() {
            let refused = match p.needs.map(|i| self.log.status(i)) {
                Some(Status::Waiting) => return false,
                Some(Status::Refused) => true,
                Some(Status::Logged) | None => false,
            };
            let Some(p) = self.pending.pop_front() else {
                break;
            };
            let command = p.needs.is_some();
            if refused && self.refuse {
                Counters::bump(&self.shared.counters.rejected);
                let e = self.log.unavailable(p.seq);
                let bytes = encode_or_internal(Message::Error(e), p.encoding);
                send(&self.publisher, to_out(bytes, p.encoding, p.reply));
                continue;
            }
            if refused {
                // Degraded mode: sent, and counted.
                Counters::bump(&self.shared.counters.unlogged);
                self.unlogged += 1;
            }
            if send(&self.publisher, to_out(p.bytes, p.encoding, p.reply)) && command {
                Counters::bump(&self.shared.counters.commands);
            }
        }
        true
    }

    /// Waits until every waiting message is sent.
    fn flush_all(&mut self) {
        let mut tries = 0;
        while !self.flush() {
            pause(&mut tries);
        }
    }

    /// Sends a state's command once its record `index` is logged: at once in process mode
    /// (the write is normally done before the step), later with `power` (the worker steps
    /// the next states while the fsync runs).
    fn command(
        &mut self,
        index: u64,
        cmd: ergodic_protocol::Command,
        encoding: Encoding,
        reply: Option<Query>,
    ) {
        let seq = cmd.seq;
        let bytes = encode_or_internal(Message::Command(cmd), encoding);
        self.pending.push_back(Pending {
            needs: Some(index),
            seq: Some(seq),
            bytes,
            encoding,
            reply,
        });
        if self.pipeline {
            self.flush();
        } else {
            self.flush_all();
        }
    }

    /// While the log cannot be written: asks for the snapshot that heals it (at most every
    /// [`HEAL_RETRY`]) and, in refuse mode, returns the refusal for a state or reset.
    fn log_check(&mut self, seq: Option<u64>) -> Option<ErrorReply> {
        if !self.log.broken() {
            return None;
        }
        if self.last_heal.is_none_or(|t| t.elapsed() >= HEAL_RETRY) {
            self.last_heal = Some(Instant::now());
            self.snapshot(None);
        }
        self.refuse.then(|| self.log.unavailable(seq))
    }

    fn run(mut self, rx: Receiver<Job>) {
        let _ = self.log.worker.set(std::thread::current());
        loop {
            // Messages that wait for the log go first; with `power` the next states are
            // stepped meanwhile, so that their records share the next fsync.
            let mut tries = 0;
            while !self.flush() {
                if self.pipeline
                    && self.pending.len() < PIPELINE
                    && let Ok(job) = rx.try_recv()
                {
                    if self.run_job(job) {
                        return;
                    }
                    tries = 0;
                    continue;
                }
                pause(&mut tries);
            }
            let job = match rx.recv_timeout(self.shared.snapshot_interval) {
                Ok(job) => job,
                Err(RecvTimeoutError::Timeout) => {
                    if self.log.broken() {
                        self.log_check(None);
                    } else if self.dirty {
                        self.snapshot(None);
                    }
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => {
                    self.snapshot(None);
                    return;
                }
            };
            if self.run_job(job) {
                return;
            }
        }
    }

    /// Handles one job; true when the session stops.
    fn run_job(&mut self, job: Job) -> bool {
        let since = self.shared.epoch.elapsed().as_nanos().max(1) as u64;
        self.shared.busy_since.store(since, Ordering::Relaxed);
        let stop = self.handle(job);
        self.shared.busy_since.store(0, Ordering::Relaxed);
        if stop {
            return true;
        }
        if self.dirty && self.last_snapshot.elapsed() >= self.shared.snapshot_interval {
            self.snapshot(None);
        }
        false
    }

    fn send(&self, w: ToWriter) {
        // The writer only goes away after a Stop, which ends this loop first.
        let _ = self.writer.send(w);
    }

    fn handle(&mut self, job: Job) -> bool {
        match job {
            Job::State {
                state,
                encoding,
                reply,
            } => self.step(state, encoding, reply),
            Job::Info(tx) => {
                let mut info = self.session.info();
                info.unlogged = self.unlogged;
                let _ = tx.send(info);
            }
            Job::Reset(ack) => {
                if let Some(e) = self.log_check(None) {
                    let _ = ack.send(Err(e));
                    return false;
                }
                let index = self.session.next_index();
                self.session.reset();
                self.shared.steps.store(0, Ordering::Relaxed);
                let daemon_ns = self.shared.clock.now_ns();
                let mut buf = Vec::new();
                frame(&WalRecord::Reset { index, daemon_ns }, &mut buf);
                self.dirty = true;
                self.send(ToWriter::Append {
                    index,
                    frame: buf,
                    ack: Some(ack),
                });
                if let Some(line) = self.line(&record::reset(index, daemon_ns)) {
                    self.send(ToWriter::Record(index, line));
                }
            }
            Job::Snapshot(ack) => self.snapshot(Some(ack)),
            Job::Stop { delete, done } => {
                self.flush_all();
                if !delete {
                    self.snapshot(None);
                }
                self.send(ToWriter::Stop { delete, ack: done });
                return true;
            }
        }
        false
    }

    fn line(&self, line: &RecordLine) -> Option<Vec<u8>> {
        if !self.recording {
            return None;
        }
        record::to_bytes(line).ok()
    }

    /// Sends a message, behind any that wait for the log (replies keep their order, and a
    /// retry's command does not overtake its record's fsync).
    fn out(&mut self, message: Message, encoding: Encoding, reply: Option<Query>) -> bool {
        let bytes = encode_or_internal(message, encoding);
        if !self.pending.is_empty() {
            self.pending.push_back(Pending {
                needs: None,
                seq: None,
                bytes,
                encoding,
                reply,
            });
            return true;
        }
        send(&self.publisher, to_out(bytes, encoding, reply))
    }

    fn step(&mut self, state: State, encoding: Encoding, reply: Option<Query>) {
        let started = Instant::now();
        if let Some(e) = self.log_check(Some(state.seq)) {
            // The log cannot be written: nothing is applied, retries included.
            Counters::bump(&self.shared.counters.rejected);
            self.out(Message::Error(e), encoding, reply);
            return;
        }
        match self.session.seen(&state) {
            Seen::New => {}
            Seen::Retry(cmd) => {
                // The last state again: the same command again, nothing applied.
                let cmd = cmd.clone();
                Counters::bump(&self.shared.counters.retries);
                self.out(Message::Command(cmd), encoding, reply);
                return;
            }
            Seen::SeqReused => {
                Counters::bump(&self.shared.counters.rejected);
                let e = ErrorReply::new(
                    ErrorCode::SeqReused,
                    format!(
                        "agent {} already sent seq {} with another observation: a retry repeats \
                         the observation bit for bit, a new state takes a new seq",
                        state.agent, state.seq
                    ),
                )
                .with_field("seq")
                .with_seq(state.seq);
                self.out(Message::Error(e), encoding, reply);
                return;
            }
        }
        let point = match self.session.check(&state) {
            Ok(p) => p,
            Err(e) => {
                Counters::bump(&self.shared.counters.rejected);
                self.out(Message::Error(e), encoding, reply);
                return;
            }
        };
        // The record goes to the writer first, so the log write overlaps the step.
        let index = self.session.next_index();
        let daemon_ns = self.shared.clock.now_ns();
        let mut buf = Vec::new();
        frame(
            &WalRecord::Observed {
                index,
                daemon_ns,
                agent: state.agent,
                seq: state.seq,
                stamp_ns: state.stamp_ns,
                observation: state.observation.clone(),
                point: point.clone(),
            },
            &mut buf,
        );
        self.send(ToWriter::Append {
            index,
            frame: buf,
            ack: None,
        });
        self.dirty = true;
        let cmd = match self.session.apply(
            state.agent,
            state.seq,
            state.stamp_ns,
            Some(&state.observation),
            &point,
        ) {
            Ok(c) => c.clone(),
            Err(e) => {
                // Checked states do not fail; if one did, the restore fails on it alike.
                Counters::bump(&self.shared.counters.rejected);
                self.out(Message::Error(e), encoding, reply);
                return;
            }
        };
        let us = started.elapsed().as_micros().min(u32::MAX as u128) as u32;
        self.session.set_compute_us(state.agent, us);
        let cmd = ergodic_protocol::Command {
            compute_us: us,
            ..cmd
        };
        Counters::bump(&self.shared.counters.states);
        self.shared
            .steps
            .store(self.session.steps(), Ordering::Relaxed);
        self.command(index, cmd.clone(), encoding, reply);
        self.show_step(index, &point, &cmd);
        if self.recording
            && let Some(line) = self.line(&record::step(index, daemon_ns, state, point, cmd))
        {
            self.send(ToWriter::Record(index, line));
        }
    }

    fn snapshot(&mut self, ack: Option<Ack>) {
        let st = self.session.controller().state();
        let snap = SnapshotFile {
            next_index: self.session.next_index(),
            y: TrainData::of(&st.y),
            steps: st.steps,
            reversed: st.reversed,
            canonical: st.canonical,
            agents: self.session.agents(),
        };
        self.last_snapshot = Instant::now();
        self.dirty = false;
        self.send(ToWriter::Snapshot {
            snap: Box::new(snap),
            ack,
        });
    }
}

fn to_out(bytes: Vec<u8>, encoding: Encoding, reply: Option<Query>) -> Out {
    match reply {
        Some(q) => Out::Reply(q, bytes, encoding),
        None => Out::Publish(bytes, encoding),
    }
}

/// Encodes a reply; a message that cannot be encoded becomes an `internal` error.
pub fn encode_or_internal(message: Message, encoding: Encoding) -> Vec<u8> {
    ergodic_protocol::encode(&Envelope::new(message), encoding).unwrap_or_else(|e| {
        let err = ErrorReply::new(ErrorCode::Internal, format!("cannot encode the reply: {e}"));
        ergodic_protocol::encode(&Envelope::new(Message::Error(err)), encoding).unwrap_or_default()
    })
}

/// A snapshot for the snapshotter: the log file it closes and the recording to sync first.
struct SnapshotJob {
    snap: Box<SnapshotFile>,
    closed_wal: File,
    recording: Option<File>,
    ack: Option<Ack>,
    /// Told the result, for a snapshot the writer waits for (one that heals the log).
    done: Option<SyncSender<Result<(), String>>>,
}

/// Snapshots the snapshotter may hold before the writer skips one (one is taken every
/// `snapshot_interval_s` while stepping, and on request).
const SNAPSHOT_QUEUE: usize = 4;

/// Starts the session's snapshotter, with `write` to write a snapshot (tests hold it back to
/// show that appends do not wait for it), and its writer, which owns the snapshotter and
/// waits for it when it stops; the writer's handle. `start` is the open log file's first
/// index.
fn start_writer<W>(
    name: &str,
    files: Files,
    rx: Receiver<ToWriter>,
    log: Arc<LogState>,
    (durability, log_failure): (Durability, LogFailure),
    start: u64,
    write: W,
) -> std::io::Result<JoinHandle<()>>
where
    W: Fn(&SessionDir, &SnapshotJob) -> Result<(), String> + Send + 'static,
{
    let len = files.wal.metadata()?.len();
    let (stx, srx) = sync_channel::<SnapshotJob>(SNAPSHOT_QUEUE);
    let dir = files.dir.clone();
    let snapshotter = std::thread::Builder::new()
        .name(format!("snap-{name}"))
        .spawn(move || snapshot_loop(&dir, srx, write))?;
    let writer = Writer {
        files,
        log,
        power: durability == Durability::Power,
        refuse: log_failure == LogFailure::Refuse,
        snapshots: stx,
        start: Some(start),
        good_len: len,
        written: len,
        group: Vec::with_capacity(PIPELINE + 8),
        heal_failures: 0,
    };
    std::thread::Builder::new()
        .name(format!("wal-{name}"))
        .spawn(move || writer.run(rx, snapshotter))
}

/// The writer's side of the log.
struct Writer {
    files: Files,
    log: Arc<LogState>,
    /// fdatasync before a record counts as logged (`durability = "power"`).
    power: bool,
    /// A reset that cannot be logged is refused (`log_failure = "refuse"`).
    refuse: bool,
    snapshots: SyncSender<SnapshotJob>,
    /// The open log file's first index; None once a failed snapshot removed that file.
    start: Option<u64>,
    /// Bytes of the open file that hold logged records (a failure cuts it back to this).
    good_len: u64,
    /// Bytes written to it (more than `good_len` while a group waits for its fsync).
    written: u64,
    /// Records written since the last commit, with their acks.
    group: Vec<(u64, Option<Ack>)>,
    /// Failed snapshots since the log broke (only the first is logged).
    heal_failures: u64,
}

impl Writer {
    fn run(mut self, rx: Receiver<ToWriter>, snapshotter: JoinHandle<()>) {
        let mut next = None;
        loop {
            let w = match next.take() {
                Some(w) => w,
                None => match rx.recv() {
                    Ok(w) => w,
                    Err(_) => break,
                },
            };
            match w {
                ToWriter::Append { index, frame, ack } => {
                    self.append(index, &frame, ack);
                    // Group commit: every append already queued shares this one's fsync.
                    loop {
                        match rx.try_recv() {
                            Ok(ToWriter::Append { index, frame, ack }) => {
                                self.append(index, &frame, ack)
                            }
                            Ok(other) => {
                                next = Some(other);
                                break;
                            }
                            Err(_) => break,
                        }
                    }
                    self.commit();
                }
                ToWriter::Record(index, line) => {
                    if let Some(rec) = self.files.recording.as_mut() {
                        rec.record(index, &line);
                    }
                }
                ToWriter::Snapshot { snap, ack } => self.snapshot(snap, ack),
                ToWriter::Stop { delete, ack } => {
                    let Writer {
                        mut files,
                        snapshots,
                        ..
                    } = self;
                    // The pending snapshots first: a deletion must not race their writes, and a
                    // final snapshot must be on disk before the stop is acknowledged.
                    finish_snapshots(snapshots, snapshotter);
                    if let Some(rec) = files.recording.take() {
                        rec.finish();
                    }
                    let r = if delete {
                        files
                            .dir
                            .remove()
                            .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))
                    } else {
                        files
                            .wal
                            .sync_data()
                            .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))
                    };
                    let _ = ack.send(r);
                    return;
                }
            }
        }
        finish_snapshots(self.snapshots, snapshotter);
    }

    /// Writes a record; it is logged at the next commit (at once in process mode).
    fn append(&mut self, index: u64, frame: &[u8], ack: Option<Ack>) {
        if self.log.broken() {
            // The log has a hole: nothing more goes into this file.
            refuse(&self.log, self.refuse, index, ack);
            return;
        }
        match self.files.wal.write_all(frame) {
            Ok(()) => {
                self.written += frame.len() as u64;
                self.group.push((index, ack));
                if !self.power {
                    // Once in the kernel the record survives kill -9 of the daemon.
                    self.commit();
                }
            }
            Err(e) => {
                self.fail(format!("cannot append to the log: {e}"));
                refuse(&self.log, self.refuse, index, ack);
            }
        }
    }

    /// Marks the records written since the last commit logged (with `power`, after one
    /// fdatasync for all of them).
    fn commit(&mut self) {
        let Some(&(last, _)) = self.group.last() else {
            return;
        };
        if self.power {
            if let Err(e) = self.files.wal.sync_data() {
                self.fail(format!("cannot sync the log: {e}"));
                return;
            }
            self.log.syncs.fetch_add(1, Ordering::Relaxed);
        }
        self.good_len = self.written;
        self.log.logged.store(last + 1, Ordering::Release);
        for (_, ack) in self.group.drain(..) {
            if let Some(ack) = ack {
                let _ = ack.send(Ok(()));
            }
        }
        self.log.wake();
    }

    /// The log cannot be written: the records since the last commit are refused and cut
    /// off (a torn or unsynced tail must not stay before the records that follow the
    /// snapshot which heals the log), and appends are refused until that snapshot.
    fn fail(&mut self, why: String) {
        if !self.log.broken() {
            let then = if self.refuse {
                "states are refused"
            } else {
                "commands are sent unlogged (log_failure = \"continue\")"
            };
            tracing::error!(dir = %self.files.dir.path().display(), "{why}: {then} until a snapshot of the session has been written");
        }
        if let Ok(mut w) = self.log.why.lock() {
            *w = why;
        }
        self.log.broken.store(true, Ordering::Release);
        let len = self.files.wal.metadata().map_or(0, |m| m.len());
        if len > self.good_len
            && let Err(e) = self.files.wal.set_len(self.good_len)
        {
            tracing::error!(dir = %self.files.dir.path().display(), "cannot cut the log back to its last record: {e}");
        }
        self.written = self.good_len;
        for (index, ack) in self.group.drain(..) {
            refuse(&self.log, self.refuse, index, ack);
        }
    }

    /// Starts a new log file at the snapshot's index and hands the snapshot over. While the
    /// log is broken the snapshot heals it: the writer waits for it to be written, and only
    /// then does the new file take appends (its records follow the snapshot, not the hole).
    fn snapshot(&mut self, snap: Box<SnapshotFile>, ack: Option<Ack>) {
        let heal = self.log.broken();
        let start = snap.next_index;
        let dir = self.files.dir.clone();
        // With `power` a record in the new file is logged only once the file's directory
        // entry is on the disk; a heal waits for the snapshot's own directory fsync instead.
        let opened = if self.power && !heal {
            dir.open_wal(start)
        } else {
            dir.open_wal_unsynced(start)
        };
        let wal = match opened {
            Ok(f) => f,
            Err(e) => {
                if self.start != Some(start) {
                    // Created but its entry not synced: gone, so the open file stays the last.
                    let _ = dir.remove_wal(start);
                }
                self.snapshot_failed(heal, e.to_string(), ack);
                return;
            }
        };
        let (done, result) = if heal {
            let (tx, rx) = sync_channel(1);
            (Some(tx), Some(rx))
        } else {
            (None, None)
        };
        // A heal's ack is the writer's to send, once appends go on.
        let (ack, held) = if heal { (None, ack) } else { (ack, None) };
        let handed = hand_over(&mut self.files, &self.snapshots, wal, snap, ack, done);
        if self.start.replace(start) != Some(start) {
            self.good_len = 0;
            self.written = 0;
        }
        let r = match handed {
            Err((e, ack)) => Err((e, ack)),
            Ok(()) => match result.map(|r| r.recv()) {
                None => return,
                Some(Ok(Ok(()))) => Ok(()),
                Some(Ok(Err(e))) => Err((e, None)),
                Some(Err(_)) => Err(("the snapshotter is gone".into(), None)),
            },
        };
        match r {
            Ok(()) => {
                self.log.broken.store(false, Ordering::Release);
                self.log.logged.fetch_max(start, Ordering::AcqRel);
                self.log.wake();
                tracing::info!(dir = %dir.path().display(), "the log is written again: the snapshot at record {start} holds the session ({} snapshots failed before it)", self.heal_failures);
                self.heal_failures = 0;
                if let Some(ack) = held {
                    let _ = ack.send(Ok(()));
                }
            }
            Err((e, ack)) => {
                if heal {
                    // Nothing was written to the new file; left there it would make the end
                    // of the one before it (where a restore may have to cut a torn record)
                    // not the last.
                    if let Err(e) = dir.remove_wal(start) {
                        tracing::warn!(dir = %dir.path().display(), "{e}");
                    }
                    self.start = None;
                }
                self.snapshot_failed(heal, e, ack.or(held));
            }
        }
    }

    /// Says a snapshot failed (while the log is broken, the first time only).
    fn snapshot_failed(&mut self, heal: bool, e: String, ack: Option<Ack>) {
        if !heal {
            tracing::error!(dir = %self.files.dir.path().display(), "snapshot failed: {e}");
        } else if self.heal_failures == 0 {
            tracing::warn!(dir = %self.files.dir.path().display(), "the snapshot that lets the log go on failed: {e} (retried every {} ms while states arrive)", HEAL_RETRY.as_millis());
        }
        self.heal_failures += u64::from(heal);
        if let Some(ack) = ack {
            let _ = ack.send(Err(ErrorReply::new(ErrorCode::Internal, e)));
        }
    }
}

/// Refuses a record: the worker answers (or counts) its command, a reset's ack says so.
fn refuse(log: &LogState, refuse: bool, index: u64, ack: Option<Ack>) {
    log.refused.fetch_max(index + 1, Ordering::AcqRel);
    if let Some(ack) = ack {
        let _ = ack.send(if refuse {
            Err(log.unavailable(None))
        } else {
            Ok(())
        });
    }
    log.wake();
}

/// Closes the snapshotter's queue and waits for the snapshots in it to be written.
fn finish_snapshots(snapshots: SyncSender<SnapshotJob>, snapshotter: JoinHandle<()>) {
    drop(snapshots);
    let _ = snapshotter.join();
}

/// Makes `wal`, the log file starting at the snapshot's index, the open one (so the old
/// ones can be dropped once the snapshot is written) and queues the snapshot for the
/// snapshotter; when the queue is full, why and the ack back (the new file stays open).
fn hand_over(
    files: &mut Files,
    snapshots: &SyncSender<SnapshotJob>,
    wal: File,
    snap: Box<SnapshotFile>,
    ack: Option<Ack>,
    done: Option<SyncSender<Result<(), String>>>,
) -> Result<(), (String, Option<Ack>)> {
    let job = SnapshotJob {
        snap,
        closed_wal: std::mem::replace(&mut files.wal, wal),
        recording: files.recording.as_ref().and_then(|r| r.sync_handle()),
        ack,
        done,
    };
    snapshots.try_send(job).map_err(|e| {
        let job = match e {
            TrySendError::Full(j) | TrySendError::Disconnected(j) => j,
        };
        (
            format!(
                "{SNAPSHOT_QUEUE} snapshots are still being written (the disk is slow); this \
                 one is skipped, the log keeps every record"
            ),
            job.ack,
        )
    })
}

fn snapshot_loop<W>(dir: &SessionDir, rx: Receiver<SnapshotJob>, write: W)
where
    W: Fn(&SessionDir, &SnapshotJob) -> Result<(), String>,
{
    while let Ok(job) = rx.recv() {
        let r = write(dir, &job);
        match &job.done {
            // The writer waits for this one and says what happened.
            Some(done) => {
                let _ = done.send(r.clone());
            }
            None => {
                if let Err(e) = &r {
                    tracing::error!(dir = %dir.path().display(), "snapshot failed: {e}");
                }
            }
        }
        if let Some(ack) = job.ack {
            let _ = ack.send(r.map_err(|e| ErrorReply::new(ErrorCode::Internal, e)));
        }
    }
}

/// Syncs the log file the snapshot closes and the recording, writes the snapshot (its
/// directory fsync also makes the new log file's entry durable), then drops the log files
/// it covers.
fn write_snapshot(dir: &SessionDir, job: &SnapshotJob) -> Result<(), String> {
    job.closed_wal.sync_data().map_err(|e| e.to_string())?;
    if let Some(r) = &job.recording {
        let _ = r.sync_data();
    }
    dir.write_snapshot(&job.snap).map_err(|e| e.to_string())?;
    dir.prune_wal(job.snap.next_index)
        .map_err(|e| e.to_string())
}

/// Sends a message; false when it could not be sent.
fn send(publisher: &zenoh::pubsub::Publisher<'static>, out: Out) -> bool {
    let r = match out {
        Out::Publish(bytes, enc) => publisher
            .put(bytes)
            .encoding(crate::service::mime(enc))
            .wait(),
        Out::Reply(q, bytes, enc) => q
            .reply(q.key_expr().clone(), bytes)
            .encoding(crate::service::mime(enc))
            .wait(),
    };
    match r {
        Ok(()) => true,
        Err(e) => {
            tracing::debug!("cannot send a command: {e}");
            false
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use ergodic_engine::tt::TensorTrain;
    use std::sync::Mutex;

    fn append(index: u64) -> ToWriter {
        let mut buf = Vec::new();
        frame(
            &WalRecord::Reset {
                index,
                daemon_ns: index,
            },
            &mut buf,
        );
        ToWriter::Append {
            index,
            frame: buf,
            ack: None,
        }
    }

    fn snapshot(next_index: u64) -> Box<SnapshotFile> {
        Box::new(SnapshotFile {
            next_index,
            y: TrainData::of(&TensorTrain::zeros(&[2, 2]).unwrap()),
            steps: next_index,
            reversed: false,
            canonical: false,
            agents: Vec::new(),
        })
    }

    fn wait_for(logged: &AtomicU64, n: u64) -> bool {
        let start = Instant::now();
        while logged.load(Ordering::Acquire) < n {
            if start.elapsed() > Duration::from_secs(10) {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        true
    }

    #[test]
    fn appends_are_logged_while_a_snapshot_is_still_being_written() {
        let path = std::env::temp_dir().join(format!("ergodicd-writer-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).unwrap();
        let dir = SessionDir::at(path.clone());
        let files = Files {
            dir: dir.clone(),
            wal: dir.open_wal(0).unwrap(),
            recording: None,
        };
        // The snapshotter's write waits until the test lets it go: a disk whose fsyncs take
        // as long as the test wants.
        let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
        let go_rx = Mutex::new(go_rx);
        let write = move |d: &SessionDir, j: &SnapshotJob| {
            go_rx.lock().unwrap().recv().unwrap();
            write_snapshot(d, j)
        };
        let (tx, rx) = sync_channel(16);
        let log = Arc::new(LogState::new(0));
        let logged = &log.logged;
        let writer = start_writer("test", files, rx, log.clone(), PROCESS, 0, write).unwrap();
        for i in 0..3 {
            tx.send(append(i)).unwrap();
        }
        let (ack, acked) = oneshot::channel();
        tx.send(ToWriter::Snapshot {
            snap: snapshot(3),
            ack: Some(ack),
        })
        .unwrap();
        for i in 3..6 {
            tx.send(append(i)).unwrap();
        }
        // Every record is in the log while the snapshot is held back.
        assert!(
            wait_for(logged, 6),
            "logged {}",
            logged.load(Ordering::Acquire)
        );
        assert!(dir.read_snapshot().unwrap().is_none());
        go_tx.send(()).unwrap();
        acked.blocking_recv().unwrap().unwrap();
        // Written: the snapshot covers records 0-2, their log file is gone, and the log
        // still holds 3-5 for a restore.
        assert_eq!(dir.read_snapshot().unwrap().unwrap().next_index, 3);
        let left: Vec<u64> = dir.read_wal().unwrap().iter().map(|r| r.index()).collect();
        assert_eq!(left, vec![3, 4, 5]);
        let (ack, acked) = oneshot::channel();
        tx.send(ToWriter::Stop { delete: true, ack }).unwrap();
        acked.blocking_recv().unwrap().unwrap();
        writer.join().unwrap();
        assert!(!path.exists());
    }

    const PROCESS: (Durability, LogFailure) = (Durability::Process, LogFailure::Refuse);

    fn tmp(name: &str) -> SessionDir {
        let path = std::env::temp_dir().join(format!("ergodicd-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).unwrap();
        SessionDir::at(path)
    }

    fn reset_ack(index: u64) -> (ToWriter, oneshot::Receiver<Result<(), ErrorReply>>) {
        let (ack, acked) = oneshot::channel();
        let ToWriter::Append { frame, .. } = append(index) else {
            unreachable!()
        };
        (
            ToWriter::Append {
                index,
                frame,
                ack: Some(ack),
            },
            acked,
        )
    }

    fn stop(tx: &SyncSender<ToWriter>, writer: JoinHandle<()>, delete: bool) {
        let (ack, acked) = oneshot::channel();
        tx.send(ToWriter::Stop { delete, ack }).unwrap();
        let _ = acked.blocking_recv().unwrap();
        writer.join().unwrap();
    }

    #[test]
    fn power_group_commits_what_is_queued_with_one_fsync() {
        let dir = tmp("group");
        let files = Files {
            dir: dir.clone(),
            wal: dir.open_wal(0).unwrap(),
            recording: None,
        };
        // Forty appends queued before the writer runs: it writes them all, syncs once.
        let (tx, rx) = sync_channel(64);
        for i in 0..40 {
            tx.send(append(i)).unwrap();
        }
        let log = Arc::new(LogState::new(0));
        let policy = (Durability::Power, LogFailure::Refuse);
        let writer = start_writer("group", files, rx, log.clone(), policy, 0, write_snapshot);
        assert!(wait_for(&log.logged, 40));
        assert_eq!(log.syncs.load(Ordering::Relaxed), 1);
        // One at a time, one fsync each.
        for i in 40..43 {
            tx.send(append(i)).unwrap();
            assert!(wait_for(&log.logged, i + 1));
        }
        assert_eq!(log.syncs.load(Ordering::Relaxed), 4);
        assert_eq!(dir.read_wal().unwrap().len(), 43);
        stop(&tx, writer.unwrap(), true);
    }

    #[test]
    fn process_mode_does_not_sync() {
        let dir = tmp("nosync");
        let files = Files {
            dir: dir.clone(),
            wal: dir.open_wal(0).unwrap(),
            recording: None,
        };
        let (tx, rx) = sync_channel(64);
        let log = Arc::new(LogState::new(0));
        let writer = start_writer("nosync", files, rx, log.clone(), PROCESS, 0, write_snapshot);
        for i in 0..5 {
            tx.send(append(i)).unwrap();
        }
        assert!(wait_for(&log.logged, 5));
        assert_eq!(log.syncs.load(Ordering::Relaxed), 0);
        stop(&tx, writer.unwrap(), true);
    }

    /// A log file on /dev/full: every write fails with ENOSPC, like a full disk.
    fn full_disk(dir: &SessionDir) -> Files {
        let wal = std::fs::OpenOptions::new()
            .append(true)
            .open("/dev/full")
            .unwrap();
        Files {
            dir: dir.clone(),
            wal,
            recording: None,
        }
    }

    #[test]
    fn a_failed_append_is_refused_until_a_snapshot_heals_the_log() {
        for power in [false, true] {
            let dir = tmp(&format!("full-{power}"));
            let files = full_disk(&dir);
            let (tx, rx) = sync_channel(64);
            let log = Arc::new(LogState::new(0));
            let durability = if power {
                Durability::Power
            } else {
                Durability::Process
            };
            // The first snapshot fails (the disk is still full), the second is written.
            let tries = Arc::new(AtomicU64::new(0));
            let t = tries.clone();
            let write = move |d: &SessionDir, j: &SnapshotJob| {
                if t.fetch_add(1, Ordering::Relaxed) == 0 {
                    Err("No space left on device".to_string())
                } else {
                    write_snapshot(d, j)
                }
            };
            let policy = (durability, LogFailure::Refuse);
            let writer = start_writer("full", files, rx, log.clone(), policy, 0, write).unwrap();
            let (a, acked) = reset_ack(0);
            tx.send(a).unwrap();
            let e = acked.blocking_recv().unwrap().unwrap_err();
            assert_eq!(e.code, ErrorCode::Unavailable);
            assert!(
                e.message.contains("the log cannot be written"),
                "{}",
                e.message
            );
            assert!(log.broken());
            assert_eq!(log.status(0), Status::Refused);
            assert_eq!(log.logged.load(Ordering::Acquire), 0);
            // Broken: the next record is refused without a write.
            let (a, acked) = reset_ack(1);
            tx.send(a).unwrap();
            assert!(acked.blocking_recv().unwrap().is_err());
            assert_eq!(log.status(1), Status::Refused);
            // A snapshot of memory (records 0 and 1 applied) that fails: still broken, and
            // the log file it opened is gone again.
            tx.send(ToWriter::Snapshot {
                snap: snapshot(2),
                ack: None,
            })
            .unwrap();
            let (a, acked) = reset_ack(2);
            tx.send(a).unwrap();
            assert!(acked.blocking_recv().unwrap().is_err());
            assert!(log.broken());
            assert!(!dir.path().join(format!("wal-{:020}.log", 2)).exists());
            // The next one is written: the log goes on in a new file at record 3.
            let (ack, snapped) = oneshot::channel();
            tx.send(ToWriter::Snapshot {
                snap: snapshot(3),
                ack: Some(ack),
            })
            .unwrap();
            snapped.blocking_recv().unwrap().unwrap();
            assert!(!log.broken());
            assert_eq!(log.logged.load(Ordering::Acquire), 3);
            let (a, acked) = reset_ack(3);
            tx.send(a).unwrap();
            acked.blocking_recv().unwrap().unwrap();
            assert_eq!(log.status(3), Status::Logged);
            assert_eq!(dir.read_snapshot().unwrap().unwrap().next_index, 3);
            let left: Vec<u64> = dir.read_wal().unwrap().iter().map(|r| r.index()).collect();
            assert_eq!(left, vec![3]);
            assert_eq!(log.syncs.load(Ordering::Relaxed), u64::from(power));
            stop(&tx, writer, true);
        }
    }

    #[test]
    fn a_failed_write_is_cut_back_to_the_last_logged_record() {
        // A real file, then appends that fail: the file ends at the last good record.
        let dir = tmp("cut");
        let mut files = Files {
            dir: dir.clone(),
            wal: dir.open_wal(0).unwrap(),
            recording: None,
        };
        let mut buf = Vec::new();
        frame(
            &WalRecord::Reset {
                index: 0,
                daemon_ns: 0,
            },
            &mut buf,
        );
        files.wal.write_all(&buf).unwrap();
        files.wal.write_all(&buf[..5]).unwrap(); // a torn record, as a full disk leaves it
        let len = buf.len() as u64;
        let (_tx, rx) = sync_channel::<ToWriter>(1);
        let (stx, _srx) = sync_channel(1);
        let mut w = Writer {
            files,
            log: Arc::new(LogState::new(1)),
            power: false,
            refuse: true,
            snapshots: stx,
            start: Some(0),
            good_len: len,
            written: len + 5,
            group: Vec::new(),
            heal_failures: 0,
        };
        drop(rx);
        w.fail("No space left on device".into());
        assert!(w.log.broken());
        assert!(w.log.unavailable(Some(4)).message.contains("No space left"));
        assert_eq!(w.files.wal.metadata().unwrap().len(), len);
        assert_eq!(dir.read_wal().unwrap().len(), 1);
        std::fs::remove_dir_all(dir.path()).unwrap();
    }
}
