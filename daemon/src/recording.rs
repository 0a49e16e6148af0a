//! A session's recording (`record = true`), written as a series of parts so that it cannot
//! fill the disk: the open part is closed once it would grow past `max_file_bytes` or is
//! `max_file_age_s` old (checked at each record), closed parts are gzipped, and the oldest
//! closed parts beyond `retain_bytes` or `retain_files` are deleted, each deletion counted in
//! `stats.recordings_pruned`. The format and the part names are in
//! `protocol/src/recording.rs`.
//!
//! Only the session's writer thread appends. A rotation writes the new part's header to a
//! temporary file and renames it into place before the record that opens it is written, so
//! after a crash at any instant the last part is whole up to a possibly torn last line, and
//! the series holds every record up to the last one in its last part exactly once. Syncing,
//! compressing and pruning closed parts run on a thread of their own, never the writer's; a
//! compression writes `<part>.jsonl.gz.tmp`, syncs it, renames it and only then removes the
//! plain part, so a crash leaves the plain part, or both (equal), never neither.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use ergodic_protocol::CreateSession;
use ergodic_protocol::recording::{
    PartFiles, RecordCreate, RecordLine, RecordPart, parse_part_name, part_name, series_parts,
};
use thiserror::Error;

use crate::stats::{Clock, Counters};

/// Why a recording could not be written or reopened.
#[derive(Debug, Error)]
pub enum RecordingError {
    /// A file operation failed.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// A file does not hold what a recording part must.
    #[error("{path}: {why}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RecordingError + '_ {
    move |error| RecordingError::Io {
        path: path.to_path_buf(),
        error,
    }
}

fn corrupt(path: &Path, why: impl Into<String>) -> RecordingError {
    RecordingError::Corrupt {
        path: path.to_path_buf(),
        why: why.into(),
    }
}

/// When parts are closed and how many closed parts are kept (`[recording]` in the config).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingSettings {
    /// A part is closed before a record would take it past this many bytes.
    pub max_file_bytes: u64,
    /// A part is closed at the first record after it is this old.
    pub max_file_age: Duration,
    /// The closed parts of one recording may take this many bytes on disk; the oldest
    /// beyond are deleted.
    pub retain_bytes: u64,
    /// At most this many closed parts of one recording are kept; the oldest beyond are
    /// deleted.
    pub retain_files: u64,
    /// Gzip closed parts.
    pub compress: bool,
}

impl Default for RecordingSettings {
    /// 64 MiB or one hour a part, 1 GiB of closed parts per recording: a 6D session at 100 Hz
    /// (786 bytes a step) closes a part every 14 minutes and, gzipped (5.8x on a 2D session,
    /// `measure_recording_sizes` in `tools/tests/cli.rs`), keeps most of its last day in at
    /// most 1 GiB plus the open part, for as long as it runs.
    fn default() -> Self {
        Self {
            max_file_bytes: 64 << 20,
            max_file_age: Duration::from_secs(3600),
            retain_bytes: 1 << 30,
            retain_files: 1000,
            compress: true,
        }
    }
}

/// Where and how sessions are recorded: what a [`Recorder`] needs besides its own files.
#[derive(Clone)]
pub struct Recordings {
    dir: PathBuf,
    settings: RecordingSettings,
    clock: Arc<dyn Clock>,
    counters: Arc<Counters>,
}

impl Recordings {
    /// Recordings in `dir` (`state_dir/recordings`), timestamped by `clock`, deletions
    /// counted in `counters`.
    pub fn new(
        dir: PathBuf,
        settings: RecordingSettings,
        clock: Arc<dyn Clock>,
        counters: Arc<Counters>,
    ) -> Self {
        Self {
            dir,
            settings,
            clock,
            counters,
        }
    }

