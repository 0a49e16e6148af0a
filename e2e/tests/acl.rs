//! The shipped access-control configuration (`config/zenoh-secure.json5`): who may create
//! and steer a session, on the native keys and the ROS 2 face's.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::common::{Daemon, bin, runtime, scratch, spec_2d};
use ergodic_client::{Client, ClientError, CommandSubscriber, decode_sample, peer_config_over};
use ergodic_protocol::{CreateSession, Message, Observation, State};

fn state(session: &str, seq: u64, observation: Observation) -> State {
    State {
        session: session.into(),
        agent: 0,
        seq,
        stamp_ns: seq,
        observation,
        velocity: None,
    }
}

/// The shipped `config/zenoh-secure.json5` with this test's prefix, copied with the shipped
/// credentials into `dir/zenoh/`: it names them by a relative path, as shipped.
fn secure_config(dir: &Path, prefix: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let text = std::fs::read_to_string(root.join("zenoh-secure.json5")).unwrap();
    assert!(text.contains("dictionary_file: \"credentials.txt\""));
    let text = text.replace("\"ergodic/", &format!("\"{prefix}/"));
    let z = dir.join("zenoh");
    std::fs::create_dir_all(&z).unwrap();
    std::fs::copy(root.join("credentials.txt"), z.join("credentials.txt")).unwrap();
    let p = z.join("zenoh-secure.json5");
    std::fs::write(&p, text).unwrap();
    p
}

/// A daemon on the shipped secure Zenoh config (named by a relative path, `zenoh/...`), started
/// from `/` as systemd starts it (no WorkingDirectory): neither file is in the working directory.
fn secure_daemon(name: &str) -> Daemon {
    secure_daemon_with(name, "")
}

