//! ergodicd end to end: the real binary, real Zenoh, real files and signals.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

use crate::common::{Daemon, bin, create, key, runtime, scratch, state};
use ergodic_client::{Client, ClientError};
use ergodic_protocol::{
    Command, CreateSession, Encoding, Envelope, ErrorCode, Message, State, UpdateReference, encode,
};

/// The closed loop of a perfect point-mass tracker: the next state is the commanded point.
async fn closed_loop(client: &Client, id: &str, steps: u64) -> Vec<Command> {
    let mut x = vec![0.5, 1.0];
    let mut out = Vec::new();
    for seq in 0..steps {
        let c = client.step(state(id, seq, &x)).await.unwrap();
        x.clone_from(&c.next);
        out.push(c);
    }
    out
}

fn code_of(r: Result<impl std::fmt::Debug, ClientError>) -> ErrorCode {
    match r {
        Err(ClientError::Refused { code, .. }) => code,
        other => panic!("expected a refusal, got {other:?}"),
    }
}

/// A session of the batched update, the default (named, so that the test keeps restoring
/// held samples should the default move), its daemon killed at random instants.
#[test]
fn kill_9_at_random_instants_loses_nothing_and_changes_no_command() {
    kill_9_at_random_instants(ergodic_engine::control::WUpdate::Batched);
}

/// The same with the fast update, the default before the batched one (whose steps, nine in
/// ten holding their sample, the test above restores: most of its snapshots and log restores
/// carry held samples, snapshot version 6).
#[test]
fn kill_9_at_random_instants_of_a_fast_session_changes_no_command() {
    kill_9_at_random_instants(ergodic_engine::control::WUpdate::Fast);
}

fn kill_9_at_random_instants(update: ergodic_engine::control::WUpdate) {
    let rt = runtime();
    const STEPS: u64 = 400;
    // The metric every 3rd step: a restore between two computations (from a snapshot or
    // the log) must carry the last one, bit for bit, as the daemon that never stops does.
    let create = |id: &str| {
        let mut req = create(id);
        req.spec.controller.metric_every = Some(3);
        req.spec.controller.update = Some(update);
        req
    };
    // The reference: a daemon that never stops.
    let reference = {
        let dir = scratch(&format!("kill-ref-{update:?}"));
        let d = Daemon::start(&dir, "");
        rt.block_on(async {
            let c = d.client(Encoding::Bincode).await;
            c.create(create("s")).await.unwrap();
            closed_loop(&c, "s", STEPS).await
        })
    };

    // The same robot against a daemon killed with SIGKILL at random moments mid-request;
    // snapshots every 50 ms, so kills also land during snapshot writes and log rotation.
    let dir = scratch(&format!("kill-{update:?}"));
    let mut d = Daemon::start(&dir, "snapshot_interval_s = 0.05\n");
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut rand = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    let mut got: Vec<Command> = Vec::new();
    let mut kills = 0;
    rt.block_on(async {
        let mut c = d.client(Encoding::Bincode).await;
        c.create(create("s")).await.unwrap();
        let mut x = vec![0.5, 1.0];
        let mut seq = 0;
        let mut next_kill = 20 + rand() % 60;
        while seq < STEPS {
            if seq == next_kill {
                // Kill from another thread a random 0-3 ms into this request.
                let pid = d.child.id();
                let delay = Duration::from_micros(rand() % 3000);
                std::thread::spawn(move || {
                    std::thread::sleep(delay);
                    let _ = std::process::Command::new("kill")
                        .args(["-9", &pid.to_string()])
                        .status();
                });
                next_kill += 20 + rand() % 80;
            }
            match tokio::time::timeout(Duration::from_secs(2), c.step(state("s", seq, &x))).await {
                Ok(Ok(cmd)) => {
                    x.clone_from(&cmd.next);
                    got.push(cmd);
                    seq += 1;
                }
                _ => {
                    // The daemon died: restart it and resend the same state (same seq). If
                    // it had been applied, the daemon answers with the logged command.
                    d.wait_exit(Duration::from_secs(5))
                        .expect("killed daemon exits");
                    kills += 1;
                    d.restart_with(&[]);
                    c = d.client(Encoding::Bincode).await;
                }
            }
        }
    });
    assert!(kills >= 3, "only {kills} kills landed");
    assert_eq!(got.len(), reference.len());
    for (a, b) in got.iter().zip(&reference) {
        assert_eq!(
            key(a),
            key(b),
            "command for seq {} differs after {kills} kills",
            a.seq
        );
    }
    let log = d.log_text();
    assert!(log.contains("restored"), "{log}");
}

