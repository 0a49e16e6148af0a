//! The ROS 2 face (`[ros2] enabled = true`): the same sessions on ROS-shaped keys, as
//! `zenoh-bridge-ros2dds` maps ROS 2 topics onto Zenoh (`/<ns>/<session>/pose` is the key
//! `<ns>/<session>/pose`), with the messages in CDR. A pose arrives on `pose`
//! (`geometry_msgs/msg/PoseStamped`, or `PointStamped` for a 3D point session), becomes a
//! state of agent 0 whose seq is its header stamp in nanoseconds, and goes through the same
//! queue, validation, log, retry rule and recording as a native state; its command goes out
//! on `desired_pose`, `twist` and `metric`, a refusal on `error` (a `std_msgs/msg/String`
//! holding the error's JSON). The rules are in the README's ROS 2 section.

use std::time::Instant;

use ergodic_protocol::ros::{Header, PointStamped, PoseStamped, RosKeys, convert, from_cdr};
use ergodic_protocol::{ErrorCode, ErrorReply, Observation, Pose, State};
use zenoh::Wait;
use zenoh::sample::Sample;

use crate::answer::error_bytes;
use crate::context::Context;
use crate::job::{Arrival, Job, RosShape, Route};
use crate::stats::Stage;

/// A ROS message decoded into a state of agent 0 (seq and stamp: the header stamp in ns),
/// and the header to echo.
fn state_of(shape: RosShape, session: &str, bytes: &[u8]) -> Result<(State, Header), ErrorReply> {
    let malformed = |what: &str, e: &dyn std::fmt::Display| {
        ErrorReply::new(ErrorCode::Malformed, format!("{what}: {e}"))
    };
    let (header, observation) = match shape {
        RosShape::Pose => {
            let m: PoseStamped = from_cdr(bytes)
                .map_err(|e| malformed("not a CDR geometry_msgs/msg/PoseStamped", &e))?;
            let pose: Pose = convert::pose_of(&m);
            (m.header, Observation::Pose(pose))
        }
        RosShape::Point => {
            let m: PointStamped = from_cdr(bytes)
                .map_err(|e| malformed("not a CDR geometry_msgs/msg/PointStamped", &e))?;
            (m.header, Observation::Point(m.point.to_vec()))
        }
        RosShape::Unsupported => {
            return Err(ErrorReply::new(
                ErrorCode::WrongKey,
                format!(
                    "session {session:?} has no ROS 2 face: it serves pose sessions \
                     (PoseStamped) and 3-dimensional point sessions (PointStamped) only"
                ),
            ));
        }
    };
    let stamp = header.stamp.to_ns().map_err(|e| {
        ErrorReply::new(
            ErrorCode::InvalidState,
            format!("header.stamp: {e} (the stamp is the state's seq: it must be a time)"),
        )
        .with_field("header.stamp")
    })?;
    let state = State {
        session: session.to_string(),
        agent: 0,
        seq: stamp,
        stamp_ns: stamp,
        observation,
        velocity: None,
    };
    Ok((state, header))
}

/// A pose published on a session's ROS 2 `pose` key.
pub(crate) fn on_pose(ctx: &Context, keys: &RosKeys, sample: Sample) {
    let received = Instant::now();
    let key = sample.key_expr().as_str();
    let Some(session) = keys.session_of(key, "pose") else {
        return;
    };
    let refusal = match ctx.unready() {
        Some(e) => e,
        None => match enqueue(ctx, session, &sample, received) {
            Ok(()) => return,
            // A flood of full-queue drops is counted (in `dropped`), not answered one by one.
            Err(e) if e.code == ErrorCode::Unavailable => return,
            Err(e) => e,
        },
    };
    if !ctx.answers_for(Some(session)) {
        return;
    }
    let refusal = ctx.unless_owner_down(refusal, Some(session));
    ctx.count_refusal(&refusal);
    let _ = ctx
        .zenoh
        .put(keys.error(session), error_bytes(refusal))
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .wait();
}

