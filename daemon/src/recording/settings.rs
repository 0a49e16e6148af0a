//! When a recording's parts are closed and how many closed parts are kept.

use std::time::Duration;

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
    /// `measure_recording_sizes` in `tools/tests/replay.rs`), keeps most of its last day in at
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
