//! `ergodic replay FILE --mcap out.mcap`: a recording as an MCAP file that `ros2 bag` and
//! Foxglove open. Topics are the daemon's ROS 2 face's (`/<ns>/<session>/<leaf>`), messages
//! the same CDR as the face publishes: the state on `pose` and the command's desired pose on
//! `desired_pose` (`PoseStamped` for a pose session, `PointStamped` for a 3D point session),
//! `twist` (`TwistStamped`) and `metric` (`Float64`) for every session. Only what has no ROS
//! type is JSON (with a JSON Schema): the state and command of a point session of another
//! dimension, on `state` and `command`, and the resets, on `reset`. A message's log time is
//! the daemon's receive time (`daemon_ns`), its publish time and header stamp the robot's
//! (`stamp_ns`); sequence numbers count from 1 per channel (0 is MCAP's "none"). The file is
//! written beside its destination and renamed into place only once the replay succeeded.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use ergodic_engine::manifold::r6_to_pose;
use ergodic_protocol::recording::{RecordReference, RecordReset, RecordStep};
use ergodic_protocol::ros::cdr::MAX_FRAME_ID;
use ergodic_protocol::ros::{
    Float64, Header, PointStamped, PoseStamped, RosKeys, RosMessage, Time, TwistStamped,
    check_ros_session, convert, to_cdr_into,
};
use ergodic_protocol::{CheckedCreate, CreateSession, Observation, Pose};
use mcap::records::{MessageHeader, Metadata};
use serde::Serialize;
use serde_json::{Value, json};

/// The `--mcap` flags, checked before anything is read.
#[derive(Debug, Clone)]
pub struct McapOptions {
    path: PathBuf,
    keys: RosKeys,
    frame_id: String,
}

impl McapOptions {
    /// `--mcap PATH --ros-namespace NS --frame-id ID`; an error names the flag.
    pub fn new(path: PathBuf, namespace: &str, frame_id: &str) -> Result<Self> {
        let keys = RosKeys::new(namespace).map_err(|e| anyhow!("--ros-namespace: {e}"))?;
        if frame_id.is_empty() || frame_id.len() > MAX_FRAME_ID || frame_id.contains('\0') {
            bail!(
                "--frame-id {frame_id:?}: a frame's name must be 1 to {MAX_FRAME_ID} bytes \
                 without NUL"
            );
        }
        Ok(Self {
            path,
            keys,
            frame_id: frame_id.to_string(),
        })
    }

    /// The file to write.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// What was written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Written {
    /// Messages, on every channel.
    pub messages: u64,
    /// Channels.
    pub channels: u64,
}

/// One channel: its id and how many messages it has (a message's sequence number is its
/// place on the channel from 1, wrapping round to 1 after `u32::MAX`).
struct Channel {
    id: u16,
    count: u64,
}

/// The pose of a pose session's point (position, then the tangent at the session's base).
type PoseOfPoint = Box<dyn Fn(&[f64; 6]) -> Pose>;

/// How a session's states and desired poses are written.
enum Shape {
    /// A pose session: `PoseStamped`; a state sent as a point is mapped to its pose as the
    /// daemon maps a command's next point.
    Pose(PoseOfPoint),
    /// A 3D point session: `PointStamped`.
    Point,
    /// Any other session: the protocol's state and command as JSON.
    Json,
}

/// The file being written (`None` once finished or dropped) and a buffer for one message.
struct Out {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    buf: Vec<u8>,
}

impl Out {
    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>> {
        self.writer
            .as_mut()
            .ok_or_else(|| anyhow!("the MCAP file is closed"))
    }

    /// A schema (name, encoding, data) and a channel on `topic` with it.
    fn channel(&mut self, topic: &str, schema: (&str, &str, &[u8]), enc: &str) -> Result<Channel> {
        let w = self.writer()?;
        let (name, encoding, data) = schema;
        let schema = w.add_schema(name, encoding, data)?;
        let id = w.add_channel(schema, topic, enc, &BTreeMap::new())?;
        Ok(Channel { id, count: 0 })
    }

    /// A channel of ROS type `M`: schema encoding `ros2msg` (its definition), messages CDR.
    fn ros_channel<M: RosMessage>(&mut self, topic: &str) -> Result<Channel> {
        self.channel(
            topic,
            (M::ROS_TYPE, "ros2msg", M::DEFINITION.as_bytes()),
            "cdr",
        )
    }

