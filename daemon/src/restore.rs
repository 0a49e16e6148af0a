//! Bringing a session back from its files: the create request and W-hat, the last snapshot,
//! then every logged record after it, applied in order exactly as the first time.

use ergodic_protocol::recording::{RecordLine, RecordReset, RecordStep};
use ergodic_protocol::{Limits, Observation, State, check_create};

use crate::recording::Recordings;
use crate::session::Session;
use crate::store::{SessionDir, WalRecord};
use crate::worker::Files;

/// A restored session and the files it continues writing.
pub struct Restored {
    /// The session, exactly as it was after its last logged record.
    pub session: Session,
    /// Its open files.
    pub files: Files,
    /// Records replayed from the log.
    pub replayed: usize,
}

/// Restores the session in `dir`; the error says what is wrong with which file.
pub fn restore(
    dir: SessionDir,
    limits: &Limits,
    recordings: &Recordings,
) -> Result<Restored, String> {
    let (request, what) = dir.load().map_err(|e| e.to_string())?;
    // Its W-hat is stored, so the preprocessing's work limits do not apply to a restore.
    let limits = Limits {
        max_work: u64::MAX,
        max_memory_bytes: u64::MAX,
        ..limits.clone()
    };
    let checked = check_create(&request, &limits).map_err(|e| {
        format!(
            "{}: the stored request no longer passes this daemon's checks: {}",
            dir.path().display(),
            e.message
        )
    })?;
    let train = what.what.train().map_err(|e| format!("what.bin: {e}"))?;
    let mut session =
        Session::new(checked, request, train, what.preprocess_us).map_err(|e| e.message)?;
    if let Some(snap) = dir.read_snapshot().map_err(|e| e.to_string())? {
        let st = snap.tt_state().map_err(|e| format!("snapshot.bin: {e}"))?;
        session
            .restore(st, snap.next_index, snap.agents)
            .map_err(|e| format!("snapshot.bin: {}", e.message))?;
    }
    let records = dir.read_wal().map_err(|e| e.to_string())?;
    let mut recording = match &what.recording {
        Some(p) => Some(recordings.reopen(p).map_err(|e| e.to_string())?),
        None => None,
    };
    let mut replayed = 0;
    for rec in records {
        let index = rec.index();
        if index < session.next_index() {
            continue;
        }
        if index != session.next_index() {
            return Err(format!(
                "{}: the log jumps from record {} to {index}",
                dir.path().display(),
                session.next_index()
            ));
        }
        let line = match rec {
            WalRecord::Observed {
                daemon_ns,
                agent,
                seq,
                stamp_ns,
                observation,
                point,
                ..
            } => {
                let state = State {
                    session: session.id().to_string(),
                    agent,
                    seq,
                    stamp_ns,
                    observation,
                };
                apply_logged(&mut session, index, daemon_ns, state, true, point)?
            }
            // A version-1 log kept only the point: it stands for the observation in the
            // recording, and a same-seq state stays a retry as in version 1.
            WalRecord::State {
                daemon_ns,
                agent,
                seq,
                stamp_ns,
                point,
                ..
            } => {
                let state = State {
                    session: session.id().to_string(),
                    agent,
                    seq,
                    stamp_ns,
                    observation: Observation::Point(point.clone()),
                };
                apply_logged(&mut session, index, daemon_ns, state, false, point)?
            }
            WalRecord::Reset { daemon_ns, .. } => {
                session.reset();
                RecordLine::Reset(RecordReset { index, daemon_ns })
            }
        };
        replayed += 1;
        // A record logged but not yet recorded when the daemon died is recorded now.
        if let Some((rec, last)) = recording.as_mut()
            && last.is_none_or(|l| index > l)
        {
            let mut v = serde_json::to_vec(&line).map_err(|e| e.to_string())?;
            v.push(b'\n');
            rec.append(index, &v).map_err(|e| e.to_string())?;
            *last = Some(index);
        }
    }
    let wal = dir
        .open_wal(session.next_index())
        .map_err(|e| e.to_string())?;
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

/// Applies a logged state as the first time (`observed`: the log kept its observation);
/// its recording line.
fn apply_logged(
    session: &mut Session,
    index: u64,
    daemon_ns: u64,
    state: State,
    observed: bool,
    point: Vec<f64>,
) -> Result<RecordLine, String> {
    let command = session
        .apply(
            state.agent,
            state.seq,
            state.stamp_ns,
            observed.then_some(&state.observation),
            &point,
        )
        .map_err(|e| format!("record {index}: {}", e.message))?
        .clone();
    Ok(RecordLine::Step(RecordStep {
        index,
        daemon_ns,
        state,
        point,
        command,
    }))
}
