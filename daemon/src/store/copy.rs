//! A session's files as its standby keeps them (`<state_dir>/follow/<owner>/<id>/`): read
//! from the owner's running directory without touching it, written whole on the standby
//! after every part is checked, and kept up to date by appending the owner's log records and
//! replacing its snapshot. The copy is an ordinary session directory, so a takeover restores
//! it as a restart would.

use std::fs::{self, File};
use std::io::{self, Read, Write};
use std::path::Path;

use ergodic_protocol::CreateSession;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::codec::decode_bounded;
use super::dir::{SessionDir, WhatFile, sync_dir, write_atomic};
use super::error::{StoreError, io_err};
use super::snapshot::SnapshotFile;
use super::wal::parse_record;

/// Everything a restore reads, as bytes: the create request, W-hat, the last snapshot and
/// every log record after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionCopy {
    /// `create.json`.
    pub create: Vec<u8>,
    /// `what.bin`.
    pub what: Vec<u8>,
    /// `snapshot.bin`, if one was written.
    pub snapshot: Option<Vec<u8>>,
    /// The index of the first record in `frames` (the snapshot's `next_index`, or 0).
    pub first: u64,
    /// The log records from `first` on, framed as in the log, one after another.
    pub frames: Vec<u8>,
}

/// Why bytes sent for a copy are not one.
#[derive(Debug, Error)]
pub enum CopyError {
    /// A file of the copy could not be written or read.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A part does not decode as what it stands for.
    #[error("{part}: {message}")]
    Bad {
        /// Which part (`create.json`, `what.bin`, `snapshot.bin`, `records`).
        part: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The records do not follow on from what the copy holds.
    #[error("the records start at {found}, the copy needs {expected}")]
    Gap {
        /// The index the copy needs next.
        expected: u64,
        /// The first index sent.
        found: u64,
    },
}

fn bad(part: &'static str, message: impl ToString) -> CopyError {
    CopyError::Bad {
        part,
        message: message.to_string(),
    }
}

/// The records in `bytes`, framed one after another, numbered on from `first`: the index
/// one past the last. A damaged frame, a short tail or a record out of turn is an error.
fn check_frames(bytes: &[u8], first: u64) -> Result<u64, CopyError> {
    let mut at = 0;
    let mut next = first;
    while at < bytes.len() {
        let (rec, used) = parse_record(&bytes[at..])
            .ok_or_else(|| bad("records", format!("no whole record at byte {at}")))?;
        if rec.index() != next {
            return Err(bad(
                "records",
                format!("record {} where {next} belongs", rec.index()),
            ));
        }
        next = next
            .checked_add(1)
            .ok_or_else(|| bad("records", "a record index past u64::MAX"))?;
        at += used;
    }
    Ok(next)
}

impl SessionDir {
    /// A copy of this directory, read without changing it (the session may be running: a
    /// record half-written at the end of the log is left out, not cut off). An error if the
    /// log does not hold every record from the snapshot on (a snapshot pruned it meanwhile:
    /// try again).
    pub fn copy_out(&self) -> Result<SessionCopy, CopyError> {
        let read = |name: &str| {
            let p = self.path().join(name);
            fs::read(&p).map_err(io_err(&p))
        };
        let create = read("create.json")?;
        let what = read("what.bin")?;
        let snapshot = match read("snapshot.bin") {
            Ok(b) => Some(b),
            Err(StoreError::Io { error, .. }) if error.kind() == io::ErrorKind::NotFound => None,
            Err(e) => return Err(e.into()),
        };
        let first = match &snapshot {
            Some(b) => {
                SnapshotFile::from_bytes(b)
                    .map_err(|e| bad("snapshot.bin", e))?
                    .next_index
            }
            None => 0,
        };
        let mut frames = Vec::new();
        let mut next = first;
        for (_, path) in self.wal_files()? {
            let mut bytes = Vec::new();
            File::open(&path)
                .and_then(|mut f| f.read_to_end(&mut bytes))
                .map_err(io_err(&path))?;
            let mut at = 0;
            while let Some((rec, used)) = parse_record(&bytes[at..]) {
                let index = rec.index();
                if index == next {
                    frames.extend_from_slice(&bytes[at..at + used]);
                    next = index.saturating_add(1);
                } else if index > next {
                    return Err(CopyError::Gap {
                        expected: next,
                        found: index,
                    });
                }
                at += used;
            }
        }
        Ok(SessionCopy {
            create,
            what,
            snapshot,
            first,
            frames,
        })
    }

