//! A standby (`[standby] follow`): it keeps a copy of its owner's sessions, takes them over
//! when the owner is killed, and the robot's retries reach it; in `sync` mode the commands go
//! on bit for bit as an uninterrupted session's, in `async` mode the states it missed are
//! counted. The owner, back, finds its session owned and does not serve it.

use std::time::{Duration, Instant};

use crate::common::{Daemon, create, key, pair, runtime, state};
use ergodic_client::{Client, ClientError, peer_config};
use ergodic_protocol::{Command, ErrorCode, Stats};

/// An owner `cell-a` and its standby `cell-b` (connected to it) in `mode`, with `grace_s`.
fn owner_and_standby(name: &str, mode: &str, grace_s: f64) -> (Daemon, Daemon, String) {
    let standby =
        format!("[standby]\nfollow = \"cell-a\"\nmode = \"{mode}\"\ngrace_s = {grace_s}\n");
    pair(name, "standby", &standby)
}

async fn on_node(endpoint: &str, prefix: &str, node: &str) -> Client {
    let c = Client::open(peer_config(&[endpoint.to_string()]).unwrap(), prefix)
        .await
        .unwrap()
        .with_timeout(Duration::from_secs(2))
        .with_node(node)
        .unwrap();
    c.wait_for_daemon(Duration::from_secs(30)).await.unwrap();
    c
}

