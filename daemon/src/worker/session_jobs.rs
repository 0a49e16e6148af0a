//! The worker's jobs that change what a session is or save it, beside its steps: swapping in
//! a reference change, and taking a snapshot (`worker.rs` runs the rest).

use std::sync::atomic::Ordering;
use std::time::Instant;

use ergodic_protocol::{ErrorCode, ErrorReply};
use ergodic_session::Prepared;

use super::Worker;
use crate::job::Ack;
use crate::store::{SnapshotFile, StoredHeld, StoredReference, TrainData, WalRecord, frame};
use crate::writer::ToWriter;

impl Worker {
    /// Swaps in a reference change between two steps and logs it (the ack waits for the
    /// log, as a reset's does).
    pub(super) fn change(&mut self, prepared: Prepared, ack: Ack) {
        if let Some(e) = self.log_check(None) {
            let _ = ack.send(Err(e));
            return;
        }
        let index = self.session.next_index();
        let daemon_ns = self.shared.clock.now_ns();
        let change = prepared.change().clone();
        let line = match self.session.apply_change(prepared, daemon_ns) {
            Ok(line) => line,
            Err(e) => {
                let _ = ack.send(Err(e));
                return;
            }
        };
        self.shared
            .steps
            .store(self.session.steps(), Ordering::Relaxed);
        let mut buf = Vec::new();
        frame(
            &WalRecord::Reference {
                index,
                daemon_ns,
                change,
            },
            &mut buf,
        );
        self.dirty = true;
        self.send(ToWriter::Append {
            index,
            frame: buf,
            ack: Some(ack),
        });
        if let Some(bytes) = self.line(&line) {
            self.send(ToWriter::Record(index, bytes));
        }
    }

    pub(super) fn snapshot(&mut self, ack: Option<Ack>) {
        let st = self.session.controller().state();
        // A changed reference goes into the snapshot as its JSON (which serde_json writes for
        // any reference; were it ever to fail, this snapshot is skipped and the log keeps
        // everything until the next one).
        let reference = match self.session.changed_reference() {
            None => None,
            Some((r, what)) => match serde_json::to_string(r) {
                Ok(reference) => Some(StoredReference {
                    reference,
                    what: TrainData::of(what),
                }),
                Err(e) => {
                    tracing::error!(session = self.session.id(), "snapshot skipped: {e}");
                    if let Some(ack) = ack {
                        let _ = ack.send(Err(ErrorReply::new(ErrorCode::Internal, e.to_string())));
                    }
                    return;
                }
            },
        };
        let snap = SnapshotFile {
            next_index: self.session.next_index(),
            y: TrainData::of(&st.y),
            steps: st.steps,
            reversed: st.reversed,
            canonical: st.canonical,
            agents: self.session.agents(),
            metric: st.metric,
            reference,
            held: st.held.into_iter().map(StoredHeld::from).collect(),
        };
        self.last_snapshot = Instant::now();
        self.dirty = false;
        self.send(ToWriter::Snapshot {
            snap: Box::new(snap),
            ack,
        });
    }
}
