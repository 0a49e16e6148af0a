//! The write-ahead log: its records, their framing (`u32 length | u32 crc32 | bincode
//! payload`, little-endian), and a session directory's log files (`wal-<first index>.log`),
//! read back with a torn last record cut off.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read};
use std::path::PathBuf;

use ergodic_protocol::Observation;
use ergodic_protocol::recording::ReferenceChange;
use serde::{Deserialize, Serialize};

use super::codec::{bincode_config, decode_bounded};
use super::dir::{SessionDir, sync_dir};
use super::error::{StoreError, io_err};

/// One write-ahead-log record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum WalRecord {
    /// An accepted state, as the controller took it.
    State {
        /// Record index.
        index: u64,
        /// Daemon wall clock, Unix ns.
        daemon_ns: u64,
        /// The state's agent.
        agent: u32,
        /// Its sequence number.
        seq: u64,
        /// Its timestamp.
        stamp_ns: u64,
        /// The point, domain coordinates.
        point: Vec<f64>,
    },
    /// A reset.
    Reset {
        /// Record index.
        index: u64,
        /// Daemon wall clock, Unix ns.
        daemon_ns: u64,
    },
    /// An accepted state with its observation as received (version 2; appended after the
    /// version-1 variants so that old logs keep their variant indices).
    Observed {
        /// Record index.
        index: u64,
        /// Daemon wall clock, Unix ns.
        daemon_ns: u64,
        /// The state's agent.
        agent: u32,
        /// Its sequence number.
        seq: u64,
        /// Its timestamp.
        stamp_ns: u64,
        /// The observation, as decoded.
        observation: Observation,
        /// The point the controller took, domain coordinates.
        point: Vec<f64>,
    },
    /// An accepted state that carried a velocity (second-order dynamics; appended last so
    /// that older logs keep their variant indices, and written only for such states).
    Moving {
        /// Record index.
        index: u64,
        /// Daemon wall clock, Unix ns.
        daemon_ns: u64,
        /// The state's agent.
        agent: u32,
        /// Its sequence number.
        seq: u64,
        /// Its timestamp.
        stamp_ns: u64,
        /// The observation, as decoded.
        observation: Observation,
        /// The velocity, as decoded.
        velocity: Vec<f64>,
        /// The point the controller took, domain coordinates.
        point: Vec<f64>,
    },
    /// A change of the reference between two steps (appended last, like `Moving`). The new
    /// W-hat is not logged: a restore computes it again from the change, the same bits.
    Reference {
        /// Record index.
        index: u64,
        /// Daemon wall clock, Unix ns.
        daemon_ns: u64,
        /// The change: an update or looks that saw nothing.
        change: ReferenceChange,
    },
}

impl WalRecord {
    /// The record's index.
    pub fn index(&self) -> u64 {
        match self {
            Self::State { index, .. }
            | Self::Reset { index, .. }
            | Self::Observed { index, .. }
            | Self::Moving { index, .. }
            | Self::Reference { index, .. } => *index,
        }
    }
}

/// Encodes a framed record into `out` (cleared first).
pub fn frame(record: &WalRecord, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&[0; 8]);
    // Writing into a Vec cannot fail, and the record has no map or unsized field (a reference
    // travels as its JSON text, which serde_json always writes for a spec's reference).
    let _ = bincode::serde::encode_into_std_write(record, out, bincode_config());
    let len = (out.len() - 8) as u32;
    let crc = crc32fast::hash(&out[8..]);
    out[..4].copy_from_slice(&len.to_le_bytes());
    out[4..8].copy_from_slice(&crc.to_le_bytes());
}

