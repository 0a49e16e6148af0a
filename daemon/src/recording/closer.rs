//! The closer: on a thread of its own, never the writer's, it syncs a recording's closed
//! parts, gzips them (`<part>.jsonl.gz.tmp`, synced, renamed, then the plain part removed) and
//! deletes the oldest beyond the retention, counting each deletion.

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::Arc;

use ergodic_protocol::recording::{PartFiles, series_parts};

use super::error::{RecordingError, io_err};
use super::settings::RecordingSettings;
use crate::stats::Counters;

/// What the closer does with a recording's closed parts.
pub(super) struct Close {
    pub(super) dir: PathBuf,
    pub(super) base: String,
    /// The open part: every part before it is closed.
    pub(super) open: u64,
    pub(super) settings: RecordingSettings,
    pub(super) counters: Arc<Counters>,
    pub(super) closed: Vec<File>,
}

impl Close {
    pub(super) fn run(self) {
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