/// [`secure_daemon`] with `extra` lines in its config.
fn secure_daemon_with(name: &str, extra: &str) -> Daemon {
    let dir = scratch(name);
    let mut d = Daemon::start(&dir, extra);
    d.kill9();
    secure_config(&dir, &d.prefix);
    let cfg = std::fs::read_to_string(&d.config).unwrap().replace(
        "[zenoh]\n",
        "[zenoh]\nconfig_file = \"zenoh/zenoh-secure.json5\"\n",
    );
    std::fs::write(&d.config, cfg).unwrap();
    let log = std::fs::OpenOptions::new()
        .append(true)
        .open(&d.log)
        .unwrap();
    d.child = Command::new(bin("ergodicd"))
        .arg("--config")
        .arg(&d.config)
        .current_dir("/")
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap();
    d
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

/// A credentialed client, once it sees the daemon; the daemon's log if it never does.
async fn user(d: &mut Daemon, name: &str, password: &str) -> Client {
    let c = client_as(d, Some((name, password))).await;
    if let Err(e) = c.wait_for_daemon(Duration::from_secs(20)).await {
        let exit = d.child.try_wait().unwrap();
        panic!(
            "{name}: {e}; daemon exit: {exit:?}\n--- daemon log ---\n{}",
            d.log_text()
        );
    }
    c
}

fn create(id: &str) -> CreateSession {
    CreateSession {
        session: id.into(),
        spec: spec_2d(),
        orientation: None,
    }
}

/// The next command on a subscription, if one comes within `wait`.
async fn next_command(
    sub: &CommandSubscriber,
    wait: Duration,
) -> Option<ergodic_protocol::Command> {
    match tokio::time::timeout(wait, sub.recv_async()).await {
        Ok(Ok(sample)) => match decode_sample(&sample).unwrap() {
            Message::Command(c) => Some(c),
            m => panic!("not a command: {m:?}"),
        },
        _ => None,
    }
}

#[test]
fn with_the_shipped_access_control_only_credentialed_peers_create_and_steer() {
    let rt = runtime();
    let mut d = secure_daemon("acl");
    rt.block_on(async {
        let operator = user(&mut d, "operator", "change-me-three").await;
        operator.create(create("arm1")).await.unwrap();

        let robot = user(&mut d, "robot-arm1", "change-me-too").await;
        robot
            .step(state("arm1", 0, Observation::Point(vec![0.5, 1.0])))
            .await
            .unwrap();
        // A robot may steer but not administer.
        assert!(matches!(
            robot.create(create("r")).await,
            Err(ClientError::NoReply { .. })
        ));

        for (name, who) in [
            ("no credentials", None),
            ("a wrong password", Some(("robot-arm1", "guess"))),
        ] {
            let intruder = client_as(&d, who).await;
            let step = intruder
                .step(state("arm1", 1, Observation::Point(vec![0.5, 1.0])))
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
            let _ = intruder.publish_state(state("arm1", 2, Observation::Point(vec![0.5, 1.0])));
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(operator.info("arm1").await.unwrap().steps, 1);
        assert_eq!(operator.list().await.unwrap().len(), 1);
        // The node names and owners of several daemons are visible to a credentialed peer,
        // and the operator's requests may name the daemon.
        assert_eq!(
            operator.nodes().await.unwrap().len(),
            1,
            "node tokens denied"
        );
    });
}

#[test]
fn a_robot_credential_steers_its_own_session_and_no_other() {
    let rt = runtime();
    let mut d = secure_daemon("acl-own");
    rt.block_on(async {
        let operator = user(&mut d, "operator", "change-me-three").await;
        operator.create(create("arm1")).await.unwrap();
        operator.create(create("arm2")).await.unwrap();
        let arm1 = user(&mut d, "robot-arm1", "change-me-too").await;
        let arm2 = user(&mut d, "robot-arm2", "change-me-too").await;
        let p = || Observation::Point(vec![0.5, 1.0]);
        let wait = Duration::from_secs(2);

        // Its own session: query `step`, and publish `state` / subscribe to `command`.
        assert_eq!(arm1.step(state("arm1", 0, p())).await.unwrap().seq, 0);
        let own = arm1.subscribe_commands("arm1").await.unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        arm1.publish_state(state("arm1", 1, p())).unwrap();
        let cmd = next_command(&own, wait).await;
        assert_eq!(cmd.map(|c| (c.session, c.seq)), Some(("arm1".into(), 1)));

        // Another session's keys: its query gets no reply, its states no command, and it
        // does not see the other robot's commands.
        let step = arm1.step(state("arm2", 0, p())).await;
        assert!(matches!(step, Err(ClientError::NoReply { .. })), "{step:?}");
        let theirs = arm1.subscribe_commands("arm2").await.unwrap();
        let mine = arm2.subscribe_commands("arm2").await.unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        for seq in 0..5 {
            arm1.publish_state(state("arm2", 100 + seq, p())).unwrap();
        }
        arm2.publish_state(state("arm2", 0, p())).unwrap();
        let cmd = next_command(&mine, wait).await;
        assert_eq!(cmd.map(|c| (c.session, c.seq)), Some(("arm2".into(), 0)));
        assert!(
            next_command(&mine, Duration::from_millis(500))
                .await
                .is_none()
        );
        assert!(
            next_command(&theirs, Duration::from_millis(500))
                .await
                .is_none()
        );
        // And robot arm2 cannot steer arm1 either; neither robot may administer.
        let step = arm2.step(state("arm1", 2, p())).await;
        assert!(matches!(step, Err(ClientError::NoReply { .. })), "{step:?}");
        for robot in [&arm1, &arm2] {
            let info = robot.info("arm1").await;
            assert!(matches!(info, Err(ClientError::NoReply { .. })), "{info:?}");
        }

        // Only the steps each robot was allowed reached the sessions.
        assert_eq!(operator.info("arm1").await.unwrap().steps, 2);
        assert_eq!(operator.info("arm2").await.unwrap().steps, 1);
        assert_eq!(operator.stats().await.unwrap().states, 3);
    });
}

#[test]
fn a_robot_credential_reaches_its_own_sessions_ros2_keys_only() {
    use ergodic_protocol::ros::{Header, PointStamped, RosKeys, Time, from_cdr, to_cdr};
    let rt = runtime();
    let mut d = secure_daemon_with("acl-ros", "[ros2]\nenabled = true\n");
    let keys = RosKeys::new(&d.prefix).unwrap();
    rt.block_on(async {
        let operator = user(&mut d, "operator", "change-me-three").await;
        for id in ["arm1", "arm2"] {
            let mut req = create(id);
            req.spec.domain.lower = vec![0.0; 3];
            req.spec.domain.upper = vec![1.0; 3];
            req.spec.reference = serde_json::from_str(r#"{"kind": "uniform"}"#).unwrap();
            req.spec.controller.x0 = vec![0.5; 3];
            operator.create(req).await.unwrap();
        }
        let arm1 = user(&mut d, "robot-arm1", "change-me-too").await;
        let point = |nanosec| PointStamped {
            header: Header {
                stamp: Time { sec: 1, nanosec },
                frame_id: "world".into(),
            },
            point: [0.5; 3],
        };
        let z = arm1.zenoh();
        let own = z
            .declare_subscriber(keys.desired_pose("arm1"))
            .await
            .unwrap();
        let theirs = z
            .declare_subscriber(keys.desired_pose("arm2"))
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        z.put(keys.pose("arm1"), to_cdr(&point(1))).await.unwrap();
        let got = tokio::time::timeout(Duration::from_secs(5), own.recv_async())
            .await
            .expect("its own session answers")
            .unwrap();
        let p: PointStamped = from_cdr(&got.payload().to_bytes()).unwrap();
        assert_eq!(p.header.stamp.nanosec, 1);
        // Another session's pose is dropped unanswered, and applied nowhere.
        for n in 2..5 {
            z.put(keys.pose("arm2"), to_cdr(&point(n))).await.unwrap();
        }
        let none = tokio::time::timeout(Duration::from_millis(800), theirs.recv_async()).await;
        assert!(none.is_err(), "robot-arm1 steered arm2 over ROS 2");
        assert_eq!(operator.info("arm1").await.unwrap().steps, 1);
        assert_eq!(operator.info("arm2").await.unwrap().steps, 0);
    });
}

/// An owner `cell-a` on the shipped secure config and its standby `cell-b` under the same
/// prefix, connected to a with the daemons' own credentials. Zenoh's user/password names the
/// side that connects only, so b (which connects out) has no name for a to match: b's file
/// carries the credentials and no access control.
fn secure_pair(name: &str) -> (Daemon, Daemon) {
    let a = secure_daemon_with(&format!("{name}-a"), "node = \"cell-a\"\n");
    let dir = scratch(&format!("{name}-b"));
    let mut b = Daemon::start(&dir, "node = \"cell-b\"\n[standby]\nfollow = \"cell-a\"\n");
    b.kill9();
    std::fs::write(
        dir.join("credentials.json5"),
        r#"{ transport: { auth: { usrpwd: { user: "ergodicd", password: "change-me" } } } }"#,
    )
    .unwrap();
    let cfg = std::fs::read_to_string(&b.config)
        .unwrap()
        .replace(
            &format!("prefix = \"{}\"", b.prefix),
            &format!("prefix = \"{}\"", a.prefix),
        )
        .replace(
            "[zenoh]\n",
            &format!(
                "[zenoh]\nconfig_file = \"credentials.json5\"\nconnect = [\"{}\"]\n",
                a.endpoint
            ),
        );
    std::fs::write(&b.config, cfg).unwrap();
    b.prefix = a.prefix.clone();
    b.restart_with(&[]);
    (a, b)
}

/// A credentialed Zenoh client of `d` (not a peer: it meets the other daemons only through
/// `d`, and so only through its access control).
async fn client_user(d: &Daemon, name: &str, password: &str) -> Client {
    let mut base = zenoh::Config::default();
    base.insert_json5("transport/auth/usrpwd/user", &format!("{name:?}"))
        .unwrap();
    base.insert_json5("transport/auth/usrpwd/password", &format!("{password:?}"))
        .unwrap();
    let mut config = peer_config_over(base, std::slice::from_ref(&d.endpoint)).unwrap();
    config.insert_json5("mode", "\"client\"").unwrap();
    // A client gives up at once when the daemon is not listening yet.
    let t = std::time::Instant::now();
    let c = loop {
        match Client::open(config.clone(), &d.prefix).await {
            Ok(c) => break c.with_timeout(Duration::from_secs(2)),
            Err(e) => assert!(t.elapsed() < Duration::from_secs(20), "{e}"),
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    c.wait_for_daemon(Duration::from_secs(20)).await.unwrap();
    c
}

#[test]
fn under_the_shipped_access_control_a_standby_follows_and_no_robot_reaches_its_keys() {
    let rt = runtime();
    let (a, b) = secure_pair("acl-standby");
    rt.block_on(async {
        let operator = client_user(&a, "operator", "change-me-three").await;
        let robot = client_user(&a, "robot-arm1", "change-me-too").await;
        let t = std::time::Instant::now();
        while operator.nodes().await.map_or(0, |n| n.len()) < 2 {
            assert!(t.elapsed() < Duration::from_secs(30), "{}", b.log_text());
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let on_a = client_user(&a, "operator", "change-me-three")
            .await
            .with_node("cell-a")
            .unwrap();
        let in_step = || async { on_a.stats().await.ok().map(|s| s.standby) };
        on_a.create(create("arm1")).await.unwrap();
        robot
            .step(state("arm1", 0, Observation::Point(vec![0.5, 1.0])))
            .await
            .unwrap();
        // The owner's records reach its standby through the access control.
        loop {
            let s = in_step().await;
            if s.as_ref()
                .is_some_and(|s| s.followed_by == "cell-b" && s.in_step == 1)
            {
                break;
            }
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "{s:?}\n--- a ---\n{}\n--- b ---\n{}",
                a.log_text(),
                b.log_text()
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        // A robot can neither send records to the standby nor pose as one (a name that
        // sorts first, so the owner would ship to it).
        let z = robot.zenoh();
        let got = z
            .get(format!("{}/node/cell-b/replica", a.prefix))
            .payload(vec![0u8; 8])
            .timeout(Duration::from_secs(2))
            .await
            .unwrap();
        let mut answers = 0;
        while let Ok(r) = got.recv_async().await {
            answers += usize::from(r.result().is_ok());
        }
        assert_eq!(
            answers, 0,
            "a robot reached the standby's replica queryable"
        );
        let _rogue = z
            .liveliness()
            .declare_token(format!(
                "{}/node/cell-a/standby/a-rogue/async/abcd",
                a.prefix
            ))
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(800)).await;
        assert_eq!(in_step().await.unwrap().followed_by, "cell-b");
        assert!(!a.log_text().contains("a-rogue"), "{}", a.log_text());
    });
}