#[test]
fn bad_input_is_refused_counted_and_changes_nothing() {
    let rt = runtime();
    let dir = scratch("bad");
    let d = Daemon::start(&dir, "[limits]\nmax_k = 16\n");
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        let j = d.client(Encoding::Json).await;
        c.create(create("victim")).await.unwrap();
        c.create(create("twin")).await.unwrap();
        let a = closed_loop(&c, "victim", 10).await;
        let b = closed_loop(&c, "twin", 10).await;
        assert_eq!(a.iter().map(key).collect::<Vec<_>>(), b.iter().map(key).collect::<Vec<_>>());
        let x = a[9].next.clone();
        let before = c.stats().await.unwrap();

        // Raw bytes on the step key, in both encodings, and an unknown encoding.
        let step_key = c.keys().step("victim");
        let raw = |bytes: Vec<u8>, mime: &'static str| {
            let z = c.zenoh().clone();
            let key = step_key.clone();
            async move {
                let replies = z
                    .get(&key)
                    .payload(bytes)
                    .encoding(mime)
                    .timeout(Duration::from_secs(10))
                    .await
                    .unwrap();
                let r = replies.recv_async().await.unwrap();
                let s = r.result().unwrap();
                let enc = Encoding::from_mime(&s.encoding().to_string()).unwrap();
                match ergodic_protocol::decode(&s.payload().to_bytes(), enc).unwrap().message {
                    Message::Error(e) => e.code,
                    m => panic!("expected an error, got {m:?}"),
                }
            }
        };
        let bin = Encoding::BINCODE_MIME;
        let json = Encoding::JSON_MIME;
        let mut rng = 7u64;
        for len in [0usize, 1, 2, 3, 17, 200] {
            let bytes: Vec<u8> = (0..len)
                .map(|_| {
                    rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1);
                    (rng >> 33) as u8
                })
                .collect();
            let code = raw(bytes.clone(), bin).await;
            assert!(matches!(code, ErrorCode::Malformed | ErrorCode::UnsupportedVersion), "{code:?}");
            assert_eq!(raw(bytes, json).await, ErrorCode::Malformed);
        }
        assert_eq!(raw(b"{}".to_vec(), "text/plain").await, ErrorCode::Malformed);
        // An old version, in both encodings.
        let mut old = encode(&Envelope::new(Message::State(state("victim", 10, &x))), Encoding::Bincode).unwrap();
        old[0] = 0;
        assert_eq!(raw(old, bin).await, ErrorCode::UnsupportedVersion);
        let old_json = br#"{"version":0,"message":{"state":{"session":"victim","agent":0,"seq":10,"stamp_ns":0,"observation":{"point":[0.5,0.5]}}}}"#;
        assert_eq!(raw(old_json.to_vec(), json).await, ErrorCode::UnsupportedVersion);
        // Trailing bytes.
        let mut trailing = encode(&Envelope::new(Message::State(state("victim", 10, &x))), Encoding::Bincode).unwrap();
        trailing.push(0);
        assert_eq!(raw(trailing, bin).await, ErrorCode::Malformed);
        // NaN (bincode can carry it; JSON cannot), wrong dimension, far outside.
        assert_eq!(code_of(c.step(state("victim", 10, &[f64::NAN, 0.5])).await), ErrorCode::InvalidState);
        assert_eq!(code_of(c.step(state("victim", 10, &[0.5, 0.5, 0.5])).await), ErrorCode::InvalidState);
        assert_eq!(code_of(j.step(state("victim", 10, &[0.5, 9.0])).await), ErrorCode::InvalidState);
        // A state for another session on this session's key, a non-state, an unknown session.
        let wrong = encode(&Envelope::new(Message::State(state("twin", 10, &x))), Encoding::Json).unwrap();
        assert_eq!(raw(wrong, json).await, ErrorCode::WrongKey);
        let list = encode(&Envelope::new(Message::List), Encoding::Json).unwrap();
        assert_eq!(raw(list, json).await, ErrorCode::WrongKey);
        assert_eq!(code_of(c.step(state("ghost", 0, &x)).await), ErrorCode::UnknownSession);
        assert_eq!(code_of(c.info("ghost").await), ErrorCode::UnknownSession);
        // Specs: oversize, invalid, an existing id, a bad id.
        let mut big = create("big");
        big.spec.basis.k = ergodic_engine::spec::PerAxis::One(1000);
        assert_eq!(code_of(c.create(big).await), ErrorCode::TooLarge);
        let mut invalid = create("invalid");
        invalid.spec.controller.x0 = vec![0.5, 5.0];
        match c.create(invalid).await {
            Err(ClientError::Refused { code, field, .. }) => {
                assert_eq!(code, ErrorCode::InvalidSpec);
                assert_eq!(field.as_deref(), Some("controller.x0[1]"));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(code_of(c.create(create("victim")).await), ErrorCode::SessionExists);
        assert_eq!(code_of(c.create(create("no/slash")).await), ErrorCode::InvalidSpec);

        let after = c.stats().await.unwrap();
        assert!(after.rejected >= before.rejected + 25, "{before:?} -> {after:?}");
        assert!(after.malformed >= before.malformed + 14, "{before:?} -> {after:?}");
        assert_eq!(after.states, before.states, "a refused state was applied");
        assert_eq!(c.info("victim").await.unwrap().steps, 10);
        assert!(c.info("big").await.is_err() && c.info("invalid").await.is_err());

        // The victim continues exactly as its twin, which saw none of it.
        let va = c.step(state("victim", 10, &x)).await.unwrap();
        let vb = c.step(state("twin", 10, &x)).await.unwrap();
        assert_eq!(key(&va), key(&vb));
        // A repeated sequence number is a retry: the same command, nothing applied.
        let again = c.step(state("victim", 10, &x)).await.unwrap();
        assert_eq!(key(&again), key(&va));
        assert_eq!(c.info("victim").await.unwrap().steps, 11);
    });
}

