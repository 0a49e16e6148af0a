//! `snapshot.bin`: the controller state after `next_index` records. Version 6 starts with
//! [`SNAPSHOT_MAGIC`] and keeps the batched update's samples not yet folded into Y; version
//! 5 ([`SNAPSHOT_MAGIC_V5`]) the session's reference and W-hat when a change made them
//! differ from its stored request's (an update or a look that saw nothing); version 4
//! ([`SNAPSHOT_MAGIC_V4`]) each agent's last velocity and acceleration (second-order
//! dynamics); version 3 ([`SNAPSHOT_MAGIC_V3`]) the last metric computed (a session with
//! `metric_every` > 1 carries it between two computations); version 2
//! ([`SNAPSHOT_MAGIC_V2`]) each agent's last observation; version 1 has no magic. All six
//! restore; the older layouts are in `snapshot_old.rs`.

use ergodic_engine::control::{HeldTerm, TtState};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::codec::{bincode_config, decode_bounded};
pub use super::snapshot_old::{
    SnapshotFileV1, SnapshotFileV2, SnapshotFileV3, SnapshotFileV4, SnapshotFileV5,
};
pub use super::stored::{StoredHeld, StoredReference};
use super::train::{TrainData, TrainError};

/// The first bytes of a version-6 `snapshot.bin`, the one written.
pub const SNAPSHOT_MAGIC: [u8; 8] = *b"ergsnap6";

/// The first bytes of a version-5 `snapshot.bin`.
pub const SNAPSHOT_MAGIC_V5: [u8; 8] = *b"ergsnap5";

/// The first bytes of a version-4 `snapshot.bin`.
pub const SNAPSHOT_MAGIC_V4: [u8; 8] = *b"ergsnap4";

/// The first bytes of a version-3 `snapshot.bin`.
pub const SNAPSHOT_MAGIC_V3: [u8; 8] = *b"ergsnap3";

/// The first bytes of a version-2 `snapshot.bin`. A version-1 file starts with its
/// `next_index` as a little-endian u64, which would have to be about 1.2e17 to match either.
pub const SNAPSHOT_MAGIC_V2: [u8; 8] = *b"ergsnap2";

/// What a session remembers of an agent (a snapshot keeps it): the session model's own type.
pub use ergodic_session::AgentLast;

/// Which layout a `snapshot.bin` was read as: its first bytes decide.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SnapshotLayout {
    /// No magic: version 1.
    V1,
    /// After [`SNAPSHOT_MAGIC_V2`]: version 2.
    V2,
    /// After [`SNAPSHOT_MAGIC_V3`]: version 3.
    V3,
    /// After [`SNAPSHOT_MAGIC_V4`]: version 4.
    V4,
    /// After [`SNAPSHOT_MAGIC_V5`]: version 5.
    V5,
    /// After [`SNAPSHOT_MAGIC`]: version 6.
    V6,
}

impl SnapshotLayout {
    /// What an error message adds to say how the file was read.
    fn note(&self) -> &'static str {
        match self {
            Self::V1 => " (read as a version-1 snapshot: no magic)",
            Self::V2 => " (read as a version-2 snapshot)",
            Self::V3 => " (read as a version-3 snapshot)",
            Self::V4 => " (read as a version-4 snapshot)",
            Self::V5 => " (read as a version-5 snapshot)",
            Self::V6 => "",
        }
    }
}

/// Why bytes are not a snapshot.
#[derive(Debug, Error)]
pub enum SnapshotError {
    /// The payload does not decode (`LimitExceeded` for a length the file cannot hold).
    #[error("{error}{}", .layout.note())]
    Decode {
        /// The layout it was read as.
        layout: SnapshotLayout,
        /// The bincode error.
        error: bincode::error::DecodeError,
    },
    /// Bytes are left after the snapshot.
    #[error("{count} trailing bytes{}", .layout.note())]
    TrailingBytes {
        /// The layout it was read as.
        layout: SnapshotLayout,
        /// How many.
        count: usize,
    },
}

