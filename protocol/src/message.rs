//! The messages. Every one travels inside an [`Envelope`] that carries the protocol version.

use ergodic_engine::spec::{ReferenceSpec, Spec};
use serde::{Deserialize, Serialize};

/// The protocol version this crate speaks; a message with any other is refused. Version 2
/// changed the wire (README, "Changes in version 2"), so version-1 peers are refused by name.
pub const VERSION: u16 = 2;

/// What crosses the wire: a version and one message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Envelope {
    /// Always [`VERSION`] for messages this crate writes.
    pub version: u16,
    /// The message.
    pub message: Message,
}

impl Envelope {
    /// A message in an envelope of the current version.
    pub fn new(message: Message) -> Self {
        Self {
            version: VERSION,
            message,
        }
    }
}

/// Every message, requests and replies alike.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Message {
    /// Create a session (admin, request).
    CreateSession(CreateSession),
    /// A session's description (reply to create and info).
    SessionInfo(SessionInfo),
    /// An observed state (robot -> daemon).
    State(State),
    /// The command answering a state (daemon -> robot).
    Command(Command),
    /// Ask for a session's description (admin, request).
    Info(SessionRef),
    /// Forget a session's trajectory: W(t) = 0, t = 0 (admin, request).
    Reset(SessionRef),
    /// Write a session's snapshot now (admin, request).
    Snapshot(SessionRef),
    /// Delete a session (admin, request).
    Delete(SessionRef),
    /// List the sessions (admin, request).
    List,
    /// The sessions (reply to list).
    Sessions(Vec<SessionSummary>),
    /// Ask for the daemon's counters (admin, request).
    GetStats,
    /// The daemon's counters (reply to get_stats).
    Stats(Stats),
    /// A request that changed something succeeded (reply to reset, snapshot, delete).
    Done(SessionRef),
    /// A request failed, or an input was refused.
    Error(ErrorReply),
    /// Replace a session's reference (admin, request; appended within version 2, so the
    /// variants before it keep their bincode indices).
    UpdateReference(UpdateReference),
    /// A sensor looked and saw nothing: lower the reference there (admin, request).
    ObserveAbsence(ObserveAbsence),
}

impl ErrorCode {
    /// The code's name on the wire (`unknown_session`).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Malformed => "malformed",
            Self::UnsupportedVersion => "unsupported_version",
            Self::UnknownSession => "unknown_session",
            Self::SessionExists => "session_exists",
            Self::InvalidSpec => "invalid_spec",
            Self::InvalidState => "invalid_state",
            Self::TooLarge => "too_large",
            Self::Unavailable => "unavailable",
            Self::WrongKey => "wrong_key",
            Self::Internal => "internal",
            Self::SeqReused => "seq_reused",
        }
    }
}

impl Message {
    /// The message's name on the wire (its JSON tag): what an error calls it.
    pub fn name(&self) -> &'static str {
        match self {
            Self::CreateSession(_) => "create_session",
            Self::SessionInfo(_) => "session_info",
            Self::State(_) => "state",
            Self::Command(_) => "command",
            Self::Info(_) => "info",
            Self::Reset(_) => "reset",
            Self::Snapshot(_) => "snapshot",
            Self::Delete(_) => "delete",
            Self::List => "list",
            Self::Sessions(_) => "sessions",
            Self::GetStats => "get_stats",
            Self::Stats(_) => "stats",
            Self::Done(_) => "done",
            Self::Error(_) => "error",
            Self::UpdateReference(_) => "update_reference",
            Self::ObserveAbsence(_) => "observe_absence",
        }
    }
}

/// Names a session.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionRef {
    /// Session id: 1-64 of `[A-Za-z0-9_-]`.
    pub session: String,
}

/// Which three consecutive dimensions hold an orientation, as the tangent vector
/// `Log_base(q)` (paper eqs. 9-14), and the base quaternion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Orientation {
    /// Index of the first of the three tangent dimensions.
    pub first_dim: u32,
    /// The base (mean) quaternion, `[w, x, y, z]`.
    pub base: [f64; 4],
}

/// Create a session from a spec (the engine's spec: domain, basis, reference, controller).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    /// Session id: 1-64 of `[A-Za-z0-9_-]`.
    pub session: String,
    /// The exploration spec. In JSON an object with the TOML's tables; in bincode, that
    /// object's JSON text as a string.
    #[serde(with = "json_in_binary")]
    pub spec: Spec,
    /// Set when three dimensions are an orientation; states and commands may then carry poses.
    #[serde(deserialize_with = "present")]
    pub orientation: Option<Orientation>,
}