/// Decodes the pose for its session's shape and queues it.
fn enqueue(
    ctx: &Context,
    session: &str,
    sample: &Sample,
    received: Instant,
) -> Result<(), ErrorReply> {
    let shape = ctx.ros_shape(session)?;
    let bytes = sample.payload().to_bytes();
    let (state, header) = state_of(shape, session, &bytes)?;
    let seq = state.seq;
    let queued = Instant::now();
    ctx.counters
        .stages
        .record(Stage::Ingress, queued.duration_since(received));
    ctx.enqueue(
        session,
        Job::State {
            state,
            route: Route::Ros(header),
            arrival: Arrival { received, queued },
        },
    )
    .map_err(|(e, _)| e.with_seq(seq))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use crate::answer::command_bytes;
    use ergodic_protocol::Command;
    use ergodic_protocol::ros::{Float64, StringMsg, Time, TwistStamped, to_cdr};

    fn header() -> Header {
        Header {
            stamp: Time {
                sec: 3,
                nanosec: 250,
            },
            frame_id: "world".into(),
        }
    }

    #[test]
    fn the_shape_follows_the_orientation_and_the_dimension() {
        assert_eq!(RosShape::of(6, true), RosShape::Pose);
        assert_eq!(RosShape::of(3, false), RosShape::Point);
        assert_eq!(RosShape::of(2, false), RosShape::Unsupported);
        assert_eq!(RosShape::of(6, false), RosShape::Unsupported);
    }

    #[test]
    fn a_pose_becomes_a_state_of_agent_0_whose_seq_is_its_stamp() {
        let msg = PoseStamped {
            header: header(),
            position: [0.5, -0.25, 0.125],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        };
        let (state, h) = state_of(RosShape::Pose, "arm1", &to_cdr(&msg)).unwrap();
        assert_eq!(h, header());
        assert_eq!(
            (state.agent, state.seq, state.stamp_ns),
            (0, 3_000_000_250, 3_000_000_250)
        );
        let Observation::Pose(p) = state.observation else {
            panic!("a pose session takes poses")
        };
        assert_eq!(p.position, [0.5, -0.25, 0.125]);
        assert_eq!(p.orientation, [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn a_point_session_takes_points_and_refusals_say_what() {
        let msg = PointStamped {
            header: header(),
            point: [1.0, 2.0, 3.0],
        };
        let (state, _) = state_of(RosShape::Point, "p", &to_cdr(&msg)).unwrap();
        assert_eq!(state.observation, Observation::Point(vec![1.0, 2.0, 3.0]));
        // A point sent to a pose session does not decode as a pose.
        let e = state_of(RosShape::Pose, "p", &to_cdr(&msg)).unwrap_err();
        assert_eq!(e.code, ErrorCode::Malformed);
        assert!(e.message.contains("PoseStamped"), "{}", e.message);
        let e = state_of(RosShape::Unsupported, "flat", &to_cdr(&msg)).unwrap_err();
        assert!(e.message.contains("no ROS 2 face"), "{}", e.message);
        // A stamp before 1970 cannot be a seq.
        let mut neg = msg.clone();
        neg.header.stamp.sec = -1;
        let e = state_of(RosShape::Point, "p", &to_cdr(&neg)).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("header.stamp"));
    }

    #[test]
    fn a_command_is_published_with_the_header_echoed_and_an_error_as_json() {
        let cmd = Command {
            session: "p".into(),
            agent: 0,
            seq: 3_000_000_250,
            stamp_ns: 3_000_000_250,
            velocity: vec![0.25, -0.5, 1.0],
            next: vec![1.0, 2.0, 3.5],
            pose: None,
            metric: 0.125,
            compute_us: 42,
            acceleration: None,
        };
        let out = command_bytes(&cmd, &header(), None, 0.01);
        let p: PointStamped = from_cdr(&out.desired).unwrap();
        assert_eq!((p.header, p.point), (header(), [1.0, 2.0, 3.5]));
        let t: TwistStamped = from_cdr(&out.twist).unwrap();
        assert_eq!((t.linear, t.angular), ([0.25, -0.5, 1.0], [0.0; 3]));
        let m: Float64 = from_cdr(&out.metric).unwrap();
        assert_eq!(m.data.to_bits(), 0.125f64.to_bits());

        let e = ErrorReply::new(ErrorCode::SeqReused, "again").with_seq(7);
        let s: StringMsg = from_cdr(&error_bytes(e)).unwrap();
        let v: serde_json::Value = serde_json::from_str(&s.data).unwrap();
        assert_eq!(v["message"]["error"]["code"], "seq_reused");
        assert_eq!(v["message"]["error"]["seq"], 7);
    }
}
