//! A session's writer thread: it appends the worker's records to the write-ahead log, hands
//! snapshots to the snapshotter (starting a new log file at each snapshot's index), and
//! writes the recording. The threads of a session are described in docs/ARCHITECTURE.md.
//!
//! **Durability.** With `durability = "process"` a record counts as logged once it is in
//! the kernel (it survives `kill -9`, not a power cut). Then a record the writer has nothing
//! queued before is written by the thread that steps the session, under the writer's lock
//! ([`ToLog::append_here`]), and the order of the log is kept: the write costs that thread
//! about what waking the writer did (3-4 us on the project's VM), but the command no longer
//! waits for the writer to be scheduled (docs/BENCHMARKS.md). With `"power"` the writer group-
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

use std::fs::File;
use std::io::Write;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SendError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;

use ergodic_protocol::{ErrorCode, ErrorReply};
use thiserror::Error;

use crate::config::{Durability, LogFailure};
use crate::job::Ack;
use crate::log_state::{HEAL_RETRY, LogState, PIPELINE};
use crate::recording::Recorder;
use crate::shipper::Ship;
use crate::snapshotter::{self, SnapshotError, SnapshotJob};
use crate::store::{SessionDir, SnapshotFile};

/// What the worker asks of the writer.
pub(crate) enum ToWriter {
    /// A log record; `logged` becomes `index + 1` once it is written.
    Append {
        /// The record's index.
        index: u64,
        /// The record, framed.
        frame: Vec<u8>,
        /// Told once it is logged (or refused), for a reset.
        ack: Option<Ack>,
    },
    /// Record `index`'s recording line.
    Record(u64, Vec<u8>),
    /// Start a new log file at the snapshot's index and have the snapshot written.
    Snapshot {
        /// The snapshot.
        snap: Box<SnapshotFile>,
        /// Told once it is written, for an admin request.
        ack: Option<Ack>,
    },
    /// Stop, once the snapshots queued are written.
    Stop {
        /// Delete the session's files.
        delete: bool,
        /// Told when done.
        ack: Ack,
    },
}

/// Why the log could not be written (kept as text in [`LogState`] for the refusals).
#[derive(Debug, Error)]
pub(crate) enum LogError {
    /// A record could not be appended.
    #[error("cannot append to the log: {0}")]
    Append(std::io::Error),
    /// The log could not be synced (`durability = "power"`).
    #[error("cannot sync the log: {0}")]
    Sync(std::io::Error),
}

/// The files a running session writes.
pub(crate) struct Files {
    /// The session's directory.
    pub(crate) dir: SessionDir,
    /// The open log file.
    pub(crate) wal: File,
    /// The recording, if the session is recorded.
    pub(crate) recording: Option<Recorder>,
}

/// A session's way to its writer: the queue of what it asks, and the writer itself for an
/// append written by the sending thread.
pub(crate) struct ToLog {
    tx: SyncSender<ToWriter>,
    core: Arc<Core>,
}

/// The writer's state (once started), and how many messages it has not finished with.
struct Core {
    writer: OnceLock<Mutex<Writer>>,
    /// Messages sent and not yet handled: an append written here must not overtake them.
    queued: AtomicUsize,
}

impl ToLog {
    /// A queue of `capacity` messages to a writer, and its far end for [`start_writer`].
    pub(crate) fn channel(capacity: usize) -> (Self, Receiver<ToWriter>) {
        let (tx, rx) = sync_channel(capacity);
        let core = Arc::new(Core {
            writer: OnceLock::new(),
            queued: AtomicUsize::new(0),
        });
        (Self { tx, core }, rx)
    }

    /// Queues a message for the writer thread.
    pub(crate) fn send(&self, w: ToWriter) -> Result<(), SendError<ToWriter>> {
        self.core.queued.fetch_add(1, Ordering::AcqRel);
        self.tx.send(w).inspect_err(|_| {
            self.core.queued.fetch_sub(1, Ordering::AcqRel);
        })
    }