    /// Starts the recording of a new session: part 0, `<session>-<ms>.jsonl`, holding the
    /// create request (synced, so the recording exists once the create is answered).
    pub fn create(&self, req: &CreateSession) -> Result<Recorder, RecordingError> {
        std::fs::create_dir_all(&self.dir).map_err(io_err(&self.dir))?;
        let now = self.clock.now_ns();
        let base = format!("{}-{}", req.session, now / 1_000_000);
        let path = self.dir.join(part_name(&base, 0, false));
        let mut line = serde_json::to_vec(&RecordLine::Create(RecordCreate {
            daemon_ns: now,
            request: req.clone(),
        }))
        .map_err(|e| corrupt(&path, e.to_string()))?;
        line.push(b'\n');
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(io_err(&path))?;
        file.write_all(&line)
            .and_then(|()| file.sync_all())
            .map_err(io_err(&path))?;
        Ok(Recorder {
            rec: self.clone(),
            dir: self.dir.clone(),
            base,
            session: req.session.clone(),
            file,
            part: 0,
            bytes: line.len() as u64,
            opened_ns: now,
            has_records: false,
            closer: None,
            closed: Vec::new(),
            sweep: false,
            failing: false,
        })
    }

    /// Reopens the recording whose part 0 is `first` after a restart, to continue it: the
    /// leftovers of an interrupted rotation or compression are removed, a torn last line is
    /// cut off, and the index of the last record in the series is returned (`None`: none
    /// yet). Closed parts left uncompressed or beyond the retention are dealt with on the
    /// recorder's own thread.
    pub fn reopen(&self, first: &Path) -> Result<(Recorder, Option<u64>), RecordingError> {
        let dir = first
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let base = first
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(parse_part_name)
            .filter(|p| p.part == 0 && !p.compressed)
            .ok_or_else(|| corrupt(first, "not the name of a recording's first part"))?
            .base;
        remove_leftovers(&dir, &base)?;
        let parts = series_parts(&dir, &base).map_err(io_err(&dir))?;
        let Some((&part, files)) = parts.last_key_value() else {
            return Err(corrupt(first, "no part of this recording is left"));
        };
        let (session, part, file, bytes, opened_ns, has_records, last) = match &files.plain {
            Some(path) => {
                let (file, tail) = open_for_append(path)?;
                let has = tail.last_record.is_some();
                (
                    tail.session,
                    part,
                    file,
                    tail.bytes,
                    tail.opened_ns,
                    has,
                    tail.last,
                )
            }
            // Only a closed part is compressed, so this is a series someone changed by hand:
            // it goes on in a new part.
            None => {
                let path = files.compressed.as_deref().unwrap_or(first);
                let tail = read_tail(path, &read_gz(path)?)?;
                let first_index = tail.last.map_or(0, |l| l + 1);
                let now = self.clock.now_ns();
                let (file, bytes) =
                    write_header(&dir, &base, &tail.session, part + 1, first_index, now)?;
                (tail.session, part + 1, file, bytes, now, false, tail.last)
            }
        };
        let mut r = Recorder {
            rec: self.clone(),
            dir,
            base,
            session,
            file,
            part,
            bytes,
            opened_ns,
            has_records,
            closer: None,
            closed: Vec::new(),
            sweep: true,
            failing: false,
        };
        r.start_closer();
        Ok((r, last))
    }
}

/// A session's open recording. Appended to by one thread (the session's writer).
pub struct Recorder {
    rec: Recordings,
    dir: PathBuf,
    base: String,
    session: String,
    /// The open part.
    file: File,
    part: u64,
    /// Bytes in the open part.
    bytes: u64,
    /// When the open part was opened (its header's `daemon_ns`).
    opened_ns: u64,
    /// The open part holds a record (a part is never closed empty).
    has_records: bool,
    /// The thread closing parts, if one has run.
    closer: Option<JoinHandle<()>>,
    /// Parts closed since the closer last started, to sync before compressing.
    closed: Vec<File>,
    /// Closed parts may need compressing or pruning (after a restart).
    sweep: bool,
    /// The last append failed (logged once per run of failures).
    failing: bool,
}

impl Recorder {
    /// The path of part 0 (kept in the session's `what.bin` to find the series again).
    pub fn first_part(&self) -> PathBuf {
        self.dir.join(part_name(&self.base, 0, false))
    }

    /// The number of the open part.
    pub fn part(&self) -> u64 {
        self.part
    }