#[test]
fn a_flood_is_dropped_and_counted_and_the_daemon_keeps_serving() {
    let rt = runtime();
    let dir = scratch("flood");
    let d = Daemon::start(&dir, "[limits]\nqueue_depth = 2\n");
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(create("f")).await.unwrap();
        for seq in 0..3000 {
            c.publish_state(state("f", seq, &[0.5, 1.0])).unwrap();
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let s = c.stats().await.unwrap();
        assert!(s.dropped > 0, "{s:?}");
        assert!(s.states > 0 && s.states < 3000, "{s:?}");
        // Still serving, and its count agrees with what it says it took.
        let info = c.info("f").await.unwrap();
        assert_eq!(info.steps, s.states);
        c.step(state("f", 5000, &[0.5, 1.0])).await.unwrap();
    });
}

#[test]
fn systemd_notify_sigterm_snapshot_and_restart() {
    let rt = runtime();
    let dir = scratch("notify");
    let sock_path = dir.join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mut d = Daemon::start(&dir, "snapshot_interval_s = 3600\n");
    d.kill9();
    d.restart_with(&[
        ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
        ("WATCHDOG_USEC", "200000"),
    ]);
    let mut seen = String::new();
    let recv = |seen: &mut String, want: &str| {
        let t = Instant::now();
        let mut buf = [0u8; 512];
        while !seen.contains(want) {
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "no {want} in {seen:?}"
            );
            let n = sock.recv(&mut buf).unwrap();
            seen.push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    };
    recv(&mut seen, "READY=1");
    recv(&mut seen, "WATCHDOG=1");
    let steps = rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        c.create(create("n")).await.unwrap();
        let cmds = closed_loop(&c, "n", 25).await;
        c.close().await.unwrap();
        cmds
    });
    // SIGHUP with a broken config changes nothing and keeps the daemon up.
    std::fs::write(
        &d.config,
        std::fs::read_to_string(&d.config).unwrap() + "\nlog_level = 5\n",
    )
    .ok();
    d.signal("HUP");
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        d.child.try_wait().unwrap().is_none(),
        "died on a bad reload"
    );
    d.signal("TERM");
    recv(&mut seen, "STOPPING=1");
    let status = d
        .wait_exit(Duration::from_secs(15))
        .expect("exits within the timeout");
    assert!(status.success(), "{status:?}\n{}", d.log_text());
    let snap = d.state_dir().join("sessions/n/snapshot.bin");
    assert!(snap.exists(), "no final snapshot");
    let log = d.log_text();
    assert!(log.contains("reload refused"), "{log}");
    assert!(log.contains("snapshot written, stopped"), "{log}");
    // Steps are not logged one by one at the default level.
    assert!(log.lines().count() < 40, "{log}");

    // Restart from the snapshot alone (the log after it is empty): the next command is the
    // one the first run would have given.
    let cfg = std::fs::read_to_string(&d.config)
        .unwrap()
        .replace("\nlog_level = 5\n", "");
    std::fs::write(&d.config, cfg).unwrap();
    d.restart_with(&[]);
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        assert_eq!(c.info("n").await.unwrap().steps, 25);
        let next = c.step(state("n", 25, &steps[24].next)).await.unwrap();
        // A daemon that never stopped, for comparison.
        let dir2 = scratch("notify-ref");
        let d2 = Daemon::start(&dir2, "");
        let c2 = d2.client(Encoding::Bincode).await;
        c2.create(create("n")).await.unwrap();
        let reference = closed_loop(&c2, "n", 26).await;
        assert_eq!(key(&next), key(&reference[25]));
    });
}