    /// Writes record `index` on this thread, as the writer would, when nothing is queued
    /// before it (`durability = "process"` only); false: send it instead. The session's
    /// messages come from one thread at a time, so nothing is queued while this runs. The
    /// waiting thread is not woken: it is this one.
    pub(crate) fn append_here(&self, index: u64, frame: &[u8]) -> bool {
        if self.core.queued.load(Ordering::Acquire) != 0 {
            return false;
        }
        let Some(Ok(mut w)) = self.core.writer.get().map(Mutex::lock) else {
            return false;
        };
        // With `power` the writer's group commit batches appends for one fdatasync; a
        // stopped writer has no snapshotter.
        if w.power || w.snapshots.is_none() {
            return false;
        }
        w.append(index, frame, None, false);
        true
    }
}

/// Starts the session's snapshotter, with `write` to write a snapshot (tests hold it back to
/// show that appends do not wait for it), and its writer, which owns the snapshotter and
/// waits for it when it stops; the writer's thread, which takes `to_log`'s messages from
/// `rx` (its [`ToLog::channel`]). `start` is the open log file's first index.
pub(crate) fn start_writer<W>(
    name: &str,
    files: Files,
    (to_log, rx): (&ToLog, Receiver<ToWriter>),
    log: Arc<LogState>,
    (durability, log_failure): (Durability, LogFailure),
    start: u64,
    write: W,
    (ship, id): (Arc<Ship>, Arc<str>),
) -> std::io::Result<JoinHandle<()>>
where
    W: Fn(&SessionDir, &SnapshotJob) -> Result<(), SnapshotError> + Send + 'static,
{
    let len = files.wal.metadata()?.len();
    let (snapshots, snapshotter) = snapshotter::start(name, files.dir.clone(), write)?;
    let writer = Writer {
        files,
        log,
        power: durability == Durability::Power,
        refuse: log_failure == LogFailure::Refuse,
        snapshots: Some(snapshots),
        start: Some(start),
        good_len: len,
        written: len,
        group: Vec::with_capacity(PIPELINE + 8),
        heal_failures: 0,
        heal_told: false,
        ship,
        id,
        outbox: Vec::new(),
        outbox_first: 0,
    };
    if to_log.core.writer.set(Mutex::new(writer)).is_err() {
        return Err(std::io::Error::other(
            "the session's writer was started twice",
        ));
    }
    let core = to_log.core.clone();
    std::thread::Builder::new()
        .name(format!("wal-{name}"))
        .spawn(move || run(&core, rx, snapshotter))
}

/// The writer's side of the log.
struct Writer {
    files: Files,
    log: Arc<LogState>,
    /// fdatasync before a record counts as logged (`durability = "power"`).
    power: bool,
    /// A reset that cannot be logged is refused (`log_failure = "refuse"`).
    refuse: bool,
    /// The snapshotter's queue; None once stopped.
    snapshots: Option<SyncSender<SnapshotJob>>,
    /// The open log file's first index; None once a failed snapshot removed that file.
    start: Option<u64>,
    /// Bytes of the open file that hold logged records (a failure cuts it back to this).
    good_len: u64,
    /// Bytes written to it (more than `good_len` while a group waits for its fsync).
    written: u64,
    /// Records written since the last commit, with their acks.
    group: Vec<(u64, Option<Ack>)>,
    /// Failed snapshots since the log broke.
    heal_failures: u64,
    /// Whether a failure of those has been logged (only the first nobody else is told of).
    heal_told: bool,
    /// Hands the committed records to the standby, when one follows this daemon.
    ship: Arc<Ship>,
    /// The session's id, as the shipper names it.
    id: Arc<str>,
    /// The records of the group being committed, for the shipper.
    outbox: Vec<u8>,
    /// The index of the first of them.
    outbox_first: u64,
}

