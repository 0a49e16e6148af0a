//! A session's files under `<state_dir>/sessions/<id>/`:
//!
//! - `create.json`: the create request, as received;
//! - `what.bin`: W-hat's TT cores and the preprocessing time (restores skip the cross);
//! - `snapshot.bin`: the controller state after `next_index` records (atomic: temp, fsync,
//!   rename, fsync of the directory). Since protocol version 2 it starts with
//!   [`SNAPSHOT_MAGIC`] and keeps each agent's last observation; a file without the magic is
//!   the version-1 layout and still restores;
//! - `wal-<first index>.log`: the write-ahead log, one framed record per accepted state or
//!   reset: `u32 length | u32 crc32 | bincode payload`, little-endian. A torn last record
//!   (a crash mid-write) is cut off on restore; a bad record anywhere else is an error.
//!   Version-1 logs hold [`WalRecord::State`] records (the point only); this daemon writes
//!   [`WalRecord::Observed`] (the observation as received as well) and reads both.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

use ergodic_engine::control::TtState;
use ergodic_engine::tt::{Core, TensorTrain};
use ergodic_protocol::{Command, CreateSession, Observation};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A persistence failure.
#[derive(Debug, Error)]
pub enum StoreError {
    /// A file operation failed.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        error: io::Error,
    },
    /// A file's content is not what this daemon writes.
    #[error("{path}: {why}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> StoreError + '_ {
    move |error| StoreError::Io {
        path: path.to_path_buf(),
        error,
    }
}

fn corrupt(path: &Path, why: impl std::fmt::Display) -> StoreError {
    StoreError::Corrupt {
        path: path.to_path_buf(),
        why: why.to_string(),
    }
}

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
}

/// Decodes a `T` from the start of `bytes` as [`bincode_config`] wrote it, with what bincode
/// may allocate bounded by the input: it allocates a string's bytes before reading them, so a
/// corrupt length would otherwise abort the daemon (a 2^62-byte allocation) or take gigabytes.
/// A valid input claims exactly its own size; the limit is the first of 1, 16, 256 MiB, 4 and
/// 64 GiB that holds it (so at most max(1 MiB, 16 x the input)), and an input over 64 GiB is
/// refused.
fn decode_bounded<T: serde::de::DeserializeOwned>(
    bytes: &[u8],
) -> Result<(T, usize), bincode::error::DecodeError> {
    fn limited<T: serde::de::DeserializeOwned, const LIMIT: usize>(
        bytes: &[u8],
    ) -> Result<(T, usize), bincode::error::DecodeError> {
        let config = bincode::config::standard()
            .with_little_endian()
            .with_fixed_int_encoding()
            .with_limit::<LIMIT>();
        bincode::serde::decode_from_slice(bytes, config)
    }
    const MIB: usize = 1 << 20;
    match bytes.len() {
        n if n <= MIB => limited::<T, MIB>(bytes),
        n if n <= 16 * MIB => limited::<T, { 16 * MIB }>(bytes),
        n if n <= 256 * MIB => limited::<T, { 256 * MIB }>(bytes),
        n if n <= 4096 * MIB => limited::<T, { 4096 * MIB }>(bytes),
        n if n <= 65536 * MIB => limited::<T, { 65536 * MIB }>(bytes),
        _ => Err(bincode::error::DecodeError::LimitExceeded),
    }
}

/// A tensor train as stored.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainData {
    cores: Vec<(u32, u32, u32, Vec<f64>)>,
}

impl TrainData {
    /// The cores of `tt`.
    pub fn of(tt: &TensorTrain) -> Self {
        Self {
            cores: tt
                .cores()
                .iter()
                .map(|c| {
                    (
                        c.r0() as u32,
                        c.n() as u32,
                        c.r1() as u32,
                        c.data().to_vec(),
                    )
                })
                .collect(),
        }
    }

    /// The train back (checked).
    pub fn train(self) -> Result<TensorTrain, String> {
        let cores = self
            .cores
            .into_iter()
            .map(|(a, n, b, data)| Core::from_data(a as usize, n as usize, b as usize, data))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| e.to_string())?;
        TensorTrain::from_cores(cores).map_err(|e| e.to_string())
    }
}

