//! Key expressions, all under one configurable prefix.
//!
//! - `<prefix>/<session>/state`: robot -> daemon, states (publish).
//! - `<prefix>/<session>/command`: daemon -> robot, commands (publish).
//! - `<prefix>/<session>/step`: queryable, a state in, its command out.
//! - `<prefix>/admin/<op>`: queryables, op one of [`AdminOp`].
//! - `<prefix>/daemon/alive`: the daemon's liveliness token.
//! - `<prefix>/nodes/<node>/<zid>`: each daemon's name on the network (liveliness).
//! - `<prefix>/sessions/<session>/<node>`: who owns a session (liveliness).
//! - `<prefix>/node/<node>/admin/<op>`: the admin queryables of one daemon.
//! - `<prefix>/node/<owner>/standby/<standby>/<mode>/<zid>`: a daemon following `owner`'s
//!   sessions (liveliness; `mode` is `sync` or `async`, `zid` its Zenoh id).
//! - `<prefix>/node/<standby>/replica`: queryable, the owner's log records in, the standby's
//!   acknowledgement out (daemon to daemon; the payload is the daemon's own, not protocol).

use thiserror::Error;

/// A key prefix or a session id that cannot be used.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum KeyError {
    /// The prefix is empty, has empty chunks, a wildcard or a special character.
    #[error("key prefix {0:?}: need non-empty `/`-separated chunks of [A-Za-z0-9_.-]")]
    BadPrefix(String),
    /// The session id is not 1-64 of `[A-Za-z0-9_-]`, or is reserved.
    #[error(
        "session id {}: need 1-64 of [A-Za-z0-9_-], and none of \"admin\", \"daemon\", \"node\", \"nodes\", \"sessions\"",
        shown(.0)
    )]
    BadSession(String),
    /// The node name is not 1-64 of `[A-Za-z0-9_-]`.
    #[error("node name {}: need 1-64 of [A-Za-z0-9_-]", shown(.0))]
    BadNode(String),
}

/// An id as an error message quotes it: whole when it could be one (64 bytes or fewer), else
/// its first 64 characters and its length, so that a huge id gets a short refusal.
pub fn shown(id: &str) -> String {
    const SHOWN: usize = 64;
    if id.len() <= SHOWN {
        format!("{id:?}")
    } else {
        let head: String = id.chars().take(SHOWN).collect();
        format!("{head:?}... ({} bytes)", id.len())
    }
}

/// Session ids that are key chunks of the daemon's own keys.
pub const RESERVED_SESSION_IDS: [&str; 5] = ["admin", "daemon", "node", "nodes", "sessions"];

/// 1-64 of `[A-Za-z0-9_-]`: one key chunk without wildcards.
fn is_chunk(s: &str) -> bool {
    (1..=64).contains(&s.len())
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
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
    if is_chunk(id) && !RESERVED_SESSION_IDS.contains(&id) {
        Ok(())
    } else {
        Err(KeyError::BadSession(id.to_string()))
    }
}

