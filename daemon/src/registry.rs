//! The daemon's sessions: the running ones by id (their [`Handle`]s) and the ids being
//! created or deleted, and handing a job to a session's bounded queue (a full queue refuses
//! the job; a state dropped so is counted).

use std::collections::{HashMap, HashSet};
use std::sync::atomic::Ordering;
use std::sync::mpsc::TrySendError;
use std::sync::{Arc, RwLock, RwLockReadGuard, RwLockWriteGuard};
use std::time::Duration;

use ergodic_protocol::keys::shown;
use ergodic_protocol::{ErrorCode, ErrorReply, SessionSummary, check_session};
use zenoh::query::Query;

use crate::job::{Handle, Job, StepInPlace};
use crate::stats::Counters;

/// The sessions.
#[derive(Default)]
pub(crate) struct Registry {
    /// Running sessions by id.
    pub(crate) sessions: HashMap<String, Handle>,
    /// Ids whose create is still running (taken, and counted against the limit).
    pub(crate) pending: HashSet<String>,
    /// Ids whose delete is still running (their files and token not yet gone).
    pub(crate) deleting: HashSet<String>,
    /// The liveliness token that tells the network this daemon owns a session (held from a
    /// create's claim or a restore until the session is deleted or the daemon stops).
    pub(crate) tokens: HashMap<String, zenoh::liveliness::LivelinessToken>,
}

/// Reads a lock; poisoning only follows a panic elsewhere, and the registry stays usable.
pub(crate) fn read<T>(l: &RwLock<T>) -> RwLockReadGuard<'_, T> {
    l.read().unwrap_or_else(|e| e.into_inner())
}

/// Writes a lock (poisoning as in [`read`]).
pub(crate) fn write<T>(l: &RwLock<T>) -> RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(|e| e.into_inner())
}

/// The refusal of a create whose id has this daemon's token without a session: a restore or
/// a standby's takeover of it is under way.
pub(crate) fn in_transition(id: &str) -> ErrorReply {
    ErrorReply::new(
        ErrorCode::SessionExists,
        format!("session {id:?} is being restored or taken over here: wait, or pick another id"),
    )
    .with_field("session")
}

/// The refusal of a request for a session this daemon does not hold.
pub(crate) fn unknown(session: &str) -> ErrorReply {
    let message = match check_session(session) {
        Ok(()) => format!("no session {}", shown(session)),
        Err(e) => format!("no session: {e}"),
    };
    ErrorReply::new(ErrorCode::UnknownSession, message).with_field("session")
}

/// The query a job carries, handed back for its refusal.
fn query_of(job: Job) -> Option<Query> {
    match job {
        Job::State { route, .. } => route.into_query(),
        _ => None,
    }
}

impl Registry {
    /// `session`'s worker, for a state's callback to step it.
    pub(crate) fn cell(&self, session: &str) -> Option<Arc<dyn StepInPlace>> {
        self.sessions.get(session).and_then(|h| h.cell.clone())
    }

    /// Hands `job` to `session`'s worker without waiting. A full queue drops it (answered
    /// `unavailable`; a state is counted in `dropped`); the refusal hands back the job's
    /// query, if any.
    // The error hands the query back for the refusal; boxing it would allocate per step.
    #[allow(clippy::result_large_err)]
    pub(crate) fn enqueue(
        &self,
        session: &str,
        job: Job,
        counters: &Counters,
    ) -> Result<(), (ErrorReply, Option<Query>)> {
        let Some(h) = self.sessions.get(session) else {
            return Err((unknown(session), query_of(job)));
        };
        match Handle::counted(h.cell.as_ref(), || h.tx.try_send(job)) {
            Ok(()) => Ok(()),
            Err(TrySendError::Disconnected(job)) => Err((
                ErrorReply::new(
                    ErrorCode::Unavailable,
                    format!("session {session:?} stopped: its worker is gone"),
                ),
                query_of(job),
            )),
            Err(TrySendError::Full(job)) => {
                let state = matches!(job, Job::State { .. });
                if state {
                    Counters::bump(&counters.dropped);
                }
                let what = if state { "state dropped" } else { "try again" };
                Err((
                    ErrorReply::new(
                        ErrorCode::Unavailable,
                        format!("session {session:?} has a full queue: {what}"),
                    ),
                    query_of(job),
                ))
            }
        }
    }