/// The log files of a session directory.
impl SessionDir {
    pub(super) fn wal_files(&self) -> Result<Vec<(u64, PathBuf)>, StoreError> {
        let mut files = Vec::new();
        for entry in fs::read_dir(self.path()).map_err(io_err(self.path()))? {
            let entry = entry.map_err(io_err(self.path()))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(start) = name
                .strip_prefix("wal-")
                .and_then(|n| n.strip_suffix(".log"))
                .and_then(|n| n.parse::<u64>().ok())
            {
                files.push((start, entry.path()));
            }
        }
        files.sort();
        Ok(files)
    }

    /// Every record in the log, in order; a torn record at the very end is cut off.
    pub fn read_wal(&self) -> Result<Vec<WalRecord>, StoreError> {
        let files = self.wal_files()?;
        let mut out = Vec::new();
        for (n, (_, path)) in files.iter().enumerate() {
            let last = n + 1 == files.len();
            let mut bytes = Vec::new();
            File::open(path)
                .and_then(|mut f| f.read_to_end(&mut bytes))
                .map_err(io_err(path))?;
            let mut at = 0;
            while at < bytes.len() {
                match parse_record(&bytes[at..]) {
                    Some((rec, used)) => {
                        out.push(rec);
                        at += used;
                    }
                    None if last => {
                        tracing::warn!(file = %path.display(), offset = at, "cutting off a torn last log record");
                        OpenOptions::new()
                            .write(true)
                            .open(path)
                            .and_then(|f| {
                                f.set_len(at as u64)?;
                                f.sync_all()
                            })
                            .map_err(io_err(path))?;
                        break;
                    }
                    None => {
                        return Err(StoreError::BadRecord {
                            path: path.clone(),
                            offset: at,
                        });
                    }
                }
            }
        }
        Ok(out)
    }

    /// Opens the log file that starts at record `start` for appending.
    pub fn open_wal(&self, start: u64) -> Result<File, StoreError> {
        let f = self.open_wal_unsynced(start)?;
        sync_dir(self.path())?;
        Ok(f)
    }

    /// [`SessionDir::open_wal`] without the directory's fsync, for a caller that must not
    /// wait on the disk: the file's entry is durable after the next fsync of the directory
    /// (a snapshot's), and survives a kill of the daemon before it, not a power cut (with
    /// `durability = "power"` the writer uses [`SessionDir::open_wal`]).
    pub fn open_wal_unsynced(&self, start: u64) -> Result<File, StoreError> {
        let p = self.path().join(format!("wal-{start:020}.log"));
        OpenOptions::new()
            .create(true)
            .append(true)
            .open(&p)
            .map_err(io_err(&p))
    }

    /// Removes the log file that starts at record `start` (an empty one a failed snapshot
    /// left: a later file would make the torn tail of the one before it an error on restore).
    pub fn remove_wal(&self, start: u64) -> Result<(), StoreError> {
        let p = self.path().join(format!("wal-{start:020}.log"));
        match fs::remove_file(&p) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(io_err(&p)(e)),
            _ => Ok(()),
        }
    }

    /// Removes log files that hold only records before `next_index` (a snapshot covers
    /// them): every file but the newest whose successor starts at or before `next_index`.
    pub fn prune_wal(&self, next_index: u64) -> Result<(), StoreError> {
        let files = self.wal_files()?;
        for w in files.windows(2) {
            if w[1].0 <= next_index {
                fs::remove_file(&w[0].1).map_err(io_err(&w[0].1))?;
            }
        }
        Ok(())
    }
}

/// The record framed at the start of `bytes` and the bytes it takes; `None` if the frame is
/// incomplete, its CRC is wrong or its payload is not exactly one record.
pub(super) fn parse_record(bytes: &[u8]) -> Option<(WalRecord, usize)> {
    let len = u32::from_le_bytes(bytes.get(..4)?.try_into().ok()?) as usize;
    let crc = u32::from_le_bytes(bytes.get(4..8)?.try_into().ok()?);
    let payload = bytes.get(8..8 + len)?;
    if crc32fast::hash(payload) != crc {
        return None;
    }
    let (rec, used): (WalRecord, usize) = decode_bounded(payload).ok()?;
    (used == len).then_some((rec, 8 + len))
}

