//! What a configuration error says, and the checks of a number of seconds that several
//! tables share.

use std::path::PathBuf;
use std::time::Duration;

use thiserror::Error;

/// A configuration that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read {path}: {error}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The TOML does not parse, or has an unknown key or a wrong type.
    #[error("{path}: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message (it names the key and line).
        message: String,
    },
    /// A key has a value that cannot be used.
    #[error("{key} = {value}: {why}")]
    Value {
        /// The key, dotted (`zenoh.listen[0]`).
        key: String,
        /// The value.
        value: String,
        /// What is wrong.
        why: String,
    },
}

/// A [`ConfigError::Value`]: `key` holds `value` (shown as `Debug`), which is wrong because
/// `why`.
pub(super) fn bad(
    key: impl Into<String>,
    value: impl std::fmt::Debug,
    why: impl Into<String>,
) -> ConfigError {
    ConfigError::Value {
        key: key.into(),
        value: format!("{value:?}"),
        why: why.into(),
    }
}

/// The key `key`, a number of seconds in (0, `max`], `default` when absent.
pub(super) fn seconds(
    key: &str,
    v: Option<f64>,
    default: f64,
    max: f64,
) -> Result<Duration, ConfigError> {
    let v = v.unwrap_or(default);
    if v.is_finite() && v > 0.0 && v <= max {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(bad(
            key,
            v,
            format!("must be a number of seconds in (0, {max}]"),
        ))
    }
}
