//! The writer's unit tests: the group commit, snapshots that do not hold appends back, and a
//! log that cannot be written.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Mutex;
use std::sync::atomic::AtomicU64;
use std::time::{Duration, Instant};

use ergodic_engine::tt::TensorTrain;
use tokio::sync::oneshot;

use super::*;
use crate::log_state::Status;
use crate::snapshotter::write_snapshot;
use crate::store::{TrainData, WalRecord, frame};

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
        metric: None,
        reference: None,
        held: Vec::new(),
    })
}

/// Whether `done` holds within 10 s (looked at every millisecond).
fn eventually(done: impl Fn() -> bool) -> bool {
    let start = Instant::now();
    while !done() {
        if start.elapsed() > Duration::from_secs(10) {
            return false;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    true
}

fn wait_for(logged: &AtomicU64, n: u64) -> bool {
    eventually(|| logged.load(Ordering::Acquire) >= n)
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
    let (tx, rx) = ToLog::channel(16);
    let log = Arc::new(LogState::new(0));
    let logged = &log.logged;
    let writer = start_writer(
        "test",
        files,
        (&tx, rx),
        log.clone(),
        PROCESS,
        0,
        write,
        no_standby(),
    )
    .unwrap();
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

fn stop(tx: &ToLog, writer: JoinHandle<()>, delete: bool) {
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
    let (tx, rx) = ToLog::channel(64);
    for i in 0..40 {
        tx.send(append(i)).unwrap();
    }
    let log = Arc::new(LogState::new(0));
    let policy = (Durability::Power, LogFailure::Refuse);
    let writer = start_writer(
        "group",
        files,
        (&tx, rx),
        log.clone(),
        policy,
        0,
        write_snapshot,
        no_standby(),
    );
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

/// A new log file in `dir`, starting at record 0.
fn fresh(dir: &SessionDir) -> Files {
    Files {
        dir: dir.clone(),
        wal: dir.open_wal(0).unwrap(),
        recording: None,
    }
}

/// A writer of `files` under `policy`, its log at record 0, snapshots written as the daemon
/// writes them.
fn started(
    name: &str,
    files: Files,
    policy: (Durability, LogFailure),
) -> (ToLog, Arc<LogState>, JoinHandle<()>) {
    let (tx, rx) = ToLog::channel(64);
    let log = Arc::new(LogState::new(0));
    let writer = start_writer(
        name,
        files,
        (&tx, rx),
        log.clone(),
        policy,
        0,
        write_snapshot,
        no_standby(),
    )
    .unwrap();
    (tx, log, writer)
}

#[test]
fn process_mode_does_not_sync() {
    let dir = tmp("nosync");
    let (tx, log, writer) = started("nosync", fresh(&dir), PROCESS);
    for i in 0..5 {
        tx.send(append(i)).unwrap();
    }
    assert!(wait_for(&log.logged, 5));
    assert_eq!(log.syncs.load(Ordering::Relaxed), 0);
    stop(&tx, writer, true);
}

/// The bytes of record `index`'s frame (a reset's).
fn framed(index: u64) -> Vec<u8> {
    match append(index) {
        ToWriter::Append { frame, .. } => frame,
        _ => unreachable!(),
    }
}

/// Waits until the writer has handled everything sent to it.
fn drained(tx: &ToLog) -> bool {
    eventually(|| tx.core.queued.load(Ordering::Acquire) == 0)
}

#[test]
fn in_process_mode_a_record_with_nothing_queued_before_it_is_written_by_the_sender() {
    let dir = tmp("here");
    let (tx, log, writer) = started("here", fresh(&dir), PROCESS);
    // Logged when the call returns: written on this thread.
    assert!(tx.append_here(0, &framed(0)));
    assert_eq!(log.status(0), Status::Logged);
    // A message the writer has not handled yet: the next record must not overtake it, and
    // is refused here at once rather than waiting for the writer. The test holds the
    // writer's lock, so the writer thread waits with record 1 in hand.
    let held = tx.core.writer.get().unwrap().lock().unwrap();
    tx.send(append(1)).unwrap();
    let answer = std::thread::scope(|s| {
        let (done, finished) = std::sync::mpsc::channel();
        let tx = &tx;
        s.spawn(move || done.send(tx.append_here(2, &framed(2))));
        let answer = finished.recv_timeout(Duration::from_secs(2));
        assert_eq!(log.status(1), Status::Waiting);
        drop(held);
        answer
    });
    assert_eq!(
        answer,
        Ok(false),
        "with record 1 queued, record 2 goes to the queue at once"
    );
    assert!(wait_for(&log.logged, 2));
    assert!(drained(&tx));
    assert!(tx.append_here(2, &framed(2)));
    assert_eq!(log.status(2), Status::Logged);
    let indices: Vec<u64> = dir.read_wal().unwrap().iter().map(|r| r.index()).collect();
    assert_eq!(indices, vec![0, 1, 2]);
    assert_eq!(log.syncs.load(Ordering::Relaxed), 0);
    stop(&tx, writer, false);
    // A stopped writer writes nothing more (with nothing queued: the stop is handled).
    assert_eq!(tx.core.queued.load(Ordering::Acquire), 0);
    assert!(!tx.append_here(3, &framed(3)));
    assert_eq!(dir.read_wal().unwrap().len(), 3);
    std::fs::remove_dir_all(dir.path()).unwrap();
}

#[test]
fn with_power_durability_every_record_goes_to_the_writer_for_its_group_commit() {
    let dir = tmp("here-power");
    let power = (Durability::Power, LogFailure::Refuse);
    let (tx, log, writer) = started("power", fresh(&dir), power);
    assert!(drained(&tx));
    assert!(!tx.append_here(0, &framed(0)));
    assert_eq!(log.status(0), Status::Waiting);
    assert!(dir.read_wal().unwrap().is_empty());
    stop(&tx, writer, true);
}

#[test]
fn a_record_written_by_the_sender_on_a_full_disk_is_refused_and_breaks_the_log() {
    let dir = tmp("here-full");
    let (tx, log, writer) = started("full", full_disk(&dir), PROCESS);
    // Handled here, as the writer would: refused, the log broken, the reason kept.
    assert!(tx.append_here(0, &framed(0)));
    assert_eq!(log.status(0), Status::Refused);
    assert!(log.broken());
    assert!(log.unavailable(Some(0)).message.contains("No space left"));
    // Broken: the next is refused without a write, on this thread too.
    assert!(tx.append_here(1, &framed(1)));
    assert_eq!(log.status(1), Status::Refused);
    stop(&tx, writer, true);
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
        let (tx, rx) = ToLog::channel(64);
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
                Err(SnapshotError::Sync(std::io::Error::from_raw_os_error(28)))
            } else {
                write_snapshot(d, j)
            }
        };
        let policy = (durability, LogFailure::Refuse);
        let writer = start_writer(
            "full",
            files,
            (&tx, rx),
            log.clone(),
            policy,
            0,
            write,
            no_standby(),
        )
        .unwrap();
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
        snapshots: Some(stx),
        start: Some(0),
        good_len: len,
        written: len + 5,
        group: Vec::new(),
        heal_failures: 0,
        heal_told: false,
        ship: no_standby().0,
        id: "test".into(),
        outbox: Vec::new(),
        outbox_first: 0,
    };
    drop(rx);
    w.fail(LogError::Append(std::io::Error::from_raw_os_error(28)));
    assert!(w.log.broken());
    assert!(w.log.unavailable(Some(4)).message.contains("No space left"));
    assert_eq!(w.files.wal.metadata().unwrap().len(), len);
    assert_eq!(dir.read_wal().unwrap().len(), 1);
    std::fs::remove_dir_all(dir.path()).unwrap();
}

/// A shipper no standby follows: the writer hands it nothing.
fn no_standby() -> (Arc<crate::shipper::Ship>, Arc<str>) {
    (Arc::new(crate::shipper::Ship::new()), "test".into())
}