    /// A JSON channel whose messages `schema` (a JSON Schema titled with its name) describes.
    fn json_channel(&mut self, topic: &str, schema: &Value) -> Result<Channel> {
        let name = schema["title"].as_str().unwrap_or_default();
        let data = schema.to_string();
        self.channel(topic, (name, "jsonschema", data.as_bytes()), "json")
    }

    /// Writes `self.buf` on `ch`.
    fn put(&mut self, ch: &mut Channel, log_time: u64, publish_time: u64) -> Result<()> {
        ch.count += 1;
        let header = MessageHeader {
            channel_id: ch.id,
            sequence: ((ch.count - 1) % u64::from(u32::MAX)) as u32 + 1,
            log_time,
            publish_time,
        };
        let w = self
            .writer
            .as_mut()
            .ok_or_else(|| anyhow!("the MCAP file is closed"))?;
        w.write_to_known_channel(&header, &self.buf)?;
        Ok(())
    }

    /// Writes a ROS message in CDR on `ch`.
    fn cdr<M: RosMessage>(
        &mut self,
        ch: &mut Channel,
        m: &M,
        log: u64,
        publish: u64,
    ) -> Result<()> {
        to_cdr_into(m, &mut self.buf);
        self.put(ch, log, publish)
    }

    /// Writes a value as JSON on `ch`.
    fn json<T: Serialize>(
        &mut self,
        ch: &mut Channel,
        v: &T,
        log: u64,
        publish: u64,
    ) -> Result<()> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, v)?;
        self.put(ch, log, publish)
    }
}

/// An MCAP file being written from a replay.
pub struct McapExport {
    out: Out,
    /// The file being written, renamed to `dest` by [`McapExport::finish`], removed if dropped.
    tmp: PathBuf,
    dest: PathBuf,
    keys: RosKeys,
    session: String,
    frame_id: String,
    dt: f64,
    shape: Shape,
    /// `pose` or `state`.
    state: Channel,
    /// `desired_pose` or `command`.
    command: Channel,
    twist: Channel,
    metric: Channel,
    /// Added at the first reset, so that a recording without one is CDR only.
    reset: Option<Channel>,
    reference: Option<Channel>,
}

impl McapExport {
    /// Starts the file for the session of `request` (`checked` is its validated form).
    pub fn start(
        opts: &McapOptions,
        request: &CreateSession,
        checked: &CheckedCreate,
    ) -> Result<Self> {
        let session = request.session.clone();
        check_ros_session(&session).map_err(|e| {
            anyhow!(
                "{e}: --mcap names its topics /<namespace>/<session>/<leaf> as the ROS 2 face does"
            )
        })?;
        let dims = checked.spec.domain.dim();
        let shape = match (checked.orientation, dims) {
            (Some((_, base)), _) => Shape::Pose(Box::new(move |v: &[f64; 6]| {
                let p = r6_to_pose(v, &base);
                let q = p.orientation.into_inner();
                Pose {
                    position: [p.position.x, p.position.y, p.position.z],
                    orientation: [q.w, q.i, q.j, q.k],
                }
            })),
            (None, 3) => Shape::Point,
            (None, _) => Shape::Json,
        };
        let dest = opts.path.clone();
        let mut name = dest
            .file_name()
            .ok_or_else(|| anyhow!("--mcap {}: not a file name", dest.display()))?
            .to_os_string();
        name.push(format!(".{}.partial", std::process::id()));
        let tmp = dest.with_file_name(name);
        let file = File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
        // From here on a failure drops `me`, which removes `tmp`.
        let mut me = Self {
            out: Out {
                writer: None,
                buf: Vec::new(),
            },
            tmp,
            dest,
            keys: opts.keys.clone(),
            session,
            frame_id: opts.frame_id.clone(),
            dt: checked.spec.dt,
            shape,
            state: Channel { id: 0, count: 0 },
            command: Channel { id: 0, count: 0 },
            twist: Channel { id: 0, count: 0 },
            metric: Channel { id: 0, count: 0 },
            reset: None,
            reference: None,
        };
        me.out.writer = Some(
            mcap::WriteOptions::new()
                .compression(None)
                .library(concat!("ergodic ", env!("CARGO_PKG_VERSION")))
                .create(BufWriter::new(file))?,
        );
        me.add_channels(request, dims)?;
        Ok(me)
    }

