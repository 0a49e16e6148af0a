//! Zenoh JSON5 files as the daemon, `ergodic router` and every client command read them: the
//! relative file paths in them (credentials, TLS certificates and keys) are resolved against
//! the file's own directory, not the working directory (which under systemd is `/`).

use std::path::Path;

use thiserror::Error;

/// A Zenoh JSON5 file that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ZenohFileError {
    /// The file cannot be read or parsed as a Zenoh configuration.
    #[error("{file:?}: {why}")]
    Read {
        /// The file.
        file: std::path::PathBuf,
        /// Zenoh's message.
        why: String,
    },
    /// A key in it names a file that cannot be used.
    #[error("{key} = {path:?}: {why}")]
    Path {
        /// The dotted key and the file it is in: `transport.link.tls.root_ca_certificate in
        /// /etc/ergodic/z.json5`.
        key: String,
        /// The path, resolved.
        path: std::path::PathBuf,
        /// Why it cannot be used.
        why: String,
    },
}

/// The keys of a Zenoh 1.10 configuration whose values name files (zenoh-config's `UsrPwdConf`,
/// `PubKeyConf` and `TLSConf`).
const PATH_KEYS: [&str; 9] = [
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/public_key_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/known_keys_file",
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_private_key",
    "transport/link/tls/connect_certificate",
];

/// Reads a Zenoh JSON5 configuration, each file path in it made absolute against the file's
/// directory and checked to name a file.
pub fn read_zenoh_file(file: &Path) -> Result<zenoh::Config, ZenohFileError> {
    let read = |why: String| ZenohFileError::Read {
        file: file.to_path_buf(),
        why,
    };
    let mut c = zenoh::Config::from_file(file).map_err(|e| read(e.to_string()))?;
    let bad = |key: String, path: &Path, why: &str| ZenohFileError::Path {
        key,
        path: path.to_path_buf(),
        why: why.to_string(),
    };
    let dir = std::path::absolute(file)
        .map_err(|e| read(e.to_string()))?
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    for key in PATH_KEYS {
        let name = || format!("{} in {}", key.replace('/', "."), file.display());
        let json = c.get_json(key).map_err(|e| read(e.to_string()))?;
        let Ok(serde_json::Value::String(value)) = serde_json::from_str(&json) else {
            continue; // null: not set
        };
        let path = dir.join(&value);
        if !path.is_file() {
            return Err(bad(name(), &path, "no such file"));
        }
        let text = path
            .to_str()
            .ok_or_else(|| bad(name(), &path, "the path is not UTF-8"))?;
        let quoted = serde_json::Value::String(text.to_string()).to_string();
        c.insert_json5(key, &quoted)
            .map_err(|e| bad(name(), &path, &e.to_string()))?;
    }
    Ok(c)
}

/// The mode a configuration names (`"peer"`, `"client"`, `"router"`), if it names one.
pub fn named_mode(c: &zenoh::Config) -> Option<String> {
    let json = c.get_json("mode").ok()?;
    match serde_json::from_str(&json) {
        Ok(serde_json::Value::String(m)) => Some(m),
        _ => None,
    }
}
