//! Reference changes through the real daemon: updates and looks that saw nothing between steps,
//! kill -9 across them (once replayed from the log, once restored from a snapshot that holds
//! the changed reference), every command bit for bit what the session model gives in process,
//! the recording replayed with `--verify`; an update without history against a session created
//! with the new reference; and refusals that change nothing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use ergodic_client::{Client, ClientError};
use ergodic_engine::cancel::Cancel;
use ergodic_engine::spec::ReferenceSpec;
use ergodic_protocol::recording::ReferenceChange;
use ergodic_protocol::{
    Command, CreateSession, Encoding, ErrorCode, Limits, ObserveAbsence, State, UpdateReference,
    check_create,
};
use ergodic_session::{Session, compute_what, prepare, same_decisions};

use crate::common::{Daemon, create, key, runtime, scratch, state};

fn mixture(mean: [f64; 2]) -> ReferenceSpec {
    ReferenceSpec::Gmm {
        weights: vec![1.0],
        means: vec![mean.to_vec()],
        covariances: vec![vec![vec![0.01, 0.0], vec![0.0, 0.04]]],
    }
}

fn update(session: &str, mean: [f64; 2], keep_history: bool) -> UpdateReference {
    UpdateReference {
        session: session.into(),
        reference: mixture(mean),
        keep_history,
    }
}

fn look(session: &str, center: [f64; 2], p_detect: f64) -> ObserveAbsence {
    ObserveAbsence {
        session: session.into(),
        center: center.to_vec(),
        sigma: vec![0.08, 0.15],
        p_detect,
    }
}

/// What the robot did, in order: states and changes.
enum Event {
    Step(State),
    Change(ReferenceChange),
}

/// Steps `n` states from `seq`, each at the last command's next point.
async fn walk(
    c: &Client,
    id: &str,
    seq: &mut u64,
    n: u64,
    log: &mut Vec<Event>,
    got: &mut Vec<Command>,
) {
    let mut x = got.last().map_or(vec![0.5, 1.0], |c| c.next.clone());
    for _ in 0..n {
        let st = state(id, *seq, &x);
        let cmd = c.step(st.clone()).await.unwrap();
        x.clone_from(&cmd.next);
        log.push(Event::Step(st));
        got.push(cmd);
        *seq += 1;
    }
}

/// The session model, in process, never stopped.
fn model(req: &CreateSession) -> Session {
    let req = ergodic_session::pin_new(req.clone());
    let checked = check_create(&req, &Limits::default()).unwrap();
    // Pinned as the daemon stores it, so that its updates are computed on the same nodes.
    let req = ergodic_session::pin_nodes(req, &checked.spec);
    let (what, us) = compute_what(&checked, &Cancel::never()).unwrap();
    Session::new(checked, req, what, us).unwrap()
}