    /// Appends record `index`'s line (JSON and a newline), first closing the open part if
    /// the line would take it past `max_file_bytes` or it is `max_file_age_s` old. If the
    /// next part cannot be opened the line goes to the open part (a recording with a record
    /// missing could not be verified) and the error is returned.
    pub fn append(&mut self, index: u64, line: &[u8]) -> Result<(), RecordingError> {
        if !self.closed.is_empty() || self.sweep {
            self.start_closer();
        }
        let s = &self.rec.settings;
        let due = self.has_records
            && (self.bytes + line.len() as u64 > s.max_file_bytes
                || self.rec.clock.now_ns().saturating_sub(self.opened_ns)
                    >= s.max_file_age.as_nanos().min(u64::MAX as u128) as u64);
        let rotated = if due { self.rotate(index) } else { Ok(()) };
        if let Err(error) = self.file.write_all(line) {
            // A torn line would sit before the next one: cut it off.
            let _ = self
                .file
                .set_len(self.bytes)
                .and_then(|()| self.file.seek(SeekFrom::Start(self.bytes)));
            return Err(RecordingError::Io {
                path: self.dir.join(part_name(&self.base, self.part, false)),
                error,
            });
        }
        self.bytes += line.len() as u64;
        self.has_records = true;
        rotated
    }

    /// [`Recorder::append`] for the writer thread: a failure is logged, once per run of
    /// failures, and the daemon goes on (the recording is not what commands wait for).
    pub fn record(&mut self, index: u64, line: &[u8]) {
        match self.append(index, line) {
            Ok(()) => {
                if self.failing {
                    tracing::info!(session = self.session, "the recording is written again");
                }
                self.failing = false;
            }
            Err(e) => {
                if !self.failing {
                    tracing::warn!(session = self.session, "cannot write the recording: {e}");
                }
                self.failing = true;
            }
        }
    }

    /// A handle on the open part, for the snapshotter to sync.
    pub fn sync_handle(&self) -> Option<File> {
        self.file.try_clone().ok()
    }

    /// Waits for the closed parts to be synced, compressed and pruned.
    pub fn settle(&mut self) {
        if let Some(h) = self.closer.take() {
            let _ = h.join();
        }
        if !self.closed.is_empty() || self.sweep {
            self.close_job().run();
        }
    }

    /// Settles and syncs the open part: for a clean stop.
    pub fn finish(mut self) {
        self.settle();
        if let Err(e) = self.file.sync_data() {
            tracing::warn!(session = self.session, "cannot sync the recording: {e}");
        }
    }

    /// Opens part `part + 1` starting at record `first_index` and hands the closed one over.
    fn rotate(&mut self, first_index: u64) -> Result<(), RecordingError> {
        let part = self.part + 1;
        let now = self.rec.clock.now_ns();
        let (file, bytes) =
            write_header(&self.dir, &self.base, &self.session, part, first_index, now)?;
        self.closed.push(std::mem::replace(&mut self.file, file));
        self.part = part;
        self.bytes = bytes;
        self.opened_ns = now;
        self.has_records = false;
        self.start_closer();
        Ok(())
    }

    fn close_job(&mut self) -> Close {
        self.sweep = false;
        Close {
            dir: self.dir.clone(),
            base: self.base.clone(),
            open: self.part,
            settings: self.rec.settings.clone(),
            counters: self.rec.counters.clone(),
            closed: std::mem::take(&mut self.closed),
        }
    }

    /// Starts the closer on what is pending, unless it is still busy (then a later append
    /// starts it again).
    fn start_closer(&mut self) {
        if self.closer.as_ref().is_some_and(|h| !h.is_finished()) {
            return;
        }
        if let Some(h) = self.closer.take() {
            let _ = h.join();
        }
        let job = self.close_job();
        match std::thread::Builder::new()
            .name(format!("rec-{}", self.session))
            .spawn(move || job.run())
        {
            Ok(h) => self.closer = Some(h),
            // The closed parts are dealt with at the next rotation or restart.
            Err(e) => tracing::warn!(
                session = self.session,
                "cannot start the recording's closer: {e}"
            ),
        }
    }
}