    /// The channels every step writes, in this order (ids 1 to 4), and the metadata record
    /// `ergodic` (the session, its create request as JSON, the frame).
    fn add_channels(&mut self, request: &CreateSession, dims: usize) -> Result<()> {
        let topic = |leaf: &str| self.keys.topic(&self.session, leaf);
        let (state, command, twist, metric) = (
            topic("pose"),
            topic("desired_pose"),
            topic("twist"),
            topic("metric"),
        );
        let out = &mut self.out;
        (self.state, self.command) = match &self.shape {
            Shape::Pose(_) => (
                out.ros_channel::<PoseStamped>(&state)?,
                out.ros_channel::<PoseStamped>(&command)?,
            ),
            Shape::Point => (
                out.ros_channel::<PointStamped>(&state)?,
                out.ros_channel::<PointStamped>(&command)?,
            ),
            Shape::Json => (
                out.json_channel(&topic("state"), &schemas::state(dims))?,
                out.json_channel(&topic("command"), &schemas::command(dims))?,
            ),
        };
        self.twist = out.ros_channel::<TwistStamped>(&twist)?;
        self.metric = out.ros_channel::<Float64>(&metric)?;
        out.writer()?.write_metadata(&Metadata {
            name: "ergodic".into(),
            metadata: BTreeMap::from([
                ("session".to_string(), self.session.clone()),
                ("request".to_string(), serde_json::to_string(request)?),
                ("frame_id".to_string(), self.frame_id.clone()),
            ]),
        })?;
        Ok(())
    }

    /// Writes a recorded step: its state, desired pose, twist and metric; an error names
    /// what in the record cannot be written (a recording that `--verify` would refuse).
    pub fn step(&mut self, s: &RecordStep) -> Result<()> {
        let (log, publish) = (s.daemon_ns, s.state.stamp_ns);
        let header = Header {
            stamp: Time::from_ns(publish),
            frame_id: self.frame_id.clone(),
        };
        let i = s.index;
        let c = &s.command;
        let out = &mut self.out;
        let state_orientation = match &self.shape {
            Shape::Pose(pose_of) => {
                let pose = match &s.state.observation {
                    Observation::Pose(p) => *p,
                    Observation::Point(v) => pose_of(v.as_slice().try_into().map_err(|_| {
                        anyhow!(
                            "record {i}: state.observation has {} coordinates, not 6",
                            v.len()
                        )
                    })?),
                };
                let desired = c.pose.ok_or_else(|| {
                    anyhow!("record {i}: command.pose is missing in a pose session")
                })?;
                let state = convert::pose_stamped(&pose, header.clone());
                out.cdr(&mut self.state, &state, log, publish)?;
                let desired = convert::pose_stamped(&desired, header.clone());
                out.cdr(&mut self.command, &desired, log, publish)?;
                Some(pose.orientation)
            }
            Shape::Point => {
                let three = |v: &[f64], what: &str| -> Result<[f64; 3]> {
                    v.try_into().map_err(|_| {
                        anyhow!("record {i}: {what} has {} coordinates, not 3", v.len())
                    })
                };
                let Observation::Point(p) = &s.state.observation else {
                    bail!(
                        "record {i}: state.observation is a pose in a session without an \
                         orientation"
                    );
                };
                let state = convert::point_stamped(&three(p, "state.observation")?, header.clone());
                out.cdr(&mut self.state, &state, log, publish)?;
                let next = convert::point_stamped(&three(&c.next, "command.next")?, header.clone());
                out.cdr(&mut self.command, &next, log, publish)?;
                None
            }
            Shape::Json => {
                out.json(&mut self.state, &s.state, log, publish)?;
                out.json(&mut self.command, c, log, publish)?;
                None
            }
        };
        let twist = convert::twist_of(state_orientation, c, self.dt, header);
        out.cdr(&mut self.twist, &twist, log, publish)?;
        out.cdr(&mut self.metric, &Float64 { data: c.metric }, log, publish)
    }

    /// Writes a reset (log and publish time: the daemon's; a reset has no robot stamp).
    pub fn reset(&mut self, r: &RecordReset) -> Result<()> {
        let ch = match &mut self.reset {
            Some(ch) => ch,
            None => {
                let topic = self.keys.topic(&self.session, "reset");
                self.reset
                    .insert(self.out.json_channel(&topic, &schemas::reset())?)
            }
        };
        let v = json!({"index": r.index, "daemon_ns": r.daemon_ns});
        self.out.json(ch, &v, r.daemon_ns, r.daemon_ns)
    }

    /// Writes a reference change as JSON (the recording's own `change`; it has no ROS type).
    pub fn reference(&mut self, r: &RecordReference) -> Result<()> {
        let ch = match &mut self.reference {
            Some(ch) => ch,
            None => {
                let topic = self.keys.topic(&self.session, "reference");
                self.reference
                    .insert(self.out.json_channel(&topic, &schemas::reference())?)
            }
        };
        let v = json!({"index": r.index, "daemon_ns": r.daemon_ns, "change": r.change});
        self.out.json(ch, &v, r.daemon_ns, r.daemon_ns)
    }