/// The writer's thread: each message under the writer's lock, counted done once handled.
fn run(core: &Core, rx: Receiver<ToWriter>, snapshotter: JoinHandle<()>) {
    let mut snapshotter = Some(snapshotter);
    let mut next = None;
    loop {
        let w = match next.take() {
            Some(w) => w,
            None => match rx.recv() {
                Ok(w) => w,
                Err(_) => break,
            },
        };
        // Poisoned only by a panic in an append on the stepping thread, which stopped the
        // session: take nothing more, but still wait for the snapshotter below.
        let Some(Ok(mut writer)) = core.writer.get().map(Mutex::lock) else {
            break;
        };
        let mut handled = 1;
        match w {
            ToWriter::Append { index, frame, ack } => {
                writer.append(index, &frame, ack, true);
                // Group commit: every append already queued shares this one's fsync.
                loop {
                    match rx.try_recv() {
                        Ok(ToWriter::Append { index, frame, ack }) => {
                            writer.append(index, &frame, ack, true);
                            handled += 1;
                        }
                        Ok(other) => {
                            next = Some(other);
                            break;
                        }
                        Err(_) => break,
                    }
                }
                writer.commit(true);
            }
            ToWriter::Record(index, line) => {
                if let Some(rec) = writer.files.recording.as_mut() {
                    rec.record(index, &line);
                }
            }
            ToWriter::Snapshot { snap, ack } => writer.snapshot(snap, ack),
            ToWriter::Stop { delete, ack } => {
                if let Some(s) = snapshotter.take() {
                    writer.stop(delete, ack, s);
                }
                drop(writer);
                core.queued.fetch_sub(1, Ordering::AcqRel);
                return;
            }
        }
        drop(writer);
        core.queued.fetch_sub(handled, Ordering::AcqRel);
    }
    let writer = core
        .writer
        .get()
        .map(|m| m.lock().unwrap_or_else(std::sync::PoisonError::into_inner));
    if let (Some(mut writer), Some(s)) = (writer, snapshotter.take())
        && let Some(snapshots) = writer.snapshots.take()
    {
        snapshotter::finish(snapshots, s);
    }
}