    /// Takes `id` for a create, unless it exists or the daemon holds `max_sessions`.
    pub(crate) fn reserve(&mut self, id: &str, max_sessions: usize) -> Result<(), ErrorReply> {
        if self.sessions.contains_key(id) {
            return Err(ErrorReply::new(
                ErrorCode::SessionExists,
                format!("session {id:?} exists: delete it first or pick another id"),
            )
            .with_field("session"));
        }
        if self.pending.contains(id) {
            return Err(ErrorReply::new(
                ErrorCode::SessionExists,
                format!(
                    "session {id:?} is being created by another request: wait for its answer, \
                     or pick another id"
                ),
            )
            .with_field("session"));
        }
        if self.tokens.contains_key(id) {
            return Err(in_transition(id));
        }
        if self.deleting.contains(id) {
            return Err(ErrorReply::new(
                ErrorCode::SessionExists,
                format!(
                    "session {id:?} is being deleted: wait for the delete's answer, or pick \
                     another id"
                ),
            )
            .with_field("session"));
        }
        if self.sessions.len() + self.pending.len() >= max_sessions {
            return Err(ErrorReply::new(
                ErrorCode::TooLarge,
                format!(
                    "this daemon holds its limit of {max_sessions} sessions (limits.max_sessions \
                     in its configuration): delete one, or create it on another daemon"
                ),
            )
            .with_field("limits.max_sessions"));
        }
        self.pending.insert(id.to_string());
        Ok(())
    }

    /// Whether `id` runs here or is being created or deleted here.
    pub(crate) fn holds(&self, id: &str) -> bool {
        self.sessions.contains_key(id) || self.pending.contains(id) || self.deleting.contains(id)
    }

    /// Sessions running or being created.
    pub(crate) fn held(&self) -> usize {
        self.sessions.len() + self.pending.len()
    }

    /// The running sessions, by id, each named as owned by `node`.
    pub(crate) fn list(&self, node: &str) -> Vec<SessionSummary> {
        let mut list: Vec<SessionSummary> = self
            .sessions
            .iter()
            .map(|(id, h)| SessionSummary {
                session: id.clone(),
                dims: h.dims,
                steps: h.steps.load(Ordering::Relaxed),
                node: node.to_string(),
            })
            .collect();
        list.sort_by(|a, b| a.session.cmp(&b.session));
        list
    }