#[test]
fn a_bad_config_stops_the_start_with_the_key_named() {
    let dir = scratch("badcfg");
    for (text, key) in [
        ("[zenoh]\nlisten = [\"tcp/127.0.0.1\"]\n", "zenoh.listen[0]"),
        ("snapshot_interval_s = 0\n", "snapshot_interval_s"),
        ("[limits]\nmax_dim = 0\n", "limits.max_dim"),
        ("prefix = \"a/*\"\n", "prefix"),
        ("unknown_key = 1\n", "unknown_key"),
    ] {
        let cfg = dir.join("bad.toml");
        std::fs::write(&cfg, text).unwrap();
        let out = std::process::Command::new(bin("ergodicd"))
            .arg("--config")
            .arg(&cfg)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{text}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(key), "{text}: {err}");
    }
}

#[test]
fn sighup_reloads_the_limits() {
    let rt = runtime();
    let dir = scratch("hup");
    let d = Daemon::start(&dir, "");
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(create("before")).await.unwrap();
        let cfg = std::fs::read_to_string(&d.config).unwrap();
        std::fs::write(&d.config, format!("{cfg}\n[limits]\nmax_k = 8\n")).unwrap();
        d.signal("HUP");
        // The reload is asynchronous: wait until it shows.
        let t = Instant::now();
        loop {
            match c.create(create("after")).await {
                Err(ClientError::Refused {
                    code: ErrorCode::TooLarge,
                    field,
                    ..
                }) => {
                    assert_eq!(field.as_deref(), Some("basis.k"));
                    break;
                }
                Ok(_) => {
                    c.delete("after").await.unwrap();
                    assert!(
                        t.elapsed() < Duration::from_secs(10),
                        "the reload never took"
                    );
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Err(e) => panic!("{e}"),
            }
        }
        // Sessions made before keep working.
        c.step(state("before", 0, &[0.5, 1.0])).await.unwrap();
    });
}

#[test]
fn agents_share_one_w_and_each_gets_its_own_command() {
    let rt = runtime();
    let dir = scratch("agents");
    let d = Daemon::start(&dir, "");
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(create("team")).await.unwrap();
        c.create(create("solo")).await.unwrap();
        let mut xs = [vec![0.2, 0.4], vec![0.8, 1.6]];
        for seq in 0..30 {
            for (agent, x) in xs.iter_mut().enumerate() {
                let st = State {
                    agent: agent as u32,
                    ..state("team", seq, x)
                };
                let cmd = c.step(st).await.unwrap();
                assert_eq!(cmd.agent, agent as u32);
                *x = cmd.next;
            }
        }
        assert_eq!(c.info("team").await.unwrap().steps, 60);
        // Agent 0 alone would have moved differently: the shared W(t) steers both.
        let alone = {
            let mut x = vec![0.2, 0.4];
            for seq in 0..30 {
                x = c.step(state("solo", seq, &x)).await.unwrap().next;
            }
            x
        };
        assert_ne!(alone, xs[0]);
    });
}

#[test]
fn a_slow_create_does_not_stall_other_sessions() {
    let rt = runtime();
    let dir = scratch("slowcreate");
    let d = Daemon::start(&dir, "");
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(create("fast")).await.unwrap();
        // A 6D session with a fine basis and correlated components (high TT ranks): its
        // preprocessing takes seconds (diagonal covariances were separable, rank 2, and quick).
        let mut slow = create("slow");
        slow.spec = serde_json::from_str(
            r#"{"domain": {"lower": [0,0,0,0,0,0], "upper": [1,1,1,1,1,1]},
                "basis": {"k": 16, "quadrature": 40, "tolerance": 1e-4},
                "reference": {"kind": "gmm", "weights": [0.5, 0.5],
                  "means": [[0.3,0.3,0.3,0.3,0.3,0.3],[0.7,0.4,0.6,0.3,0.5,0.7]],
                  "covariances": [[[0.02,0.015,0.015,0.015,0.015,0.015],[0.015,0.02,0.015,0.015,0.015,0.015],[0.015,0.015,0.02,0.015,0.015,0.015],[0.015,0.015,0.015,0.02,0.015,0.015],[0.015,0.015,0.015,0.015,0.02,0.015],[0.015,0.015,0.015,0.015,0.015,0.02]],
                                  [[0.02,-0.01,0,0,0,0],[-0.01,0.02,0.01,0,0,0],[0,0.01,0.02,-0.01,0,0],[0,0,-0.01,0.02,0.01,0],[0,0,0,0.01,0.02,-0.01],[0,0,0,0,-0.01,0.02]]]},
                "controller": {"u_max": 0.2, "dt": 0.1, "x0": [0.5,0.5,0.5,0.5,0.5,0.5]}}"#,
        )
        .unwrap();
        // Step the other session until the create answers; count the steps answered meanwhile.
        let created = std::sync::atomic::AtomicBool::new(false);
        let creating = async {
            let r = c.create(slow).await;
            created.store(true, std::sync::atomic::Ordering::SeqCst);
            r
        };
        let stepping = async {
            let mut x = vec![0.5, 1.0];
            let mut done = 0;
            while !created.load(std::sync::atomic::Ordering::SeqCst) {
                x = c.step(state("fast", done, &x)).await.unwrap().next;
                done += 1;
            }
            done
        };
        let (info, steps) = tokio::join!(creating, stepping);
        let info = info.unwrap();
        assert!(info.preprocess_us > 200_000, "the create was too quick to tell: {info:?}");
        // A stalled session would answer none; a 2D step takes well under a millisecond.
        assert!(
            steps >= 10,
            "only {steps} steps of another session during {} ms of preprocessing",
            info.preprocess_us / 1000
        );
    });
}