/// What the closer does with a recording's closed parts.
struct Close {
    dir: PathBuf,
    base: String,
    /// The open part: every part before it is closed.
    open: u64,
    settings: RecordingSettings,
    counters: Arc<Counters>,
    closed: Vec<File>,
}

impl Close {
    fn run(self) {
        for f in &self.closed {
            let _ = f.sync_data();
        }
        let parts = match series_parts(&self.dir, &self.base) {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!(dir = %self.dir.display(), "cannot list the recording {}: {e}", self.base);
                return;
            }
        };
        let mut closed: Vec<(u64, PartFiles)> =
            parts.into_iter().filter(|(n, _)| *n < self.open).collect();
        if self.settings.compress {
            for (_, files) in &mut closed {
                if let Err(e) = compress(files) {
                    tracing::warn!("cannot compress a recording part: {e}");
                }
            }
        }
        self.prune(&closed);
        if let Ok(d) = File::open(&self.dir) {
            let _ = d.sync_all();
        }
    }

    /// Deletes the oldest closed parts while they are more than the retention allows.
    fn prune(&self, closed: &[(u64, PartFiles)]) {
        let size = |f: &PartFiles| {
            [&f.plain, &f.compressed]
                .into_iter()
                .flatten()
                .filter_map(|p| std::fs::metadata(p).ok())
                .map(|m| m.len())
                .sum::<u64>()
        };
        let mut total: u64 = closed.iter().map(|(_, f)| size(f)).sum();
        let mut count = closed.len() as u64;
        for (n, files) in closed {
            if count <= self.settings.retain_files && total <= self.settings.retain_bytes {
                break;
            }
            let bytes = size(files);
            let mut ok = true;
            for p in [&files.plain, &files.compressed].into_iter().flatten() {
                if let Err(e) = std::fs::remove_file(p) {
                    tracing::warn!(file = %p.display(), "cannot delete a recording part: {e}");
                    ok = false;
                }
            }
            if ok {
                Counters::bump(&self.counters.recordings_pruned);
                tracing::info!(
                    recording = self.base,
                    part = n,
                    bytes,
                    "deleted by the retention"
                );
            }
            total = total.saturating_sub(bytes);
            count -= 1;
        }
    }
}

/// Gzips a closed part: `<part>.jsonl.gz.tmp`, synced, renamed to `.jsonl.gz`, then the plain
/// part removed. A part already in both forms (a crash before the removal) loses its plain
/// form.
fn compress(files: &mut PartFiles) -> Result<(), RecordingError> {
    let Some(plain) = files.plain.clone() else {
        return Ok(());
    };
    let gz = PathBuf::from(format!("{}.gz", plain.display()));
    if files.compressed.is_none() {
        let tmp = PathBuf::from(format!("{}.tmp", gz.display()));
        let mut input = File::open(&plain).map_err(io_err(&plain))?;
        let out = File::create(&tmp).map_err(io_err(&tmp))?;
        let mut enc =
            flate2::write::GzEncoder::new(BufWriter::new(out), flate2::Compression::default());
        std::io::copy(&mut input, &mut enc).map_err(io_err(&tmp))?;
        let out = enc
            .finish()
            .and_then(|w| w.into_inner().map_err(|e| e.into_error()))
            .map_err(io_err(&tmp))?;
        out.sync_all().map_err(io_err(&tmp))?;
        std::fs::rename(&tmp, &gz).map_err(io_err(&gz))?;
        files.compressed = Some(gz);
    }
    std::fs::remove_file(&plain).map_err(io_err(&plain))?;
    files.plain = None;
    Ok(())
}

/// Removes the temporary files of the series `base` in `dir`: a part header never renamed
/// into place (it holds no record) and an interrupted compression (its plain part is kept).
fn remove_leftovers(dir: &Path, base: &str) -> Result<(), RecordingError> {
    for entry in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let entry = entry.map_err(io_err(dir))?;
        let name = entry.file_name();
        let ours = name
            .to_str()
            .and_then(|n| n.strip_suffix(".tmp"))
            .and_then(parse_part_name)
            .is_some_and(|p| p.base == base);
        if ours {
            let path = entry.path();
            std::fs::remove_file(&path).map_err(io_err(&path))?;
            tracing::info!(file = %path.display(), "removed an unfinished recording file");
        }
    }
    Ok(())
}