    /// Writes the summary (with its statistics) and puts the file in place.
    pub fn finish(mut self) -> Result<Written> {
        let mut w = self
            .out
            .writer
            .take()
            .ok_or_else(|| anyhow!("the MCAP file is closed"))?;
        w.finish()?;
        w.into_inner()
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("cannot write {}", self.tmp.display()))?;
        std::fs::rename(&self.tmp, &self.dest)
            .with_context(|| format!("cannot write {}", self.dest.display()))?;
        let all = [&self.state, &self.command, &self.twist, &self.metric];
        let all = all
            .into_iter()
            .chain(self.reset.as_ref())
            .chain(self.reference.as_ref());
        Ok(Written {
            messages: all.clone().map(|c| c.count).sum(),
            channels: all.count() as u64,
        })
    }
}

impl Drop for McapExport {
    /// An unfinished file (the replay failed) is removed: nothing is left beside `dest`.
    fn drop(&mut self) {
        drop(self.out.writer.take());
        let _ = std::fs::remove_file(&self.tmp);
    }
}

/// The JSON Schemas of the channels that have no ROS type.
mod schemas {
    use serde_json::{Value, json};

    /// Schema name of `state`.
    pub const STATE: &str = "ergodic/State";
    /// Schema name of `command`.
    pub const COMMAND: &str = "ergodic/Command";
    /// Schema name of `reset`.
    pub const RESET: &str = "ergodic/Reset";
    /// Schema name of `reference`.
    pub const REFERENCE: &str = "ergodic/ReferenceChange";

    const DRAFT: &str = "https://json-schema.org/draft/2020-12/schema";

    fn uint() -> Value {
        json!({"type": "integer", "minimum": 0})
    }

    fn vector(dims: usize) -> Value {
        json!({"type": "array", "items": {"type": "number"}, "minItems": dims, "maxItems": dims})
    }

    /// The protocol's `state` of a point session of `dims` dimensions (`velocity`, which
    /// second-order sessions read, only when the robot sent one).
    pub fn state(dims: usize) -> Value {
        json!({
            "$schema": DRAFT,
            "title": STATE,
            "description": "A robot's state as the daemon received it (the protocol's state message)",
            "type": "object",
            "properties": {
                "session": {"type": "string"},
                "agent": uint(),
                "seq": uint(),
                "stamp_ns": uint(),
                "observation": {
                    "type": "object",
                    "properties": {"point": vector(dims)},
                    "required": ["point"],
                    "additionalProperties": false
                },
                "velocity": vector(dims)
            },
            "required": ["session", "agent", "seq", "stamp_ns", "observation"],
            "additionalProperties": false
        })
    }

    /// The protocol's `command` of a point session of `dims` dimensions (`acceleration` only
    /// in a second-order session's).
    pub fn command(dims: usize) -> Value {
        json!({
            "$schema": DRAFT,
            "title": COMMAND,
            "description": "The daemon's command answering a state (the protocol's command message)",
            "type": "object",
            "properties": {
                "session": {"type": "string"},
                "agent": uint(),
                "seq": uint(),
                "stamp_ns": uint(),
                "velocity": vector(dims),
                "next": vector(dims),
                "pose": {"type": "null"},
                "metric": {"type": "number"},
                "compute_us": uint(),
                "acceleration": vector(dims)
            },
            "required": ["session", "agent", "seq", "stamp_ns", "velocity", "next", "pose",
                         "metric", "compute_us"],
            "additionalProperties": false
        })
    }

    /// A reset of the session's trajectory: its record index and the daemon's time.
    pub fn reset() -> Value {
        json!({
            "$schema": DRAFT,
            "title": RESET,
            "description": "The session's trajectory was reset (its record index and the daemon's time)",
            "type": "object",
            "properties": {"index": uint(), "daemon_ns": uint()},
            "required": ["index", "daemon_ns"],
            "additionalProperties": false
        })
    }

    /// A reference change: its record index, the daemon's time, and the change as the
    /// recording holds it (`{"update": ...}` or `{"absences": [...]}`, protocol README).
    pub fn reference() -> Value {
        json!({
            "$schema": DRAFT,
            "title": REFERENCE,
            "description": "The session's reference changed between two steps",
            "type": "object",
            "properties": {"index": uint(), "daemon_ns": uint(), "change": {"type": "object"}},
            "required": ["index", "daemon_ns", "change"],
            "additionalProperties": false
        })
    }
}