#[test]
fn a_retry_repeats_the_observation_and_a_reused_seq_is_refused_across_a_restart() {
    let rt = runtime();
    let dir = scratch("retry");
    let mut d = Daemon::start(&dir, "");
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        c.create(create("r")).await.unwrap();
        let first = c.step(state("r", 0, &[0.5, 1.0])).await.unwrap();
        let x = first.next.clone();
        let second = c.step(state("r", 1, &x)).await.unwrap();
        let before = c.stats().await.unwrap();
        // The same agent, seq and observation: the same command, nothing applied.
        let again = c.step(state("r", 1, &x)).await.unwrap();
        assert_eq!(key(&again), key(&second));
        // The same seq with another observation (even -0.0 for 0.0 is another one) is refused.
        let moved = [x[0] + 1e-3, x[1]];
        match c.step(state("r", 1, &moved)).await {
            Err(ClientError::Refused { code, .. }) => assert_eq!(code, ErrorCode::SeqReused),
            other => panic!("expected seq_reused, got {other:?}"),
        }
        let after = c.stats().await.unwrap();
        assert_eq!(after.retries, before.retries + 1, "{before:?} -> {after:?}");
        assert_eq!(
            after.rejected,
            before.rejected + 1,
            "{before:?} -> {after:?}"
        );
        assert_eq!(
            after.states, before.states,
            "a retry or a reuse was applied"
        );
        assert_eq!(c.info("r").await.unwrap().steps, 2);
        // Another agent may use the same seq: seqs are per agent.
        let mut other = state("r", 1, &moved);
        other.agent = 1;
        c.step(other).await.unwrap();
    });
    // The last observations survive a kill -9 (from the log) and a snapshot (SIGTERM).
    for stop in ["kill", "term"] {
        if stop == "kill" {
            d.kill9();
        } else {
            d.term();
        }
        d.restart_with(&[]);
        rt.block_on(async {
            let c = d.client(Encoding::Bincode).await;
            let x = c.step(state("r", 0, &[0.5, 1.0])).await.map(|c| c.next);
            // Seq 0 is not agent 0's last seq, so it is a new state (applied): fine either way.
            assert!(x.is_ok(), "{stop}: {x:?}");
            let last = c.step(state("r", 0, &[0.5, 1.0])).await.unwrap();
            let reused = c.step(state("r", 0, &[0.25, 1.0])).await;
            assert!(
                matches!(
                    reused,
                    Err(ClientError::Refused {
                        code: ErrorCode::SeqReused,
                        ..
                    })
                ),
                "{stop}: {reused:?}"
            );
            let again = c.step(state("r", 0, &[0.5, 1.0])).await.unwrap();
            assert_eq!(key(&again), key(&last), "{stop}");
        });
    }
}

#[test]
fn a_session_restored_between_two_metrics_sends_the_one_it_carried() {
    let rt = runtime();
    let mut req = create("m");
    req.spec.controller.metric_every = Some(3);
    // The fast update computes the metric on this schedule from the first step; the batched
    // one only at its folds (its restores between two: the kill -9 test's).
    req.spec.controller.update = Some(ergodic_engine::control::WUpdate::Fast);
    // The reference: six steps on a daemon that never stops. The metric is computed after
    // steps 1 and 4, so the commands of steps 5 and 6 carry step 4's.
    let reference = {
        let dir = scratch("metric-ref");
        let d = Daemon::start(&dir, "");
        rt.block_on(async {
            let c = d.client(Encoding::Bincode).await;
            c.create(req.clone()).await.unwrap();
            closed_loop(&c, "m", 6).await
        })
    };
    let bits = |i: usize| reference[i].metric.to_bits();
    assert_eq!((bits(4), bits(5)), (bits(3), bits(3)));
    assert_ne!(bits(3), bits(2));
    // The same five steps, a SIGTERM (its final snapshot holds step 5, and no log record
    // follows it), a restart, step 6: it must carry step 4's metric, not one recomputed.
    let dir = scratch("metric");
    let mut d = Daemon::start(&dir, "");
    let mut got = rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(req.clone()).await.unwrap();
        closed_loop(&c, "m", 5).await
    });
    d.term();
    d.restart_with(&[]);
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        let x = got[4].next.clone();
        got.push(c.step(state("m", 5, &x)).await.unwrap());
    });
    for (a, b) in got.iter().zip(&reference) {
        assert_eq!(key(a), key(b), "seq {}", a.seq);
    }
    assert!(d.log_text().contains("restored"));
}