impl Writer {
    /// Stops, once the snapshots queued are written: the recording closed, the log synced
    /// (or the session's files deleted), then `ack`.
    fn stop(&mut self, delete: bool, ack: Ack, snapshotter: JoinHandle<()>) {
        self.ship.close(&self.id, delete);
        // The pending snapshots first: a deletion must not race their writes, and a final
        // snapshot must be on disk before the stop is acknowledged.
        if let Some(snapshots) = self.snapshots.take() {
            snapshotter::finish(snapshots, snapshotter);
        }
        if let Some(rec) = self.files.recording.take() {
            rec.finish();
        }
        let r = if delete {
            self.files
                .dir
                .remove()
                .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))
        } else {
            self.files
                .wal
                .sync_data()
                .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))
        };
        let _ = ack.send(r);
    }

    /// Writes a record; it is logged at the next commit (at once in process mode, waking the
    /// waiting thread if `wake`).
    fn append(&mut self, index: u64, frame: &[u8], ack: Option<Ack>, wake: bool) {
        if self.log.broken() {
            // The log has a hole: nothing more goes into this file.
            refuse(&self.log, self.refuse, index, ack);
            return;
        }
        match self.files.wal.write_all(frame) {
            Ok(()) => {
                self.written += frame.len() as u64;
                self.group.push((index, ack));
                if self.ship.active() {
                    if self.outbox.is_empty() {
                        self.outbox_first = index;
                    }
                    self.outbox.extend_from_slice(frame);
                }
                if !self.power {
                    // Once in the kernel the record survives kill -9 of the daemon.
                    self.commit(wake);
                }
            }
            Err(e) => {
                self.fail(LogError::Append(e));
                refuse(&self.log, self.refuse, index, ack);
            }
        }
    }

    /// Marks the records written since the last commit logged (with `power`, after one
    /// fdatasync for all of them), then wakes the waiting thread if `wake`.
    fn commit(&mut self, wake: bool) {
        let Some(&(last, _)) = self.group.last() else {
            return;
        };
        if self.power {
            if let Err(e) = self.files.wal.sync_data() {
                self.fail(LogError::Sync(e));
                return;
            }
            self.log.syncs.fetch_add(1, Ordering::Relaxed);
        }
        self.good_len = self.written;
        self.log.logged.store(last + 1, Ordering::Release);
        if !self.outbox.is_empty() {
            let frames = std::mem::take(&mut self.outbox);
            self.ship
                .records(&self.id, self.outbox_first, frames, &self.log);
        }
        for (_, ack) in self.group.drain(..) {
            if let Some(ack) = ack {
                let _ = ack.send(Ok(()));
            }
        }
        if wake {
            self.log.wake();
        }
    }

    /// The log cannot be written: the records since the last commit are refused and cut
    /// off (a torn or unsynced tail must not stay before the records that follow the
    /// snapshot which heals the log), and appends are refused until that snapshot.
    fn fail(&mut self, why: LogError) {
        if !self.log.broken() {
            let then = if self.refuse {
                "states are refused"
            } else {
                "commands are sent unlogged (log_failure = \"continue\")"
            };
            tracing::error!(dir = %self.files.dir.path().display(), "{why}: {then} until a snapshot of the session has been written");
        }
        if let Ok(mut w) = self.log.why.lock() {
            *w = why.to_string();
        }
        self.log.broken.store(true, Ordering::Release);
        let len = self.files.wal.metadata().map_or(0, |m| m.len());
        if len > self.good_len
            && let Err(e) = self.files.wal.set_len(self.good_len)
        {
            tracing::error!(dir = %self.files.dir.path().display(), "cannot cut the log back to its last record: {e}");
        }
        self.written = self.good_len;
        // Not in the log, so not for the standby either (a snapshot closes the hole there too).
        self.outbox.clear();
        for (index, ack) in self.group.drain(..) {
            refuse(&self.log, self.refuse, index, ack);
        }
    }

    /// Starts a new log file at the snapshot's index and hands the snapshot over. While the
    /// log is broken the snapshot heals it: the writer waits for it to be written, and only
    /// then does the new file take appends (its records follow the snapshot, not the hole).
    fn snapshot(&mut self, snap: Box<SnapshotFile>, ack: Option<Ack>) {
        let Some(snapshots) = self.snapshots.clone() else {
            // Stopped: nothing is asked of a stopped writer, and no file is opened for it.
            return;
        };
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
                self.snapshot_failed(heal, e.into(), ack);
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
        let handed = hand_over(&mut self.files, &snapshots, wal, snap, ack, done);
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
                Some(Err(_)) => Err((SnapshotError::Gone, None)),
            },
        };
        match r {
            Ok(()) => {
                self.log.broken.store(false, Ordering::Release);
                self.log.logged.fetch_max(start, Ordering::AcqRel);
                self.log.wake();
                tracing::info!(dir = %dir.path().display(), "the log is written again: the snapshot at record {start} holds the session ({} snapshots failed before it)", self.heal_failures);
                self.heal_failures = 0;
                self.heal_told = false;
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

    /// Says a snapshot failed, once: to the admin request that asked for it, else to the
    /// log (while the log is broken, the first failure only: the heal is retried).
    fn snapshot_failed(&mut self, heal: bool, e: SnapshotError, ack: Option<Ack>) {
        self.heal_failures += u64::from(heal);
        if let Some(ack) = ack {
            let _ = ack.send(Err(e.reply()));
        } else if !heal {
            tracing::error!(dir = %self.files.dir.path().display(), "snapshot failed: {e}");
        } else if !self.heal_told {
            self.heal_told = true;
            tracing::warn!(dir = %self.files.dir.path().display(), "the snapshot that lets the log go on failed: {e} (retried every {} ms while states arrive)", HEAL_RETRY.as_millis());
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

/// Makes `wal`, the log file starting at the snapshot's index, the open one (so the old
/// ones can be dropped once the snapshot is written) and queues the snapshot for the
/// snapshotter; when the queue is full, why and the ack back (the new file stays open).
fn hand_over(
    files: &mut Files,
    snapshots: &SyncSender<SnapshotJob>,
    wal: File,
    snap: Box<SnapshotFile>,
    ack: Option<Ack>,
    done: Option<SyncSender<Result<(), SnapshotError>>>,
) -> Result<(), (SnapshotError, Option<Ack>)> {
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
        (SnapshotError::QueueFull, job.ack)
    })
}

#[cfg(test)]
mod tests;
