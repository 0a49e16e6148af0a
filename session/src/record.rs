//! The lines of a session's recording (`ergodic_protocol::recording`) for the records it
//! applies, built here once: the daemon's worker writes them as it steps, its restore writes
//! those a crash left unrecorded, and `ergodic replay` reads them back. A line is one JSON
//! object and a newline.

use ergodic_protocol::recording::{
    RecordLine, RecordReference, RecordReset, RecordStep, ReferenceChange,
};
use ergodic_protocol::{Command, Observation, State};

/// A logged state, as either log version holds it.
#[derive(Debug, Clone)]
pub struct Logged {
    /// Its record index.
    pub index: u64,
    /// When the daemon applied it.
    pub daemon_ns: u64,
    /// The agent.
    pub agent: u32,
    /// The state's seq.
    pub seq: u64,
    /// The state's stamp.
    pub stamp_ns: u64,
    /// The observation; `None` in a version-1 log, which kept only the point.
    pub observation: Option<Observation>,
    /// The state's velocity, if it had one.
    pub velocity: Option<Vec<f64>>,
    /// The point the controller took.
    pub point: Vec<f64>,
}

/// The line of an applied state and the command it got.
pub fn step(
    index: u64,
    daemon_ns: u64,
    state: State,
    point: Vec<f64>,
    command: Command,
) -> RecordLine {
    RecordLine::Step(RecordStep {
        index,
        daemon_ns,
        state,
        point,
        command,
    })
}

/// The line of a reset.
pub fn reset(index: u64, daemon_ns: u64) -> RecordLine {
    RecordLine::Reset(RecordReset { index, daemon_ns })
}

/// The line of a reference change.
pub fn reference(index: u64, daemon_ns: u64, change: ReferenceChange) -> RecordLine {
    RecordLine::Reference(RecordReference {
        index,
        daemon_ns,
        change,
    })
}

/// The state a logged record stands for. A version-1 record kept no observation: its point
/// stands for it (a point session's observation is its point).
pub(crate) fn logged_state(session: &str, logged: &Logged) -> State {
    State {
        session: session.to_string(),
        agent: logged.agent,
        seq: logged.seq,
        stamp_ns: logged.stamp_ns,
        observation: logged
            .observation
            .clone()
            .unwrap_or_else(|| Observation::Point(logged.point.clone())),
        velocity: logged.velocity.clone(),
    }
}

/// A line as the recording holds it: its JSON and a newline.
pub fn to_bytes(line: &RecordLine) -> serde_json::Result<Vec<u8>> {
    let mut v = serde_json::to_vec(line)?;
    v.push(b'\n');
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_version_1_record_stands_for_its_point_and_a_line_ends_in_a_newline() {
        let mut l = Logged {
            index: 3,
            daemon_ns: 9,
            agent: 1,
            seq: 4,
            stamp_ns: 5,
            observation: None,
            velocity: None,
            point: vec![0.25, 0.5],
        };
        let st = logged_state("s", &l);
        assert_eq!(st.observation, Observation::Point(vec![0.25, 0.5]));
        assert_eq!((st.session.as_str(), st.agent, st.seq), ("s", 1, 4));
        l.observation = Some(Observation::Point(vec![0.0, 1.0]));
        assert_eq!(
            logged_state("s", &l).observation,
            Observation::Point(vec![0.0, 1.0])
        );
        let bytes = to_bytes(&reset(7, 8)).unwrap();
        assert_eq!(bytes.last(), Some(&b'\n'));
        let back: RecordLine = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(back, reset(7, 8));
    }
}
