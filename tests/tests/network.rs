//! Over the wire versus in process, two daemons side by side, and the shipped access-control
//! configuration.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::Path;
use std::time::Duration;

use common::{Daemon, runtime, scratch, spec_2d};
use ergodic_client::{Client, ClientError, peer_config, peer_config_over};
use ergodic_engine::control::Controller;
use ergodic_engine::manifold::r6_to_pose;
use ergodic_engine::preprocess::{preprocess, tt_controller};
use ergodic_protocol::{
    CreateSession, Encoding, Limits, Observation, Orientation, Pose, State, check_create,
    check_state,
};
use nalgebra::UnitQuaternion;

fn state(session: &str, seq: u64, observation: Observation) -> State {
    State {
        session: session.into(),
        agent: 0,
        seq,
        stamp_ns: seq,
        observation,
    }
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn a_thousand_steps_over_zenoh_equal_the_in_process_engine_exactly() {
    let rt = runtime();
    let dir = scratch("engine-eq");
    let d = Daemon::start(&dir, "");
    let spec = spec_2d();
    let valid = spec.validate().unwrap();
    let mut ctrl = tt_controller(&valid, preprocess(&valid).unwrap().what).unwrap();
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(CreateSession {
            session: "eq".into(),
            spec,
            orientation: None,
        })
        .await
        .unwrap();
        let mut x = valid.x0.clone();
        for seq in 0..1000 {
            let cmd = c
                .step(state("eq", seq, Observation::Point(x.clone())))
                .await
                .unwrap();
            let local = ctrl.step(&x).unwrap();
            assert_eq!(bits(&cmd.next), bits(local.next), "step {seq}");
            assert_eq!(bits(&cmd.velocity), bits(local.velocity), "step {seq}");
            assert_eq!(cmd.metric.to_bits(), local.metric.to_bits(), "step {seq}");
            x.clone_from(&cmd.next);
        }
    });
}

#[test]
fn a_6d_pose_session_maps_poses_like_the_engine() {
    let rt = runtime();
    let dir = scratch("pose");
    let d = Daemon::start(&dir, "");
    let spec: ergodic_engine::spec::Spec = serde_json::from_str(
        r#"{
        "domain": {"lower": [0.3, -0.2, 0.0, -0.5, -0.5, -0.5], "upper": [0.7, 0.2, 0.4, 0.5, 0.5, 0.5]},
        "basis": {"k": 6},
        "reference": {"kind": "gmm", "weights": [1.0], "means": [[0.5, 0.0, 0.2, 0.1, 0.0, -0.1]],
                      "covariances": [[[0.004,0,0,0,0,0],[0,0.004,0,0,0,0],[0,0,0.004,0,0,0],
                                       [0,0,0,0.03,0,0],[0,0,0,0,0.03,0],[0,0,0,0,0,0.03]]]},
        "controller": {"u_max": 0.05, "dt": 0.01, "x0": [0.5, 0.0, 0.2, 0.0, 0.0, 0.0]}
    }"#,
    )
    .unwrap();
    let q = UnitQuaternion::from_euler_angles(3.1, 0.05, -0.2).into_inner();
    let req = CreateSession {
        session: "arm".into(),
        spec,
        orientation: Some(Orientation {
            first_dim: 3,
            base: [q.w, q.i, q.j, q.k],
        }),
    };
    // The in-process side: the protocol's checks, then the engine.
    let checked = check_create(&req, &Limits::default()).unwrap();
    let orientation = checked.orientation.unwrap();
    let base = orientation.1;
    let valid = checked.spec;
    let mut ctrl = tt_controller(&valid, preprocess(&valid).unwrap().what).unwrap();
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        c.create(req).await.unwrap();
        let mut pose = Pose {
            position: [0.5, 0.0, 0.2],
            orientation: [q.w, q.i, q.j, q.k],
        };
        for seq in 0..100 {
            let st = state("arm", seq, Observation::Pose(pose));
            let point = check_state(&st, &valid.domain, Some(&orientation)).unwrap();
            let cmd = c.step(st).await.unwrap();
            let local = ctrl.step(&point).unwrap();
            assert_eq!(bits(&cmd.next), bits(local.next), "step {seq}");
            let want = r6_to_pose(local.next.try_into().unwrap(), &base);
            let got = cmd.pose.expect("a pose session's command carries the pose");
            let wq = want.orientation.into_inner();
            assert_eq!(
                bits(&got.position),
                bits(&[want.position.x, want.position.y, want.position.z])
            );
            assert_eq!(bits(&got.orientation), bits(&[wq.w, wq.i, wq.j, wq.k]));
            pose = got;
        }
    });
}