/// Checks a node (daemon) name.
pub fn check_node(name: &str) -> Result<(), KeyError> {
    if is_chunk(name) {
        Ok(())
    } else {
        Err(KeyError::BadNode(name.to_string()))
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

    /// `<prefix>/node/<node>/admin/<op>`: an admin request for one daemon only.
    pub fn node_admin(&self, node: &str, op: AdminOp) -> String {
        format!("{}/node/{node}/admin/{}", self.prefix, op.name())
    }

    /// `<prefix>/node/<node>/admin/**`, for that daemon's addressed admin queryable.
    pub fn node_all_admin(&self, node: &str) -> String {
        format!("{}/node/{node}/admin/**", self.prefix)
    }

    /// The op of a `<prefix>/node/<node>/admin/<op>` key, if it names `node` and an op.
    pub fn node_admin_op_of(&self, node: &str, key: &str) -> Option<AdminOp> {
        let rest = key
            .strip_prefix(&self.prefix)?
            .strip_prefix("/node/")?
            .strip_prefix(node)?
            .strip_prefix("/admin/")?;
        AdminOp::ALL.into_iter().find(|op| op.name() == rest)
    }

    /// `<prefix>/nodes/<node>/<zid>`: a daemon's name, held while it runs (`zid`: its Zenoh
    /// id, which tells two daemons that claim one name apart).
    pub fn node_token(&self, node: &str, zid: &str) -> String {
        format!("{}/nodes/{node}/{zid}", self.prefix)
    }

    /// `<prefix>/nodes/<node>/*`: every holder of one name.
    pub fn node_tokens(&self, node: &str) -> String {
        format!("{}/nodes/{node}/*", self.prefix)
    }

    /// `<prefix>/nodes/*/*`: every daemon's name.
    pub fn all_node_tokens(&self) -> String {
        format!("{}/nodes/*/*", self.prefix)
    }

    /// `(node, zid)` of a node token.
    pub fn node_token_of<'a>(&self, key: &'a str) -> Option<(&'a str, &'a str)> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix("/nodes/")?;
        let (node, zid) = rest.split_once('/')?;
        (is_chunk(node) && !zid.is_empty() && !zid.contains('/')).then_some((node, zid))
    }

    /// `<prefix>/node/<owner>/standby/<standby>/<mode>/<zid>`: `standby` (the run with Zenoh
    /// id `zid`, which tells a restarted standby from its previous run) follows `owner`'s
    /// sessions in `mode` (held while it does).
    pub fn standby_token(&self, owner: &str, standby: &str, mode: &str, zid: &str) -> String {
        format!(
            "{}/node/{owner}/standby/{standby}/{mode}/{zid}",
            self.prefix
        )
    }

    /// `<prefix>/node/<owner>/standby/*/*/*`: every daemon that follows `owner`.
    pub fn standby_tokens(&self, owner: &str) -> String {
        format!("{}/node/{owner}/standby/*/*/*", self.prefix)
    }

    /// `(standby, mode, zid)` of a standby token of `owner`.
    pub fn standby_token_of<'a>(
        &self,
        owner: &str,
        key: &'a str,
    ) -> Option<(&'a str, &'a str, &'a str)> {
        let rest = key
            .strip_prefix(&self.prefix)?
            .strip_prefix("/node/")?
            .strip_prefix(owner)?
            .strip_prefix("/standby/")?;
        let mut parts = rest.split('/');
        let (standby, mode, zid) = (parts.next()?, parts.next()?, parts.next()?);
        (parts.next().is_none() && is_chunk(standby) && is_chunk(mode) && is_chunk(zid))
            .then_some((standby, mode, zid))
    }

    /// `<prefix>/node/<standby>/replica`: where an owner sends its records to its standby.
    pub fn replica(&self, standby: &str) -> String {
        format!("{}/node/{standby}/replica", self.prefix)
    }

    /// `<prefix>/sessions/<session>/<node>`: `node` owns `session` (held while it does).
    pub fn session_token(&self, session: &str, node: &str) -> String {
        format!("{}/sessions/{session}/{node}", self.prefix)
    }

    /// `<prefix>/sessions/<session>/*`: every owner of one session (one, but for a race or a
    /// partition).
    pub fn session_tokens(&self, session: &str) -> String {
        format!("{}/sessions/{session}/*", self.prefix)
    }

    /// `<prefix>/sessions/*/*`: every session's owner.
    pub fn all_session_tokens(&self) -> String {
        format!("{}/sessions/*/*", self.prefix)
    }

    /// `(session, node)` of a session token.
    pub fn session_token_of<'a>(&self, key: &'a str) -> Option<(&'a str, &'a str)> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix("/sessions/")?;
        let (session, node) = rest.split_once('/')?;
        (check_session(session).is_ok() && is_chunk(node)).then_some((session, node))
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

    #[test]
    fn several_daemons_keys_name_their_node_and_the_ids_they_need_are_reserved() {
        let k = Keys::new("lab").unwrap();
        for op in AdminOp::ALL {
            let key = k.node_admin("cell-a", op);
            assert_eq!(k.node_admin_op_of("cell-a", &key), Some(op));
            assert_eq!(k.node_admin_op_of("cell", &key), None);
            assert_eq!(
                k.admin_op_of(&key),
                None,
                "{key} is not an unaddressed request"
            );
        }
        assert_eq!(k.node_all_admin("b"), "lab/node/b/admin/**");
        let t = k.session_token("arm1", "cell-a");
        assert_eq!(t, "lab/sessions/arm1/cell-a");
        assert_eq!(k.session_token_of(&t), Some(("arm1", "cell-a")));
        assert_eq!(k.session_token_of("lab/sessions/arm1"), None);
        assert_eq!(k.session_token_of("lab/sessions/admin/cell-a"), None);
        let n = k.node_token("cell-a", "1f2e");
        assert_eq!(k.node_token_of(&n), Some(("cell-a", "1f2e")));
        assert_eq!(k.node_token_of("lab/nodes/cell-a"), None);
        assert_eq!(k.node_tokens("x"), "lab/nodes/x/*");
        for id in RESERVED_SESSION_IDS {
            assert!(check_session(id).is_err(), "{id}");
            assert!(check_node(id).is_ok(), "{id} is a fine node name");
        }
        let t = k.standby_token("cell-a", "cell-b", "sync", "1f2e");
        assert_eq!(t, "lab/node/cell-a/standby/cell-b/sync/1f2e");
        assert_eq!(
            k.standby_token_of("cell-a", &t),
            Some(("cell-b", "sync", "1f2e"))
        );
        assert_eq!(k.standby_token_of("cell", &t), None);
        assert_eq!(
            k.standby_token_of("cell-a", "lab/node/cell-a/standby/b/sync"),
            None
        );
        assert_eq!(k.standby_token_of("cell-a", &format!("{t}/x")), None);
        assert_eq!(k.replica("cell-b"), "lab/node/cell-b/replica");
        assert_eq!(k.node_admin_op_of("cell-b", &k.replica("cell-b")), None);
        assert!(check_node("").is_err() && check_node("a/b").is_err());
        assert!(check_node(&"n".repeat(65)).is_err());
    }
}
