//! Bringing a session back from its files: the create request and W-hat, the last snapshot
//! (with the reference and W-hat a change left, if any), then every logged record after it, applied in order exactly as the first time by the same
//! session model that `ergodic replay` verifies recordings with (`ergodic-session`). The
//! persistence format is described in docs/ARCHITECTURE.md.

use std::path::PathBuf;

use ergodic_protocol::{Limits, check_create};
use ergodic_session::Session;
use ergodic_session::record::{self, Logged};
use thiserror::Error;

use crate::recording::{RecordingError, Recordings};
use crate::store::{SessionDir, StoreError, WalRecord};
use crate::writer::Files;

/// A restored session and the files it continues writing.
pub(crate) struct Restored {
    /// The session, exactly as it was after its last logged record.
    pub(crate) session: Session,
    /// Its open files.
    pub(crate) files: Files,
    /// Records replayed from the log.
    pub(crate) replayed: usize,
}

/// Why a session could not be restored; each says which file or record is wrong. The files
/// are left as they are for a person to look at.
#[derive(Debug, Error)]
pub(crate) enum RestoreError {
    /// A file of the session cannot be read or opened.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The stored request is refused by this daemon's checks (its limits changed).
    #[error("{}: the stored request no longer passes this daemon's checks: {message}", dir.display())]
    Request {
        /// The session's directory.
        dir: PathBuf,
        /// Why it is refused.
        message: String,
    },
    /// The stored W-hat is not a tensor train.
    #[error("what.bin: {0}")]
    What(String),
    /// The session cannot be built from its request and W-hat.
    #[error("{0}")]
    Session(String),
    /// The snapshot does not fit the session.
    #[error("snapshot.bin: {0}")]
    Snapshot(String),
    /// A record is missing from the log.
    #[error("{}: the log jumps from record {expected} to {found}", dir.display())]
    Gap {
        /// The session's directory.
        dir: PathBuf,
        /// The record the session needs next.
        expected: u64,
        /// The record the log holds instead.
        found: u64,
    },
    /// A logged record does not apply.
    #[error("record {index}: {message}")]
    Record {
        /// Its index.
        index: u64,
        /// Why.
        message: String,
    },
    /// The recording cannot be reopened or continued.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// A recording line cannot be encoded.
    #[error(transparent)]
    Line(#[from] serde_json::Error),
}

/// Restores the session in `dir`.
pub(crate) fn restore(
    dir: SessionDir,
    limits: &Limits,
    recordings: &Recordings,
) -> Result<Restored, RestoreError> {
    let (request, what) = dir.load()?;
    let request = ergodic_session::pin_stored(request);
    // Its W-hat is stored, so the preprocessing's work limits do not apply to a restore.
    let limits = Limits {
        max_work: u64::MAX,
        max_memory_bytes: u64::MAX,
        ..limits.clone()
    };
    let checked = check_create(&request, &limits).map_err(|e| RestoreError::Request {
        dir: dir.path().to_path_buf(),
        message: e.message,
    })?;
    let train = what
        .what
        .train()
        .map_err(|e| RestoreError::What(e.to_string()))?;
    let mut session = Session::new(checked, request, train, what.preprocess_us)
        .map_err(|e| RestoreError::Session(e.message))?;
    if let Some(mut snap) = dir.read_snapshot()? {
        if let Some(stored) = snap.reference.take() {
            let reference = serde_json::from_str(&stored.reference)
                .map_err(|e| RestoreError::Snapshot(format!("its reference: {e}")))?;
            let what = stored
                .what
                .train()
                .map_err(|e| RestoreError::Snapshot(format!("its W-hat: {e}")))?;
            session
                .restore_reference(reference, what)
                .map_err(|e| RestoreError::Snapshot(e.message))?;
        }
        let st = snap
            .tt_state()
            .map_err(|e| RestoreError::Snapshot(e.to_string()))?;
        session
            .restore(st, snap.next_index, snap.agents)
            .map_err(|e| RestoreError::Snapshot(e.message))?;
    }
    let records = dir.read_wal()?;
    let mut recording = match &what.recording {
        Some(p) => Some(recordings.reopen(p)?),
        None => None,
    };
    let mut replayed = 0;
    for rec in records {
        let index = rec.index();
        if index < session.next_index() {
            continue;
        }
        if index != session.next_index() {
            return Err(RestoreError::Gap {
                dir: dir.path().to_path_buf(),
                expected: session.next_index(),
                found: index,
            });
        }
        let applied = match logged(rec) {
            Record::State(l) => session.apply_logged(l),
            Record::Reset { daemon_ns } => {
                session.reset();
                Ok(record::reset(index, daemon_ns))
            }
            // Its W-hat is computed again from the change: the same bits as the first time.
            Record::Change { daemon_ns, change } => session.apply_logged_change(daemon_ns, change),
        };
        let line = applied.map_err(|e| RestoreError::Record {
            index,
            message: e.message,
        })?;
        replayed += 1;
        // A record logged but not yet recorded when the daemon died is recorded now.
        if let Some((rec, last)) = recording.as_mut()
            && last.is_none_or(|l| index > l)
        {
            rec.append(index, &record::to_bytes(&line)?)?;
            *last = Some(index);
        }
    }
    let wal = dir.open_wal(session.next_index())?;
    Ok(Restored {
        session,
        files: Files {
            dir,
            wal,
            recording: recording.map(|(f, _)| f),
        },
        replayed,
    })
}

/// A logged record, as the session model applies it.
enum Record {
    /// A state.
    State(Logged),
    /// A reset.
    Reset { daemon_ns: u64 },
    /// A reference change.
    Change {
        daemon_ns: u64,
        change: ergodic_protocol::recording::ReferenceChange,
    },
}

/// A logged record as the session model applies it. Version 1 kept no observation: its point
/// stands for it, and a same-seq state stays a retry as in version 1.
fn logged(rec: WalRecord) -> Record {
    let (index, daemon_ns, agent, seq, stamp_ns, observation, velocity, point) = match rec {
        WalRecord::Reset { daemon_ns, .. } => return Record::Reset { daemon_ns },
        WalRecord::Reference {
            daemon_ns, change, ..
        } => return Record::Change { daemon_ns, change },
        WalRecord::State {
            index,
            daemon_ns,
            agent,
            seq,
            stamp_ns,
            point,
        } => (index, daemon_ns, agent, seq, stamp_ns, None, None, point),
        WalRecord::Observed {
            index,
            daemon_ns,
            agent,
            seq,
            stamp_ns,
            observation,
            point,
        } => (
            index,
            daemon_ns,
            agent,
            seq,
            stamp_ns,
            Some(observation),
            None,
            point,
        ),
        WalRecord::Moving {
            index,
            daemon_ns,
            agent,
            seq,
            stamp_ns,
            observation,
            velocity,
            point,
        } => {
            let v = Some(velocity);
            (
                index,
                daemon_ns,
                agent,
                seq,
                stamp_ns,
                Some(observation),
                v,
                point,
            )
        }
    };
    Record::State(Logged {
        index,
        daemon_ns,
        agent,
        seq,
        stamp_ns,
        observation,
        velocity,
        point,
    })
}