#[test]
fn two_daemons_with_different_prefixes_do_not_interfere() {
    let rt = runtime();
    let (da, db) = (scratch("two-a"), scratch("two-b"));
    let a = Daemon::start(&da, "");
    let b = Daemon::start(&db, "");
    assert_ne!(a.prefix, b.prefix);
    rt.block_on(async {
        // One client peer that reaches both daemons.
        let both = vec![a.endpoint.clone(), b.endpoint.clone()];
        let ca = Client::open(peer_config(&both).unwrap(), &a.prefix)
            .await
            .unwrap();
        let cb = Client::open(peer_config(&both).unwrap(), &b.prefix)
            .await
            .unwrap();
        ca.wait_for_daemon(Duration::from_secs(20)).await.unwrap();
        cb.wait_for_daemon(Duration::from_secs(20)).await.unwrap();
        let create = || CreateSession {
            session: "s".into(),
            spec: spec_2d(),
            orientation: None,
        };
        ca.create(create()).await.unwrap();
        cb.create(create()).await.unwrap();
        for seq in 0..20 {
            ca.step(state("s", seq, Observation::Point(vec![0.5, 1.0])))
                .await
                .unwrap();
            ca.publish_state(state("s", 100 + seq, Observation::Point(vec![0.5, 1.0])))
                .unwrap();
        }
        for seq in 0..5 {
            cb.step(state("s", seq, Observation::Point(vec![0.5, 1.0])))
                .await
                .unwrap();
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(ca.info("s").await.unwrap().steps, 40);
        assert_eq!(cb.info("s").await.unwrap().steps, 5);
        assert_eq!(ca.stats().await.unwrap().states, 40);
        assert_eq!(cb.stats().await.unwrap().states, 5);
        cb.delete("s").await.unwrap();
        assert_eq!(ca.info("s").await.unwrap().steps, 40);
    });
}

/// The shipped `config/zenoh-secure.json5`, with this test's prefix and an absolute path to
/// the shipped credentials.
fn secure_config(dir: &Path, prefix: &str) -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let text = std::fs::read_to_string(root.join("zenoh-secure.json5")).unwrap();
    let creds = root.join("credentials.txt").canonicalize().unwrap();
    let text = text
        .replace(
            "\"credentials.txt\"",
            &format!("{:?}", creds.to_str().unwrap()),
        )
        .replace("\"ergodic/", &format!("\"{prefix}/"));
    let p = dir.join("zenoh-secure.json5");
    std::fs::write(&p, text).unwrap();
    p
}

async fn client_as(d: &Daemon, user: Option<(&str, &str)>) -> Client {
    let mut base = zenoh::Config::default();
    if let Some((u, p)) = user {
        base.insert_json5("transport/auth/usrpwd/user", &format!("{u:?}"))
            .unwrap();
        base.insert_json5("transport/auth/usrpwd/password", &format!("{p:?}"))
            .unwrap();
    }
    let config = peer_config_over(base, std::slice::from_ref(&d.endpoint)).unwrap();
    Client::open(config, &d.prefix)
        .await
        .unwrap()
        .with_timeout(Duration::from_secs(2))
}

#[test]
fn with_the_shipped_access_control_only_credentialed_peers_create_and_steer() {
    let rt = runtime();
    let dir = scratch("acl");
    // Start once to learn the prefix, then again with the secure Zenoh config.
    let mut d = Daemon::start(&dir, "");
    d.kill9();
    let secure = secure_config(&dir, &d.prefix);
    let cfg = std::fs::read_to_string(&d.config).unwrap().replace(
        "[zenoh]\n",
        &format!("[zenoh]\nconfig_file = {:?}\n", secure.to_str().unwrap()),
    );
    std::fs::write(&d.config, cfg).unwrap();
    d.restart_with(&[]);
    rt.block_on(async {
        let operator = client_as(&d, Some(("operator", "change-me-three"))).await;
        operator
            .wait_for_daemon(Duration::from_secs(20))
            .await
            .unwrap();
        let create = |id: &str| CreateSession {
            session: id.into(),
            spec: spec_2d(),
            orientation: None,
        };
        operator.create(create("s")).await.unwrap();

        let robot = client_as(&d, Some(("robot1", "change-me-too"))).await;
        robot
            .wait_for_daemon(Duration::from_secs(20))
            .await
            .unwrap();
        robot
            .step(state("s", 0, Observation::Point(vec![0.5, 1.0])))
            .await
            .unwrap();
        // A robot may steer but not administer.
        assert!(matches!(
            robot.create(create("r")).await,
            Err(ClientError::NoReply { .. })
        ));

        for (name, who) in [
            ("no credentials", None),
            ("a wrong password", Some(("robot1", "guess"))),
        ] {
            let intruder = client_as(&d, who).await;
            let step = intruder
                .step(state("s", 1, Observation::Point(vec![0.5, 1.0])))
                .await;
            assert!(
                matches!(step, Err(ClientError::NoReply { .. })),
                "{name}: {step:?}"
            );
            let made = intruder.create(create("x")).await;
            assert!(
                matches!(made, Err(ClientError::NoReply { .. })),
                "{name}: {made:?}"
            );
            let _ = intruder.publish_state(state("s", 2, Observation::Point(vec![0.5, 1.0])));
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(operator.info("s").await.unwrap().steps, 1);
        assert_eq!(operator.list().await.unwrap().len(), 1);
    });
}
