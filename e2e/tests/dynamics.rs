//! Second-order sessions through the real daemon: states with and without a velocity, a
//! kill -9 between snapshots (the restore replays the log's velocity records), and every
//! command bit for bit what the session model gives on the same states in process.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use ergodic_engine::cancel::Cancel;
use ergodic_protocol::{Command, Encoding, Limits, Observation, State, check_create};
use ergodic_session::{Session, compute_what, same_decisions};

use crate::common::{Daemon, create, runtime, scratch};

fn request() -> ergodic_protocol::CreateSession {
    let mut req = create("inertia");
    req.spec.controller.dynamics = Some(ergodic_engine::control::DynamicsKind::SecondOrder);
    req.spec.controller.a_max = Some(1.5);
    req
}

/// State `seq`: every third one reports a velocity (9/10 of the commanded one: a robot that
/// lags), the others leave it to the daemon, which takes the last command's.
fn state(seq: u64, x: &[f64], v: &[f64]) -> State {
    State {
        session: "inertia".into(),
        agent: 0,
        seq,
        stamp_ns: seq,
        observation: Observation::Point(x.to_vec()),
        velocity: (seq % 3 == 2).then(|| v.iter().map(|v| 0.9 * v).collect()),
    }
}

#[test]
fn a_second_order_session_survives_kill_9_bit_for_bit() {
    const STEPS: u64 = 120;
    let rt = runtime();
    let dir = scratch("dynamics");
    // No snapshot while stepping: the restore replays every record from the log.
    let mut d = Daemon::start(&dir, "snapshot_interval_s = 3600\n");
    let mut sent = Vec::new();
    let mut got: Vec<Command> = Vec::new();
    let drive = |d: &Daemon, from: u64, to: u64, sent: &mut Vec<State>, got: &mut Vec<Command>| {
        rt.block_on(async {
            let c = d.client(Encoding::Bincode).await;
            if from == 0 {
                c.create(request()).await.unwrap();
            }
            let (mut x, mut v) = match got.last() {
                Some(cmd) => (cmd.next.clone(), cmd.velocity.clone()),
                None => (vec![0.5, 1.0], vec![0.0, 0.0]),
            };
            for seq in from..to {
                let st = state(seq, &x, &v);
                let cmd = c.step(st.clone()).await.unwrap();
                assert!(cmd.acceleration.is_some(), "a second-order command");
                x.clone_from(&cmd.next);
                v.clone_from(&cmd.velocity);
                sent.push(st);
                got.push(cmd);
            }
        });
    };
    drive(&d, 0, STEPS / 2, &mut sent, &mut got);
    // The last state before the kill reported its velocity: unless the restore replays it from
    // the log, the last command (whose velocity the next state, which has none, takes) differs.
    assert!(sent.last().unwrap().velocity.is_some());
    d.kill9();
    d.restart_with(&[]);
    drive(&d, STEPS / 2, STEPS, &mut sent, &mut got);
    // The same states through the session model, in process, never stopped.
    let req = ergodic_session::pin_new(request());
    let checked = check_create(&req, &Limits::default()).unwrap();
    let req = ergodic_session::pin_nodes(req, &checked.spec);
    let (what, us) = compute_what(&checked, &Cancel::never()).unwrap();
    let mut model = Session::new(checked, req, what, us).unwrap();
    for (i, (st, cmd)) in sent.iter().zip(&got).enumerate() {
        let p = model.check(st).unwrap();
        let want = model
            .apply_moving(
                st.agent,
                st.seq,
                st.stamp_ns,
                Some(&st.observation),
                st.velocity.as_deref(),
                &p,
            )
            .unwrap();
        assert!(
            same_decisions(cmd, want),
            "command {i}: {cmd:?} != {want:?}"
        );
    }
}

#[test]
fn ergodic_drive_is_a_double_integrator_and_its_recording_replays() {
    let rt = runtime();
    let dir = scratch("dynamics-drive");
    let d = Daemon::start(&dir, "record = true\n");
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        c.create(request()).await.unwrap();
    });
    let commands = dir.join("commands.jsonl");
    let out = std::process::Command::new(crate::common::bin("ergodic"))
        .args(["drive", "--session", "inertia", "--steps", "80", "--json"])
        .args([
            "--connect",
            &d.endpoint,
            "--prefix",
            &d.prefix,
            "--commands",
        ])
        .arg(&commands)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cmds: Vec<Command> = std::fs::read_to_string(&commands)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(cmds.len(), 80);
    // Each command's speed is within u_max, and its velocity is the last one plus the
    // acceleration times dt (uncapped here: a_max dt = 0.15 < u_max = 0.2 from rest).
    let a0 = cmds[0].acceleration.clone().unwrap();
    for (v, a) in cmds[0].velocity.iter().zip(&a0) {
        assert!((v - a * 0.1).abs() < 1e-12, "{v} vs {a}");
    }
    for c in &cmds {
        let speed = c.velocity.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(speed <= 0.2 * (1.0 + 1e-12), "{speed}");
    }
    let rec = d.recording();
    let text = std::fs::read_to_string(&rec).unwrap();
    // The robot reported its velocity from the second state on.
    assert_eq!(
        text.matches("\"velocity\":[").count(),
        80 * 2 - 1,
        "commands and 79 states"
    );
    let replay = std::process::Command::new(crate::common::bin("ergodic"))
        .arg("replay")
        .arg(&rec)
        .arg("--verify")
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&replay.stdout);
    assert!(
        replay.status.success() && said.contains("80 steps"),
        "{said}{}",
        String::from_utf8_lossy(&replay.stderr)
    );
}
