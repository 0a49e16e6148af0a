//! After a takeover, the states a session's copy missed: each agent's last seq in the copy,
//! until its first state here says how far its seq jumped (`async` standbys lose the states
//! the owner applied after its last shipped record).

use std::collections::HashMap;
use std::sync::atomic::Ordering;

use ergodic_protocol::State;
use ergodic_session::Session;

use crate::stats::Counters;

/// Each agent's last seq in the copy, until its first state here.
pub(super) struct Missed(HashMap<u32, u64>);

impl Missed {
    /// For a session restored from a standby's copy; `None` for any other.
    pub(super) fn of(session: &Session, taken_over: bool) -> Option<Self> {
        taken_over.then(|| {
            Self(
                session
                    .agents()
                    .into_iter()
                    .map(|a| (a.agent, a.command.seq))
                    .collect(),
            )
        })
    }

    /// Counts what `state`, if its agent's first here, says the copy missed; true once every
    /// agent of the copy has been heard from.
    pub(super) fn count(&mut self, session: &str, state: &State, counters: &Counters) -> bool {
        if let Some(last) = self.0.remove(&state.agent) {
            let lost = state.seq.saturating_sub(last.saturating_add(1));
            counters.states_lost.fetch_add(lost, Ordering::Relaxed);
            tracing::info!(
                session,
                agent = state.agent,
                seq = state.seq,
                copy_had = last,
                lost,
                "first state after the takeover"
            );
        }
        self.0.is_empty()
    }
}
