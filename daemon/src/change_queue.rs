//! The queue of a session's reference changes, as the registry's handle keeps it: what a
//! request asks, and the bounded channel to the task that applies them (`changes.rs`).

use ergodic_engine::cancel::Cancel;
use ergodic_protocol::{ErrorCode, ErrorReply, ObserveAbsence, UpdateReference};
use tokio::sync::{mpsc, oneshot};

/// Changes that may wait for a session at once; beyond, a request is refused `unavailable`.
pub(crate) const MAX_WAITING: usize = 1024;

/// What a request asks.
pub(crate) enum Ask {
    /// A new reference.
    Update(UpdateReference),
    /// A look that saw nothing.
    Absence(ObserveAbsence),
}

/// A request and where its answer goes (`Ok` once the change is in the log).
pub(crate) struct Request {
    /// What it asks.
    pub(crate) ask: Ask,
    /// Its answer.
    pub(crate) reply: oneshot::Sender<Result<(), ErrorReply>>,
}

/// The queue of a session's changes (the registry's handle keeps it; when the last clone is
/// dropped the task ends once the change in hand is done).
#[derive(Clone)]
pub(crate) struct Changes {
    tx: mpsc::Sender<Request>,
    /// Raised when the session is deleted: the task stops the change in hand.
    stop: Cancel,
}

impl Changes {
    /// The handle of a queue whose task reads the other end of `tx` and watches `stop`.
    pub(crate) fn new(tx: mpsc::Sender<Request>, stop: Cancel) -> Self {
        Self { tx, stop }
    }

    /// Stops the change being prepared and refuses those waiting: the session is going, and
    /// a change prepared from it must not reach another of its id.
    pub(crate) fn stop(&self) {
        self.stop.cancel();
    }

    /// Whether `stop` is this queue's token: the change it belongs to is this session's.
    pub(crate) fn is_of(&self, stop: &Cancel) -> bool {
        self.stop.same(stop)
    }

    /// Queues `ask` and waits until it took effect (or was refused).
    pub(crate) async fn ask(&self, session: &str, ask: Ask) -> Result<(), ErrorReply> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .try_send(Request { ask, reply })
            .map_err(|e| match e {
                mpsc::error::TrySendError::Full(_) => ErrorReply::new(
                    ErrorCode::Unavailable,
                    format!(
                        "session {session:?} has {MAX_WAITING} reference changes waiting: try again"
                    ),
                ),
                mpsc::error::TrySendError::Closed(_) => stopped(session),
            })?;
        rx.await.unwrap_or_else(|_| Err(stopped(session)))
    }
}

impl Changes {
    /// A queue nobody serves (a registry test's session): every change is refused.
    #[cfg(test)]
    pub(crate) fn detached() -> Self {
        Self {
            tx: mpsc::channel(1).0,
            stop: Cancel::new(),
        }
    }
}

/// The refusal of a change whose session stopped first.
pub(crate) fn stopped(session: &str) -> ErrorReply {
    ErrorReply::new(
        ErrorCode::Unavailable,
        format!("session {session:?} stopped before its reference changed"),
    )
}
