//! `ergodic replay --mcap`: recordings made without the daemon (the session model steps them
//! and the daemon's recorder writes them, as in `replay.rs`), exported by the real binary and
//! read back with the `mcap` crate and with the independent reader, `scripts/mcap_check.py`
//! (`mcap_read.rs` has both): channels, schemas, counts, times, sequence numbers and
//! messages against what the recording says, bit for bit.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::Arc;

use ergodic_daemon::recording::{RecordingSettings, Recordings};
use ergodic_daemon::stats::{Counters, SystemClock};
use ergodic_engine::manifold::r6_to_pose;
use ergodic_protocol::recording::{RecordLine, RecordReset, RecordStep};
use ergodic_protocol::ros::{Float64, from_cdr};
use ergodic_protocol::{
    CreateSession, Limits, Observation, Orientation, Pose, State, check_create,
};
use ergodic_session::{Session, compute_what};
use serde_json::{Value, json};

use crate::common::{bin, ok, tmpdir};
use crate::mcap_read::{
    Expected, check_with_python, check_with_rust, header, pose_json, python_with_mcap, xyz,
};

/// The robot's stamps: 10 ms apart, from a Unix time in 2023 (its seconds fit a ROS `Time`).
const STAMP0: u64 = 1_700_000_000_123_456_789;
/// The daemon's receive times: 10.000123 ms apart, a little after the stamps.
const DAEMON0: u64 = 1_700_000_000_200_000_000;

fn request(session: &str, spec: &str, orientation: Option<Orientation>) -> CreateSession {
    CreateSession {
        session: session.into(),
        spec: serde_json::from_str(spec).unwrap(),
        orientation,
    }
}

/// A 2D session (two agents take turns).
fn flat(session: &str) -> CreateSession {
    request(
        session,
        r#"{"domain": {"lower": [0.0, 0.0], "upper": [2.0, 1.0]}, "basis": {"k": 6, "quadrature": 12},
            "reference": {"kind": "gmm", "weights": [0.6, 0.4], "means": [[0.5, 0.3], [1.4, 0.7]],
                "covariances": [[[0.02, 0.0], [0.0, 0.01]], [[0.04, 0.0], [0.0, 0.008]]]},
            "controller": {"u_max": 0.2, "dt": 0.01, "x0": [1.0, 0.5], "metric_every": 3}}"#,
        None,
    )
}

/// A 3D point session.
fn cube() -> CreateSession {
    request(
        "cube",
        r#"{"domain": {"lower": [0.0, 0.0, 0.0], "upper": [1.0, 1.0, 1.0]}, "basis": {"k": 6},
            "reference": {"kind": "uniform"},
            "controller": {"u_max": 0.1, "dt": 0.02, "x0": [0.5, 0.5, 0.0]}}"#,
        None,
    )
}

/// A 6D pose session whose base is a rotation far from the identity.
fn arm() -> CreateSession {
    request(
        "arm",
        r#"{"domain": {"lower": [0.3, -0.2, 0.0, -0.5, -0.5, -0.5], "upper": [0.7, 0.2, 0.4, 0.5, 0.5, 0.5]},
            "basis": {"k": 4}, "reference": {"kind": "uniform"},
            "controller": {"u_max": 0.05, "dt": 0.01, "x0": [0.5, 0.0, 0.2, 0.0, 0.0, 0.0]}}"#,
        Some(Orientation {
            first_dim: 3,
            base: [0.6, 0.0, 0.8, 0.0],
        }),
    )
}

