//! A standby's copies, batch by batch, without Zenoh: what it takes, what it answers, what it
//! refuses, and what a takeover finds.

use std::fs;
use std::time::Duration;

use ergodic_engine::tt::TensorTrain;

use super::fixtures::{frames, owner_session, standby, tmpdir};
use super::*;
use crate::config::StandbyMode;
use crate::store::{SnapshotFile, TrainData};

fn follow(root: &Path) -> Follow {
    standby(root, StandbyMode::Sync, Duration::from_millis(10))
}

fn batch(items: Vec<Item>) -> Batch {
    Batch {
        owner: "owner".into(),
        arch: arch(),
        sessions: None,
        items,
    }
}

fn records(session: &str, range: std::ops::Range<u64>) -> Item {
    Item::Records {
        session: session.into(),
        first: range.start,
        frames: frames(range),
    }
}

#[test]
fn a_copy_then_records_and_snapshots_keep_the_copy_up_to_date_and_a_gap_asks_for_a_copy() {
    let root = tmpdir("standby", "records");
    let src = owner_session(&root, "s");
    let f = follow(&root);
    // Records before any copy: the standby asks for the copy.
    assert_eq!(
        f.apply(batch(vec![records("s", 3..4)]), 8, false),
        Ack::Taken(vec![("s".into(), None)])
    );
    let copy = src.copy_out().unwrap();
    let ack = f.apply(
        batch(vec![
            Item::Copy {
                session: "s".into(),
                copy,
            },
            records("s", 2..5),
        ]),
        8,
        false,
    );
    assert_eq!(
        ack,
        Ack::Taken(vec![("s".into(), Some(3)), ("s".into(), Some(5))])
    );
    // A gap (records lost on the way) asks for the copy again; nothing is written.
    let ack = f.apply(batch(vec![records("s", 7..8)]), 8, true);
    assert_eq!(ack, Ack::Taken(vec![("s".into(), None)]));
    let copy = SessionDir::at(root.join("follow/owner/s"));
    assert_eq!(copy.read_wal().unwrap().len(), 5);
    // A snapshot for a copy that is behind (the gap) is not taken: it waits for a whole copy.
    let snap = SnapshotFile {
        next_index: 4,
        y: TrainData::of(&TensorTrain::zeros(&[4, 4]).unwrap()),
        steps: 4,
        reversed: false,
        canonical: false,
        agents: vec![],
        metric: None,
        reference: None,
        held: Vec::new(),
    };
    let bytes = snap.to_bytes().unwrap();
    let snapshot = |b: &Vec<u8>| Item::Snapshot {
        session: "s".into(),
        bytes: b.clone(),
    };
    assert_eq!(
        f.apply(batch(vec![snapshot(&bytes)]), 8, false),
        Ack::Taken(vec![("s".into(), None)])
    );
    // Sent whole again, then records and a snapshot at 4: the log file it covers only in part
    // stays (a restore skips the records the snapshot holds).
    let again = src.copy_out().unwrap();
    let ack = f.apply(
        batch(vec![
            Item::Copy {
                session: "s".into(),
                copy: again,
            },
            records("s", 3..6),
            snapshot(&bytes),
            records("s", 6..7),
        ]),
        8,
        false,
    );
    assert_eq!(
        ack,
        Ack::Taken(vec![
            ("s".into(), Some(3)),
            ("s".into(), Some(6)),
            ("s".into(), Some(6)),
            ("s".into(), Some(7)),
        ])
    );
    let held =
        |c: &SessionDir| -> Vec<u64> { c.read_wal().unwrap().iter().map(|r| r.index()).collect() };
    assert_eq!(held(&copy), (0..7).collect::<Vec<_>>());
    assert_eq!(copy.read_snapshot().unwrap().unwrap().next_index, 4);
    // A snapshot of everything the copy holds drops every log file before it.
    let at7 = SnapshotFile {
        next_index: 7,
        ..snap
    };
    let ack = f.apply(batch(vec![snapshot(&at7.to_bytes().unwrap())]), 8, false);
    assert_eq!(ack, Ack::Taken(vec![("s".into(), Some(7))]));
    assert!(held(&copy).is_empty());
    // The snapshot at 4 again, late (a whole copy overtook it): ignored.
    let ack = f.apply(batch(vec![snapshot(&bytes)]), 8, false);
    assert_eq!(ack, Ack::Taken(vec![("s".into(), Some(7))]));
    assert_eq!(copy.read_snapshot().unwrap().unwrap().next_index, 7);
    let ack = f.apply(batch(vec![records("s", 7..9)]), 8, false);
    assert_eq!(ack, Ack::Taken(vec![("s".into(), Some(9))]));
    assert_eq!(held(&copy), vec![7, 8]);
    let mut stats = StandbyStats::default();
    f.stats(&mut stats);
    assert_eq!((stats.follows.as_str(), stats.held), ("owner", 1));
    fs::remove_dir_all(&root).unwrap();
}

