//! The recording format: one JSON object per line, so any language can read it and a
//! session can be replayed (`ergodic replay`) to the same commands, bit for bit.
//!
//! The first line is `{"create": {...}}` (the request that made the session); then, in the
//! order the daemon applied them, `{"step": {...}}` and `{"reset": {...}}` lines. `index`
//! counts every applied record from 0; `daemon_ns` is the daemon's wall clock (Unix ns).

use serde::{Deserialize, Serialize};

use crate::message::{Command, CreateSession, State};

/// One line of a recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordLine {
    /// The session's create request.
    Create(RecordCreate),
    /// A state applied and the command it produced.
    Step(RecordStep),
    /// W(t) was reset.
    Reset(RecordReset),
}

/// The first line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordCreate {
    /// When the session was created.
    pub daemon_ns: u64,
    /// The request, as received.
    pub request: CreateSession,
}

/// A step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordStep {
    /// Record index.
    pub index: u64,
    /// When the daemon applied it.
    pub daemon_ns: u64,
    /// The state as received.
    pub state: State,
    /// The point the controller took (the observation in domain coordinates).
    pub point: Vec<f64>,
    /// The command sent.
    pub command: Command,
}

/// A reset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordReset {
    /// Record index.
    pub index: u64,
    /// When the daemon applied it.
    pub daemon_ns: u64,
}

impl RecordLine {
    /// The record index (`None` for the create line).
    pub fn index(&self) -> Option<u64> {
        match self {
            Self::Create(_) => None,
            Self::Step(s) => Some(s.index),
            Self::Reset(r) => Some(r.index),
        }
    }
}
