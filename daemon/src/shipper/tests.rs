//! The shipper against a real standby's copies (`Follow`, in a temp directory) in place of
//! Zenoh: a session copied whole, its records shipped as committed, a lost record healed by a
//! new copy, a standby going away, a deletion; and the sync flag a command waits on.

use std::fs;
use std::io::Write;

use super::*;
use crate::follow::fixtures::{frames, owner_session, standby, tmpdir};

/// Appends records to the owner's log, as its writer would.
fn commit(dir: &SessionDir, range: std::ops::Range<u64>) {
    let mut f = fs::OpenOptions::new()
        .append(true)
        .open(dir.path().join("wal-00000000000000000000.log"))
        .unwrap();
    f.write_all(&frames(range)).unwrap();
}

#[test]
fn records_reach_the_standby_a_lost_one_is_healed_by_a_copy_and_sync_follows_the_copy() {
    let root = tmpdir("shipper", "ship");
    let dir = owner_session(&root, "s");
    let log = Arc::new(LogState::new(3));
    let ship = Ship::new();
    let rx = lock(&ship.rx).take().unwrap();
    ship.open("s", dir.clone(), log.clone());
    let follow = standby(
        &root.join("standby"),
        StandbyMode::Sync,
        Duration::from_secs(1),
    );
    let mut send = |_: &str, b: &Batch| match follow.apply(b.clone(), 8, false) {
        Ack::Taken(a) => Ok(a),
        Ack::Refused(why) => Err(why),
    };
    let mut s = Shipper::new("owner".into());
    let copy = SessionDir::at(root.join("standby/follow/owner/s"));
    let held = |c: &SessionDir| c.read_wal().map_or(0, |r| r.len());

    // No standby: nothing is shipped, and a writer hands nothing over.
    assert!(s.round(&ship, &rx, &mut send));
    assert!(!ship.active() && !copy.path().exists());

    // A standby appears: the session is copied whole, and its commands now wait for it.
    ship.follower("sb", "sync", "z1", true);
    assert!(s.round(&ship, &rx, &mut send));
    assert!(ship.active());
    assert_eq!(held(&copy), 3);
    assert_eq!(log.replicated.load(Ordering::Acquire), 3);
    assert!(log.sync.load(Ordering::Acquire));

    // Records shipped as they are committed.
    commit(&dir, 3..5);
    ship.records(&"s".into(), 3, frames(3..5), &log);
    assert!(s.round(&ship, &rx, &mut send));
    assert_eq!(held(&copy), 5);
    assert_eq!(log.replicated.load(Ordering::Acquire), 5);

    // Records 5 and 6 never reach the shipper: 7 is a gap. The standby asks for the whole
    // copy, which the same round sends (read from the owner's log, which has them all).
    commit(&dir, 5..8);
    ship.records(&"s".into(), 7, frames(7..8), &log);
    assert!(s.round(&ship, &rx, &mut send));
    assert_eq!(held(&copy), 8);
    assert_eq!(log.replicated.load(Ordering::Acquire), 8);
    assert!(log.sync.load(Ordering::Acquire));
    let mut stats = StandbyStats::default();
    ship.stats(&mut stats);
    assert_eq!(
        (stats.followed_by.as_str(), stats.in_step, stats.copies),
        ("sb", 1, 2)
    );

    // A standby that does not answer: out of step, and copied again once it does.
    let mut silent = |_: &str, _: &Batch| -> Answers { Err("no answer in time".into()) };
    commit(&dir, 8..9);
    ship.records(&"s".into(), 8, frames(8..9), &log);
    assert!(s.round(&ship, &rx, &mut silent));
    assert!(!log.sync.load(Ordering::Acquire));
    assert!(s.round(&ship, &rx, &mut send));
    assert_eq!(held(&copy), 9);
    assert!(log.sync.load(Ordering::Acquire));

    // The standby goes: commands stop waiting at once.
    ship.follower("sb", "sync", "z1", false);
    assert!(s.round(&ship, &rx, &mut send));
    assert!(!ship.active() && !log.sync.load(Ordering::Acquire));

    // Deleted while the standby is gone, another session made: back, the standby is told
    // which sessions there are, and drops the deleted one's copy.
    let other = owner_session(&root, "t");
    let other_log = Arc::new(LogState::new(3));
    ship.close("s", true);
    ship.open("t", other, other_log.clone());
    assert!(copy.path().exists(), "the standby was not told");
    ship.follower("sb", "sync", "z2", true);
    assert!(s.round(&ship, &rx, &mut send));
    assert!(!copy.path().exists(), "the deleted session's copy stays");
    assert!(root.join("standby/follow/owner/t").exists());
    assert_eq!(other_log.replicated.load(Ordering::Acquire), 3);
    ship.open("s", dir.clone(), log.clone());
    assert!(s.round(&ship, &rx, &mut send));

    // Back, then the session is deleted: its copy goes too.
    ship.follower("sb", "sync", "z1", true);
    assert!(s.round(&ship, &rx, &mut send));
    assert!(copy.path().exists());
    ship.close("s", true);
    assert!(s.round(&ship, &rx, &mut send));
    assert!(!copy.path().exists());
    fs::remove_dir_all(&root).unwrap();
}

#[test]
fn an_async_standby_never_makes_a_command_wait() {
    let root = tmpdir("shipper", "async");
    let dir = owner_session(&root, "s");
    let log = Arc::new(LogState::new(3));
    let ship = Ship::new();
    let rx = lock(&ship.rx).take().unwrap();
    ship.open("s", dir, log.clone());
    let follow = standby(
        &root.join("standby"),
        StandbyMode::Async,
        Duration::from_secs(1),
    );
    let mut send = |_: &str, b: &Batch| match follow.apply(b.clone(), 8, false) {
        Ack::Taken(a) => Ok(a),
        Ack::Refused(why) => Err(why),
    };
    let mut s = Shipper::new("owner".into());
    ship.follower("sb", "async", "z1", true);
    assert!(s.round(&ship, &rx, &mut send));
    assert_eq!(log.replicated.load(Ordering::Acquire), 3);
    assert!(!log.sync.load(Ordering::Acquire));
    fs::remove_dir_all(&root).unwrap();
}
