//! A session's recording: created with its first part, reopened after a restart, appended to
//! by the session's writer thread, and rotated into a new part when the open one is full or
//! old (the closed part is handed to the closer, `closer.rs`).

use std::fs::{File, OpenOptions};
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;

use ergodic_protocol::CreateSession;
use ergodic_protocol::recording::{
    RecordCreate, RecordLine, parse_part_name, part_name, series_parts,
};

use super::closer::Close;
use super::error::{RecordingError, corrupt, io_err};
use super::parts::{open_for_append, read_gz, read_tail, remove_leftovers, write_header};
use super::settings::RecordingSettings;
use crate::stats::{Clock, Counters};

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
        let line = ergodic_session::record::to_bytes(&RecordLine::Create(RecordCreate {
            daemon_ns: now,
            request: req.clone(),
        }))
        .map_err(|e| corrupt(&path, e.to_string()))?;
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
    ///
    /// Only `first`'s file name is used: the series is looked for in this daemon's
    /// recordings directory, so a state directory moved or restored elsewhere as a whole
    /// (`what.bin` keeps the path the recording had when it was made) restores.
    pub fn reopen(&self, first: &Path) -> Result<(Recorder, Option<u64>), RecordingError> {
        let dir = self.dir.clone();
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