/// `node`'s counters, once `ready` holds of them (or the test fails after 30 s).
async fn stats_when(c: &Client, what: &str, ready: impl Fn(&Stats) -> bool) -> Stats {
    let t = Instant::now();
    loop {
        if let Ok(s) = c.stats().await
            && ready(&s)
        {
            return s;
        }
        assert!(t.elapsed() < Duration::from_secs(30), "never: {what}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Steps `session` with `x`'s state `seq`, sent again while the answer is `unavailable` or
/// does not come (a robot's retry, the same seq), for up to 30 s.
async fn step_until_answered(c: &Client, session: &str, seq: u64, x: &[f64]) -> Command {
    let t = Instant::now();
    loop {
        match c.step(state(session, seq, x)).await {
            Ok(cmd) => return cmd,
            Err(ClientError::Refused {
                code: ErrorCode::Unavailable,
                ..
            })
            | Err(ClientError::NoReply { .. }) => {}
            Err(e) => panic!("seq {seq}: {e}"),
        }
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "seq {seq} unanswered"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The run both tests make: 30 steps on `arm` (owned by cell-a), cell-a killed, 30 more
/// through the standby; the commands, how long the session was without an answer, and the
/// standby's counters.
struct Run {
    commands: Vec<Command>,
    states: Vec<Vec<f64>>,
    without_answer: Duration,
    standby: Stats,
    reference: Vec<Command>,
}

fn run(name: &str, mode: &str) -> (Run, Daemon, Daemon, String) {
    let rt = runtime();
    let (mut a, b, prefix) = owner_and_standby(name, mode, 0.5);
    let r = rt.block_on(async {
        // The robot and the operator are connected to the standby's host, which lives on.
        let on_a = on_node(&b.endpoint, &prefix, "cell-a").await;
        let on_b = on_node(&b.endpoint, &prefix, "cell-b").await;
        on_a.create(create("arm")).await.unwrap();
        on_b.create(create("ref")).await.unwrap();
        stats_when(&on_a, "cell-a's session in step on its standby", |s| {
            s.standby.followed_by == "cell-b" && s.standby.in_step == 1
        })
        .await;
        let (mut x, mut commands, mut states) = (vec![0.5, 0.5], Vec::new(), Vec::new());
        let mut without_answer = Duration::ZERO;
        for seq in 0..60 {
            if seq == 30 {
                a.kill9();
            }
            let t = Instant::now();
            let cmd = step_until_answered(&on_b, "arm", seq, &x).await;
            if seq == 30 {
                without_answer = t.elapsed();
            }
            states.push(x.clone());
            x.clone_from(&cmd.next);
            commands.push(cmd);
        }
        let standby =
            stats_when(&on_b, "the takeover counted", |s| s.standby.taken_over == 1).await;
        let mut reference = Vec::new();
        for (seq, x) in states.iter().enumerate() {
            reference.push(on_b.step(state("ref", seq as u64, x)).await.unwrap());
        }
        let info = on_b.info("arm").await.unwrap();
        assert_eq!(
            info.steps + standby.standby.states_lost,
            60,
            "every state applied once, but the ones the copy missed"
        );
        Run {
            commands,
            states,
            without_answer,
            standby,
            reference,
        }
    });
    eprintln!(
        "{mode}: the session was without an answer for {:?} after its owner was killed; {} states lost",
        r.without_answer, r.standby.standby.states_lost
    );
    (r, a, b, prefix)
}

#[test]
fn a_sync_standby_takes_over_a_killed_owner_bit_for_bit_and_the_owner_back_does_not_serve() {
    let (r, mut a, b, prefix) = run("sync", "sync");
    assert_eq!(r.states.len(), 60);
    assert_eq!(r.standby.standby.states_lost, 0, "{}", b.log_text());
    assert!(
        r.standby.standby.follows.is_empty(),
        "it follows nobody now"
    );
    for (got, want) in r.commands.iter().zip(&r.reference) {
        assert_eq!(key(got), key(want), "seq {}", got.seq);
    }
    // Well within grace + 1 s of the owner's name going (here at once: its links closed).
    assert!(
        r.without_answer < Duration::from_millis(1500),
        "{:?}",
        r.without_answer
    );
    // The owner comes back, connected to the network as it starts (as a client of the router
    // in a deployment; here to the standby's host): its copy of `arm` is moved aside, and the
    // standby keeps serving it.
    let config = std::fs::read_to_string(&a.config).unwrap();
    let connect = format!("[zenoh]\nconnect = [\"{}\"]\n", b.endpoint);
    std::fs::write(&a.config, config.replace("[zenoh]\n", &connect)).unwrap();
    a.restart_with(&[]);
    let rt = runtime();
    rt.block_on(async {
        let on_a = on_node(&b.endpoint, &prefix, "cell-a").await;
        let t = Instant::now();
        while !a.log_text().contains("not serving this session") {
            assert!(t.elapsed() < Duration::from_secs(30), "{}", a.log_text());
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let listed = loop {
            match on_a.list().await {
                Ok(l) => break l,
                Err(e) => assert!(t.elapsed() < Duration::from_secs(30), "{e}"),
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        assert!(listed.iter().all(|s| s.session != "arm"), "{listed:?}");
        let superseded = std::fs::read_dir(a.state_dir().join("superseded"))
            .unwrap()
            .count();
        assert_eq!(superseded, 1);
        let on_b = on_node(&b.endpoint, &prefix, "cell-b").await;
        let info = on_b.info("arm").await.unwrap();
        assert_eq!(info.steps, 60);
        let cmd = on_b
            .step(state("arm", 60, &r.commands[59].next))
            .await
            .unwrap();
        assert_eq!(cmd.seq, 60);
    });
}

#[test]
fn an_async_standby_takes_over_and_counts_the_states_its_copy_missed() {
    let (r, _a, b, _) = run("async", "async");
    // The first commands, before the kill, are the owner's own: bit for bit the reference's.
    for (got, want) in r.commands.iter().zip(&r.reference).take(30) {
        assert_eq!(key(got), key(want), "seq {}", got.seq);
    }
    assert_eq!(r.standby.standby.taken_over, 1, "{}", b.log_text());
    assert!(r.standby.standby.states_lost <= 30);
}

#[test]
fn an_owner_back_within_the_grace_keeps_its_session_and_its_standby_copies_it_again() {
    let rt = runtime();
    let (mut a, b, prefix) = owner_and_standby("within-grace", "sync", 8.0);
    rt.block_on(async {
        let on_a = on_node(&b.endpoint, &prefix, "cell-a").await;
        let on_b = on_node(&b.endpoint, &prefix, "cell-b").await;
        on_a.create(create("arm")).await.unwrap();
        on_b.create(create("ref")).await.unwrap();
        let (mut x, mut states, mut commands) = (vec![0.5, 0.5], Vec::new(), Vec::new());
        let mut step = |cmd: Command, x: &mut Vec<f64>| {
            states.push(x.clone());
            x.clone_from(&cmd.next);
            commands.push(cmd);
        };
        for seq in 0..20 {
            let cmd = step_until_answered(&on_b, "arm", seq, &x).await;
            step(cmd, &mut x);
        }
        // Killed and back at once: well within the 8 s grace, so nothing is taken over.
        a.kill9();
        a.restart_with(&[]);
        for seq in 20..40 {
            let cmd = step_until_answered(&on_b, "arm", seq, &x).await;
            step(cmd, &mut x);
        }
        let s = stats_when(&on_b, "the standby still follows", |s| {
            s.standby.follows == "cell-a"
        })
        .await;
        assert_eq!(s.standby.taken_over, 0, "{}", b.log_text());
        stats_when(&on_a, "the restarted owner's session in step again", |s| {
            s.standby.in_step == 1
        })
        .await;
        // Now it dies for good: the standby's new copy carries the session on.
        a.kill9();
        for seq in 40..60 {
            let cmd = step_until_answered(&on_b, "arm", seq, &x).await;
            step(cmd, &mut x);
        }
        stats_when(&on_b, "the takeover", |s| s.standby.taken_over == 1).await;
        for (seq, (x, got)) in states.iter().zip(&commands).enumerate() {
            let want = on_b.step(state("ref", seq as u64, x)).await.unwrap();
            assert_eq!(key(got), key(&want), "seq {seq}");
        }
    });
}