#[test]
fn an_unknown_admin_op_and_a_state_on_a_malformed_session_key_get_errors() {
    let rt = runtime();
    let dir = scratch("silence");
    let d = Daemon::start(&dir, "");
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        let before = c.stats().await.unwrap();
        // An admin op that does not exist: an error naming the ops, not silence.
        let key = format!("{}/admin/frobnicate", d.prefix);
        match c.query(&key, Message::List).await {
            Err(ClientError::Refused { code, message, .. }) => {
                assert_eq!(code, ErrorCode::WrongKey);
                assert!(message.contains("create"), "{message}");
            }
            other => panic!("expected wrong_key, got {other:?}"),
        }
        // A state published under a chunk that is no session id: the refusal is published
        // on the command key beside it.
        let z = c.zenoh().clone();
        let bad = "not.an.id";
        let sub = z
            .declare_subscriber(format!("{}/{bad}/command", d.prefix))
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let bytes = encode(
            &Envelope::new(Message::State(state(bad, 3, &[0.5, 0.5]))),
            Encoding::Json,
        )
        .unwrap();
        let mut got = None;
        for _ in 0..20 {
            z.put(format!("{}/{bad}/state", d.prefix), bytes.clone())
                .encoding(Encoding::JSON_MIME)
                .await
                .unwrap();
            if let Ok(Ok(s)) =
                tokio::time::timeout(Duration::from_millis(250), sub.recv_async()).await
            {
                got = Some(s);
                break;
            }
        }
        let s = got.expect("no error published for a state on a malformed session key");
        match ergodic_protocol::decode(&s.payload().to_bytes(), Encoding::Json)
            .unwrap()
            .message
        {
            Message::Error(e) => assert_eq!(e.code, ErrorCode::WrongKey, "{e:?}"),
            m => panic!("expected an error, got {m:?}"),
        }
        // Over the protocol's 16 MiB but within Zenoh's 17 MiB receive limit: `too_large`.
        // Over Zenoh's limit the transport drops it unseen: no reply (the README says so).
        let big = |len: usize| {
            let z = z.clone();
            let key = c.keys().step("r");
            async move {
                let replies = z
                    .get(&key)
                    .payload(vec![b' '; len])
                    .encoding(Encoding::JSON_MIME)
                    .timeout(Duration::from_secs(5))
                    .await
                    .unwrap();
                // No reply ends in Zenoh's own timeout error.
                let r = replies.recv_async().await.ok()?;
                let s = r.result().ok()?;
                match ergodic_protocol::decode(&s.payload().to_bytes(), Encoding::Json)
                    .unwrap()
                    .message
                {
                    Message::Error(e) => Some(e.code),
                    m => panic!("expected an error, got {m:?}"),
                }
            }
        };
        assert_eq!(
            big((16 << 20) + (256 << 10)).await,
            Some(ErrorCode::TooLarge)
        );
        assert_eq!(big(18 << 20).await, None);
        let after = c.stats().await.unwrap();
        assert!(
            after.rejected >= before.rejected + 3,
            "{before:?} -> {after:?}"
        );
    });
}

#[test]
fn while_it_restores_the_daemon_answers_unavailable_rather_than_nothing() {
    let rt = runtime();
    let dir = scratch("restoring");
    // Many stored sessions make the restore last long enough to be queried during it.
    let mut d = Daemon::start(&dir, "[limits]\nmax_sessions = 300\n");
    let sessions = 250;
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        for i in 0..sessions {
            c.create(create(&format!("s{i}"))).await.unwrap();
        }
    });
    d.kill9();
    d.restart_with(&[]);
    // Connect as soon as the daemon listens (a Zenoh peer that finds no listener retries only
    // a second later), without waiting for its liveliness token.
    let port: u16 = d.endpoint.rsplit(':').next().unwrap().parse().unwrap();
    let t = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "not listening\n{}",
            d.log_text()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    rt.block_on(async {
        // Ask at once and keep asking until the answer is the list.
        let c = ergodic_client::Client::open(
            ergodic_client::peer_config(std::slice::from_ref(&d.endpoint)).unwrap(),
            &d.prefix,
        )
        .await
        .unwrap()
        .with_timeout(Duration::from_millis(300));
        let (mut unavailable, mut silent_after_first) = (0, 0);
        let mut answered = false;
        let start = Instant::now();
        loop {
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "never listed\n{}",
                d.log_text()
            );
            match c.list().await {
                Ok(list) => {
                    assert_eq!(
                        list.len(),
                        sessions,
                        "a list before every session was restored"
                    );
                    break;
                }
                Err(ClientError::Refused { code, message, .. }) => {
                    assert_eq!(code, ErrorCode::Unavailable, "{message}");
                    assert!(message.contains("restoring"), "{message}");
                    unavailable += 1;
                    answered = true;
                }
                Err(ClientError::NoReply { .. }) if answered => silent_after_first += 1,
                Err(_) => {}
            }
        }
        assert!(
            unavailable > 0,
            "the restore was over before the first answer: make it longer"
        );
        assert_eq!(
            silent_after_first, 0,
            "queries went unanswered once the daemon had answered"
        );
    });
}