/// `snapshot.bin`, version 6 (after [`SNAPSHOT_MAGIC`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SnapshotFile {
    /// Records applied before this snapshot.
    pub next_index: u64,
    /// Y(t) as stored.
    pub y: TrainData,
    /// Controller steps.
    pub steps: u64,
    /// Storage order of `y`.
    pub reversed: bool,
    /// Whether `y` is left-orthogonal.
    pub canonical: bool,
    /// What each agent was last answered.
    pub agents: Vec<AgentLast>,
    /// The metric as last computed; `None` in a file of an earlier version, whose sessions
    /// computed it every step (the restore recomputes it from `y`).
    pub metric: Option<f64>,
    /// The reference and W-hat, when a change made them differ from the stored request's
    /// (`None` in a file of an earlier version, which had no changes).
    pub reference: Option<StoredReference>,
    /// The batched update's samples not yet folded into `y` (empty for the other updates
    /// and in a file of an earlier version).
    pub held: Vec<StoredHeld>,
}

impl From<SnapshotFileV5> for SnapshotFile {
    fn from(v5: SnapshotFileV5) -> Self {
        Self {
            next_index: v5.next_index,
            y: v5.y,
            steps: v5.steps,
            reversed: v5.reversed,
            canonical: v5.canonical,
            agents: v5.agents,
            metric: v5.metric,
            reference: v5.reference,
            held: Vec::new(),
        }
    }
}

impl From<SnapshotFileV4> for SnapshotFile {
    fn from(v4: SnapshotFileV4) -> Self {
        Self {
            next_index: v4.next_index,
            y: v4.y,
            steps: v4.steps,
            reversed: v4.reversed,
            canonical: v4.canonical,
            agents: v4.agents,
            metric: v4.metric,
            reference: None,
            held: Vec::new(),
        }
    }
}

impl From<SnapshotFileV3> for SnapshotFile {
    fn from(v3: SnapshotFileV3) -> Self {
        Self {
            next_index: v3.next_index,
            y: v3.y,
            steps: v3.steps,
            reversed: v3.reversed,
            canonical: v3.canonical,
            agents: v3.agents.into_iter().map(AgentLast::from).collect(),
            metric: v3.metric,
            reference: None,
            held: Vec::new(),
        }
    }
}

impl From<SnapshotFileV2> for SnapshotFile {
    fn from(v2: SnapshotFileV2) -> Self {
        Self {
            next_index: v2.next_index,
            y: v2.y,
            steps: v2.steps,
            reversed: v2.reversed,
            canonical: v2.canonical,
            agents: v2.agents.into_iter().map(AgentLast::from).collect(),
            metric: None,
            reference: None,
            held: Vec::new(),
        }
    }
}

impl From<SnapshotFileV1> for SnapshotFile {
    fn from(v1: SnapshotFileV1) -> Self {
        Self {
            next_index: v1.next_index,
            y: v1.y,
            steps: v1.steps,
            reversed: v1.reversed,
            canonical: v1.canonical,
            agents: v1
                .agents
                .into_iter()
                .map(|(agent, command)| AgentLast {
                    agent,
                    command: command.into(),
                    observation: None,
                    velocity: None,
                })
                .collect(),
            metric: None,
            reference: None,
            held: Vec::new(),
        }
    }
}

impl SnapshotFile {
    /// The file's bytes: the magic, then the bincode payload.
    pub fn to_bytes(&self) -> Result<Vec<u8>, bincode::error::EncodeError> {
        let mut out = SNAPSHOT_MAGIC.to_vec();
        bincode::serde::encode_into_std_write(self, &mut out, bincode_config())?;
        Ok(out)
    }