#[test]
fn batches_from_another_owner_bad_ids_and_copies_over_the_limit_are_refused() {
    let root = tmpdir("standby", "refused");
    let f = follow(&root);
    let mut other = batch(vec![records("s", 0..1)]);
    other.owner = "someone-else".into();
    assert!(matches!(f.apply(other, 8, false), Ack::Refused(m) if m.contains("someone-else")));
    assert!(matches!(
        f.apply(batch(vec![records("../x", 0..1)]), 8, false),
        Ack::Refused(m) if m.contains("../x")
    ));
    let a = owner_session(&root, "a").copy_out().unwrap();
    let b = owner_session(&root, "b").copy_out().unwrap();
    let ack = f.apply(
        batch(vec![
            Item::Copy {
                session: "a".into(),
                copy: a,
            },
            Item::Copy {
                session: "b".into(),
                copy: b.clone(),
            },
        ]),
        1,
        false,
    );
    assert_eq!(
        ack,
        Ack::Taken(vec![("a".into(), Some(3)), ("b".into(), None)])
    );
    assert!(!root.join("follow/owner/b").exists());
    // A damaged copy is not taken and leaves nothing behind.
    let mut bad = b;
    bad.create = b"{".to_vec();
    let ack = f.apply(
        batch(vec![Item::Copy {
            session: "b".into(),
            copy: bad,
        }]),
        8,
        false,
    );
    assert_eq!(ack, Ack::Taken(vec![("b".into(), None)]));
    assert!(!root.join("follow/owner/b").exists());
    // A deletion removes the copy; a takeover hands out what is left, and takes no more.
    f.apply(
        batch(vec![Item::Delete {
            session: "a".into(),
        }]),
        8,
        false,
    );
    assert!(!root.join("follow/owner/a").exists());
    let c = owner_session(&root, "c").copy_out().unwrap();
    f.apply(
        batch(vec![Item::Copy {
            session: "c".into(),
            copy: c,
        }]),
        8,
        false,
    );
    f.owner_token(true);
    assert!(!f.due(), "the owner is up");
    f.owner_token(false);
    assert!(!f.due(), "the owner has not been gone for the grace yet");
    std::thread::sleep(Duration::from_millis(20));
    assert!(f.due());
    let taken: Vec<String> = f.take().into_iter().map(|(id, _)| id).collect();
    assert_eq!(taken, vec!["c".to_string()]);
    assert!(!f.due());
    assert!(matches!(
        f.apply(batch(vec![records("c", 3..4)]), 8, false),
        Ack::Refused(_)
    ));
    fs::remove_dir_all(&root).unwrap();
}

#[test]
fn copies_found_at_start_are_kept_for_a_takeover_and_asked_for_again() {
    let root = tmpdir("standby", "restart");
    let copy = owner_session(&root, "s").copy_out().unwrap();
    let f = follow(&root);
    f.apply(
        batch(vec![Item::Copy {
            session: "s".into(),
            copy,
        }]),
        8,
        false,
    );
    drop(f);
    let f = follow(&root);
    let mut stats = StandbyStats::default();
    f.stats(&mut stats);
    assert_eq!(stats.held, 1);
    // Its next record is not known until the owner sends it whole.
    assert_eq!(
        f.apply(batch(vec![records("s", 3..4)]), 8, false),
        Ack::Taken(vec![("s".into(), None)])
    );
    // Gone since start, for longer than the grace: a takeover is due.
    std::thread::sleep(Duration::from_millis(20));
    assert!(f.due());
    fs::remove_dir_all(&root).unwrap();
}