/// A daemon's `[limits]` with the work and memory estimates lifted, so that only the time
/// budget stops a create.
const UNLIMITED_WORK: &str =
    "[limits]\nmax_work = 18446744073709551615\nmax_memory_bytes = 18446744073709551615\n";

/// `req` is refused `too_large` on `limits.max_preprocess_s` within `within`, and nothing is
/// created.
async fn refused_past_budget(c: &Client, req: CreateSession, within: Duration) {
    let t = Instant::now();
    match c.create(req).await {
        Err(ClientError::Refused { code, field, .. }) => {
            assert_eq!(code, ErrorCode::TooLarge);
            assert_eq!(field.as_deref(), Some("limits.max_preprocess_s"));
        }
        other => panic!("expected too_large, got {other:?}"),
    }
    assert!(t.elapsed() < within, "stopped only after {:?}", t.elapsed());
    assert!(c.list().await.unwrap().is_empty());
}

/// A 6D session whose reference is 50,000 scattered samples to fit with 32 components.
fn many_samples(id: &str) -> CreateSession {
    let mut rng = ergodic_engine::rng::Rng::new(7);
    let samples: Vec<Vec<f64>> = (0..50_000)
        .map(|_| (0..6).map(|_| rng.uniform()).collect())
        .collect();
    let spec = serde_json::json!({
        "domain": {"lower": vec![0.0; 6], "upper": vec![1.0; 6]},
        "basis": {"k": 6},
        "reference": {"kind": "samples", "samples": samples, "components": 32},
        "controller": {"u_max": 0.2, "dt": 0.1, "x0": vec![0.5; 6]}
    });
    CreateSession {
        session: id.into(),
        spec: serde_json::from_value(spec).unwrap(),
        orientation: None,
    }
}

/// The issue's case: every size within the default limits, the product beyond any budget.
fn huge_create(id: &str) -> CreateSession {
    let d = 20;
    let means: Vec<Vec<f64>> = (0..32)
        .map(|c| {
            (0..d)
                .map(|i| ((c * 7 + i * 3) % 10) as f64 / 10.0 + 0.05)
                .collect()
        })
        .collect();
    let cov: Vec<Vec<f64>> = (0..d)
        .map(|i| (0..d).map(|j| if i == j { 0.01 } else { 0.002 }).collect())
        .collect();
    let spec = serde_json::json!({
        "domain": {"lower": vec![0.0; d], "upper": vec![1.0; d]},
        "basis": {"k": 32, "quadrature": 64, "max_rank": 64, "tolerance": 1e-6},
        "reference": {"kind": "gmm", "weights": vec![1.0 / 32.0; 32], "means": means,
                      "covariances": vec![cov; 32]},
        "controller": {"u_max": 0.2, "dt": 0.1, "x0": vec![0.5; d]}
    });
    CreateSession {
        session: id.into(),
        spec: serde_json::from_value(spec).unwrap(),
        orientation: None,
    }
}

