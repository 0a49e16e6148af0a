#![allow(clippy::unwrap_used)]

use super::*;
use crate::what::compute_what;
use ergodic_protocol::{Limits, check_create};

fn session() -> Session {
    let req: CreateSession = serde_json::from_str(
        r#"{"session": "s", "orientation": null, "spec": {
            "domain": {"lower": [0.0, 0.0], "upper": [1.0, 1.0]},
            "basis": {"k": 6},
            "reference": {"kind": "uniform"},
            "controller": {"u_max": 0.2, "dt": 0.1, "x0": [0.5, 0.5]}}}"#,
    )
    .unwrap();
    let checked = check_create(&req, &Limits::default()).unwrap();
    let (what, us) = compute_what(&checked, &Cancel::never()).unwrap();
    Session::new(checked, req, what, us).unwrap()
}

/// A second-order session (a_max 1, the default damping) on a 2D mixture.
fn second_order() -> Session {
    let req: CreateSession = serde_json::from_str(
        r#"{"session": "s", "orientation": null, "spec": {
            "domain": {"lower": [0.0, 0.0], "upper": [1.0, 1.0]},
            "basis": {"k": 6},
            "reference": {"kind": "gmm", "weights": [1.0], "means": [[0.3, 0.6]],
                          "covariances": [[[0.01, 0.0], [0.0, 0.01]]]},
            "controller": {"u_max": 0.2, "dt": 0.1, "x0": [0.5, 0.5],
                           "dynamics": "second_order", "a_max": 1.0}}}"#,
    )
    .unwrap();
    let checked = check_create(&req, &Limits::default()).unwrap();
    let (what, us) = compute_what(&checked, &Cancel::never()).unwrap();
    Session::new(checked, req, what, us).unwrap()
}

fn apply_state(s: &mut Session, st: &State) -> Command {
    let p = s.check(st).unwrap();
    s.apply_moving(
        st.agent,
        st.seq,
        st.stamp_ns,
        Some(&st.observation),
        st.velocity.as_deref(),
        &p,
    )
    .unwrap()
    .clone()
}

#[test]
fn a_second_order_agent_without_a_velocity_moves_as_its_last_command_said() {
    // One robot reports its velocity, the other leaves it out: the same commands, since
    // the session takes the last command's velocity (and rest at the start).
    let (mut told, mut silent) = (second_order(), second_order());
    let (mut x, mut v) = ([0.5, 0.5], vec![0.0, 0.0]);
    for seq in 0..50 {
        let mut st = state(0, seq, x);
        let quiet = apply_state(&mut silent, &st);
        st.velocity = Some(v.clone());
        let cmd = apply_state(&mut told, &st);
        assert!(same_decisions(&cmd, &quiet), "step {seq}");
        let a = cmd
            .acceleration
            .clone()
            .expect("a second-order command has one");
        assert_eq!(a.len(), 2);
        x = [cmd.next[0], cmd.next[1]];
        v.clone_from(&cmd.velocity);
    }
    // A velocity other than the commanded one changes the command.
    let mut st = state(0, 50, x);
    st.velocity = Some(vec![0.0, 0.0]);
    let stopped = apply_state(&mut told, &st);
    let moving = apply_state(&mut silent, &state(0, 50, x));
    assert!(!same_decisions(&stopped, &moving));
    // A first-order session's commands carry none.
    let mut first = session();
    assert_eq!(
        apply(&mut first, &state(0, 0, [0.5, 0.5])).acceleration,
        None
    );
}

#[test]
fn a_retry_repeats_the_velocity_too() {
    let mut s = second_order();
    let mut st = state(0, 0, [0.5, 0.25]);
    st.velocity = Some(vec![0.1, 0.0]);
    let cmd = apply_state(&mut s, &st);
    assert!(matches!(s.seen(&st), Seen::Retry(c) if *c == cmd));
    st.velocity = Some(vec![0.1, -0.0]);
    assert!(matches!(s.seen(&st), Seen::SeqReused));
    st.velocity = None;
    assert!(matches!(s.seen(&st), Seen::SeqReused));
    // A velocity of the wrong size or not finite is refused by the check, naming it.
    st.seq = 1;
    st.velocity = Some(vec![0.1]);
    assert_eq!(s.check(&st).unwrap_err().field.as_deref(), Some("velocity"));
    st.velocity = Some(vec![0.1, f64::INFINITY]);
    assert_eq!(
        s.check(&st).unwrap_err().field.as_deref(),
        Some("velocity[1]")
    );
}