    /// Writes `copy` as this directory, replacing what is there, once every part decodes:
    /// the create request, W-hat (its recording, a file on the owner's host, dropped), the
    /// snapshot (which must start where the records do) and the records. Written into a
    /// temp directory and renamed into place, like a create. The index the copy needs next.
    pub fn write_copy(&self, copy: &SessionCopy) -> Result<u64, CopyError> {
        let req: CreateSession =
            serde_json::from_slice(&copy.create).map_err(|e| bad("create.json", e))?;
        let (mut what, used): (WhatFile, usize) =
            decode_bounded(&copy.what).map_err(|e| bad("what.bin", e))?;
        if used != copy.what.len() {
            return Err(bad("what.bin", "trailing bytes"));
        }
        what.recording = None;
        let snap_first = match &copy.snapshot {
            Some(b) => {
                SnapshotFile::from_bytes(b)
                    .map_err(|e| bad("snapshot.bin", e))?
                    .next_index
            }
            None => 0,
        };
        if snap_first != copy.first {
            return Err(bad(
                "snapshot.bin",
                format!(
                    "it holds {snap_first} records, the records sent start at {}",
                    copy.first
                ),
            ));
        }
        let next = check_frames(&copy.frames, copy.first)?;
        let parent = self.path().parent().unwrap_or(Path::new("."));
        let name = self
            .path()
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = SessionDir::at(parent.join(format!(".{name}.copying")));
        if tmp.path().exists() {
            fs::remove_dir_all(tmp.path()).map_err(io_err(tmp.path()))?;
        }
        tmp.create(&req, &what)?;
        if let Some(b) = &copy.snapshot {
            write_atomic(&tmp.path().join("snapshot.bin"), b)?;
        }
        let mut wal = tmp.open_wal_unsynced(copy.first)?;
        let p = tmp.path().to_path_buf();
        wal.write_all(&copy.frames).map_err(io_err(&p))?;
        wal.sync_data().map_err(io_err(&p))?;
        // The old copy is moved aside before the new one takes its place: a crash in between
        // leaves it whole under `.<id>.old` (not a copy: the owner sends it again).
        let old = parent.join(format!(".{name}.old"));
        if old.exists() {
            fs::remove_dir_all(&old).map_err(io_err(&old))?;
        }
        if self.path().exists() {
            fs::rename(self.path(), &old).map_err(io_err(self.path()))?;
        }
        fs::rename(tmp.path(), self.path()).map_err(io_err(self.path()))?;
        sync_dir(parent)?;
        if old.exists() {
            fs::remove_dir_all(&old).map_err(io_err(&old))?;
        }
        Ok(next)
    }

    /// Appends records `first..` (checked) to a copy that needs `next`, skipping those it
    /// has (`sync`: then fdatasync them); the index it needs next. Records beyond `next` are a
    /// gap: the copy must be sent again.
    pub fn append_copy(
        &self,
        next: u64,
        (first, frames): (u64, &[u8]),
        sync: bool,
    ) -> Result<u64, CopyError> {
        let end = check_frames(frames, first)?;
        if first > next {
            return Err(CopyError::Gap {
                expected: next,
                found: first,
            });
        }
        if end <= next {
            return Ok(next);
        }
        // Skip the records the copy has: walk the frames up to `next`.
        let mut at = 0;
        for _ in first..next {
            let len = u32::from_le_bytes(frames[at..at + 4].try_into().unwrap_or([0; 4]));
            at += 8 + len as usize;
        }
        let start = self.wal_files()?.last().map(|(s, _)| *s).unwrap_or(next);
        let mut wal = self.open_wal_unsynced(start)?;
        let p = self.path().to_path_buf();
        wal.write_all(&frames[at..]).map_err(io_err(&p))?;
        if sync {
            wal.sync_data().map_err(io_err(&p))?;
        }
        Ok(end)
    }

