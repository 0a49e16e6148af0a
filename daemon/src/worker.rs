//! Each session runs on three threads of its own. The *worker* validates a state, hands its
//! log record to the *writer*, steps the controller while the writer appends the record to
//! the write-ahead log, and sends the command once the record is in the log (the writer is
//! normally done long before the step is), so a command a robot has seen is always in the
//! log and the worker never touches the disk. Snapshots are taken by the worker (a copy of
//! Y(t)); the writer starts a new log file at the snapshot's index and hands the snapshot to
//! the *snapshotter*, which does its fsyncs, so appends never queue behind them (under heavy
//! disk load commands waited 0.34-0.42 s for them, `scripts/latency-under-disk-load.sh`).
//! Recordings are written by the writer. Every queue is bounded.

use std::fs::File;
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ergodic_protocol::recording::{RecordLine, RecordReset, RecordStep};
use ergodic_protocol::{Encoding, Envelope, ErrorCode, ErrorReply, Message, SessionInfo, State};
use tokio::sync::oneshot;
use zenoh::Wait;
use zenoh::query::Query;

use ergodic_engine::control::Controller;
use ergodic_viz::{Frame, SinkHandle};

use crate::session::Session;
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
    let logged = Arc::new(AtomicU64::new(session.next_index()));
    let l = logged.clone();
    let writer = start_writer(&name, files, wrx, l, write_snapshot)?;
    let worker = std::thread::Builder::new()
        .name(format!("step-{name}"))
        .spawn(move || {
            let w = Worker {
                session,
                shared,
                writer: wtx,
                publisher,
                logged,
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
    /// Records the writer has written: the log holds indices below this.
    logged: Arc<AtomicU64>,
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

    /// Waits until the writer has logged record `index` (normally it already has).
    fn wait_logged(&self, index: u64) {
        let mut tries = 0u32;
        while self.logged.load(Ordering::Acquire) <= index {
            tries += 1;
            if tries < 64 {
                std::thread::yield_now();
            } else {
                std::thread::sleep(Duration::from_micros(20));
            }
        }
    }

    fn run(mut self, rx: Receiver<Job>) {
        loop {
            let job = match rx.recv_timeout(self.shared.snapshot_interval) {
                Ok(job) => job,
                Err(RecvTimeoutError::Timeout) => {
                    if self.dirty {
                        self.snapshot(None);
                    }
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => {
                    self.snapshot(None);
                    return;
                }
            };
            let since = self.shared.epoch.elapsed().as_nanos().max(1) as u64;
            self.shared.busy_since.store(since, Ordering::Relaxed);
            let stop = self.handle(job);
            self.shared.busy_since.store(0, Ordering::Relaxed);
            if stop {
                return;
            }
            if self.dirty && self.last_snapshot.elapsed() >= self.shared.snapshot_interval {
                self.snapshot(None);
            }
        }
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
                let _ = tx.send(self.session.info());
            }
            Job::Reset(ack) => {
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
                if let Some(line) = self.line(&RecordLine::Reset(RecordReset { index, daemon_ns }))
                {
                    self.send(ToWriter::Record(index, line));
                }
            }
            Job::Snapshot(ack) => self.snapshot(Some(ack)),
            Job::Stop { delete, done } => {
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
        let mut v = serde_json::to_vec(line).ok()?;
        v.push(b'\n');
        Some(v)
    }

    fn out(&self, message: Message, encoding: Encoding, reply: Option<Query>) -> bool {
        let bytes = encode_or_internal(message, encoding);
        send(
            &self.publisher,
            match reply {
                Some(q) => Out::Reply(q, bytes, encoding),
                None => Out::Publish(bytes, encoding),
            },
        )
    }

    fn step(&mut self, state: State, encoding: Encoding, reply: Option<Query>) {
        let started = Instant::now();
        if let Some(cmd) = self.session.repeated(&state) {
            // A retry of the last state: the same command again, nothing applied.
            self.out(Message::Command(cmd.clone()), encoding, reply);
            return;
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
            &WalRecord::State {
                index,
                daemon_ns,
                agent: state.agent,
                seq: state.seq,
                stamp_ns: state.stamp_ns,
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
        let cmd = match self
            .session
            .apply(state.agent, state.seq, state.stamp_ns, &point)
        {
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
        self.wait_logged(index);
        if self.out(Message::Command(cmd.clone()), encoding, reply) {
            Counters::bump(&self.shared.counters.commands);
        }
        self.show_step(index, &point, &cmd);
        if self.recording
            && let Some(line) = self.line(&RecordLine::Step(RecordStep {
                index,
                daemon_ns,
                state,
                point,
                command: cmd,
            }))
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
            agents: self
                .session
                .agents()
                .map(|(a, c)| (*a, c.clone()))
                .collect(),
        };
        self.last_snapshot = Instant::now();
        self.dirty = false;
        self.send(ToWriter::Snapshot {
            snap: Box::new(snap),
            ack,
        });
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
}

/// Snapshots the snapshotter may hold before the writer skips one (one is taken every
/// `snapshot_interval_s` while stepping, and on request).
const SNAPSHOT_QUEUE: usize = 4;

/// Starts the session's snapshotter, with `write` to write a snapshot (tests hold it back to
/// show that appends do not wait for it), and its writer, which owns the snapshotter and
/// waits for it when it stops; the writer's handle.
fn start_writer<W>(
    name: &str,
    files: Files,
    rx: Receiver<ToWriter>,
    logged: Arc<AtomicU64>,
    write: W,
) -> std::io::Result<JoinHandle<()>>
where
    W: Fn(&SessionDir, &SnapshotJob) -> Result<(), String> + Send + 'static,
{
    let (stx, srx) = sync_channel::<SnapshotJob>(SNAPSHOT_QUEUE);
    let dir = files.dir.clone();
    let snapshotter = std::thread::Builder::new()
        .name(format!("snap-{name}"))
        .spawn(move || snapshot_loop(&dir, srx, write))?;
    std::thread::Builder::new()
        .name(format!("wal-{name}"))
        .spawn(move || writer_loop(files, rx, logged, stx, snapshotter))
}

fn writer_loop(
    mut files: Files,
    rx: Receiver<ToWriter>,
    logged: Arc<AtomicU64>,
    snapshots: SyncSender<SnapshotJob>,
    snapshotter: JoinHandle<()>,
) {
    let mut failing = false;
    while let Ok(w) = rx.recv() {
        match w {
            ToWriter::Append { index, frame, ack } => {
                match files.wal.write_all(&frame) {
                    Ok(()) => failing = false,
                    Err(e) => {
                        if !failing {
                            tracing::error!(dir = %files.dir.path().display(), "cannot append to the log: {e}");
                        }
                        failing = true;
                    }
                }
                // Once in the kernel the record survives kill -9 of the daemon.
                logged.store(index + 1, Ordering::Release);
                if let Some(ack) = ack {
                    let _ = ack.send(Ok(()));
                }
            }
            ToWriter::Record(index, line) => {
                if let Some(rec) = files.recording.as_mut() {
                    rec.record(index, &line);
                }
            }
            ToWriter::Snapshot { snap, ack } => {
                if let Err((e, ack)) = hand_over(&mut files, &snapshots, snap, ack) {
                    tracing::error!(dir = %files.dir.path().display(), "snapshot failed: {e}");
                    if let Some(ack) = ack {
                        let _ = ack.send(Err(ErrorReply::new(ErrorCode::Internal, e)));
                    }
                }
            }
            ToWriter::Stop { delete, ack } => {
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
    finish_snapshots(snapshots, snapshotter);
}

/// Closes the snapshotter's queue and waits for the snapshots in it to be written.
fn finish_snapshots(snapshots: SyncSender<SnapshotJob>, snapshotter: JoinHandle<()>) {
    drop(snapshots);
    let _ = snapshotter.join();
}

/// Starts the log file at the snapshot's index (so the old ones can be dropped once it is
/// written) and queues the snapshot for the snapshotter; on failure, why and the ack back.
fn hand_over(
    files: &mut Files,
    snapshots: &SyncSender<SnapshotJob>,
    snap: Box<SnapshotFile>,
    ack: Option<Ack>,
) -> Result<(), (String, Option<Ack>)> {
    let wal = match files.dir.open_wal_unsynced(snap.next_index) {
        Ok(f) => f,
        Err(e) => return Err((e.to_string(), ack)),
    };
    let job = SnapshotJob {
        snap,
        closed_wal: std::mem::replace(&mut files.wal, wal),
        recording: files.recording.as_ref().and_then(|r| r.sync_handle()),
        ack,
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
        if let Err(e) = &r {
            tracing::error!(dir = %dir.path().display(), "snapshot failed: {e}");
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
        let logged = Arc::new(AtomicU64::new(0));
        let l = logged.clone();
        let writer = start_writer("test", files, rx, l, write).unwrap();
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
            wait_for(&logged, 6),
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
}