fn state(agent: u32, seq: u64, x: [f64; 2]) -> State {
    State {
        session: "s".into(),
        agent,
        seq,
        stamp_ns: 0,
        observation: Observation::Point(x.to_vec()),
        velocity: None,
    }
}

fn apply(s: &mut Session, st: &State) -> Command {
    let p = s.check(st).unwrap();
    s.apply(st.agent, st.seq, st.stamp_ns, Some(&st.observation), &p)
        .unwrap()
        .clone()
}

#[test]
fn a_retry_is_the_same_agent_seq_and_observation_bit_for_bit() {
    let mut s = session();
    let first = state(0, 0, [0.5, 0.25]);
    assert!(matches!(s.seen(&first), Seen::New));
    let cmd = apply(&mut s, &first);
    assert!(matches!(s.seen(&first), Seen::Retry(c) if *c == cmd));
    // Another observation under the same seq, even one equal as a number (-0.0 and 0.0).
    assert!(matches!(s.seen(&state(0, 0, [0.5, 0.26])), Seen::SeqReused));
    let mut zero = state(0, 1, [0.0, 0.5]);
    apply(&mut s, &zero);
    zero.observation = Observation::Point(vec![-0.0, 0.5]);
    assert!(matches!(s.seen(&zero), Seen::SeqReused));
    // A pose is another observation than a point; another agent or seq is new.
    let mut pose = state(0, 1, [0.0, 0.5]);
    pose.observation = Observation::Pose(Pose {
        position: [0.0; 3],
        orientation: [1.0, 0.0, 0.0, 0.0],
    });
    assert!(matches!(s.seen(&pose), Seen::SeqReused));
    assert!(matches!(s.seen(&state(1, 1, [0.0, 0.5])), Seen::New));
    assert!(matches!(s.seen(&state(0, 2, [0.0, 0.5])), Seen::New));
    // After a reset every seq is new.
    s.reset();
    assert!(matches!(s.seen(&state(0, 1, [0.0, 0.5])), Seen::New));
}

#[test]
fn the_last_observations_survive_a_snapshot_and_a_version_1_one_falls_back_to_seq() {
    let mut s = session();
    let st = state(4, 7, [0.75, 0.5]);
    apply(&mut s, &st);
    let agents = s.agents();
    let mut t = session();
    t.restore(s.controller().state(), s.next_index(), agents.clone())
        .unwrap();
    assert!(matches!(t.seen(&st), Seen::Retry(_)));
    assert!(matches!(t.seen(&state(4, 7, [0.7, 0.5])), Seen::SeqReused));
    // A version-1 snapshot kept no observation: the same seq is a retry, as it was.
    let mut legacy = agents;
    legacy[0].observation = None;
    t.restore(s.controller().state(), s.next_index(), legacy)
        .unwrap();
    assert!(matches!(t.seen(&state(4, 7, [0.7, 0.5])), Seen::Retry(_)));
}

#[test]
fn a_logged_state_applied_again_gives_the_same_command_and_its_line() {
    let mut live = session();
    let mut again = session();
    for (i, x) in [[0.5, 0.25], [0.75, 0.5], [0.25, 0.75]]
        .into_iter()
        .enumerate()
    {
        let st = state(2, i as u64, x);
        let point = live.check(&st).unwrap();
        let cmd = apply(&mut live, &st);
        let line = again
            .apply_logged(Logged {
                index: i as u64,
                daemon_ns: 42,
                agent: 2,
                seq: i as u64,
                stamp_ns: 0,
                observation: Some(st.observation.clone()),
                velocity: None,
                point: point.clone(),
            })
            .unwrap();
        let RecordLine::Step(step) = line else {
            panic!("not a step line")
        };
        assert!(same_decisions(&step.command, &cmd));
        assert_eq!((step.index, step.daemon_ns), (i as u64, 42));
        assert_eq!(step.state, st);
        assert_eq!(step.point, point);
    }
    assert_eq!(again.next_index(), 3);
    // Another metric is another decision; compute_us is not one.
    let mut cmd = apply(&mut live, &state(2, 9, [0.5, 0.5]));
    let same = cmd.clone();
    cmd.compute_us += 1;
    assert!(same_decisions(&cmd, &same));
    cmd.metric = f64::from_bits(cmd.metric.to_bits() ^ 1);
    assert!(!same_decisions(&cmd, &same));
}
