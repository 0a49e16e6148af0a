//! The ROS 2 face end to end: a Python robot speaking CDR (encoded and decoded by Cyclone
//! DDS's binding, an independent implementation) on the ROS-shaped keys drives a 6D pose
//! session, and every answer is bit for bit what a native client gets on the same states;
//! a 3D point session answers points; what the face refuses arrives on the `error` key; the
//! recording of a ROS-driven session replays exactly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;
use std::time::Duration;

use ergodic_protocol::ros::{
    Float64, Header, PointStamped, RosKeys, StringMsg, Time, TwistStamped, convert, from_cdr,
    to_cdr,
};
use ergodic_protocol::{CreateSession, Encoding, Observation, Orientation, Pose, State};
use nalgebra::UnitQuaternion;
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;

use crate::common::{Daemon, bin, create, python_with, runtime, scratch, workspace};

/// A small 6D pose session (fast to preprocess).
fn pose_session(id: &str, base: [f64; 4]) -> CreateSession {
    CreateSession {
        session: id.into(),
        spec: serde_json::from_str(
            r#"{
            "domain": {"lower": [0.3, -0.2, 0.0, -0.5, -0.5, -0.5], "upper": [0.7, 0.2, 0.4, 0.5, 0.5, 0.5]},
            "basis": {"k": 6},
            "reference": {"kind": "gmm", "weights": [1.0], "means": [[0.5, 0.0, 0.2, 0.1, 0.0, -0.1]],
                          "covariances": [[[0.004,0,0,0,0,0],[0,0.004,0,0,0,0],[0,0,0.004,0,0,0],
                                           [0,0,0,0.03,0,0],[0,0,0,0,0.03,0],[0,0,0,0,0,0.03]]]},
            "controller": {"u_max": 0.05, "dt": 0.01, "x0": [0.5, 0.0, 0.2, 0.0, 0.0, 0.0]}
        }"#,
        )
        .unwrap(),
        orientation: Some(Orientation {
            first_dim: 3,
            base,
        }),
    }
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn a_ros2_robot_drives_a_6d_session_bit_for_bit_as_a_native_client() {
    const STEPS: usize = 500;
    let rt = runtime();
    let dir = scratch("ros2");
    let requirements = workspace().join("examples/python/requirements-ros2.txt");
    let requirements = requirements.to_str().unwrap();
    let env = python_with(&dir, "ros2", "zenoh, cyclonedds", &["-r", requirements]);
    let d = Daemon::start(&dir, "record = true\n[ros2]\nenabled = true\n");
    let q = UnitQuaternion::from_euler_angles(3.1, 0.05, -0.2).into_inner();
    let base = [q.w, q.i, q.j, q.k];
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(pose_session("arm", base)).await.unwrap();
        c.create(pose_session("twin", base)).await.unwrap();
        // With the face on, an id that cannot be a ROS 2 name is refused, saying why.
        let e = c.create(pose_session("arm-1", base)).await.unwrap_err();
        let text = e.to_string();
        assert!(text.contains("ros2") && text.contains("arm-1"), "{text}");
    });

    let out = dir.join("ros2.jsonl");
    let run = Command::new("python3")
        .arg(workspace().join("examples/python/ros2_client.py"))
        .args(["--connect", &d.endpoint, "--namespace", &d.prefix])
        .args(["--session", "arm", "--steps", &STEPS.to_string()])
        .args(["--position", "0.5,0.0,0.2"])
        .arg(format!("--orientation={},{},{},{}", q.i, q.j, q.k, q.w))
        .args(["--frame-id", "panda_link0"])
        .arg("--out")
        .arg(&out)
        .envs(env)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "stdout: {stdout}\nstderr: {}\n--- daemon log ---\n{}",
        String::from_utf8_lossy(&run.stderr),
        d.log_text()
    );
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(summary["steps"], STEPS);
    assert_eq!(summary["retry_same"], true, "{summary}");
    assert_eq!(summary["reused_stamp"], "seq_reused", "{summary}");

    // The same states through the native keys, on the twin session.
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), STEPS);
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        for (k, l) in lines.iter().enumerate() {
            let p = floats(&l["position"]);
            let o = floats(&l["orientation"]);
            let pose = Pose {
                position: [p[0], p[1], p[2]],
                orientation: [o[3], o[0], o[1], o[2]],
            };
            let cmd = c
                .step(State {
                    session: "twin".into(),
                    agent: 0,
                    seq: k as u64,
                    stamp_ns: k as u64,
                    observation: Observation::Pose(pose),
                    velocity: None,
                })
                .await
                .unwrap();
            let want = cmd.pose.unwrap();
            let w = want.orientation;
            let mut desired = want.position.to_vec();
            desired.extend([w[1], w[2], w[3], w[0]]);
            assert_eq!(bits(&floats(&l["desired"])), bits(&desired), "step {k}");
            assert_eq!(
                l["metric"].as_f64().unwrap().to_bits(),
                cmd.metric.to_bits(),
                "step {k}"
            );
            let twist = convert::twist_of(Some(pose.orientation), &cmd, 0.01, Header::default());
            assert_eq!(
                bits(&floats(&l["linear"])),
                bits(&cmd.velocity[..3]),
                "step {k}"
            );
            assert_eq!(bits(&floats(&l["linear"])), bits(&twist.linear), "step {k}");
            assert_eq!(
                bits(&floats(&l["angular"])),
                bits(&twist.angular),
                "step {k}"
            );
            if k + 1 < lines.len() {
                // The robot went where it was told: the next state is this desired pose.
                let next = &lines[k + 1];
                let mut sent = floats(&next["position"]);
                sent.extend(floats(&next["orientation"]));
                assert_eq!(bits(&sent), bits(&desired), "step {k}");
            }
        }
        let info = c.info("arm").await.unwrap();
        assert_eq!(
            info.steps, STEPS as u64,
            "the retry and the refusal applied nothing"
        );
    });

    // The ROS-driven session's recording replays bit for bit.
    let recordings = d.state_dir().join("recordings");
    let rec = std::fs::read_dir(&recordings)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            name.starts_with("arm.") || name.starts_with("arm-")
        })
        .unwrap_or_else(|| panic!("no recording of arm in {recordings:?}"));
    let replay = Command::new(bin("ergodic"))
        .arg("replay")
        .arg(&rec)
        .arg("--verify")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&replay.stdout);
    assert!(
        replay.status.success() && text.contains(&format!("{STEPS} steps")),
        "{text}{}",
        String::from_utf8_lossy(&replay.stderr)
    );
}

