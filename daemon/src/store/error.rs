//! Why a session's files could not be written or read: each names the file, and what is
//! wrong with it (a log record's byte offset, the snapshot's layout).

use std::io;
use std::path::{Path, PathBuf};

use thiserror::Error;

use super::snapshot::SnapshotError;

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
    /// `create.json` cannot be written or read as a create request.
    #[error("{path}: {error}")]
    Json {
        /// The file (the directory being created, when writing).
        path: PathBuf,
        /// The JSON error.
        error: serde_json::Error,
    },
    /// `what.bin` or a snapshot cannot be encoded.
    #[error("{path}: {error}")]
    Encode {
        /// The file (the directory being created, for `what.bin`).
        path: PathBuf,
        /// The bincode error.
        error: bincode::error::EncodeError,
    },
    /// `what.bin` does not decode.
    #[error("{path}: {error}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The bincode error (`LimitExceeded` for a length the file cannot hold).
        error: bincode::error::DecodeError,
    },
    /// `snapshot.bin` is not a snapshot of either layout.
    #[error("{path}: {error}")]
    Snapshot {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        error: SnapshotError,
    },
    /// A log record before the end of the log is damaged (a torn last record is cut off
    /// instead).
    #[error("{path}: bad record at byte {offset}")]
    BadRecord {
        /// The log file.
        path: PathBuf,
        /// Where the record starts in it.
        offset: usize,
    },
}

/// Wraps an I/O error on `path`.
pub(super) fn io_err(path: &Path) -> impl FnOnce(io::Error) -> StoreError + '_ {
    move |error| StoreError::Io {
        path: path.to_path_buf(),
        error,
    }
}