    /// Replaces a copy's snapshot with the owner's, `bytes`, for a copy that needs `next`:
    /// the records it covers are dropped, and the copy needs the later of `next` and the
    /// snapshot's index. A new log file starts there. A snapshot older than the copy's is
    /// ignored.
    pub fn snapshot_copy(&self, next: u64, bytes: &[u8]) -> Result<u64, CopyError> {
        let snap = SnapshotFile::from_bytes(bytes).map_err(|e| bad("snapshot.bin", e))?;
        let at = snap.next_index;
        // One older than the copy's own (a whole copy overtook it) changes nothing.
        if self
            .read_snapshot()
            .ok()
            .flatten()
            .is_some_and(|held| held.next_index > at)
        {
            return Ok(next);
        }
        write_atomic(&self.path().join("snapshot.bin"), bytes)?;
        let next = next.max(at);
        let files = self.wal_files()?;
        if files.last().is_none_or(|(s, _)| *s != next) {
            self.open_wal(next)?;
        }
        if at == next {
            // Every older record is in the snapshot.
            for (s, p) in self.wal_files()? {
                if s < next {
                    fs::remove_file(&p).map_err(io_err(&p))?;
                }
            }
        } else {
            self.prune_wal(at)?;
        }
        Ok(next)
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use ergodic_engine::tt::TensorTrain;

    use super::super::train::TrainData;
    use super::super::wal::{WalRecord, frame};
    use super::*;

    fn tmpdir(name: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("ergodicd-copy-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&p);
        fs::create_dir_all(&p).unwrap();
        p
    }

    fn reset(index: u64) -> Vec<u8> {
        let mut b = Vec::new();
        frame(
            &WalRecord::Reset {
                index,
                daemon_ns: 7,
            },
            &mut b,
        );
        b
    }

    fn frames(range: std::ops::Range<u64>) -> Vec<u8> {
        range.flat_map(reset).collect()
    }

    fn source(root: &Path) -> SessionDir {
        let dir = SessionDir::at(root.join("src"));
        let req: CreateSession = serde_json::from_str(
            r#"{"session": "s", "orientation": null, "spec": {"domain": {"lower": [0, 0],
                "upper": [1, 1]}, "basis": {"k": 4}, "reference": {"kind": "uniform"},
                "controller": {"u_max": 0.5, "dt": 0.1, "x0": [0.5, 0.5]}}}"#,
        )
        .unwrap();
        let what = WhatFile {
            what: TrainData::of(&TensorTrain::zeros(&[2, 3]).unwrap()),
            preprocess_us: 5,
            recording: Some(PathBuf::from("/on/the/owner/host.jsonl")),
        };
        dir.create(&req, &what).unwrap();
        dir
    }

    #[test]
    fn a_copy_of_a_running_directory_holds_every_record_and_restores_its_files() {
        let root = tmpdir("roundtrip");
        let src = source(&root);
        // Two log files, the second with a torn record at its end (a write in progress).
        fs::write(
            src.path().join("wal-00000000000000000000.log"),
            frames(0..3),
        )
        .unwrap();
        let mut tail = frames(3..5);
        tail.extend_from_slice(&reset(5)[..6]);
        let second = src.path().join("wal-00000000000000000003.log");
        fs::write(&second, &tail).unwrap();
        let copy = src.copy_out().unwrap();
        assert_eq!(copy.first, 0);
        assert_eq!(copy.frames, frames(0..5));
        // The source was not touched: its torn tail is still there.
        assert_eq!(fs::read(&second).unwrap(), tail);
        // Written on the standby: the same records, the recording dropped.
        let dst = SessionDir::at(root.join("follow").join("s"));
        fs::create_dir_all(root.join("follow")).unwrap();
        assert_eq!(dst.write_copy(&copy).unwrap(), 5);
        let recs = dst.read_wal().unwrap();
        assert_eq!(
            recs.iter().map(|r| r.index()).collect::<Vec<_>>(),
            [0, 1, 2, 3, 4]
        );
        let (_, what) = dst.load().unwrap();
        assert_eq!((what.recording, what.preprocess_us), (None, 5));
        // Appending: records it has are skipped, the rest go on; a gap is refused.
        assert_eq!(dst.append_copy(5, (3, &frames(3..8)), false).unwrap(), 8);
        assert_eq!(dst.append_copy(8, (2, &frames(2..4)), true).unwrap(), 8);
        assert!(matches!(
            dst.append_copy(8, (9, &frames(9..10)), false),
            Err(CopyError::Gap {
                expected: 8,
                found: 9
            })
        ));
        assert_eq!(dst.read_wal().unwrap().len(), 8);
        fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn bad_parts_are_refused_and_change_nothing() {
        let root = tmpdir("bad");
        let src = source(&root);
        fs::write(
            src.path().join("wal-00000000000000000000.log"),
            frames(0..2),
        )
        .unwrap();
        let good = src.copy_out().unwrap();
        let dst = SessionDir::at(root.join("dst"));
        dst.write_copy(&good).unwrap();
        let before = dst.read_wal().unwrap();
        let mut c = good.clone();
        c.create = b"{".to_vec();
        assert!(
            dst.write_copy(&c)
                .unwrap_err()
                .to_string()
                .contains("create.json")
        );
        let mut c = good.clone();
        c.what.truncate(3);
        assert!(
            dst.write_copy(&c)
                .unwrap_err()
                .to_string()
                .contains("what.bin")
        );
        let mut c = good.clone();
        c.frames.pop();
        assert!(
            dst.write_copy(&c)
                .unwrap_err()
                .to_string()
                .contains("records")
        );
        let mut c = good.clone();
        c.first = 4;
        assert!(
            dst.write_copy(&c)
                .unwrap_err()
                .to_string()
                .contains("snapshot.bin")
        );
        assert!(
            dst.append_copy(2, (2, &frames(3..4)), false).is_err(),
            "out of turn"
        );
        assert_eq!(dst.read_wal().unwrap(), before);
        fs::remove_dir_all(&root).unwrap();
    }
}