/// The answers of one session's ROS 2 face, as they arrive.
struct Face {
    subs: Vec<zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>>,
}

impl Face {
    fn new(z: &zenoh::Session, keys: &RosKeys, session: &str) -> Self {
        let subs = [
            keys.desired_pose(session),
            keys.twist(session),
            keys.metric(session),
            keys.error(session),
        ]
        .into_iter()
        .map(|k| z.declare_subscriber(k).wait().unwrap())
        .collect();
        Self { subs }
    }

    fn next(&self, i: usize) -> Vec<u8> {
        let s = self.subs[i]
            .recv_timeout(Duration::from_secs(10))
            .unwrap()
            .unwrap_or_else(|| panic!("nothing on {}", self.subs[i].key_expr()));
        s.payload().to_bytes().into_owned()
    }

    fn error(&self) -> serde_json::Value {
        let m: StringMsg = from_cdr(&self.next(3)).unwrap();
        let v: serde_json::Value = serde_json::from_str(&m.data).unwrap();
        v["message"]["error"].clone()
    }
}

#[test]
fn a_3d_point_session_answers_points_and_refusals_come_on_the_error_key() {
    let rt = runtime();
    let dir = scratch("ros2point");
    let d = Daemon::start(
        &dir,
        "[ros2]\nenabled = true\nnamespace = \"/lab/cell_2\"\n",
    );
    let keys = RosKeys::new("lab/cell_2").unwrap();
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        let mut req = create("p3");
        req.spec.domain.lower = vec![0.0; 3];
        req.spec.domain.upper = vec![1.0; 3];
        req.spec.reference = serde_json::from_str(r#"{"kind": "uniform"}"#).unwrap();
        req.spec.controller.x0 = vec![0.5; 3];
        c.create(req.clone()).await.unwrap();
        c.create(create("flat")).await.unwrap();
        let z = c.zenoh();
        let point = Face::new(z, &keys, "p3");
        let flat = Face::new(z, &keys, "flat");
        let ghost = Face::new(z, &keys, "ghost");
        tokio::time::sleep(Duration::from_millis(300)).await;
        let stamp = Time {
            sec: 1_700_000_000,
            nanosec: 5,
        };
        let header = Header {
            stamp,
            frame_id: "table".into(),
        };
        let msg = PointStamped {
            header: header.clone(),
            point: [0.25, 0.5, 0.75],
        };
        // Until the routes are up a publication can be lost: the same state again is a retry,
        // answered with the same command and applied once.
        let mut first = None;
        for _ in 0..20 {
            z.put(keys.pose("p3"), to_cdr(&msg)).await.unwrap();
            if let Some(s) = point.subs[0].recv_timeout(Duration::from_secs(1)).unwrap() {
                first = Some(s.payload().to_bytes().into_owned());
                break;
            }
        }
        let first = first.expect("no desired point within 20 s");
        let desired: PointStamped = from_cdr(&first).unwrap();
        let twist: TwistStamped = from_cdr(&point.next(1)).unwrap();
        let metric: Float64 = from_cdr(&point.next(2)).unwrap();
        assert_eq!((&desired.header, &twist.header), (&header, &header));

        // The same state natively, on a twin: the same numbers.
        req.session = "twin".into();
        c.create(req).await.unwrap();
        let cmd = c
            .step(State {
                session: "twin".into(),
                agent: 0,
                seq: 0,
                stamp_ns: 0,
                observation: Observation::Point(vec![0.25, 0.5, 0.75]),
                velocity: None,
            })
            .await
            .unwrap();
        assert_eq!(bits(&desired.point), bits(&cmd.next));
        assert_eq!(bits(&twist.linear), bits(&cmd.velocity));
        assert_eq!(twist.angular, [0.0; 3]);
        assert_eq!(metric.data.to_bits(), cmd.metric.to_bits());

        // Refusals, each on the session's error key, none applied.
        z.put(keys.pose("p3"), vec![0u8, 1, 0, 0, 1, 2])
            .await
            .unwrap();
        let e = point.error();
        assert_eq!(e["code"], "malformed", "{e}");
        let mut out_of_domain = msg.clone();
        out_of_domain.header.stamp.nanosec = 6;
        out_of_domain.point = [0.25, f64::NAN, 0.75];
        z.put(keys.pose("p3"), to_cdr(&out_of_domain))
            .await
            .unwrap();
        let e = point.error();
        assert_eq!(e["code"], "invalid_state", "{e}");
        assert_eq!(e["seq"], 1_700_000_000_000_000_006u64, "{e}");
        z.put(keys.pose("flat"), to_cdr(&msg)).await.unwrap();
        let e = flat.error();
        assert_eq!(e["code"], "wrong_key", "{e}");
        assert!(
            e["message"].as_str().unwrap().contains("no ROS 2 face"),
            "{e}"
        );
        z.put(keys.pose("ghost"), to_cdr(&msg)).await.unwrap();
        assert_eq!(ghost.error()["code"], "unknown_session");
        assert_eq!(c.info("p3").await.unwrap().steps, 1);
        let stats = c.stats().await.unwrap();
        assert_eq!(stats.rejected, 4, "{stats:?}");
        assert!(stats.malformed >= 1, "{stats:?}");
    });
}