/// Writes part `part`'s header to a temporary file and renames it into place; the open file
/// and its length.
fn write_header(
    dir: &Path,
    base: &str,
    session: &str,
    part: u64,
    first_index: u64,
    now_ns: u64,
) -> Result<(File, u64), RecordingError> {
    let path = dir.join(part_name(base, part, false));
    let tmp = PathBuf::from(format!("{}.tmp", path.display()));
    let mut line = serde_json::to_vec(&RecordLine::Part(RecordPart {
        session: session.to_string(),
        part,
        first_index,
        daemon_ns: now_ns,
    }))
    .map_err(|e| corrupt(&path, e.to_string()))?;
    line.push(b'\n');
    let mut file = File::create(&tmp).map_err(io_err(&tmp))?;
    file.write_all(&line).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io_err(&path))?;
    Ok((file, line.len() as u64))
}

/// What the last part says about where the series stands.
struct Tail {
    session: String,
    /// When the part was opened.
    opened_ns: u64,
    /// The last record in the series.
    last: Option<u64>,
    /// The last record in this part.
    last_record: Option<u64>,
    /// The part's length without a torn last line.
    bytes: u64,
}

/// Reads a part's text: its first line says where it starts, its last complete record where
/// the series stands.
fn read_tail(path: &Path, text: &[u8]) -> Result<Tail, RecordingError> {
    let end = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let mut lines = text[..end].split(|&b| b == b'\n').filter(|l| !l.is_empty());
    let head = lines
        .next()
        .ok_or_else(|| corrupt(path, "the part has no complete line"))?;
    let (session, opened_ns, before) = match serde_json::from_slice::<RecordLine>(head) {
        Ok(RecordLine::Create(c)) => (c.request.session, c.daemon_ns, None),
        Ok(RecordLine::Part(p)) => (p.session, p.daemon_ns, p.first_index.checked_sub(1)),
        Ok(_) => {
            return Err(corrupt(
                path,
                "the first line is neither a create nor a part header",
            ));
        }
        Err(e) => return Err(corrupt(path, format!("line 1: {e}"))),
    };
    let last_record = text[..end]
        .split(|&b| b == b'\n')
        .rev()
        .filter(|l| !l.is_empty())
        .find_map(|l| serde_json::from_slice::<RecordLine>(l).ok())
        .and_then(|l| l.index());
    Ok(Tail {
        session,
        opened_ns,
        last: last_record.or(before),
        last_record,
        bytes: end as u64,
    })
}

/// Opens the last part for appending, a torn last line cut off.
fn open_for_append(path: &Path) -> Result<(File, Tail), RecordingError> {
    let mut f = OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .map_err(io_err(path))?;
    let mut text = Vec::new();
    f.read_to_end(&mut text).map_err(io_err(path))?;
    let tail = read_tail(path, &text)?;
    if tail.bytes < text.len() as u64 {
        f.set_len(tail.bytes).map_err(io_err(path))?;
        tracing::warn!(file = %path.display(), "cutting off a torn last recording line");
    }
    f.seek(SeekFrom::End(0)).map_err(io_err(path))?;
    Ok((f, tail))
}