    /// Reads either layout; the error says what is wrong and which layout was read.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, SnapshotError> {
        fn whole<T: serde::de::DeserializeOwned>(
            bytes: &[u8],
            layout: SnapshotLayout,
        ) -> Result<T, SnapshotError> {
            let (v, used): (T, usize) =
                decode_bounded(bytes).map_err(|error| SnapshotError::Decode { layout, error })?;
            if used != bytes.len() {
                return Err(SnapshotError::TrailingBytes {
                    layout,
                    count: bytes.len() - used,
                });
            }
            Ok(v)
        }
        if let Some(rest) = bytes.strip_prefix(&SNAPSHOT_MAGIC) {
            whole::<SnapshotFile>(rest, SnapshotLayout::V6)
        } else if let Some(rest) = bytes.strip_prefix(&SNAPSHOT_MAGIC_V5) {
            whole::<SnapshotFileV5>(rest, SnapshotLayout::V5).map(Self::from)
        } else if let Some(rest) = bytes.strip_prefix(&SNAPSHOT_MAGIC_V4) {
            whole::<SnapshotFileV4>(rest, SnapshotLayout::V4).map(Self::from)
        } else if let Some(rest) = bytes.strip_prefix(&SNAPSHOT_MAGIC_V3) {
            whole::<SnapshotFileV3>(rest, SnapshotLayout::V3).map(Self::from)
        } else if let Some(rest) = bytes.strip_prefix(&SNAPSHOT_MAGIC_V2) {
            whole::<SnapshotFileV2>(rest, SnapshotLayout::V2).map(Self::from)
        } else {
            whole::<SnapshotFileV1>(bytes, SnapshotLayout::V1).map(Self::from)
        }
    }

    /// The controller state.
    pub fn tt_state(&self) -> Result<TtState, TrainError> {
        Ok(TtState {
            y: self.y.clone().train()?,
            steps: self.steps,
            reversed: self.reversed,
            canonical: self.canonical,
            metric: self.metric,
            held: self.held.iter().map(HeldTerm::from).collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use ergodic_protocol::{Command, Observation, Pose};

    use super::*;

    /// A snapshot with one agent of each kind of field (velocity, acceleration, pose,
    /// observation), as `fixtures/snapshot-v4.bin` holds it (written by this code at the commit
    /// that made version 4) and, with a changed reference, `fixtures/snapshot-v5.bin` (at the
    /// commit that made version 5).
    fn pinned(reference: Option<StoredReference>) -> SnapshotFile {
        let command = Command {
            session: "arm".into(),
            agent: 2,
            seq: 9,
            stamp_ns: 11,
            velocity: vec![0.125, -0.25],
            next: vec![0.5, 0.75],
            pose: Some(Pose {
                position: [0.1, 0.2, 0.3],
                orientation: [1.0, 0.0, 0.0, 0.0],
            }),
            metric: 0.0625,
            compute_us: 7,
            acceleration: Some(vec![1.5, -2.5]),
        };
        SnapshotFile {
            next_index: 10,
            y: TrainData { cores: Vec::new() },
            steps: 10,
            reversed: false,
            canonical: true,
            agents: vec![AgentLast {
                agent: 2,
                command,
                observation: Some(Observation::Point(vec![0.5, 0.5])),
                velocity: Some(vec![0.1, 0.0]),
            }],
            metric: Some(0.0625),
            reference,
            held: Vec::new(),
        }
    }

    /// `fixtures/snapshot-v6.bin` (written by this code at the commit that made version 6):
    /// `pinned` with a changed reference and two held samples.
    fn pinned_v6() -> SnapshotFile {
        SnapshotFile {
            held: vec![
                StoredHeld {
                    weight: 0.125,
                    phi: vec![vec![1.0, 0.5], vec![1.0, -0.5]],
                },
                StoredHeld {
                    weight: 0.25,
                    phi: vec![vec![1.0, -0.25], vec![1.0, 0.75]],
                },
            ],
            ..pinned(Some(changed()))
        }
    }

    fn changed() -> StoredReference {
        StoredReference {
            reference: r#"{"kind":"uniform"}"#.into(),
            what: TrainData { cores: Vec::new() },
        }
    }

    #[test]
    fn the_version_6_layout_is_pinned_by_a_file_and_versions_5_and_4_still_read() {
        // A field added to the protocol's `Command` or the session's `AgentLast` changes these
        // bytes: the change needs a version 7, with this file still read as version 6.
        let want = pinned_v6();
        let file = include_bytes!("fixtures/snapshot-v6.bin");
        assert_eq!(want.to_bytes().unwrap(), file.to_vec());
        let got = SnapshotFile::from_bytes(file).unwrap();
        assert_eq!(
            (got.agents, got.reference, got.held),
            (want.agents, want.reference, want.held)
        );
        let v5 = SnapshotFile::from_bytes(include_bytes!("fixtures/snapshot-v5.bin")).unwrap();
        assert_eq!(v5.reference, Some(changed()));
        assert!(v5.held.is_empty());
        let v4 = SnapshotFile::from_bytes(include_bytes!("fixtures/snapshot-v4.bin")).unwrap();
        let old = pinned(None);
        assert_eq!((v4.agents, v4.metric), (old.agents, old.metric));
        assert_eq!(v4.reference, None);
    }
}