/// Replace a session's reference, in its domain and basis: a new mixture, samples to fit, or
/// uniform. The new W-hat is computed off the step thread and swapped in between two steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UpdateReference {
    /// Session id.
    pub session: String,
    /// The new reference, as a spec's `[reference]` table. In JSON an object; in bincode, that
    /// object's JSON text as a string.
    #[serde(with = "json_in_binary")]
    pub reference: ReferenceSpec,
    /// Keep W(t), the robot's history, and the time (`true`); or start afresh on the new
    /// reference, as a session created with it would (`false`).
    pub keep_history: bool,
}

/// A sensor looked at `center` and saw nothing: the reference p becomes
/// p (1 - p_detect exp(-|(x - center) / sigma|^2 / 2)), renormalised (a Bayesian search
/// update with a smooth footprint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserveAbsence {
    /// Session id.
    pub session: String,
    /// Where the sensor looked, domain units (one per dimension).
    pub center: Vec<f64>,
    /// The footprint's standard deviation per axis, domain units.
    pub sigma: Vec<f64>,
    /// The probability that the sensor would have seen a target at the centre, in [0, 1].
    pub p_detect: f64,
}

/// What a session holds and what it cost to build.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionInfo {
    /// Session id.
    pub session: String,
    /// Dimension.
    pub dims: u32,
    /// Lower corner of the domain.
    pub lower: Vec<f64>,
    /// Upper corner of the domain.
    pub upper: Vec<f64>,
    /// The spec's start point (`controller.x0`).
    pub x0: Vec<f64>,
    /// Control time step, seconds.
    pub dt: f64,
    /// Speed, domain units per second.
    pub u_max: f64,
    /// Bond ranks of W-hat.
    pub what_ranks: Vec<u32>,
    /// Parameters of W-hat in TT form.
    pub what_params: u64,
    /// Rank cap of W(t).
    pub w_max_rank: u32,
    /// Current bond ranks of W(t).
    pub w_ranks: Vec<u32>,
    /// Preprocessing wall time, microseconds.
    pub preprocess_us: u64,
    /// Steps taken so far.
    pub steps: u64,
    /// Commands this session sent whose state could not be written to the log (only in the
    /// degraded mode, `log_failure = "continue"`; a kill -9 loses them).
    pub unlogged: u64,
}

/// A short line per session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionSummary {
    /// Session id.
    pub session: String,
    /// Dimension.
    pub dims: u32,
    /// Steps taken so far.
    pub steps: u64,
    /// The node (daemon) that owns it.
    pub node: String,
}

/// A 6D pose: position and unit quaternion `[w, x, y, z]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Position.
    pub position: [f64; 3],
    /// Orientation, `[w, x, y, z]` (q and -q are the same rotation).
    pub orientation: [f64; 4],
}

/// What the robot observed: a point of the domain, or (for sessions with an orientation) a
/// pose that the daemon maps to the domain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Observation {
    /// A point in the domain's own units, one coordinate per dimension.
    Point(Vec<f64>),
    /// A pose (6D sessions with an orientation).
    Pose(Pose),
}

/// An observed state.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct State {
    /// Session id.
    pub session: String,
    /// Which robot of the session (several may share one W(t)).
    pub agent: u32,
    /// The robot's sequence number; the command answering it carries the same.
    pub seq: u64,
    /// The robot's timestamp, nanoseconds (any epoch; echoed, never interpreted).
    pub stamp_ns: u64,
    /// The observation.
    pub observation: Observation,
    /// The robot's velocity, domain units per second (for a pose session, the position's
    /// and the tangent orientation's rates, as the domain's six coordinates): read by
    /// second-order sessions only. In JSON it may be left out, unlike the other optional
    /// fields, and is left out when absent, so clients and recordings from before it are
    /// unchanged; bincode always carries it (`00` when absent).
    #[serde(default)]
    pub velocity: Option<Vec<f64>>,
}

