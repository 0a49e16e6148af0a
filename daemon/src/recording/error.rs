//! Why a recording could not be written or reopened: the file and what went wrong.

use std::path::{Path, PathBuf};

use thiserror::Error;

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

pub(super) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RecordingError + '_ {
    move |error| RecordingError::Io {
        path: path.to_path_buf(),
        error,
    }
}

pub(super) fn corrupt(path: &Path, why: impl Into<String>) -> RecordingError {
    RecordingError::Corrupt {
        path: path.to_path_buf(),
        why: why.into(),
    }
}