/// A recording of `steps` steps of `req` (agents taking turns, a reset at `reset_at`), made
/// as the daemon makes it, in `dir`; its part 0 and every line after the create line. A pose
/// session's robot reports its pose, except every 5th state, which is its point.
fn record(
    dir: &Path,
    req: CreateSession,
    steps: u64,
    agents: u32,
    reset_at: Option<u64>,
) -> (PathBuf, Vec<RecordLine>) {
    let _ = std::fs::remove_dir_all(dir);
    let req = ergodic_session::pin_new(req);
    let checked = check_create(&req, &Limits::default()).unwrap();
    let (what, us) = compute_what(&checked, &ergodic_engine::cancel::Cancel::new()).unwrap();
    let pose_session = req.orientation.is_some();
    let x0 = req.spec.controller.x0.clone();
    let mut session = Session::new(checked, req.clone(), what, us).unwrap();
    let recs = Recordings::new(
        dir.to_path_buf(),
        RecordingSettings::default(),
        Arc::new(SystemClock),
        Arc::new(Counters::default()),
    );
    let mut rec = recs.create(&req).unwrap();
    let mut last: Vec<(Vec<f64>, Option<Pose>)> = vec![(x0, None); agents as usize];
    let mut lines = Vec::new();
    let mut index = 0;
    let mut put = |line: RecordLine, lines: &mut Vec<RecordLine>| {
        let mut v = serde_json::to_vec(&line).unwrap();
        v.push(b'\n');
        rec.append(line.index().unwrap(), &v).unwrap();
        lines.push(line);
    };
    for i in 0..steps {
        if Some(i) == reset_at {
            session.reset();
            let daemon_ns = DAEMON0 + i * 10_000_123 - 5_000;
            put(
                RecordLine::Reset(RecordReset { index, daemon_ns }),
                &mut lines,
            );
            index += 1;
        }
        let agent = i as u32 % agents;
        let (point, pose) = &last[agent as usize];
        let observation = match pose {
            Some(p) if pose_session && i % 5 != 0 => Observation::Pose(*p),
            _ => Observation::Point(point.clone()),
        };
        let state = State {
            session: req.session.clone(),
            agent,
            seq: i,
            stamp_ns: STAMP0 + i * 10_000_000,
            observation,
            velocity: None,
        };
        let point = session.check(&state).unwrap();
        let mut command = session
            .apply(
                agent,
                state.seq,
                state.stamp_ns,
                Some(&state.observation),
                &point,
            )
            .unwrap()
            .clone();
        command.compute_us = 11;
        last[agent as usize] = (command.next.clone(), command.pose);
        let daemon_ns = DAEMON0 + i * 10_000_123;
        put(
            RecordLine::Step(RecordStep {
                index,
                daemon_ns,
                state,
                point,
                command,
            }),
            &mut lines,
        );
        index += 1;
    }
    let first = rec.first_part();
    rec.finish();
    (first, lines)
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().unwrap()
}

