//! Key expressions, all under one configurable prefix.
//!
//! - `<prefix>/<session>/state`: robot -> daemon, states (publish).
//! - `<prefix>/<session>/command`: daemon -> robot, commands (publish).
//! - `<prefix>/<session>/step`: queryable, a state in, its command out.
//! - `<prefix>/admin/<op>`: queryables, op one of [`AdminOp`].
//! - `<prefix>/daemon/alive`: the daemon's liveliness token.

use thiserror::Error;

/// A key prefix or a session id that cannot be used.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum KeyError {
    /// The prefix is empty, has empty chunks, a wildcard or a special character.
    #[error("key prefix {0:?}: need non-empty `/`-separated chunks of [A-Za-z0-9_.-]")]
    BadPrefix(String),
    /// The session id is not 1-64 of `[A-Za-z0-9_-]`, or is reserved.
    #[error("session id {0:?}: need 1-64 of [A-Za-z0-9_-], and not \"admin\" or \"daemon\"")]
    BadSession(String),
}

/// The admin operations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdminOp {
    /// Create a session.
    Create,
    /// Describe a session.
    Info,
    /// List sessions.
    List,
    /// Reset a session.
    Reset,
    /// Snapshot a session now.
    Snapshot,
    /// Delete a session.
    Delete,
    /// The daemon's counters.
    Stats,
    /// Replace a session's reference.
    UpdateReference,
    /// Report a look that saw nothing.
    ObserveAbsence,
}

impl AdminOp {
    /// Every op.
    pub const ALL: [AdminOp; 9] = [
        Self::Create,
        Self::Info,
        Self::List,
        Self::Reset,
        Self::Snapshot,
        Self::Delete,
        Self::Stats,
        Self::UpdateReference,
        Self::ObserveAbsence,
    ];

    /// The op's last key chunk.
    pub fn name(self) -> &'static str {
        match self {
            Self::Create => "create",
            Self::Info => "info",
            Self::List => "list",
            Self::Reset => "reset",
            Self::Snapshot => "snapshot",
            Self::Delete => "delete",
            Self::Stats => "stats",
            Self::UpdateReference => "update_reference",
            Self::ObserveAbsence => "observe_absence",
        }
    }
}

/// Checks a session id.
pub fn check_session(id: &str) -> Result<(), KeyError> {
    let ok = (1..=64).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        && id != "admin"
        && id != "daemon";
    if ok {
        Ok(())
    } else {
        Err(KeyError::BadSession(id.to_string()))
    }
}

/// The keys of one deployment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    /// Keys under `prefix` (for example `ergodic` or `lab/arm1/ergodic`).
    pub fn new(prefix: &str) -> Result<Self, KeyError> {
        let ok = !prefix.is_empty()
            && prefix.split('/').all(|c| {
                !c.is_empty()
                    && c.bytes()
                        .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b))
            });
        if ok {
            Ok(Self {
                prefix: prefix.to_string(),
            })
        } else {
            Err(KeyError::BadPrefix(prefix.to_string()))
        }
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// `<prefix>/<session>/state`.
    pub fn state(&self, session: &str) -> String {
        format!("{}/{session}/state", self.prefix)
    }

    /// `<prefix>/<session>/command`.
    pub fn command(&self, session: &str) -> String {
        format!("{}/{session}/command", self.prefix)
    }

    /// `<prefix>/<session>/step`.
    pub fn step(&self, session: &str) -> String {
        format!("{}/{session}/step", self.prefix)
    }

    /// `<prefix>/*/state`, for the daemon's one subscriber.
    pub fn all_states(&self) -> String {
        format!("{}/*/state", self.prefix)
    }

    /// `<prefix>/*/step`, for the daemon's one step queryable.
    pub fn all_steps(&self) -> String {
        format!("{}/*/step", self.prefix)
    }

    /// `<prefix>/admin/<op>`.
    pub fn admin(&self, op: AdminOp) -> String {
        format!("{}/admin/{}", self.prefix, op.name())
    }

    /// `<prefix>/admin/**`, for the daemon's one admin queryable (an unknown op gets an error
    /// reply rather than silence).
    pub fn all_admin(&self) -> String {
        format!("{}/admin/**", self.prefix)
    }

    /// The op of a `<prefix>/admin/<op>` key, if it names one.
    pub fn admin_op_of(&self, key: &str) -> Option<AdminOp> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix("/admin/")?;
        AdminOp::ALL.into_iter().find(|op| op.name() == rest)
    }

    /// `<prefix>/daemon/alive`, the liveliness token.
    pub fn liveliness(&self) -> String {
        format!("{}/daemon/alive", self.prefix)
    }

    /// The session id of a `<prefix>/<session>/<leaf>` key, if it is one.
    pub fn session_of<'a>(&self, key: &'a str, leaf: &str) -> Option<&'a str> {
        let session = self.chunk_of(key, leaf)?;
        check_session(session).ok().map(|_| session)
    }

    /// The one chunk between the prefix and `leaf` in `<prefix>/<chunk>/<leaf>`, whether or
    /// not it is a valid session id (a refusal is published beside the key it came on).
    pub fn chunk_of<'a>(&self, key: &'a str, leaf: &str) -> Option<&'a str> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix('/')?;
        let chunk = rest.strip_suffix(leaf)?.strip_suffix('/')?;
        (!chunk.is_empty() && !chunk.contains('/')).then_some(chunk)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn admin_ops_and_chunks_are_read_off_keys() {
        let k = Keys::new("robots/lab").unwrap();
        assert_eq!(k.all_admin(), "robots/lab/admin/**");
        for op in AdminOp::ALL {
            assert_eq!(k.admin_op_of(&k.admin(op)), Some(op));
        }
        assert_eq!(k.admin_op_of("robots/lab/admin/frobnicate"), None);
        assert_eq!(k.admin_op_of("robots/lab/admin/create/x"), None);
        assert_eq!(k.admin_op_of("other/admin/create"), None);
        // A chunk is read whether or not it is a session id; a session id must be one.
        assert_eq!(
            k.chunk_of("robots/lab/not.an.id/state", "state"),
            Some("not.an.id")
        );
        assert_eq!(k.session_of("robots/lab/not.an.id/state", "state"), None);
        assert_eq!(k.session_of("robots/lab/arm1/state", "state"), Some("arm1"));
        assert_eq!(k.chunk_of("robots/lab/a/b/state", "state"), None);
        assert_eq!(k.chunk_of("robots/lab//state", "state"), None);
    }
}
