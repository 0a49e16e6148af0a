//! The daemon started in process with [`run`]: Zenoh on a unix socket of the test's own with
//! scouting off, a clock the test sets, and requests sent as a client sends them.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;

use ergodic_engine::cancel::Cancel;
use ergodic_protocol::{
    AdminOp, Command, CreateSession, Encoding, Envelope, Keys, Limits, Message, Observation, State,
    check_create,
};
use ergodic_session::{Session, compute_what, same_decisions};

use super::*;
use crate::store::{SessionDir, WalRecord};
use crate::wire::mime;

/// A clock that says what the test sets.
struct FixedClock(AtomicU64);

impl Clock for FixedClock {
    fn now_ns(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

fn tmp(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("ergodicd-run-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    std::fs::create_dir_all(&p).unwrap();
    p
}

/// A daemon's configuration: state in `dir`, Zenoh on the unix socket `socket` only.
fn config(dir: &Path, socket: &str, prefix: &str) -> Config {
    let mut c = Config::defaults();
    c.state_dir = dir.join("state");
    c.keys = Keys::new(prefix).unwrap();
    c.zenoh.listen = vec![format!("unixsock-stream/{}", dir.join(socket).display())];
    c.zenoh.multicast_scouting = false;
    c.shutdown_timeout = Duration::from_secs(5);
    c
}

/// A client's Zenoh session on the daemon's socket.
async fn client(c: &Config) -> zenoh::Session {
    let mut z = zenoh::Config::default();
    z.insert_json5("mode", "\"peer\"").unwrap();
    let endpoints = format!("{:?}", c.zenoh.listen);
    z.insert_json5("connect/endpoints", &endpoints).unwrap();
    z.insert_json5("listen/endpoints", "[]").unwrap();
    z.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let z = zenoh::open(z).await.unwrap();
    // The daemon is served once its liveliness token is seen.
    for _ in 0..200 {
        let replies = z.liveliness().get(c.keys.liveliness()).await.unwrap();
        if replies.recv_async().await.is_ok() {
            return z;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    panic!("the daemon's liveliness token never appeared");
}

/// One request and its answer, in JSON.
async fn ask(z: &zenoh::Session, key: String, message: Message) -> Message {
    let bytes = ergodic_protocol::encode(&Envelope::new(message), Encoding::Json).unwrap();
    let replies = z
        .get(key)
        .payload(bytes)
        .encoding(mime(Encoding::Json))
        .timeout(Duration::from_secs(60))
        .await
        .unwrap();
    let reply = replies.recv_async().await.unwrap();
    let bytes = reply.result().unwrap().payload().to_bytes();
    ergodic_protocol::decode(&bytes, Encoding::Json)
        .unwrap()
        .message
}

fn request() -> CreateSession {
    serde_json::from_str(
        r#"{"session": "s", "orientation": null, "spec": {
            "domain": {"lower": [0.0, 0.0], "upper": [1.0, 1.0]},
            "basis": {"k": 6},
            "reference": {"kind": "uniform"},
            "controller": {"u_max": 0.2, "dt": 0.1, "x0": [0.5, 0.5]}}}"#,
    )
    .unwrap()
}

fn state(seq: u64, x: [f64; 2]) -> State {
    State {
        session: "s".into(),
        agent: 0,
        seq,
        stamp_ns: 100 + seq,
        observation: Observation::Point(x.to_vec()),
        velocity: None,
    }
}

/// What a session that never stopped answers `states` with, by the session model itself.
fn model_commands(states: &[State]) -> Vec<Command> {
    let req = request();
    let checked = check_create(&req, &Limits::default()).unwrap();
    let (what, us) = compute_what(&checked, &Cancel::never()).unwrap();
    let mut model = Session::new(checked, req, what, us).unwrap();
    states
        .iter()
        .map(|st| {
            let p = model.check(st).unwrap();
            model
                .apply(st.agent, st.seq, st.stamp_ns, Some(&st.observation), &p)
                .unwrap()
                .clone()
        })
        .collect()
}

async fn step(z: &zenoh::Session, keys: &Keys, st: &State) -> Command {
    match ask(z, keys.step("s"), Message::State(st.clone())).await {
        Message::Command(c) => c,
        m => panic!("a step answered {m:?}"),
    }
}

async fn create(z: &zenoh::Session, keys: &Keys) {
    let m = ask(
        z,
        keys.admin(AdminOp::Create),
        Message::CreateSession(request()),
    )
    .await;
    assert!(matches!(m, Message::SessionInfo(_)), "{m:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_daemon_run_in_process_steps_a_session_and_its_log_carries_the_injected_clock() {
    let dir = tmp("clock");
    let c = config(&dir, "z.sock", "run-clock");
    let clock = Arc::new(FixedClock(AtomicU64::new(1_234_567_890)));
    let state_dir = c.state_dir.clone();
    let keys = c.keys.clone();
    let (cfg, dir_of, keys) = (&c, &state_dir, &keys);
    run(&c, clock.clone(), |daemon| async move {
        let z = client(cfg).await;
        create(&z, keys).await;
        let cmd = step(&z, keys, &state(0, [0.25, 0.75])).await;
        assert_eq!((cmd.seq, cmd.stamp_ns), (0, 100));
        let stats = daemon.stats();
        assert_eq!((stats.sessions, stats.states), (1, 1));
        // The command is sent once its record is in the log, timestamped by our clock.
        let wal = SessionDir::new(dir_of, "s").read_wal().unwrap();
        assert!(
            matches!(
                wal.as_slice(),
                [WalRecord::Observed {
                    daemon_ns: 1_234_567_890,
                    ..
                }]
            ),
            "{wal:?}"
        );
        clock.0.store(2_000_000_000, Ordering::Relaxed);
        let m = ask(&z, keys.admin(AdminOp::Stats), Message::GetStats).await;
        assert!(matches!(m, Message::Stats(ref s) if s.states == 1), "{m:?}");
        z.close().await.unwrap();
    })
    .await
    .unwrap();
    // Shut down with a final snapshot, which holds the record.
    let snap = SessionDir::new(&state_dir, "s").read_snapshot().unwrap();
    assert_eq!(snap.map(|s| s.next_index), Some(1));
    // The request was stored with the update method it steps with named (it named none).
    assert_eq!(request().spec.controller.update, None);
    let (stored, _) = SessionDir::new(&state_dir, "s").load().unwrap();
    assert_eq!(
        stored.spec.controller.update,
        Some(ergodic_engine::control::WUpdate::Batched)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_daemon_answers_a_retry_and_goes_on_as_the_session_model_does() {
    let dir = tmp("restart");
    let states: Vec<State> = [
        [0.5, 0.25],
        [0.75, 0.5],
        [0.25, 0.75],
        [0.5, 0.5],
        [0.1, 0.9],
    ]
    .into_iter()
    .enumerate()
    .map(|(i, x)| state(i as u64, x))
    .collect();
    let want = model_commands(&states);
    let clock: Arc<dyn Clock> = Arc::new(FixedClock(AtomicU64::new(7)));
    let mut got = Vec::new();
    let first = config(&dir, "a.sock", "run-restart");
    run(&first, clock.clone(), |_| async {
        let z = client(&first).await;
        create(&z, &first.keys).await;
        for st in &states[..3] {
            got.push(step(&z, &first.keys, st).await);
        }
        z.close().await.unwrap();
    })
    .await
    .unwrap();
    let second = config(&dir, "b.sock", "run-restart");
    let (cfg, got_ref, want_ref, states_ref) = (&second, &mut got, &want, &states);
    run(&second, clock, |daemon| async move {
        let second = cfg;
        let (got, want, states) = (got_ref, want_ref, states_ref);
        let z = client(second).await;
        // The last state before the restart again: a retry, answered with its command.
        let retry = step(&z, &second.keys, &states[2]).await;
        assert!(same_decisions(&retry, &want[2]));
        assert_eq!(daemon.stats().retries, 1);
        for st in &states[3..] {
            got.push(step(&z, &second.keys, st).await);
        }
        z.close().await.unwrap();
    })
    .await
    .unwrap();
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(same_decisions(g, w), "command {i}: {g:?} != {w:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn states_step_on_zenohs_thread_while_the_worker_is_idle_with_the_commands_of_the_threads_path()
 {
    let states: Vec<State> = (0..20)
        .map(|i| state(i, [0.05 * i as f64, 1.0 - 0.04 * i as f64]))
        .collect();
    let want = model_commands(&states);
    for in_callback in [true, false] {
        let dir = tmp(&format!("callback-{in_callback}"));
        let mut c = config(&dir, "z.sock", &format!("run-callback-{in_callback}"));
        c.step_in_callback = in_callback;
        let (cfg, states, want) = (&c, &states, &want);
        run(
            &c,
            Arc::new(FixedClock(AtomicU64::new(5))),
            |daemon| async move {
                let z = client(cfg).await;
                create(&z, &cfg.keys).await;
                for (i, st) in states.iter().enumerate() {
                    let got = step(&z, &cfg.keys, st).await;
                    assert!(same_decisions(&got, &want[i]), "{in_callback}: command {i}");
                }
                // Both routes in: the queryable above, the subscription here (the last state
                // again, a retry: its command again).
                let commands = z.declare_subscriber(cfg.keys.command("s")).await.unwrap();
                let retry = ergodic_protocol::encode(
                    &Envelope::new(Message::State(states[19].clone())),
                    Encoding::Json,
                )
                .unwrap();
                z.put(cfg.keys.state("s"), retry)
                    .encoding(mime(Encoding::Json))
                    .await
                    .unwrap();
                let sample = commands.recv_async().await.unwrap();
                let m = ergodic_protocol::decode(&sample.payload().to_bytes(), Encoding::Json)
                    .unwrap()
                    .message;
                assert!(matches!(m, Message::Command(ref c) if same_decisions(c, &want[19])));
                let stepped = daemon.ctx.counters.in_callback.load(Ordering::Relaxed);
                // One at a time, each answered before the next: the worker is idle for nearly
                // every state (its thread may hold the lock now and then, and a loaded machine
                // may deliver two within the backlog gap), so at least half.
                if in_callback {
                    assert!(stepped >= 11, "{stepped} of 21 stepped in the callback");
                } else {
                    assert_eq!(stepped, 0);
                }
                z.close().await.unwrap();
            },
        )
        .await
        .unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }
}
