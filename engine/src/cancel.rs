//! A cancellation token for long computations (the preprocessing of W-hat): a shared flag
//! another thread can raise, and an optional deadline. Loops poll [`Cancel::check`] often
//! enough that a cancel or a passed deadline stops them within a fraction of a second.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use thiserror::Error;

/// Why a computation stopped before its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum Stopped {
    /// [`Cancel::cancel`] was called on the token or one of its clones.
    #[error("cancelled")]
    Cancelled,
    /// The token's deadline passed.
    #[error("deadline exceeded")]
    DeadlineExceeded,
}

/// A cancellation token: cheap to clone (an `Arc<AtomicBool>`, its parents' and an optional
/// deadline); every clone shares the flag, so cancelling one cancels all.
#[derive(Debug, Clone, Default)]
pub struct Cancel {
    flag: Arc<AtomicBool>,
    /// The flags of the tokens this one is a [`child`](Self::child) of, nearest first.
    parents: Vec<Arc<AtomicBool>>,
    deadline: Option<Instant>,
}

impl Cancel {
    /// A token that stops only when cancelled.
    pub fn new() -> Self {
        Self::default()
    }

    /// A token that is never cancelled (nobody else holds its flag) and has no deadline.
    pub fn never() -> Self {
        Self::default()
    }

    /// The same flag (cancelling either cancels both) with this deadline instead.
    pub fn with_deadline(&self, deadline: Instant) -> Self {
        Self {
            deadline: Some(deadline),
            ..self.clone()
        }
    }

    /// A token of its own flag that also stops when this one does (a session's work, which
    /// its delete stops, inside the daemon's, which the shutdown stops); cancelling the child
    /// leaves this token running.
    pub fn child(&self) -> Self {
        let mut parents = Vec::with_capacity(self.parents.len() + 1);
        parents.push(Arc::clone(&self.flag));
        parents.extend(self.parents.iter().cloned());
        Self {
            flag: Arc::default(),
            parents,
            deadline: self.deadline,
        }
    }

    /// The same flag with a deadline `budget` from now (saturating far in the future).
    pub fn with_timeout(&self, budget: Duration) -> Self {
        let now = Instant::now();
        match now.checked_add(budget) {
            Some(d) => self.with_deadline(d),
            None => self.clone(),
        }
    }

    /// Whether `other` is this token or a clone of it (the same flag, whatever the deadline).
    pub fn same(&self, other: &Cancel) -> bool {
        Arc::ptr_eq(&self.flag, &other.flag)
    }

    /// Raises the flag: every clone's next [`check`](Self::check) fails.
    pub fn cancel(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }

    /// Whether the flag, or a parent's, is raised (the deadline aside).
    pub fn is_cancelled(&self) -> bool {
        std::iter::once(&self.flag)
            .chain(&self.parents)
            .any(|f| f.load(Ordering::Relaxed))
    }

    /// The deadline, if any.
    pub fn deadline(&self) -> Option<Instant> {
        self.deadline
    }

    /// `Err` once cancelled or past the deadline (a cancel wins over the deadline).
    pub fn check(&self) -> Result<(), Stopped> {
        if self.is_cancelled() {
            return Err(Stopped::Cancelled);
        }
        match self.deadline {
            Some(d) if Instant::now() >= d => Err(Stopped::DeadlineExceeded),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clones_share_the_flag_and_deadlines_stop() {
        let a = Cancel::new();
        let b = a.with_timeout(Duration::from_secs(3600));
        assert_eq!(b.check(), Ok(()));
        b.cancel();
        assert_eq!(a.check(), Err(Stopped::Cancelled));
        let past = Cancel::never().with_deadline(Instant::now());
        assert_eq!(past.check(), Err(Stopped::DeadlineExceeded));
        assert_eq!(Cancel::never().with_timeout(Duration::MAX).check(), Ok(()));
    }

    #[test]
    fn a_child_stops_with_its_parents_and_alone() {
        let daemon = Cancel::new();
        let session = daemon.child();
        let work = session.child().with_timeout(Duration::from_secs(3600));
        session.cancel();
        assert_eq!(work.check(), Err(Stopped::Cancelled));
        assert_eq!(
            daemon.check(),
            Ok(()),
            "a child's cancel stays in the child"
        );
        let other = daemon.child().child();
        assert_eq!(other.check(), Ok(()));
        daemon.cancel();
        assert_eq!(
            other.check(),
            Err(Stopped::Cancelled),
            "a grandparent's cancel reaches"
        );
    }
}