/// A delete during an update's preprocessing stops it: the update is answered `unavailable`
/// at once rather than after its cross (minutes), and the id can be created again at once, a
/// session like any other.
#[test]
fn a_delete_stops_the_update_being_prepared() {
    let rt = runtime();
    let dir = scratch("delete-update");
    let d = Daemon::start(&dir, UNLIMITED_WORK);
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        // The huge case's basis with a uniform reference (at once), then its mixture (a cross
        // that would run for minutes).
        let mut uniform = huge_create("s");
        uniform.spec.reference = ergodic_engine::spec::ReferenceSpec::Uniform {};
        c.create(uniform).await.unwrap();
        let update = UpdateReference {
            session: "s".into(),
            reference: huge_create("s").spec.reference,
            keep_history: true,
        };
        let updating = c.update_reference(update);
        let deleting = async {
            tokio::time::sleep(Duration::from_secs(1)).await;
            let t = Instant::now();
            c.delete("s").await.unwrap();
            t
        };
        let (updated, deleted_at) = tokio::join!(updating, deleting);
        let after = deleted_at.elapsed();
        match updated {
            Err(ClientError::Refused { code, message, .. }) => {
                assert_eq!(code, ErrorCode::Unavailable, "{message}");
                assert!(
                    message.contains("stopped before its reference changed"),
                    "{message}"
                );
            }
            other => panic!("expected unavailable, got {other:?}"),
        }
        assert!(
            after < Duration::from_secs(5),
            "answered {after:?} after the delete"
        );
        // The id again, on another spec: its reference is its own, as a twin's is.
        c.create(create("s")).await.unwrap();
        c.create(create("twin")).await.unwrap();
        let (mut xs, mut xt) = (vec![0.5, 1.0], vec![0.5, 1.0]);
        for seq in 0..30 {
            let a = c.step(state("s", seq, &xs)).await.unwrap();
            let b = c.step(state("twin", seq, &xt)).await.unwrap();
            assert_eq!(key(&a), key(&b), "step {seq}");
            (xs, xt) = (a.next, b.next);
        }
        let info = c.info("s").await.unwrap();
        assert_eq!(info.what_ranks, c.info("twin").await.unwrap().what_ranks);
    });
    assert!(!d.log_text().contains("panicked"), "{}", d.log_text());
}

#[test]
fn a_create_is_bounded_in_work_and_time_and_a_shutdown_cancels_it() {
    let rt = runtime();
    // Default limits: refused at once, naming what was too much.
    let dir = scratch("bounded");
    let d = Daemon::start(&dir, "");
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        let t = Instant::now();
        match c.create(huge_create("huge")).await {
            Err(ClientError::Refused { code, message, .. }) => {
                assert_eq!(code, ErrorCode::TooLarge, "{message}");
                assert!(message.contains("limits.max_"), "{message}");
            }
            other => panic!("expected too_large, got {other:?}"),
        }
        assert!(
            t.elapsed() < Duration::from_secs(5),
            "refused only after {:?}",
            t.elapsed()
        );
    });
    drop(d);
    // With the work limits lifted, the time budget stops it; nothing is created.
    let dir = scratch("budget");
    let d = Daemon::start(&dir, &format!("{UNLIMITED_WORK}max_preprocess_s = 1.0\n"));
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        refused_past_budget(&c, huge_create("slow"), Duration::from_secs(15)).await;
        // A samples fit counts against the budget too: 50,000 samples and 32 components take
        // about 19 s to fit (a release build here), unstopped and on the runtime's thread
        // before they were.
        refused_past_budget(&c, many_samples("fit"), Duration::from_secs(6)).await;
    });
    drop(d);
    // SIGTERM during a create that would run for ever: the daemon cancels it after half its
    // shutdown timeout (the create is cancelled 2 s into its cross, as before the budget was
    // split), answers it `unavailable`, and the other half is the final snapshots': the
    // session beside it is snapshotted (they all failed "in time" when the create took the
    // whole budget).
    let dir = scratch("termcreate");
    let mut d = Daemon::start(&dir, &format!("shutdown_timeout_s = 2.0\n{UNLIMITED_WORK}"));
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        c.create(create("beside")).await.unwrap();
        let creating = c.create(huge_create("forever"));
        let stopping = async {
            // Early in the cross, before its supercores (and their uninterruptible SVDs) grow.
            tokio::time::sleep(Duration::from_secs(1)).await;
            d.signal("TERM");
            let t = Instant::now();
            let status = tokio::task::block_in_place(|| d.wait_exit(Duration::from_secs(20)));
            (status, t.elapsed())
        };
        let (created, (status, took)) = tokio::join!(creating, stopping);
        assert!(
            status.is_some(),
            "still running 20 s after SIGTERM\n{}",
            d.log_text()
        );
        assert!(took < Duration::from_secs(8), "exited only after {took:?}");
        match created {
            Err(ClientError::Refused { code, .. }) => assert_eq!(code, ErrorCode::Unavailable),
            other => panic!("expected unavailable, got {other:?}"),
        }
    });
    let log = d.log_text();
    assert!(
        log.contains("snapshot written, stopped") && !log.contains("did not finish in time"),
        "{log}"
    );
    // Nothing half-made is left: the next start has only the session beside it.
    d.restart_with(&[]);
    rt.block_on(async {
        let c = d.client(Encoding::Json).await;
        let ids: Vec<String> = c
            .list()
            .await
            .unwrap()
            .into_iter()
            .map(|s| s.session)
            .collect();
        assert_eq!(ids, ["beside"]);
    });
}