/// `what.bin`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WhatFile {
    /// W-hat.
    pub what: TrainData,
    /// Preprocessing wall time, microseconds.
    pub preprocess_us: u64,
    /// The recording file, if the session is recorded.
    pub recording: Option<PathBuf>,
}

/// The first bytes of a version-2 `snapshot.bin`. A version-1 file starts with its
/// `next_index` as a little-endian u64, which would have to be about 1.2e17 to match.
pub const SNAPSHOT_MAGIC: [u8; 8] = *b"ergsnap2";

/// What a session remembers of an agent (a snapshot keeps it): the session model's own type.
pub use ergodic_session::AgentLast;

/// `snapshot.bin`, version 2 (after [`SNAPSHOT_MAGIC`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SnapshotFile {
    /// Records applied before this snapshot.
    pub next_index: u64,
    /// Y(t) as stored.
    pub y: TrainData,
    /// Controller steps.
    pub steps: u64,
    /// Storage order of `y`.
    pub reversed: bool,
    /// Whether `y` is left-orthogonal.
    pub canonical: bool,
    /// What each agent was last answered.
    pub agents: Vec<AgentLast>,
}

/// `snapshot.bin` as version 1 wrote it (no magic; agents without observations).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SnapshotFileV1 {
    /// Records applied before this snapshot.
    pub next_index: u64,
    /// Y(t) as stored.
    pub y: TrainData,
    /// Controller steps.
    pub steps: u64,
    /// Storage order of `y`.
    pub reversed: bool,
    /// Whether `y` is left-orthogonal.
    pub canonical: bool,
    /// Each agent's last command (for answering a repeated state).
    pub agents: Vec<(u32, Command)>,
}

impl From<SnapshotFileV1> for SnapshotFile {
    fn from(v1: SnapshotFileV1) -> Self {
        Self {
            next_index: v1.next_index,
            y: v1.y,
            steps: v1.steps,
            reversed: v1.reversed,
            canonical: v1.canonical,
            agents: v1
                .agents
                .into_iter()
                .map(|(agent, command)| AgentLast {
                    agent,
                    command,
                    observation: None,
                })
                .collect(),
        }
    }
}

impl SnapshotFile {
    /// The file's bytes: the magic, then the bincode payload.
    pub fn to_bytes(&self) -> Result<Vec<u8>, bincode::error::EncodeError> {
        let mut out = SNAPSHOT_MAGIC.to_vec();
        bincode::serde::encode_into_std_write(self, &mut out, bincode_config())?;
        Ok(out)
    }

    /// Reads either layout; the error says what is wrong.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        fn whole<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
            let (v, used): (T, usize) = decode_bounded(bytes).map_err(|e| e.to_string())?;
            if used != bytes.len() {
                return Err(format!("{} trailing bytes", bytes.len() - used));
            }
            Ok(v)
        }
        match bytes.strip_prefix(&SNAPSHOT_MAGIC) {
            Some(rest) => whole::<SnapshotFile>(rest),
            None => whole::<SnapshotFileV1>(bytes)
                .map(Self::from)
                .map_err(|e| format!("{e} (read as a version-1 snapshot: no magic)")),
        }
    }

    /// The controller state.
    pub fn tt_state(&self) -> Result<TtState, String> {
        Ok(TtState {
            y: self.y.clone().train()?,
            steps: self.steps,
            reversed: self.reversed,
            canonical: self.canonical,
        })
    }
}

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
}

impl WalRecord {
    /// The record's index.
    pub fn index(&self) -> u64 {
        match self {
            Self::State { index, .. }
            | Self::Reset { index, .. }
            | Self::Observed { index, .. } => *index,
        }
    }
}