/// The channels of a recording as `--mcap` should write them, from the recording alone.
fn expected(req: &CreateSession, lines: &[RecordLine], ns: &str, frame: &str) -> Vec<Expected> {
    let topic = |leaf: &str| format!("/{ns}/{}/{leaf}", req.session);
    let dims = req.spec.domain.lower.len();
    let base = check_create(req, &Limits::unlimited()).unwrap().orientation;
    const POSE: &str = "geometry_msgs/msg/PoseStamped";
    const POINT: &str = "geometry_msgs/msg/PointStamped";
    let ((sleaf, sschema), (cleaf, cschema), schema_encoding, encoding) =
        match (req.orientation.is_some(), dims) {
            (true, _) => (("pose", POSE), ("desired_pose", POSE), "ros2msg", "cdr"),
            (false, 3) => (("pose", POINT), ("desired_pose", POINT), "ros2msg", "cdr"),
            _ => (
                ("state", "ergodic/State"),
                ("command", "ergodic/Command"),
                "jsonschema",
                "json",
            ),
        };
    let chan = |leaf: &str, schema: &'static str, schema_encoding, encoding| Expected {
        topic: topic(leaf),
        schema,
        schema_encoding,
        encoding,
        messages: vec![],
    };
    let mut state = chan(sleaf, sschema, schema_encoding, encoding);
    let mut command = chan(cleaf, cschema, schema_encoding, encoding);
    let mut twist = chan("twist", "geometry_msgs/msg/TwistStamped", "ros2msg", "cdr");
    let mut metric = chan("metric", "std_msgs/msg/Float64", "ros2msg", "cdr");
    let mut reset = chan("reset", "ergodic/Reset", "jsonschema", "json");
    for line in lines {
        match line {
            RecordLine::Step(s) => {
                let (log, stamp) = (s.daemon_ns, s.state.stamp_ns);
                let c = &s.command;
                let (st, cmd) = match (&s.state.observation, &base) {
                    (Observation::Pose(p), _) => (
                        pose_json(stamp, frame, p),
                        pose_json(stamp, frame, &c.pose.unwrap()),
                    ),
                    (Observation::Point(v), Some((_, base))) => {
                        let p = r6_to_pose(v.as_slice().try_into().unwrap(), base);
                        let q = p.orientation.into_inner();
                        let pose = Pose {
                            position: [p.position.x, p.position.y, p.position.z],
                            orientation: [q.w, q.i, q.j, q.k],
                        };
                        (
                            pose_json(stamp, frame, &pose),
                            pose_json(stamp, frame, &c.pose.unwrap()),
                        )
                    }
                    (Observation::Point(v), None) if dims == 3 => (
                        json!({"header": header(stamp, frame), "point": xyz(v)}),
                        json!({"header": header(stamp, frame), "point": xyz(&c.next)}),
                    ),
                    (Observation::Point(_), None) => (
                        serde_json::to_value(&s.state).unwrap(),
                        serde_json::to_value(c).unwrap(),
                    ),
                };
                state.messages.push((log, stamp, st));
                command.messages.push((log, stamp, cmd));
                let mut v = [0.0; 3];
                for (o, x) in v.iter_mut().zip(&c.velocity) {
                    *o = *x;
                }
                let mut t = json!({"header": header(stamp, frame), "twist": {"linear": xyz(&v),
                                   "angular": xyz(&[0.0; 3])}});
                if base.is_some() {
                    t["twist"].as_object_mut().unwrap().remove("angular");
                }
                twist.messages.push((log, stamp, t));
                metric
                    .messages
                    .push((log, stamp, json!({"data": c.metric})));
            }
            RecordLine::Reset(r) => reset.messages.push((
                r.daemon_ns,
                r.daemon_ns,
                json!({"index": r.index, "daemon_ns": r.daemon_ns}),
            )),
            _ => panic!("only steps and resets follow the create line"),
        }
    }
    let mut all = vec![state, command, twist, metric];
    if !reset.messages.is_empty() {
        all.push(reset);
    }
    all
}

/// Exports the recording made by `record` and checks the file both ways.
fn export_and_check(
    name: &str,
    req: CreateSession,
    steps: u64,
    agents: u32,
    reset_at: Option<u64>,
    flags: &[&str],
    ns: &str,
    frame: &str,
) {
    let dir = tmpdir(name);
    let (first, lines) = record(&dir.join("rec"), req.clone(), steps, agents, reset_at);
    let file = dir.join("out.mcap");
    let _ = std::fs::remove_file(&file);
    let mut args = vec![
        "replay",
        first.to_str().unwrap(),
        "--mcap",
        file.to_str().unwrap(),
    ];
    args.extend_from_slice(flags);
    let stdout = ok(run(&args));
    let want = expected(&req, &lines, ns, frame);
    let total: usize = want.iter().map(|w| w.messages.len()).sum();
    assert!(
        stdout.contains(&format!("({total} messages on {} channels)", want.len())),
        "{stdout}"
    );
    check_with_rust(&file, &want, req.spec.controller.dt);
    if let Some(env) = python_with_mcap() {
        check_with_python(&file, &want, &env);
    }
}

#[test]
fn a_pose_session_exports_posestamped_twist_and_metric_as_ros2_cdr() {
    export_and_check(
        "mcap-pose",
        arm(),
        60,
        1,
        None,
        &["--verify"],
        "ergodic",
        "world",
    );
}

