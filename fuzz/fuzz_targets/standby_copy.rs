//! A session's copy as a standby takes it from its owner (`daemon/src/store/copy.rs`:
//! `write_copy`): `create.json`, `what.bin`, `snapshot.bin` (absent when empty) and the log
//! records, cut from one input by three little-endian u16 lengths after a control byte (0:
//! the records start at the snapshot's index, as an owner sends them; n: at n). A copy that
//! is taken must read back as a session directory, its records the ones it said it holds.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use ergodic_fuzz::store::{SessionCopy, SessionDir, SnapshotFile};
use ergodic_fuzz::take;
use libfuzzer_sys::fuzz_target;

fn root() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let p = std::env::temp_dir().join(format!("ergodic-fuzz-copy-{}", std::process::id()));
        std::fs::create_dir_all(&p).expect("temp dir");
        p
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&control, mut data)) = data.split_first() else {
        return;
    };
    let create = take(&mut data).to_vec();
    let what = take(&mut data).to_vec();
    let snapshot = take(&mut data);
    let snapshot = (!snapshot.is_empty()).then(|| snapshot.to_vec());
    let first = match control {
        0 => snapshot
            .as_deref()
            .and_then(|b| SnapshotFile::from_bytes(b).ok())
            .map_or(0, |s| s.next_index),
        n => u64::from(n),
    };
    let copy = SessionCopy {
        create,
        what,
        snapshot,
        first,
        frames: data.to_vec(),
    };
    let dir = SessionDir::at(root().join("s"));
    if let Ok(next) = dir.write_copy(&copy) {
        dir.load().expect("a copy taken loads");
        let snap = dir
            .read_snapshot()
            .expect("a copy taken has a readable snapshot");
        assert_eq!(snap.map_or(0, |s| s.next_index), first);
        let records = dir.read_wal().expect("a copy taken has a readable log");
        assert_eq!(first + records.len() as u64, next);
        for (i, r) in records.iter().enumerate() {
            assert_eq!(r.index(), first + i as u64);
        }
    }
});
