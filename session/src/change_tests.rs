#![allow(clippy::unwrap_used)]

use super::*;
use crate::Session;
use ergodic_engine::spec::ReferenceSpec;
use ergodic_protocol::recording::RecordLine;
use ergodic_protocol::{
    Command, Observation, ObserveAbsence, State, UpdateReference, check_create,
};

fn request(reference: &str) -> CreateSession {
    serde_json::from_str(&format!(
        r#"{{"session": "s", "orientation": null, "spec": {{
            "domain": {{"lower": [0.0, 0.0], "upper": [2.0, 1.0]}},
            "basis": {{"k": 8}},
            "reference": {reference},
            "controller": {{"u_max": 0.2, "dt": 0.1, "x0": [1.0, 0.5]}}}}}}"#
    ))
    .unwrap()
}

const UNIFORM: &str = r#"{"kind": "uniform"}"#;
const MIXTURE: &str = r#"{"kind": "gmm", "weights": [0.7, 0.3], "means": [[0.5, 0.3], [1.5, 0.7]],
    "covariances": [[[0.02, 0.0], [0.0, 0.01]], [[0.02, 0.0], [0.0, 0.01]]]}"#;

fn session(reference: &str) -> Session {
    let req = request(reference);
    let checked = check_create(&req, &Limits::default()).unwrap();
    let (what, us) = compute_what(&checked, &Cancel::never()).unwrap();
    Session::new(checked, req, what, us).unwrap()
}

fn update(reference: &str, keep_history: bool) -> ReferenceChange {
    let reference: ReferenceSpec = serde_json::from_str(reference).unwrap();
    ReferenceChange::Update(UpdateReference {
        session: "s".into(),
        reference,
        keep_history,
    })
}

fn look(center: [f64; 2], sigma: f64, p_detect: f64) -> ObserveAbsence {
    ObserveAbsence {
        session: "s".into(),
        center: center.to_vec(),
        sigma: vec![sigma; 2],
        p_detect,
    }
}

/// Steps `n` states of agent 0 from seq `from`, each at the last command's next point.
fn walk(s: &mut Session, x: &mut Vec<f64>, from: u64, n: u64) -> Vec<Command> {
    (from..from + n)
        .map(|seq| {
            let st = State {
                session: "s".into(),
                agent: 0,
                seq,
                stamp_ns: 0,
                observation: Observation::Point(x.clone()),
                velocity: None,
            };
            let p = s.check(&st).unwrap();
            let c = s
                .apply(0, seq, 0, Some(&st.observation), &p)
                .unwrap()
                .clone();
            x.clone_from(&c.next);
            c
        })
        .collect()
}

fn change(s: &mut Session, c: ReferenceChange) {
    let p = prepare(&s.current(), c, &Limits::default(), &Cancel::never()).unwrap();
    s.apply_change(p, 7).unwrap();
}

#[test]
fn an_update_without_history_is_a_session_created_with_the_new_reference() {
    let mut s = session(UNIFORM);
    let mut x = vec![1.0, 0.5];
    walk(&mut s, &mut x, 0, 50);
    change(&mut s, update(MIXTURE, false));
    assert_eq!((s.steps(), s.next_index()), (0, 51));
    let mut fresh = session(MIXTURE);
    let mut y = x.clone();
    // The agents were forgotten too: seq 0 is new again.
    assert_eq!(
        walk(&mut s, &mut x, 0, 200),
        walk(&mut fresh, &mut y, 0, 200)
    );
    assert_eq!(s.info().what_ranks, fresh.info().what_ranks);
    assert_eq!(s.request().spec, fresh.request().spec);
}

#[test]
fn a_logged_change_applied_again_gives_the_same_bits() {
    // The live side prepares and swaps; the restore or replay side applies the logged
    // changes: an update keeping the history, then two looks batched, then one more.
    let (mut live, mut again) = (session(UNIFORM), session(UNIFORM));
    let (mut x, mut y) = (vec![1.0, 0.5], vec![1.0, 0.5]);
    let changes = [
        update(MIXTURE, true),
        ReferenceChange::Absences(vec![
            look([0.5, 0.3], 0.1, 0.9),
            look([0.6, 0.35], 0.05, 0.5),
        ]),
        ReferenceChange::Absences(vec![look([1.5, 0.7], 0.2, 0.3)]),
    ];
    let mut seq = 0;
    for c in changes {
        assert_eq!(
            walk(&mut live, &mut x, seq, 40),
            walk(&mut again, &mut y, seq, 40)
        );
        seq += 40;
        change(&mut live, c.clone());
        let line = again.apply_logged_change(7, c.clone()).unwrap();
        let RecordLine::Reference(r) = line else {
            panic!("not a reference line")
        };
        assert_eq!(
            (r.index, r.daemon_ns, r.change),
            (live.next_index() - 1, 7, c)
        );
        // The history was kept.
        assert_eq!(live.steps(), seq);
    }
    assert_eq!(
        walk(&mut live, &mut x, seq, 100),
        walk(&mut again, &mut y, seq, 100)
    );
    assert_eq!(live.next_index(), again.next_index());
}