    /// True unless some session has been busy with one job for longer than `stall` (`now`
    /// and the sessions' `busy_since` are nanoseconds since the daemon's start).
    pub(crate) fn healthy(&self, now: u64, stall: Duration) -> bool {
        self.sessions.values().all(|h| {
            let since = h.busy_since.load(Ordering::Relaxed);
            since == 0 || now.saturating_sub(since) < stall.as_nanos() as u64
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use std::sync::Arc;
    use std::sync::atomic::AtomicU64;
    use std::sync::mpsc::{Receiver, sync_channel};

    use super::*;

    /// A session of `dims` whose queue holds `depth` jobs and which nobody serves.
    fn session(dims: u32, depth: usize) -> (Handle, Receiver<Job>) {
        let (tx, rx) = sync_channel(depth);
        let h = Handle {
            tx,
            dims,
            shape: crate::job::RosShape::Unsupported,
            steps: Arc::new(AtomicU64::new(u64::from(dims) * 10)),
            busy_since: Arc::new(AtomicU64::new(0)),
            threads: Vec::new(),
            changes: crate::change_queue::Changes::detached(),
            cell: None,
        };
        (h, rx)
    }

    fn info() -> Job {
        Job::Info(tokio::sync::oneshot::channel().0)
    }

    #[test]
    fn a_full_queue_refuses_an_admin_job_and_an_unknown_session_is_named() {
        let mut reg = Registry::default();
        let (h, rx) = session(2, 1);
        reg.sessions.insert("a".into(), h);
        let counters = Counters::default();
        assert!(reg.enqueue("a", info(), &counters).is_ok());
        let (e, query) = reg.enqueue("a", info(), &counters).unwrap_err();
        assert_eq!(e.code, ErrorCode::Unavailable);
        assert!(e.message.contains("full queue: try again"), "{}", e.message);
        assert!(query.is_none());
        // `dropped` counts states only.
        assert_eq!(counters.dropped.load(Ordering::Relaxed), 0);
        // The first job is still there for the worker.
        assert!(matches!(rx.try_recv(), Ok(Job::Info(_))));
        let (e, _) = reg.enqueue("b", info(), &counters).unwrap_err();
        assert_eq!(e.code, ErrorCode::UnknownSession);
        assert_eq!(e.field.as_deref(), Some("session"));
        assert_eq!(counters.dropped.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn a_create_takes_its_id_until_the_limit_and_listings_are_sorted() {
        let mut reg = Registry::default();
        let (h, _rx) = session(3, 1);
        reg.sessions.insert("z".into(), h);
        reg.reserve("m", 3).unwrap();
        // Taken, whether running or still being created.
        for id in ["z", "m"] {
            assert_eq!(
                reg.reserve(id, 3).unwrap_err().code,
                ErrorCode::SessionExists
            );
        }
        // A create still running is named as such: a delete of it would be unknown_session.
        let pending = reg.reserve("m", 3).unwrap_err().message;
        assert!(pending.contains("is being created"), "{pending}");
        // So is an id whose delete is still removing its files and token.
        reg.deleting.insert("d".into());
        let deleting = reg.reserve("d", 9).unwrap_err();
        assert_eq!(deleting.code, ErrorCode::SessionExists);
        assert!(
            deleting.message.contains("is being deleted"),
            "{deleting:?}"
        );
        reg.deleting.remove("d");
        reg.reserve("n", 3).unwrap();
        let full = reg.reserve("o", 3).unwrap_err();
        assert_eq!(full.code, ErrorCode::TooLarge);
        assert_eq!(full.field.as_deref(), Some("limits.max_sessions"));
        let (h, _rx2) = session(2, 1);
        reg.sessions.insert("a".into(), h);
        let ids: Vec<(String, u32, u64, String)> = reg
            .list("n1")
            .into_iter()
            .map(|s| (s.session, s.dims, s.steps, s.node))
            .collect();
        assert_eq!(
            ids,
            vec![
                ("a".into(), 2, 20, "n1".into()),
                ("z".into(), 3, 30, "n1".into())
            ]
        );
        assert!(reg.holds("m") && reg.holds("a") && !reg.holds("q"));
        assert_eq!(reg.held(), 4);
    }

    /// A refusal quotes a huge or invalid id in bounded form (a client sent 10 MB ids and got
    /// 10 MB replies and log lines), and says when it is no id at all.
    #[test]
    fn an_unknown_session_refusal_is_short_whatever_the_id() {
        let huge = "x".repeat(10_000_000);
        let e = unknown(&huge);
        assert_eq!(e.code, ErrorCode::UnknownSession);
        assert!(e.message.len() < 300, "{} bytes", e.message.len());
        assert!(e.message.contains("10000000 bytes"), "{}", e.message);
        let e = unknown("a b");
        assert!(
            e.message.contains("need 1-64 of [A-Za-z0-9_-]"),
            "{}",
            e.message
        );
        assert_eq!(unknown("arm-1").message, "no session \"arm-1\"");
    }

    #[test]
    fn a_session_busy_with_one_job_past_the_stall_is_unhealthy() {
        let mut reg = Registry::default();
        let (h, _rx) = session(2, 1);
        let busy = h.busy_since.clone();
        reg.sessions.insert("a".into(), h);
        let stall = Duration::from_secs(1);
        assert!(reg.healthy(5_000_000_000, stall));
        busy.store(1_000_000_000, Ordering::Relaxed);
        assert!(reg.healthy(1_900_000_000, stall));
        assert!(!reg.healthy(2_000_000_000, stall));
    }
}