/// The command answering a state.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Command {
    /// Session id.
    pub session: String,
    /// The agent the state came from.
    pub agent: u32,
    /// Sequence number of the state answered.
    pub seq: u64,
    /// Timestamp of the state answered, echoed.
    pub stamp_ns: u64,
    /// Velocity, domain units per second.
    pub velocity: Vec<f64>,
    /// Next desired point, in the domain.
    pub next: Vec<f64>,
    /// Next desired pose, for sessions with an orientation.
    #[serde(deserialize_with = "present")]
    pub pose: Option<Pose>,
    /// Ergodic metric after this state.
    pub metric: f64,
    /// Time the daemon spent on the step, microseconds.
    pub compute_us: u32,
    /// The commanded acceleration, domain units per second squared: second-order sessions
    /// only (`velocity` is then the velocity after the step). In JSON it is left out when
    /// absent (and may be), so a first-order session's commands are as before it existed;
    /// bincode always carries it (`00` when absent).
    #[serde(default)]
    pub acceleration: Option<Vec<f64>>,
}

/// Counters of a daemon.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stats {
    /// Sessions alive.
    pub sessions: u64,
    /// States accepted.
    pub states: u64,
    /// Commands sent.
    pub commands: u64,
    /// Inputs refused, all reasons.
    pub rejected: u64,
    /// Inputs that did not decode.
    pub malformed: u64,
    /// States dropped because a queue was full.
    pub dropped: u64,
    /// States answered as retries (the agent's last seq and observation again).
    pub retries: u64,
    /// Commands sent whose state could not be written to the log (degraded mode only).
    pub unlogged: u64,
    /// Closed recording files deleted by the recording retention.
    pub recordings_pruned: u64,
    /// How long each stage of the control path took, per step, since the daemon started
    /// (the README lists the stages): one histogram each, in a fixed order.
    pub stages: Vec<StageTimes>,
    /// The node (daemon) these counters are of.
    pub node: String,
    /// Its standby's and its own following of another daemon (`[standby]`).
    pub standby: StandbyStats,
}

/// A daemon as an owner followed by a standby, and as a standby following an owner. Names are
/// empty where there is none.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StandbyStats {
    /// The daemon that follows this one.
    pub followed_by: String,
    /// Its mode: `sync` (commands wait for its copy) or `async`.
    pub followed_mode: String,
    /// This daemon's sessions whose copy on the standby is up to date (in sync mode their
    /// commands wait for it; the others' do not until their copy is).
    pub in_step: u64,
    /// Batches of records sent to the standby and answered.
    pub batches: u64,
    /// Whole copies of a session sent (a new standby, a new session, or a gap).
    pub copies: u64,
    /// Batches the standby did not answer in time, or refused.
    pub failures: u64,
    /// The daemon this one follows.
    pub follows: String,
    /// Copies of its sessions this daemon holds.
    pub held: u64,
    /// Sessions this daemon took over.
    pub taken_over: u64,
    /// States the taken-over sessions missed (`async`): on each agent's first state after
    /// the takeover, how far its seq jumped past the last state the copy held.
    pub states_lost: u64,
    /// The owner computes with other vector kernels than this daemon: after a takeover the
    /// commands are close to, not bit for bit, what the owner's would have been.
    pub other_arch: bool,
}

/// The durations of one stage of the control path: a histogram with log-spaced buckets.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageTimes {
    /// The stage's name.
    pub stage: String,
    /// Steps timed.
    pub count: u64,
    /// Their total duration, nanoseconds.
    pub sum_ns: u64,
    /// The longest, nanoseconds.
    pub max_ns: u64,
    /// The buckets that hold any step, in ascending order.
    pub buckets: Vec<StageBucket>,
}

/// One bucket of a [`StageTimes`]: `count` steps took at least `lo_ns` and less than
/// `hi_ns`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageBucket {
    /// Lower bound, nanoseconds (inclusive).
    pub lo_ns: u64,
    /// Upper bound, nanoseconds (exclusive).
    pub hi_ns: u64,
    /// Steps in it.
    pub count: u64,
}

impl StageTimes {
    /// The duration below which a fraction `p` (0 to 1) of the steps fell, nanoseconds,
    /// interpolated linearly inside its bucket and never above the maximum; 0 with no step.
    pub fn quantile_ns(&self, p: f64) -> f64 {
        let total: u64 = self.buckets.iter().map(|b| b.count).sum();
        if total == 0 {
            return 0.0;
        }
        let rank = p.clamp(0.0, 1.0) * total as f64;
        let mut below = 0u64;
        for b in &self.buckets {
            let upto = below + b.count;
            if upto as f64 >= rank {
                let within = (rank - below as f64) / b.count.max(1) as f64;
                let v = b.lo_ns as f64 + within * (b.hi_ns - b.lo_ns) as f64;
                return v.min(self.max_ns as f64);
            }
            below = upto;
        }
        self.max_ns as f64
    }
}

