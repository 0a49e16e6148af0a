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
            } => apply_logged(
                &mut session,
                Logged {
                    index,
                    daemon_ns,
                    agent,
                    seq,
                    stamp_ns,
                    observation: Some(observation),
                    point,
                },
            )?,
            WalRecord::State {
                daemon_ns,
                agent,
                seq,
                stamp_ns,
                point,
                ..
            } => apply_logged(
                &mut session,
                Logged {
                    index,
                    daemon_ns,
                    agent,
                    seq,
                    stamp_ns,
                    observation: None,
                    point,
                },
            )?,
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

/// A logged state, as either log version holds it.
struct Logged {
    index: u64,
    daemon_ns: u64,
    agent: u32,
    seq: u64,
    stamp_ns: u64,
    /// `None` in a version-1 log, which kept only the point.
    observation: Option<Observation>,
    point: Vec<f64>,
}

/// Applies a logged state as the first time; its recording line. Without a logged
/// observation the point stands for it in the recording, and a same-seq state stays a retry
/// as in version 1.
fn apply_logged(session: &mut Session, l: Logged) -> Result<RecordLine, String> {
    let command = session
        .apply(l.agent, l.seq, l.stamp_ns, l.observation.as_ref(), &l.point)
        .map_err(|e| format!("record {}: {}", l.index, e.message))?
        .clone();
    let observation = l
        .observation
        .unwrap_or_else(|| Observation::Point(l.point.clone()));
    Ok(RecordLine::Step(RecordStep {
        index: l.index,
        daemon_ns: l.daemon_ns,
        state: State {
            session: session.id().to_string(),
            agent: l.agent,
            seq: l.seq,
            stamp_ns: l.stamp_ns,
            observation,
        },
        point: l.point,
        command,
    }))
}