fn read_gz(path: &Path) -> Result<Vec<u8>, RecordingError> {
    let f = File::open(path).map_err(io_err(path))?;
    let mut text = Vec::new();
    flate2::read::MultiGzDecoder::new(f)
        .read_to_end(&mut text)
        .map_err(io_err(path))?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use ergodic_protocol::recording::RecordReset;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// A clock the test moves.
    struct TestClock(AtomicU64);

    impl Clock for TestClock {
        fn now_ns(&self) -> u64 {
            self.0.load(Ordering::Relaxed)
        }
    }

    struct Fixture {
        dir: PathBuf,
        clock: Arc<TestClock>,
        counters: Arc<Counters>,
    }

    impl Fixture {
        fn new(name: &str) -> Self {
            let dir =
                std::env::temp_dir().join(format!("ergodicd-rec-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            Self {
                dir,
                clock: Arc::new(TestClock(AtomicU64::new(1_700_000_000_000_000_000))),
                counters: Arc::new(Counters::default()),
            }
        }

        fn recordings(&self, settings: RecordingSettings) -> Recordings {
            Recordings::new(
                self.dir.clone(),
                settings,
                self.clock.clone(),
                self.counters.clone(),
            )
        }

        fn files(&self) -> Vec<String> {
            let mut v: Vec<String> = std::fs::read_dir(&self.dir)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        }

        fn pruned(&self) -> u64 {
            self.counters.recordings_pruned.load(Ordering::Relaxed)
        }

        fn advance(&self, ns: u64) {
            self.clock.0.fetch_add(ns, Ordering::Relaxed);
        }
    }

    impl Drop for Fixture {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }

    fn request() -> CreateSession {
        serde_json::from_str(
            r#"{"session": "s", "orientation": null, "spec": {"domain": {"lower": [0, 0], "upper": [1, 1]},
                "basis": {"k": 4}, "reference": {"kind": "uniform"},
                "controller": {"u_max": 0.5, "dt": 0.1, "x0": [0.5, 0.5]}}}"#,
        )
        .unwrap()
    }

    fn base_of(first: &Path) -> String {
        parse_part_name(first.file_name().unwrap().to_str().unwrap())
            .unwrap()
            .base
    }

    /// A reset line padded to `pad` bytes of JSON (a stand-in for a step of that size).
    fn line(index: u64, pad: usize) -> Vec<u8> {
        let mut v = serde_json::to_vec(&RecordLine::Reset(RecordReset {
            index,
            daemon_ns: index,
        }))
        .unwrap();
        v.resize(pad.max(v.len()), b' ');
        v.push(b'\n');
        v
    }

    fn part_text(files: &PartFiles) -> Vec<u8> {
        let (path, gz) = files.read_from().unwrap();
        if gz {
            read_gz(path).unwrap()
        } else {
            std::fs::read(path).unwrap()
        }
    }

    /// Every record index in the series in part order; each part's first line checked.
    fn read_series(dir: &Path, base: &str) -> Vec<u64> {
        let mut out: Vec<u64> = Vec::new();
        for (n, files) in series_parts(dir, base).unwrap() {
            let text = part_text(&files);
            let mut lines = text.split(|&b| b == b'\n').filter(|l| !l.is_empty());
            match serde_json::from_slice::<RecordLine>(lines.next().unwrap()).unwrap() {
                RecordLine::Create(_) => assert_eq!(n, 0),
                RecordLine::Part(p) => {
                    assert_eq!(p.part, n);
                    assert_eq!(p.session, "s");
                    assert_eq!(p.first_index, out.len() as u64, "part {n}");
                }
                other => panic!("{other:?}"),
            }
            for l in lines {
                let rec: RecordLine = serde_json::from_slice(l).unwrap();
                out.push(rec.index().unwrap());
            }
        }
        out
    }

    fn settings(max_file_bytes: u64) -> RecordingSettings {
        RecordingSettings {
            max_file_bytes,
            max_file_age: Duration::from_secs(3600),
            retain_bytes: u64::MAX,
            retain_files: u64::MAX,
            compress: false,
        }
    }

    #[test]
    fn a_part_is_closed_before_a_record_would_take_it_past_the_size() {
        let f = Fixture::new("size");
        let mut r = f.recordings(settings(1000)).create(&request()).unwrap();
        let base = base_of(&r.first_part());
        for i in 0..30 {
            r.append(i, &line(i, 99)).unwrap();
        }
        let open = part_name(&base, r.part(), false);
        r.finish();
        let files = f.files();
        assert!(files.len() >= 3, "{files:?}");
        for name in &files {
            let len = std::fs::metadata(f.dir.join(name)).unwrap().len();
            assert!(len <= 1000, "{name}: {len} bytes");
            // Closed parts are full: one more record would not have fitted.
            if *name != open {
                assert!(len + 100 > 1000, "{name}: {len} bytes");
            }
        }
        assert_eq!(read_series(&f.dir, &base), (0..30).collect::<Vec<_>>());
        assert_eq!(f.pruned(), 0);
    }

    #[test]
    fn a_part_is_closed_at_the_first_record_after_it_is_max_age_old() {
        let f = Fixture::new("age");
        let mut s = settings(u64::MAX);
        s.max_file_age = Duration::from_secs(60);
        let mut r = f.recordings(s).create(&request()).unwrap();
        let base = base_of(&r.first_part());
        r.append(0, &line(0, 0)).unwrap();
        f.advance(59_999_999_999);
        r.append(1, &line(1, 0)).unwrap();
        assert_eq!(r.part(), 0);
        f.advance(1);
        r.append(2, &line(2, 0)).unwrap();
        assert_eq!(r.part(), 1);
        // An idle part stays open: the record that finds it old closes it.
        f.advance(3_600_000_000_000);
        assert_eq!(r.part(), 1);
        r.append(3, &line(3, 0)).unwrap();
        assert_eq!(r.part(), 2);
        r.finish();
        assert_eq!(read_series(&f.dir, &base), vec![0, 1, 2, 3]);
    }

    #[test]
    fn closed_parts_are_gzipped_and_read_back_byte_for_byte() {
        let f = Fixture::new("gzip");
        let mut s = settings(2000);
        s.compress = true;
        let mut r = f.recordings(s).create(&request()).unwrap();
        let base = base_of(&r.first_part());
        let mut written: Vec<Vec<u8>> = Vec::new();
        for i in 0..40 {
            let l = line(i, 150);
            r.append(i, &l).unwrap();
            written.push(l);
        }
        r.finish();
        let files = f.files();
        let plain = files.iter().filter(|n| n.ends_with(".jsonl")).count();
        let gz = files.iter().filter(|n| n.ends_with(".jsonl.gz")).count();
        assert_eq!(plain, 1, "only the open part is plain: {files:?}");
        assert!(gz >= 2, "{files:?}");
        assert!(files.iter().all(|n| !n.ends_with(".tmp")), "{files:?}");
        // Decompressed, the parts hold exactly the lines written, in order.
        let mut body = Vec::new();
        for (_, files) in series_parts(&f.dir, &base).unwrap() {
            let text = part_text(&files);
            let at = text.iter().position(|&b| b == b'\n').unwrap() + 1;
            body.extend_from_slice(&text[at..]);
        }
        assert_eq!(body, written.concat());
    }

    #[test]
    fn the_oldest_closed_parts_beyond_the_retention_are_deleted_and_counted() {
        let f = Fixture::new("retain");
        let mut s = settings(1000);
        s.retain_files = 2;
        let mut r = f.recordings(s).create(&request()).unwrap();
        let base = base_of(&r.first_part());
        for i in 0..60 {
            r.append(i, &line(i, 99)).unwrap();
        }
        let open = r.part();
        r.finish();
        let parts: Vec<u64> = series_parts(&f.dir, &base).unwrap().into_keys().collect();
        // The open part and the two closed parts before it are left; every other part was
        // deleted, each counted once.
        assert_eq!(parts, vec![open - 2, open - 1, open]);
        assert_eq!(f.pruned(), open - 2);

        // By bytes: closed parts of 900-1000 bytes each, 2500 bytes kept: two of them.
        let g = Fixture::new("retain-bytes");
        let mut s = settings(1000);
        s.retain_bytes = 2500;
        let mut r = g.recordings(s).create(&request()).unwrap();
        for i in 0..60 {
            r.append(i, &line(i, 99)).unwrap();
        }
        let open = r.part();
        r.finish();
        assert_eq!(g.files().len(), 3, "{:?}", g.files());
        assert_eq!(g.pruned(), open - 2);
    }

    /// Puts the files as a crash at each point of a rotation would leave them, then reopens
    /// the series as a restore does and appends from the record after the last one found.
    #[test]
    fn a_crash_between_parts_loses_and_duplicates_no_record() {
        // 1: the new part's header written but not yet renamed into place.
        // 2: the new part in place, the record that opened it not yet written.
        // 3: the closed part compressed, its plain form not yet removed.
        // 4: a compression interrupted (its .gz.tmp half written).
        for crash in 1..=4 {
            let f = Fixture::new(&format!("crash{crash}"));
            let mut s = settings(1000);
            s.compress = true;
            let recs = f.recordings(s);
            let mut r = recs.create(&request()).unwrap();
            let first = r.first_part();
            let base = base_of(&first);
            let mut next = 0;
            while r.part() < 2 {
                r.append(next, &line(next, 99)).unwrap();
                next += 1;
            }
            r.settle();
            drop(r);
            // Records 0..next are in the series, the last of them alone in part 2.
            let open = f.dir.join(part_name(&base, 2, false));
            let closed = f.dir.join(part_name(&base, 1, false));
            let closed_gz = f.dir.join(part_name(&base, 1, true));
            let text = std::fs::read(&open).unwrap();
            let head = text.iter().position(|&b| b == b'\n').unwrap() + 1;
            let mut expect_last = next - 1;
            match crash {
                1 => {
                    std::fs::write(format!("{}.tmp", open.display()), &text[..head]).unwrap();
                    std::fs::remove_file(&open).unwrap();
                    std::fs::write(&closed, read_gz(&closed_gz).unwrap()).unwrap();
                    std::fs::remove_file(&closed_gz).unwrap();
                    expect_last -= 1;
                }
                2 => {
                    std::fs::write(&open, &text[..head]).unwrap();
                    expect_last -= 1;
                }
                3 => std::fs::write(&closed, read_gz(&closed_gz).unwrap()).unwrap(),
                _ => {
                    std::fs::write(&closed, read_gz(&closed_gz).unwrap()).unwrap();
                    let gz = std::fs::read(&closed_gz).unwrap();
                    std::fs::remove_file(&closed_gz).unwrap();
                    let tmp = format!("{}.tmp", closed_gz.display());
                    std::fs::write(&tmp, &gz[..gz.len() / 2]).unwrap();
                }
            }
            let (mut r, last) = recs.reopen(&first).unwrap();
            assert_eq!(last, Some(expect_last), "crash {crash}");
            // A restore appends the logged records from the first one not recorded.
            for j in expect_last + 1..next + 25 {
                r.append(j, &line(j, 99)).unwrap();
            }
            r.finish();
            assert_eq!(
                read_series(&f.dir, &base),
                (0..next + 25).collect::<Vec<_>>(),
                "crash {crash}"
            );
            let files = f.files();
            assert!(
                files.iter().all(|n| !n.ends_with(".tmp")),
                "crash {crash}: {files:?}"
            );
            assert_eq!(
                files.iter().filter(|n| n.ends_with(".jsonl")).count(),
                1,
                "crash {crash}: {files:?}"
            );
        }
    }

    #[test]
    fn a_reopened_series_ends_where_its_last_complete_record_is() {
        let f = Fixture::new("reopen");
        let recs = f.recordings(settings(1000));
        let r = recs.create(&request()).unwrap();
        let first = r.first_part();
        let base = base_of(&first);
        drop(r);
        // Nothing recorded yet.
        let (mut r, last) = recs.reopen(&first).unwrap();
        assert_eq!(last, None);
        for i in 0..12 {
            r.append(i, &line(i, 99)).unwrap();
        }
        let open = f.dir.join(part_name(&base, r.part(), false));
        assert!(r.part() >= 1);
        r.finish();
        // A torn last line is cut off.
        let mut file = OpenOptions::new().append(true).open(&open).unwrap();
        file.write_all(br#"{"reset":{"index":12,"daem"#).unwrap();
        let (_, last) = recs.reopen(&first).unwrap();
        assert_eq!(last, Some(11));
        assert!(
            !std::fs::read_to_string(&open)
                .unwrap()
                .contains("\"index\":12")
        );
        // A name that is not a first part is refused, naming the file.
        let e = recs.reopen(&open).err().unwrap().to_string();
        assert!(e.contains("first part") && e.contains(&base), "{e}");
    }
}