/// Encodes a framed record into `out` (cleared first).
pub fn frame(record: &WalRecord, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&[0; 8]);
    // Writing into a Vec cannot fail, and the record has no map or unsized field.
    let _ = bincode::serde::encode_into_std_write(record, out, bincode_config());
    let len = (out.len() - 8) as u32;
    let crc = crc32fast::hash(&out[8..]);
    out[..4].copy_from_slice(&len.to_le_bytes());
    out[4..8].copy_from_slice(&crc.to_le_bytes());
}

/// Writes `bytes` to `path` atomically: temp file, fsync, rename, fsync of the directory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let tmp = path.with_extension("tmp");
    {
        let mut f = File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(bytes).map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
    }
    fs::rename(&tmp, path).map_err(io_err(path))?;
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}

/// The directory of one session.
#[derive(Debug, Clone)]
pub struct SessionDir {
    path: PathBuf,
}

/// Where sessions live under the state directory.
pub fn sessions_dir(state_dir: &Path) -> PathBuf {
    state_dir.join("sessions")
}

impl SessionDir {
    /// The directory of session `id`.
    pub fn new(state_dir: &Path, id: &str) -> Self {
        Self {
            path: sessions_dir(state_dir).join(id),
        }
    }

    /// An existing directory.
    pub fn at(path: PathBuf) -> Self {
        Self { path }
    }

    /// The path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes a new session's files into a temp directory and renames it into place, so a
    /// crash leaves either the whole session or none of it.
    pub fn create(&self, req: &CreateSession, what: &WhatFile) -> Result<(), StoreError> {
        let parent = self.path.parent().unwrap_or(Path::new("."));
        fs::create_dir_all(parent).map_err(io_err(parent))?;
        let name = self
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = parent.join(format!(".{name}.creating"));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
        }
        fs::create_dir(&tmp).map_err(io_err(&tmp))?;
        let json = serde_json::to_vec(req).map_err(|e| corrupt(&tmp, e))?;
        write_atomic(&tmp.join("create.json"), &json)?;
        let bin =
            bincode::serde::encode_to_vec(what, bincode_config()).map_err(|e| corrupt(&tmp, e))?;
        write_atomic(&tmp.join("what.bin"), &bin)?;
        fs::rename(&tmp, &self.path).map_err(io_err(&self.path))?;
        sync_dir(parent)
    }

    /// Reads the create request and W-hat.
    pub fn load(&self) -> Result<(CreateSession, WhatFile), StoreError> {
        let p = self.path.join("create.json");
        let text = fs::read(&p).map_err(io_err(&p))?;
        let req: CreateSession = serde_json::from_slice(&text).map_err(|e| corrupt(&p, e))?;
        let p = self.path.join("what.bin");
        let bytes = fs::read(&p).map_err(io_err(&p))?;
        let (what, _): (WhatFile, usize) = decode_bounded(&bytes).map_err(|e| corrupt(&p, e))?;
        Ok((req, what))
    }

    /// Writes a snapshot atomically.
    pub fn write_snapshot(&self, snap: &SnapshotFile) -> Result<(), StoreError> {
        let p = self.path.join("snapshot.bin");
        let bytes = snap.to_bytes().map_err(|e| corrupt(&p, e))?;
        write_atomic(&p, &bytes)
    }

    /// The last snapshot, if one was written.
    pub fn read_snapshot(&self) -> Result<Option<SnapshotFile>, StoreError> {
        let p = self.path.join("snapshot.bin");
        match fs::read(&p) {
            Ok(bytes) => SnapshotFile::from_bytes(&bytes)
                .map(Some)
                .map_err(|e| corrupt(&p, e)),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io_err(&p)(e)),
        }
    }

    fn wal_files(&self) -> Result<Vec<(u64, PathBuf)>, StoreError> {
        let mut files = Vec::new();
        for entry in fs::read_dir(&self.path).map_err(io_err(&self.path))? {
            let entry = entry.map_err(io_err(&self.path))?;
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
                    None => return Err(corrupt(path, format!("bad record at byte {at}"))),
                }
            }
        }
        Ok(out)
    }

    /// Opens the log file that starts at record `start` for appending.
    pub fn open_wal(&self, start: u64) -> Result<File, StoreError> {
        let f = self.open_wal_unsynced(start)?;
        sync_dir(&self.path)?;
        Ok(f)
    }

    /// [`SessionDir::open_wal`] without the directory's fsync, for a caller that must not
    /// wait on the disk: the file's entry is durable after the next fsync of the directory
    /// (a snapshot's), and survives a kill of the daemon before it, not a power cut (with
    /// `durability = "power"` the writer uses [`SessionDir::open_wal`]).
    pub fn open_wal_unsynced(&self, start: u64) -> Result<File, StoreError> {
        let p = self.path.join(format!("wal-{start:020}.log"));
        OpenOptions::new()
            .create(true)
            .append(true)
            .open(&p)
            .map_err(io_err(&p))
    }

    /// Removes the log file that starts at record `start` (an empty one a failed snapshot
    /// left: a later file would make the torn tail of the one before it an error on restore).
    pub fn remove_wal(&self, start: u64) -> Result<(), StoreError> {
        let p = self.path.join(format!("wal-{start:020}.log"));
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

    /// Deletes the session's files.
    pub fn remove(&self) -> Result<(), StoreError> {
        fs::remove_dir_all(&self.path).map_err(io_err(&self.path))
    }
}