/// Why something was refused, by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The bytes are not a message (bad encoding, trailing bytes, wrong sizes).
    Malformed,
    /// The message's version is not [`VERSION`].
    UnsupportedVersion,
    /// No session has this id.
    UnknownSession,
    /// A session with this id exists already.
    SessionExists,
    /// The spec of a create request is invalid.
    InvalidSpec,
    /// A state is invalid (size, non-finite, far outside the domain).
    InvalidState,
    /// A size is over the daemon's limits.
    TooLarge,
    /// The daemon is overloaded or shutting down; try again.
    Unavailable,
    /// The message is valid but not a request on this key.
    WrongKey,
    /// A failure inside the daemon.
    Internal,
    /// A state reuses its agent's last applied seq with another observation or velocity (a
    /// client bug: a retry repeats both bit for bit).
    SeqReused,
}

/// A structured error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorReply {
    /// What kind of failure.
    pub code: ErrorCode,
    /// What was wrong and where, for a person.
    pub message: String,
    /// The offending field, dotted (`controller.x0[1]`, `observation[2]`), when there is one.
    #[serde(deserialize_with = "present")]
    pub field: Option<String>,
    /// Sequence number of the offending state, when there is one.
    #[serde(deserialize_with = "present")]
    pub seq: Option<u64>,
}

impl ErrorReply {
    /// An error without field or sequence number.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
            field: None,
            seq: None,
        }
    }

    /// Names the offending field.
    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// Names the offending state's sequence number.
    pub fn with_seq(mut self, seq: u64) -> Self {
        self.seq = Some(seq);
        self
    }
}

/// Serializes a struct's fields in order; `$opt`, its last field, is left out of JSON (and
/// every human-readable format) when `None`, and always written in bincode.
macro_rules! serialize_with_optional_last {
    ($ty:ident, $name:literal, [$($field:ident),*], $opt:ident) => {
        impl Serialize for $ty {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                use serde::ser::SerializeStruct;
                let skip = s.is_human_readable() && self.$opt.is_none();
                let n = [$(stringify!($field)),*].len() + usize::from(!skip);
                let mut st = s.serialize_struct($name, n)?;
                $(st.serialize_field(stringify!($field), &self.$field)?;)*
                if skip {
                    st.skip_field(stringify!($opt))?;
                } else {
                    st.serialize_field(stringify!($opt), &self.$opt)?;
                }
                st.end()
            }
        }
    };
}

serialize_with_optional_last!(
    State,
    "State",
    [session, agent, seq, stamp_ns, observation],
    velocity
);
serialize_with_optional_last!(
    Command,
    "Command",
    [
        session, agent, seq, stamp_ns, velocity, next, pose, metric, compute_us
    ],
    acceleration
);

/// An optional field that must be present: serde would read a missing `Option` as `None`, but
/// decoding is strict, so an absent value is written `null` (JSON) or `00` (bincode), never
/// left out (a `deserialize_with` field has no implicit default).
fn present<'de, D: serde::Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
) -> Result<Option<T>, D::Error> {
    Option::<T>::deserialize(d)
}

/// A spec (or a reference) as an object in human-readable formats (JSON) and as its JSON text
/// in binary ones (bincode cannot carry the spec's tagged and untagged enums directly).
mod json_in_binary {
    use serde::de::DeserializeOwned;
    use serde::{
        Deserialize, Deserializer, Serialize, Serializer, de::Error as _, ser::Error as _,
    };

    pub fn serialize<S: Serializer, T: Serialize>(v: &T, s: S) -> Result<S::Ok, S::Error> {
        if s.is_human_readable() {
            v.serialize(s)
        } else {
            let text = serde_json::to_string(v).map_err(S::Error::custom)?;
            text.serialize(s)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>, T: DeserializeOwned>(
        d: D,
    ) -> Result<T, D::Error> {
        if d.is_human_readable() {
            T::deserialize(d)
        } else {
            let text = String::deserialize(d)?;
            // The same strict JSON as a JSON envelope's (no repeated keys), refused in the
            // codec's words for malformed input (`CodecError::Malformed`).
            let value = crate::strict_json::parse(text.as_bytes())
                .map_err(|e| D::Error::custom(format!("malformed message: {e}")))?;
            serde_json::from_value(value).map_err(D::Error::custom)
        }
    }
}