#[test]
fn a_3d_point_session_exports_pointstamped_and_its_resets_with_an_rrd_too() {
    let rrd = tmpdir("mcap-point-rrd").join("out.rrd");
    let flags = ["--rrd", rrd.to_str().unwrap(), "--frame-id", "base_link"];
    export_and_check(
        "mcap-point",
        cube(),
        40,
        1,
        Some(25),
        &flags,
        "ergodic",
        "base_link",
    );
    assert!(std::fs::metadata(&rrd).unwrap().len() > 0);
}

#[test]
fn a_2d_session_has_its_states_and_commands_on_json_channels() {
    let flags = ["--verify", "--ros-namespace", "/lab/arm1"];
    export_and_check(
        "mcap-flat",
        flat("flat"),
        50,
        2,
        Some(20),
        &flags,
        "lab/arm1",
        "world",
    );
}

#[test]
fn bad_flags_and_a_non_ros_session_id_write_nothing() {
    let dir = tmpdir("mcap-refused");
    let (first, _) = record(&dir.join("rec"), flat("flat-1"), 4, 1, None);
    let file = dir.join("out.mcap");
    let rec = first.to_str().unwrap();
    let out_path = file.to_str().unwrap();
    let cases: [(&[&str], &[&str]); 4] = [
        (
            &["--mcap", out_path, "--ros-namespace", "1bad"],
            &["--ros-namespace", "1bad", "digit"],
        ),
        (&["--mcap", out_path, "--frame-id", ""], &["--frame-id"]),
        // The flags of the MCAP file need one.
        (&["--verify", "--ros-namespace", "lab"], &["--mcap"]),
        // "flat-1" is no ROS name token, so it cannot name a topic.
        (
            &["--mcap", out_path],
            &["flat-1", "not a ROS name", "out.mcap not written"],
        ),
    ];
    for (flags, needles) in cases {
        let mut args = vec!["replay", rec];
        args.extend_from_slice(flags);
        let out = run(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{flags:?} was taken");
        for n in needles {
            assert!(err.contains(n), "{flags:?}: {n:?} not in {err}");
        }
        let left: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left, ["rec"], "{flags:?} left files behind");
    }
}

#[test]
fn a_recording_that_fails_verify_writes_no_file_and_keeps_the_old_one() {
    let dir = tmpdir("mcap-tampered");
    let (first, _) = record(&dir.join("rec"), cube(), 30, 1, None);
    // Record 20's metric, one bit off: the engine computes another.
    let text = std::fs::read_to_string(&first).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut v: Value = serde_json::from_str(&lines[21]).unwrap();
    assert_eq!(v["step"]["index"], 20);
    let m = v["step"]["command"]["metric"].as_f64().unwrap();
    v["step"]["command"]["metric"] = json!(f64::from_bits(m.to_bits() + 1));
    lines[21] = v.to_string();
    std::fs::write(&first, lines.join("\n") + "\n").unwrap();
    let file = dir.join("out.mcap");
    std::fs::write(&file, b"an older export").unwrap();
    let rec = first.to_str().unwrap();
    let out = run(&["replay", rec, "--verify", "--mcap", file.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    for n in ["out.mcap not written", "record 20", "the command differs"] {
        assert!(err.contains(n), "{n:?} not in {err}");
    }
    assert_eq!(std::fs::read(&file).unwrap(), b"an older export");
    let mut left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    left.sort();
    assert_eq!(left, ["out.mcap", "rec"], "a partial file was left");
    // Without --verify the recording is exported as it stands, the changed metric included.
    ok(run(&["replay", rec, "--mcap", file.to_str().unwrap()]));
    let bytes = std::fs::read(&file).unwrap();
    let metric = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == "/ergodic/cube/metric")
        .nth(20)
        .unwrap();
    let got: Float64 = from_cdr(&metric.data).unwrap();
    assert_eq!(got.data.to_bits(), m.to_bits() + 1);
}
