//! A session's snapshotter thread: it syncs the log file a snapshot closes and the
//! recording, writes the snapshot (its directory fsync also makes the new log file's entry
//! durable), then drops the log files the snapshot covers. Its fsyncs are off the writer's
//! thread so appends never queue behind them (under heavy disk load commands waited
//! 0.34-0.42 s for them, `scripts/latency-under-disk-load.sh`).

use std::fs::File;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use ergodic_protocol::{ErrorCode, ErrorReply};
use thiserror::Error;

use crate::job::Ack;
use crate::log_state::LogState;
use crate::shipper::Ship;
use crate::store::{SessionDir, SnapshotFile, StoreError};

/// Snapshots the snapshotter may hold before the writer skips one (one is taken every
/// `snapshot_interval_s` while stepping, and on request).
pub(crate) const SNAPSHOT_QUEUE: usize = 4;

/// A snapshot for the snapshotter: the log file it closes and the recording to sync first.
pub(crate) struct SnapshotJob {
    /// The snapshot.
    pub(crate) snap: Box<SnapshotFile>,
    /// The log file it closes, synced before the snapshot is written.
    pub(crate) closed_wal: File,
    /// The recording's open file, synced too.
    pub(crate) recording: Option<File>,
    /// Told the result, for a snapshot requested by an admin request.
    pub(crate) ack: Option<Ack>,
    /// Told the result, for a snapshot the writer waits for (one that heals the log).
    pub(crate) done: Option<SyncSender<Result<(), SnapshotError>>>,
}

/// Why a snapshot was not written.
#[derive(Debug, Error)]
pub(crate) enum SnapshotError {
    /// The log file it closes could not be synced.
    #[error(transparent)]
    Sync(std::io::Error),
    /// A file of the session could not be written, opened or removed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The snapshotter's queue is full.
    #[error(
        "{SNAPSHOT_QUEUE} snapshots are still being written (the disk is slow); this one is \
         skipped, the log keeps every record"
    )]
    QueueFull,
    /// The snapshotter thread is gone.
    #[error("the snapshotter is gone")]
    Gone,
}

impl SnapshotError {
    /// As an admin request's answer.
    pub(crate) fn reply(&self) -> ErrorReply {
        ErrorReply::new(ErrorCode::Internal, self.to_string())
    }
}

/// Starts the snapshotter of the session in `dir`, with `write` to write a snapshot (tests
/// hold it back to show that appends do not wait for it): its queue and thread.
pub(crate) fn start<W>(
    name: &str,
    dir: SessionDir,
    write: W,
) -> std::io::Result<(SyncSender<SnapshotJob>, JoinHandle<()>)>
where
    W: Fn(&SessionDir, &SnapshotJob) -> Result<(), SnapshotError> + Send + 'static,
{
    let (tx, rx) = sync_channel::<SnapshotJob>(SNAPSHOT_QUEUE);
    let thread = std::thread::Builder::new()
        .name(format!("snap-{name}"))
        .spawn(move || snapshot_loop(&dir, rx, write))?;
    Ok((tx, thread))
}

/// Closes the snapshotter's queue and waits for the snapshots in it to be written.
pub(crate) fn finish(snapshots: SyncSender<SnapshotJob>, snapshotter: JoinHandle<()>) {
    drop(snapshots);
    let _ = snapshotter.join();
}

/// Writes every snapshot queued; each result goes to whoever waits for it (the writer or an
/// admin request), or to the log when nobody does.
fn snapshot_loop<W>(dir: &SessionDir, rx: Receiver<SnapshotJob>, write: W)
where
    W: Fn(&SessionDir, &SnapshotJob) -> Result<(), SnapshotError>,
{
    while let Ok(job) = rx.recv() {
        let r = write(dir, &job);
        match (job.done, job.ack) {
            // The writer waits for this one and says what happened.
            (Some(done), _) => {
                let _ = done.send(r);
            }
            (None, Some(ack)) => {
                let _ = ack.send(r.map_err(|e| e.reply()));
            }
            (None, None) => {
                if let Err(e) = &r {
                    tracing::error!(dir = %dir.path().display(), "snapshot failed: {e}");
                }
            }
        }
    }
}

/// Syncs the log file the snapshot closes and the recording, writes the snapshot (its
/// directory fsync also makes the new log file's entry durable), then drops the log files
/// it covers.
pub(crate) fn write_snapshot(dir: &SessionDir, job: &SnapshotJob) -> Result<(), SnapshotError> {
    job.closed_wal.sync_data().map_err(SnapshotError::Sync)?;
    if let Some(r) = &job.recording {
        let _ = r.sync_data();
    }
    dir.write_snapshot(&job.snap)?;
    dir.prune_wal(job.snap.next_index)?;
    Ok(())
}

/// [`write_snapshot`], then the snapshot handed to the shipper for the standby's copy (which
/// drops the records it covers), when a standby follows this daemon.
pub(crate) fn write_and_ship(
    ship: Arc<Ship>,
    session: Arc<str>,
    log: Arc<LogState>,
) -> impl Fn(&SessionDir, &SnapshotJob) -> Result<(), SnapshotError> + Send + 'static {
    move |dir, job| {
        write_snapshot(dir, job)?;
        if ship.active()
            && let Ok(bytes) = job.snap.to_bytes()
        {
            ship.snapshot(&session, bytes, &log);
        }
        Ok(())
    }
}