#[test]
fn a_look_changes_the_commands_and_a_snapshot_keeps_the_changed_reference() {
    let (mut looked, mut plain) = (session(MIXTURE), session(MIXTURE));
    let (mut x, mut y) = (vec![1.0, 0.5], vec![1.0, 0.5]);
    walk(&mut looked, &mut x, 0, 30);
    walk(&mut plain, &mut y, 0, 30);
    assert!(looked.changed_reference().is_none());
    change(
        &mut looked,
        ReferenceChange::Absences(vec![look([0.5, 0.3], 0.15, 1.0)]),
    );
    // The same history, another reference: the next commands differ.
    assert_eq!(looked.steps(), plain.steps());
    let (a, b) = (
        walk(&mut looked, &mut x.clone(), 30, 20),
        walk(&mut plain, &mut x.clone(), 30, 20),
    );
    assert_ne!(a, b);
    // What a snapshot keeps: the changed reference and W-hat, and the controller state.
    let (reference, what) = looked.changed_reference().unwrap();
    let (reference, what) = (reference.clone(), what.clone());
    let mut back = session(MIXTURE);
    back.restore_reference(reference, what).unwrap();
    back.restore(
        looked.controller().state(),
        looked.next_index(),
        looked.agents(),
    )
    .unwrap();
    let mut z = x.clone();
    assert_eq!(
        walk(&mut looked, &mut x, 50, 100),
        walk(&mut back, &mut z, 50, 100)
    );
}

#[test]
fn a_refused_change_leaves_the_session_as_it_was() {
    let mut s = session(MIXTURE);
    let mut x = vec![1.0, 0.5];
    walk(&mut s, &mut x, 0, 10);
    let before = s.current().what;
    // A mean outside the dimension, a look of the wrong size, a sure look over everything.
    let bad = [
        update(
            r#"{"kind": "gmm", "weights": [1.0], "means": [[0.5]], "covariances": [[[0.01]]]}"#,
            true,
        ),
        ReferenceChange::Absences(vec![
            look([0.5, 0.3], 0.1, 0.9),
            ObserveAbsence {
                center: vec![0.5],
                ..look([0.0, 0.0], 0.1, 0.5)
            },
        ]),
        ReferenceChange::Absences(vec![look([1.0, 0.5], 1e6, 1.0)]),
    ];
    let fields = ["reference.means[0]", "center", "p_detect"];
    for (c, field) in bad.into_iter().zip(fields) {
        let e = prepare(&s.current(), c, &Limits::default(), &Cancel::never())
            .err()
            .unwrap();
        assert_eq!(e.field.as_deref(), Some(field), "{e:?}");
    }
    assert_eq!(s.current().what, before);
    assert_eq!((s.steps(), s.next_index()), (10, 10));
}

#[test]
fn a_look_on_an_empty_history_is_a_controller_built_on_the_posterior() {
    // A session that has not stepped, given a look, steps as a controller created directly
    // on the posterior W-hat does: bit for bit (the swap moves an empty history).
    use ergodic_engine::control::Controller;
    use ergodic_engine::preprocess::{observe_absence, tt_controller};
    let mut s = session(MIXTURE);
    let l = look([0.5, 0.3], 0.1, 0.9);
    let spec = s.current().checked.spec;
    let a = ergodic_protocol::check_absence(&l, &spec.domain).unwrap();
    let posterior = observe_absence(&spec, &s.current().what, &a).unwrap();
    let mut direct = tt_controller(&spec, posterior).unwrap();
    change(&mut s, ReferenceChange::Absences(vec![l]));
    let mut x = vec![1.0, 0.5];
    let mut y = x.clone();
    for (i, c) in walk(&mut s, &mut x, 0, 200).into_iter().enumerate() {
        let step = direct.step(&y).unwrap();
        assert_eq!(c.next, step.next, "step {i}");
        assert_eq!(c.metric.to_bits(), step.metric.to_bits(), "step {i}");
        y = step.next.to_vec();
    }
}