fn parse_record(bytes: &[u8]) -> Option<(WalRecord, usize)> {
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
    use super::*;

    fn tmpdir(name: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("ergodicd-store-{name}-{}", std::process::id()));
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
        assert!(matches!(dir.read_wal(), Err(StoreError::Corrupt { .. })));
        fs::remove_dir_all(dir.path()).unwrap();
    }

    fn command(seq: u64) -> Command {
        Command {
            session: "s".into(),
            agent: 3,
            seq,
            stamp_ns: 9,
            velocity: vec![0.5, -0.25],
            next: vec![0.125, 1.0],
            pose: None,
            metric: 0.75,
            compute_us: 11,
        }
    }

    #[test]
    fn a_version_1_snapshot_still_reads_and_version_2_keeps_observations() {
        let dir = SessionDir::at(tmpdir("snapv1"));
        let y = TrainData::of(&TensorTrain::zeros(&[2, 3]).unwrap());
        // The bytes version 1 wrote: its struct, no magic.
        let v1 = SnapshotFileV1 {
            next_index: 42,
            y: y.clone(),
            steps: 40,
            reversed: true,
            canonical: false,
            agents: vec![(3, command(41))],
        };
        let bytes = bincode::serde::encode_to_vec(&v1, bincode_config()).unwrap();
        assert_ne!(bytes[..8], SNAPSHOT_MAGIC);
        fs::write(dir.path().join("snapshot.bin"), &bytes).unwrap();
        let got = dir.read_snapshot().unwrap().unwrap();
        assert_eq!((got.next_index, got.steps, got.reversed), (42, 40, true));
        assert_eq!(
            got.agents,
            vec![AgentLast {
                agent: 3,
                command: command(41),
                observation: None
            }]
        );
        // Version 2 round-trips its observations and starts with the magic.
        let mut v2 = got.clone();
        v2.agents[0].observation = Some(Observation::Point(vec![-0.0, 0.5]));
        dir.write_snapshot(&v2).unwrap();
        let written = fs::read(dir.path().join("snapshot.bin")).unwrap();
        assert_eq!(written[..8], SNAPSHOT_MAGIC);
        let back = dir.read_snapshot().unwrap().unwrap();
        assert_eq!(back.agents, v2.agents);
        // A damaged version-2 payload is an error naming the file, not a version-1 read.
        fs::write(
            dir.path().join("snapshot.bin"),
            &written[..written.len() - 1],
        )
        .unwrap();
        assert!(matches!(
            dir.read_snapshot(),
            Err(StoreError::Corrupt { .. })
        ));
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

/// Property tests and regression tests of the readers above on arbitrary bytes (issue 18,
/// item 11; `fuzz/` fuzzes the same readers with cargo-fuzz).
#[cfg(test)]
#[path = "store_fuzz.rs"]
mod fuzz_tests;