#[cfg(test)]
mod tests {
    use std::io::Write;

    use super::*;

    fn tmpdir(name: &str) -> PathBuf {
        let p =
            std::env::temp_dir().join(format!("ergodicd-store-wal-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&p);
        fs::create_dir_all(&p).unwrap();
        p
    }

    fn state(index: u64) -> WalRecord {
        WalRecord::State {
            index,
            daemon_ns: 5,
            agent: 1,
            seq: index + 10,
            stamp_ns: 7,
            point: vec![0.25, 0.5 + index as f64],
        }
    }

    #[test]
    fn log_round_trips_and_a_torn_tail_is_cut_off() {
        let dir = SessionDir::at(tmpdir("wal"));
        let mut f = dir.open_wal(0).unwrap();
        let mut buf = Vec::new();
        for i in 0..3 {
            frame(&state(i), &mut buf);
            f.write_all(&buf).unwrap();
        }
        frame(&state(3), &mut buf);
        f.write_all(&buf[..buf.len() - 3]).unwrap(); // a crash mid-write
        drop(f);
        let got = dir.read_wal().unwrap();
        assert_eq!(got, vec![state(0), state(1), state(2)]);
        // The torn bytes are gone: appending now gives a clean log.
        let mut f = dir.open_wal(0).unwrap();
        frame(&state(3), &mut buf);
        f.write_all(&buf).unwrap();
        assert_eq!(dir.read_wal().unwrap().len(), 4);
        fs::remove_dir_all(dir.path()).unwrap();
    }

    #[test]
    fn a_bad_record_before_the_last_file_is_an_error() {
        let dir = SessionDir::at(tmpdir("badwal"));
        let mut buf = Vec::new();
        let mut f = dir.open_wal(0).unwrap();
        frame(&state(0), &mut buf);
        buf[10] ^= 0xff;
        f.write_all(&buf).unwrap();
        let mut g = dir.open_wal(1).unwrap();
        frame(&state(1), &mut buf);
        g.write_all(&buf).unwrap();
        match dir.read_wal() {
            Err(StoreError::BadRecord { path, offset }) => {
                assert!(path.ends_with(format!("wal-{:020}.log", 0)), "{path:?}");
                assert_eq!(offset, 0);
            }
            other => panic!("{other:?}"),
        }
        fs::remove_dir_all(dir.path()).unwrap();
    }

    #[test]
    fn a_log_mixing_version_1_and_version_2_records_reads_in_order() {
        let dir = SessionDir::at(tmpdir("walv1"));
        let mut f = dir.open_wal(0).unwrap();
        let observed = WalRecord::Observed {
            index: 1,
            daemon_ns: 6,
            agent: 2,
            seq: 4,
            stamp_ns: 8,
            observation: Observation::Point(vec![0.25, 9.0]),
            point: vec![0.25, 1.0],
        };
        let mut buf = Vec::new();
        for r in [state(0), observed.clone()] {
            frame(&r, &mut buf);
            f.write_all(&buf).unwrap();
        }
        // The version-1 variant keeps its index 0 on disk.
        frame(&state(0), &mut buf);
        assert_eq!(buf[8..12], [0, 0, 0, 0]);
        assert_eq!(dir.read_wal().unwrap(), vec![state(0), observed]);
        fs::remove_dir_all(dir.path()).unwrap();
    }

    #[test]
    fn prune_keeps_the_files_a_snapshot_does_not_cover() {
        let dir = SessionDir::at(tmpdir("prune"));
        for start in [0, 10, 20] {
            dir.open_wal(start).unwrap();
        }
        dir.prune_wal(15).unwrap();
        let left: Vec<u64> = dir.wal_files().unwrap().into_iter().map(|f| f.0).collect();
        assert_eq!(left, vec![10, 20]);
        fs::remove_dir_all(dir.path()).unwrap();
    }
}
