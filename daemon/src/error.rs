//! Why the daemon could not start or stop cleanly (a session that cannot be restored is not
//! one of these: `service.rs` logs it and leaves its files on disk).

use std::path::PathBuf;

use thiserror::Error;

use crate::config::ConfigError;

/// Why the daemon could not start or stop cleanly.
#[derive(Debug, Error)]
pub enum DaemonError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Zenoh failed (opening the session, a declaration, closing).
    #[error("zenoh: {0}")]
    Zenoh(zenoh::Error),
    /// The state directory cannot be created or read.
    #[error("state directory: {}: {error}", path.display())]
    StateDir {
        /// The directory.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// A session's thread could not be started.
    #[error("cannot start a session thread: {0}")]
    Thread(std::io::Error),
    /// The task restoring a session panicked or was cancelled.
    #[error("restoring a session: {0}")]
    RestoreTask(tokio::task::JoinError),
    /// Another daemon on the network already runs under this node name.
    #[error(
        "node name {node:?} is taken: another ergodicd on this network (prefix {prefix:?}) runs under it (held for 15 s); give this one its own `node = \"...\"` in ergodicd.toml"
    )]
    NodeTaken {
        /// The name.
        node: String,
        /// The key prefix both use.
        prefix: String,
    },
    /// The Rerun target cannot be opened (or this build has no Rerun).
    #[error(transparent)]
    Viz(#[from] ergodic_viz::VizError),
}
