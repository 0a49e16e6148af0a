//! The layouts `snapshot.bin` had before version 6, read and converted, never written:
//! version 5 (`ergsnap5`: no held samples), version 4 (`ergsnap4`: no changed reference),
//! version 3 (`ergsnap3`: the last metric), version 2 (`ergsnap2`: each agent's last
//! observation) and version 1 (no magic). Their agents' commands have no `acceleration` and
//! their agents no `velocity` (second-order dynamics came with version 4), so they keep the
//! command's layout of then, [`CommandV3`]. `snapshot.rs` converts each into the current
//! layout.

use ergodic_protocol::{Command, Observation, Pose};
use ergodic_session::AgentLast;
use serde::{Deserialize, Serialize};

use super::stored::StoredReference;
use super::train::TrainData;

/// A command as snapshots before version 4 stored it (the protocol's `Command` without
/// `acceleration`, field for field).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandV3 {
    /// Session id.
    pub session: String,
    /// The agent.
    pub agent: u32,
    /// Seq answered.
    pub seq: u64,
    /// Stamp echoed.
    pub stamp_ns: u64,
    /// Velocity.
    pub velocity: Vec<f64>,
    /// Next point.
    pub next: Vec<f64>,
    /// Next pose.
    pub pose: Option<Pose>,
    /// Metric.
    pub metric: f64,
    /// Compute time.
    pub compute_us: u32,
}

impl From<CommandV3> for Command {
    fn from(c: CommandV3) -> Self {
        Self {
            session: c.session,
            agent: c.agent,
            seq: c.seq,
            stamp_ns: c.stamp_ns,
            velocity: c.velocity,
            next: c.next,
            pose: c.pose,
            metric: c.metric,
            compute_us: c.compute_us,
            acceleration: None,
        }
    }
}

/// An agent as versions 2 and 3 stored it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentV3 {
    /// The agent.
    pub agent: u32,
    /// Its last command.
    pub command: CommandV3,
    /// The observation it answered.
    pub observation: Option<Observation>,
}

impl From<AgentV3> for AgentLast {
    fn from(a: AgentV3) -> Self {
        Self {
            agent: a.agent,
            command: a.command.into(),
            observation: a.observation,
            velocity: None,
        }
    }
}

/// `snapshot.bin`, version 3 (after `ergsnap3`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SnapshotFileV3 {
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
    pub agents: Vec<AgentV3>,
    /// The metric as last computed.
    pub metric: Option<f64>,
}

/// `snapshot.bin`, version 5 (after `ergsnap5`; no held samples: the batched update came
/// with version 6).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SnapshotFileV5 {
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
    /// The metric as last computed.
    pub metric: Option<f64>,
    /// The reference and W-hat, when a change made them differ from the stored request's.
    pub reference: Option<StoredReference>,
}

/// `snapshot.bin`, version 4 (after `ergsnap4`; no changed reference: references did not
/// change then).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SnapshotFileV4 {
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
    /// The metric as last computed.
    pub metric: Option<f64>,
}

/// `snapshot.bin`, version 2 (after `ergsnap2`; no metric).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SnapshotFileV2 {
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
    pub agents: Vec<AgentV3>,
}

/// `snapshot.bin`, version 1 (no magic; agents without observations).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SnapshotFileV1 {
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
    /// Each agent's last command (for answering a repeated state).
    pub agents: Vec<(u32, CommandV3)>,
}