#[test]
fn reference_changes_survive_kill_9_and_replay_bit_for_bit() {
    let rt = runtime();
    let dir = scratch("adapt");
    // No periodic snapshot: the first restore replays every change from the log.
    let mut d = Daemon::start(&dir, "record = true\nsnapshot_interval_s = 3600\n");
    let (mut log, mut got, mut seq) = (Vec::new(), Vec::new(), 0u64);
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(create("adapt")).await.unwrap();
        walk(&c, "adapt", &mut seq, 30, &mut log, &mut got).await;
        let u = update("adapt", [0.6, 0.8], true);
        c.update_reference(u.clone()).await.unwrap();
        log.push(Event::Change(ReferenceChange::Update(u)));
        walk(&c, "adapt", &mut seq, 30, &mut log, &mut got).await;
        // Three looks at once: the daemon may batch them, which gives the same bits as one
        // at a time (each look is applied to W-hat in order either way).
        let looks = [
            look("adapt", [0.6, 0.8], 0.9),
            look("adapt", [0.5, 0.9], 0.5),
            look("adapt", [0.7, 0.6], 0.3),
        ];
        let c2 = d.client(Encoding::Json).await;
        let (a, b, e) = tokio::join!(
            c.observe_absence(looks[0].clone()),
            c2.observe_absence(looks[1].clone()),
            c.observe_absence(looks[2].clone())
        );
        a.unwrap();
        b.unwrap();
        e.unwrap();
        // Their order in the log is the order the daemon took them: the recording says it.
        walk(&c, "adapt", &mut seq, 30, &mut log, &mut got).await;
    });
    d.kill9();
    d.restart_with(&[]);
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        walk(&c, "adapt", &mut seq, 20, &mut log, &mut got).await;
        let l = look("adapt", [0.4, 1.2], 0.8);
        c.observe_absence(l.clone()).await.unwrap();
        log.push(Event::Change(ReferenceChange::Absences(vec![l])));
        walk(&c, "adapt", &mut seq, 10, &mut log, &mut got).await;
        // A snapshot now holds the changed reference and W-hat; the second restore reads it.
        c.snapshot("adapt").await.unwrap();
        walk(&c, "adapt", &mut seq, 10, &mut log, &mut got).await;
    });
    d.kill9();
    d.restart_with(&[]);
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        walk(&c, "adapt", &mut seq, 20, &mut log, &mut got).await;
    });
    d.term();
    // The recording holds the looks as they took effect (in one to three batches); they go
    // into the events after step 60.
    let rec = d.recording();
    let text = std::fs::read_to_string(&rec).unwrap();
    let batches: Vec<ReferenceChange> = text
        .lines()
        .filter_map(|l| match serde_json::from_str(l).unwrap() {
            ergodic_protocol::recording::RecordLine::Reference(r) => Some(r.change),
            _ => None,
        })
        .collect();
    // One update, the three looks in one to three batches, the last look.
    let concurrent: Vec<ObserveAbsence> = batches[1..batches.len() - 1]
        .iter()
        .flat_map(|b| match b {
            ReferenceChange::Absences(v) => v.clone(),
            ReferenceChange::Update(_) => panic!("an update among the looks"),
        })
        .collect();
    assert_eq!(concurrent.len(), 3, "{batches:?}");
    let mut steps = 0;
    let at = log
        .iter()
        .position(|e| {
            steps += usize::from(matches!(e, Event::Step(_)));
            steps == 60
        })
        .unwrap();
    log.insert(at + 1, Event::Change(ReferenceChange::Absences(concurrent)));
    let mut m = model(&create("adapt"));
    let mut cmds = got.iter();
    for (i, e) in log.into_iter().enumerate() {
        match e {
            Event::Step(st) => {
                let p = m.check(&st).unwrap();
                let want = m
                    .apply(st.agent, st.seq, st.stamp_ns, Some(&st.observation), &p)
                    .unwrap();
                let cmd = cmds.next().unwrap();
                assert!(same_decisions(cmd, want), "event {i}: {cmd:?} != {want:?}");
            }
            Event::Change(change) => {
                let p =
                    prepare(&m.current(), change, &Limits::default(), &Cancel::never()).unwrap();
                m.apply_change(p, 0).unwrap();
            }
        }
    }
    let replay = std::process::Command::new(crate::common::bin("ergodic"))
        .args(["replay", "--verify"])
        .arg(&rec)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&replay.stdout);
    assert!(
        replay.status.success() && said.contains("150 steps") && said.contains("reference changes"),
        "{said}{}",
        String::from_utf8_lossy(&replay.stderr)
    );
}

#[test]
fn an_update_without_history_is_a_new_session_and_bad_changes_change_nothing() {
    let rt = runtime();
    let dir = scratch("adapt-fresh");
    let d = Daemon::start(&dir, "");
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        c.create(create("old")).await.unwrap();
        let (mut log, mut got, mut seq) = (Vec::new(), Vec::new(), 0u64);
        walk(&c, "old", &mut seq, 25, &mut log, &mut got).await;
        c.update_reference(update("old", [0.3, 1.4], false))
            .await
            .unwrap();
        let mut fresh = create("fresh");
        fresh.spec.reference = mixture([0.3, 1.4]);
        c.create(fresh).await.unwrap();
        let refuse = |r: Result<(), ClientError>| match r {
            Err(ClientError::Refused { code, field, .. }) => (code, field),
            other => panic!("{other:?}"),
        };
        // Refused, naming the field; none of them changes the session.
        let mut bad = look("old", [0.5, 1.0], 0.5);
        bad.center.pop();
        assert_eq!(
            refuse(c.observe_absence(bad).await),
            (ErrorCode::InvalidState, Some("center".into()))
        );
        let mut far = look("old", [0.5, 1.0], 0.5);
        far.center[1] = 9.0;
        assert_eq!(
            refuse(c.observe_absence(far).await),
            (ErrorCode::InvalidState, Some("center[1]".into()))
        );
        assert_eq!(
            refuse(c.observe_absence(look("old", [0.5, 1.0], 1.5)).await),
            (ErrorCode::InvalidState, Some("p_detect".into()))
        );
        let mut odd = update("old", [0.3, 1.4], true);
        odd.reference = ReferenceSpec::Gmm {
            weights: vec![1.0],
            means: vec![vec![0.5]],
            covariances: vec![vec![vec![0.01]]],
        };
        assert_eq!(
            refuse(c.update_reference(odd).await).0,
            ErrorCode::InvalidSpec
        );
        assert_eq!(
            refuse(c.observe_absence(look("nobody", [0.5, 1.0], 0.5)).await).0,
            ErrorCode::UnknownSession
        );
        // From here the two sessions see the same states and answer the same commands, seq 0
        // included (the update forgot the agents).
        let mut x = got.last().unwrap().next.clone();
        for s in 0..60 {
            let (a, b) = (state("old", s, &x), state("fresh", s, &x));
            let (ca, cb) = (c.step(a).await.unwrap(), c.step(b).await.unwrap());
            assert_eq!(key(&ca), key(&cb), "step {s}");
            x = ca.next;
        }
        let info = c.info("old").await.unwrap();
        assert_eq!(info.steps, 60);
        assert_eq!(info.what_ranks, c.info("fresh").await.unwrap().what_ranks);
    });
}
