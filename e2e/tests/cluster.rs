//! Several ergodicd on one Zenoh network, one prefix: one service. Each session has one owner,
//! which alone answers for it; a create goes to the daemon with the fewest sessions (ties by
//! name) or to a named one, and of two racing creates of one id exactly one wins; `list` and
//! `stats` gather every daemon's answer; a second daemon under a taken node name refuses to
//! start.

use std::time::{Duration, Instant};

use crate::common::{Daemon, bin, create, free_port, runtime, scratch, state};
use ergodic_client::{Client, ClientError, peer_config};
use ergodic_protocol::{Encoding, Envelope, ErrorCode, Message, SessionRef, decode, encode};

/// Two daemons `cell-a` and `cell-b` under one prefix, b connected to a.
fn pair(name: &str) -> (Daemon, Daemon, String) {
    crate::common::pair(name, "cluster", "")
}

/// Two daemons both named `node`, started at once, b connected to a.
fn pair_named(name: &str, node: &str) -> (Daemon, Daemon, String) {
    let (pa, pb) = (free_port(), free_port());
    let prefix = format!("cluster{pa}");
    let top = format!("node = \"{node}\"");
    let a = Daemon::start_in(&scratch(&format!("{name}-a")), &prefix, pa, &top, "", "");
    let b = Daemon::start_in(
        &scratch(&format!("{name}-b")),
        &prefix,
        pb,
        &top,
        &format!("connect = [\"tcp/127.0.0.1:{pa}\"]"),
        "",
    );
    (a, b, prefix)
}

/// A client connected to `endpoint` only, once `nodes` daemons have their names up and a
/// moment has passed for the daemons to see each other's.
async fn client_of(endpoint: &str, prefix: &str, nodes: usize) -> Client {
    let c = Client::open(peer_config(&[endpoint.to_string()]).unwrap(), prefix)
        .await
        .unwrap()
        .with_encoding(Encoding::Json)
        .with_timeout(Duration::from_secs(20));
    c.wait_for_daemon(Duration::from_secs(30)).await.unwrap();
    let t = Instant::now();
    loop {
        let replies = c
            .zenoh()
            .liveliness()
            .get(format!("{prefix}/nodes/*/*"))
            .timeout(Duration::from_millis(500))
            .await
            .unwrap();
        let mut up = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            up.extend(r.result().ok().map(|s| s.key_expr().to_string()));
        }
        if up.len() == nodes {
            break;
        }
        // The tokens seen name the daemon whose token is missing, should this ever fail.
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "{} of {nodes} nodes up: {up:?}",
            up.len()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    c
}

/// A client whose admin requests go to `node` only.
async fn on_node(endpoint: &str, prefix: &str, node: &str) -> Client {
    Client::open(peer_config(&[endpoint.to_string()]).unwrap(), prefix)
        .await
        .unwrap()
        .with_timeout(Duration::from_secs(20))
        .with_node(node)
        .unwrap()
}

/// How many replies every daemon together gives `message` on `key` (no consolidation).
async fn replies(c: &Client, key: &str, message: Message) -> Vec<Message> {
    let bytes = encode(&Envelope::new(message), Encoding::Json).unwrap();
    let got = c
        .zenoh()
        .get(key)
        .payload(bytes)
        .encoding(ergodic_client::mime(Encoding::Json))
        .target(zenoh::query::QueryTarget::All)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_secs(5))
        .await
        .unwrap();
    let mut out = Vec::new();
    while let Ok(r) = got.recv_async().await {
        let sample = r.result().unwrap();
        out.push(
            decode(&sample.payload().to_bytes(), Encoding::Json)
                .unwrap()
                .message,
        );
    }
    out
}

fn refused(r: Result<impl std::fmt::Debug, ClientError>) -> (ErrorCode, String) {
    match r {
        Err(ClientError::Refused { code, message, .. }) => (code, message),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[test]
fn several_daemons_on_one_network_serve_each_session_once() {
    let rt = runtime();
    let (a, b, prefix) = pair("one-service");
    rt.block_on(async {
        let c = client_of(&a.endpoint, &prefix, 2).await;
        // Unaddressed creates: the fewest sessions first, ties by name.
        c.create(create("arm1")).await.unwrap();
        c.create(create("arm2")).await.unwrap();
        let on_b = on_node(&a.endpoint, &prefix, "cell-b").await;
        on_b.create(create("arm3")).await.unwrap();
        let owners: Vec<(String, String)> = c
            .list()
            .await
            .unwrap()
            .into_iter()
            .map(|s| (s.session, s.node))
            .collect();
        assert_eq!(
            owners,
            vec![
                ("arm1".into(), "cell-a".into()),
                ("arm2".into(), "cell-b".into()),
                ("arm3".into(), "cell-b".into()),
            ],
            "{}\n{}",
            a.log_text(),
            b.log_text()
        );
        // The addressed list is that daemon's alone.
        assert_eq!(on_b.list().await.unwrap().len(), 2);

        // A request about a session reaches its owner through either endpoint, once; so do
        // steps, and a published state gets one command and no refusal from the other daemon.
        for (session, seqs) in [("arm2", 0..5u64), ("arm1", 0..3u64)] {
            for seq in seqs {
                c.step(state(session, seq, &[0.5, 1.0])).await.unwrap();
            }
        }
        assert_eq!(c.info("arm2").await.unwrap().steps, 5);
        let info = replies(
            &c,
            &format!("{prefix}/admin/info"),
            Message::Info(SessionRef {
                session: "arm2".into(),
            }),
        )
        .await;
        assert!(
            matches!(info.as_slice(), [Message::SessionInfo(i)] if i.steps == 5),
            "{info:?}"
        );
        let commands = c.subscribe_commands("arm2").await.unwrap();
        for seq in 10..14 {
            c.publish_state(state("arm2", seq, &[0.4, 1.0])).unwrap();
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let mut got = Vec::new();
        while let Ok(Some(s)) = commands.try_recv() {
            got.push(ergodic_client::decode_sample(&s).unwrap());
        }
        assert_eq!(got.len(), 4, "{got:?}");
        assert!(got.iter().all(|m| matches!(m, Message::Command(_))), "{got:?}");

        // A session nobody owns: one unknown_session, from one daemon.
        let unknown = replies(
            &c,
            &format!("{prefix}/admin/info"),
            Message::Info(SessionRef {
                session: "nosuch".into(),
            }),
        )
        .await;
        assert!(
            matches!(unknown.as_slice(), [Message::Error(e)] if e.code == ErrorCode::UnknownSession),
            "{unknown:?}"
        );
        // An id that exists on the other daemon is refused, addressed or not.
        let (code, message) = refused(c.create(create("arm2")).await);
        assert_eq!(code, ErrorCode::SessionExists);
        let on_a = on_node(&a.endpoint, &prefix, "cell-a").await;
        let (code, message_a) = refused(on_a.create(create("arm2")).await);
        assert_eq!(code, ErrorCode::SessionExists);
        assert!(message_a.contains("cell-b"), "{message_a} / {message}");
        // Addressed to a daemon that does not own it: unknown there.
        assert_eq!(
            refused(on_a.info("arm2").await).0,
            ErrorCode::UnknownSession
        );

        // Two creates of one id at once on the two daemons: exactly one wins.
        let (ra, rb) = tokio::join!(on_a.create(create("race")), on_b.create(create("race")));
        assert_eq!(
            [ra.is_ok(), rb.is_ok()].iter().filter(|ok| **ok).count(),
            1,
            "{ra:?} {rb:?}"
        );
        let loser = if ra.is_ok() { rb } else { ra };
        assert_eq!(refused(loser).0, ErrorCode::SessionExists);
        let races = c
            .list()
            .await
            .unwrap()
            .into_iter()
            .filter(|s| s.session == "race")
            .count();
        assert_eq!(races, 1);

        // Counters: one per daemon; the single-daemon call says there are two.
        let stats = c.stats_all().await.unwrap();
        let nodes: Vec<&str> = stats.iter().map(|s| s.node.as_str()).collect();
        assert_eq!(nodes, vec!["cell-a", "cell-b"]);
        let e = c.stats().await.unwrap_err().to_string();
        assert!(e.contains("cell-a") && e.contains("cell-b"), "{e}");
        assert_eq!(on_b.stats().await.unwrap().node, "cell-b");

        // The command line shows each session's node.
        let out = std::process::Command::new(bin("ergodic"))
            .args(["session", "list", "--connect", &a.endpoint, "--prefix", &prefix])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
        assert!(
            text.lines().any(|l| l.starts_with("arm3") && l.ends_with("cell-b")),
            "{text}"
        );

        // Unaddressed delete reaches the owner; its token goes with it.
        c.delete("arm2").await.unwrap();
        assert_eq!(refused(c.info("arm2").await).0, ErrorCode::UnknownSession);
        tokio::time::sleep(Duration::from_millis(300)).await;
        on_a.create(create("arm2")).await.unwrap();
        // The ids the new keys use are refused.
        assert_eq!(
            refused(c.create(create("sessions")).await).0,
            ErrorCode::InvalidSpec
        );
    });
    drop(b);
    drop(a);
}

#[test]
fn a_second_daemon_under_a_taken_node_name_refuses_to_start() {
    let (pa, pb) = (free_port(), free_port());
    let prefix = format!("cluster{pa}");
    let a = Daemon::start_in(&scratch("taken-a"), &prefix, pa, "node = \"same\"", "", "");
    let rt = runtime();
    rt.block_on(async {
        let _ = client_of(&a.endpoint, &prefix, 1).await;
    });
    let mut b = Daemon::start_in(
        &scratch("taken-b"),
        &prefix,
        pb,
        "node = \"same\"",
        &format!("connect = [\"tcp/127.0.0.1:{pa}\"]"),
        "",
    );
    let status = b.wait_exit(Duration::from_secs(30));
    assert!(
        status.is_some_and(|s| !s.success()),
        "{status:?}\n{}",
        b.log_text()
    );
    let log = b.log_text();
    assert!(log.contains("node name \"same\" is taken"), "{log}");
    drop(a);
}

#[test]
fn of_two_daemons_starting_at_once_under_one_name_exactly_one_stays() {
    let (mut a, mut b, prefix) = pair_named("twins", "twin");
    // The one with the larger Zenoh id gives way, after waiting out the name in case the
    // other is its own previous run (15 s).
    let t = std::time::Instant::now();
    let gone = loop {
        match (a.child.try_wait().unwrap(), b.child.try_wait().unwrap()) {
            (Some(s), None) => break (s, &a, &b),
            (None, Some(s)) => break (s, &b, &a),
            (None, None) => {}
            both => panic!("both exited: {both:?}\n{}\n{}", a.log_text(), b.log_text()),
        }
        assert!(
            t.elapsed() < Duration::from_secs(40),
            "both still run:\n{}\n{}",
            a.log_text(),
            b.log_text()
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let (status, loser, winner) = gone;
    assert!(!status.success());
    assert!(
        loser.log_text().contains("node name \"twin\" is taken"),
        "{}",
        loser.log_text()
    );
    // The other serves under the name, alone.
    let rt = runtime();
    rt.block_on(async {
        let c = client_of(&winner.endpoint, &prefix, 1).await;
        assert_eq!(c.nodes().await.unwrap(), vec!["twin".to_string()]);
    });
    std::thread::sleep(Duration::from_millis(500));
    assert!(a.child.try_wait().unwrap().is_none() || b.child.try_wait().unwrap().is_none());
    a.kill9();
    b.kill9();
}

const RESTORED: usize = 250;

/// Daemon b with [`RESTORED`] sessions, started alone (creates need no claim window then) so
/// that its restore lasts long enough to be asked during it, then a, which b connects to;
/// then b killed and restarted. Returns once b's name is back (its sessions' tokens are
/// declared before it): b is restoring. With them, a client of a.
fn restoring_pair(name: &str, rt: &tokio::runtime::Runtime) -> (Daemon, Daemon, String, Client) {
    let (pa, pb) = (free_port(), free_port());
    let prefix = format!("cluster{pa}");
    let mut b = Daemon::start_in(
        &scratch(&format!("{name}-b")),
        &prefix,
        pb,
        "node = \"cell-b\"\n[limits]\nmax_sessions = 300",
        &format!("connect = [\"tcp/127.0.0.1:{pa}\"]"),
        "",
    );
    rt.block_on(async {
        let c = b.client(Encoding::Bincode).await;
        for i in 0..RESTORED {
            c.create(create(&format!("s{i}"))).await.unwrap();
        }
    });
    let a = Daemon::start_in(
        &scratch(&format!("{name}-a")),
        &prefix,
        pa,
        "node = \"cell-a\"",
        "",
        "",
    );
    let c = rt.block_on(async {
        let c = client_of(&a.endpoint, &prefix, 2).await;
        b.kill9();
        b.restart_with(&[]);
        let t = Instant::now();
        for back in [false, true] {
            while c.nodes().await.unwrap().contains(&"cell-b".to_string()) != back {
                assert!(t.elapsed() < Duration::from_secs(30), "{}", b.log_text());
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        }
        c
    });
    (a, b, prefix, c)
}

#[test]
fn a_daemon_restoring_its_sessions_answers_for_them_and_the_others_stay_silent() {
    let rt = runtime();
    let (a, b, _, c) = restoring_pair("restoring", &rt);
    rt.block_on(async {
        // From the moment b's name is back (and its claim window over), every request about
        // its sessions is b's to answer: `unavailable` while it restores, then the session.
        // b was killed and restarted at once, so a may see b's old tokens go after its new
        // ones came.
        tokio::time::sleep(Duration::from_millis(500)).await;
        let c = c.with_timeout(Duration::from_millis(500));
        let t = Instant::now();
        let (mut unavailable, mut unknown) = (0, 0);
        for i in (0..RESTORED).rev() {
            loop {
                match c.info(&format!("s{i}")).await {
                    Ok(_) => break,
                    Err(ClientError::Refused {
                        code: ErrorCode::Unavailable,
                        ..
                    }) => unavailable += 1,
                    Err(ClientError::Refused {
                        code: ErrorCode::UnknownSession,
                        ..
                    }) => unknown += 1,
                    Err(e) => panic!("s{i}: {e}"),
                }
                assert!(t.elapsed() < Duration::from_secs(60), "{}", b.log_text());
            }
        }
        assert_eq!(
            unknown, 0,
            "another daemon answered for a restoring one's sessions"
        );
        assert!(
            unavailable > 0,
            "the restore was over before the first answer: make it longer"
        );
    });
    drop(a);
}

#[test]
fn a_client_naming_a_restoring_daemon_waits_for_it_though_another_is_up() {
    let rt = runtime();
    let (a, b, prefix, _) = restoring_pair("wait-node", &rt);
    rt.block_on(async {
        // a's liveliness token is up all along; b's request keys answer `unavailable` until
        // its sessions are back.
        let on_b = on_node(&a.endpoint, &prefix, "cell-b").await;
        let early = on_b.with_timeout(Duration::from_millis(500));
        match early.info("s0").await {
            Err(ClientError::Refused {
                code: ErrorCode::Unavailable,
                ..
            }) => {}
            other => panic!("b is restoring, yet: {other:?}"),
        }
        let on_b = early.with_timeout(Duration::from_secs(20));
        on_b.wait_for_daemon(Duration::from_secs(60))
            .await
            .unwrap_or_else(|e| panic!("{e}\n{}", b.log_text()));
        assert_eq!(on_b.list().await.unwrap().len(), RESTORED);
        for i in 0..RESTORED {
            on_b.info(&format!("s{i}")).await.unwrap();
        }
    });
    drop(a);
}

#[test]
fn a_session_whose_daemon_is_down_is_unavailable_and_not_made_again_until_it_is_back() {
    let rt = runtime();
    let (a, mut b, prefix) = pair("owner-down");
    rt.block_on(async {
        let c = client_of(&a.endpoint, &prefix, 2).await;
        let on_b = on_node(&a.endpoint, &prefix, "cell-b").await;
        on_b.create(create("arm")).await.unwrap();
        on_b.create(create("gone")).await.unwrap();
        on_b.delete("gone").await.unwrap();
        // A session whose token goes a second or more before its daemon's was deleted; one
        // that goes with its daemon stays that daemon's.
        tokio::time::sleep(Duration::from_millis(1500)).await;
        b.kill9();
        let t = Instant::now();
        while c.nodes().await.unwrap().contains(&"cell-b".to_string()) {
            assert!(t.elapsed() < Duration::from_secs(30));
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        // b's session: a says it is b's and b is down, for every kind of request.
        let (code, message) = refused(c.info("arm").await);
        assert_eq!(code, ErrorCode::Unavailable, "{message}");
        assert!(message.contains("\"cell-b\""), "{message}");
        let (code, _) = refused(c.step(state("arm", 0, &[0.5, 0.5])).await);
        assert_eq!(code, ErrorCode::Unavailable);
        let (code, message) = refused(c.create(create("arm")).await);
        assert_eq!(code, ErrorCode::SessionExists, "{message}");
        // A session b deleted while up is nobody's.
        let (code, _) = refused(c.info("gone").await);
        assert_eq!(code, ErrorCode::UnknownSession);
        // b is back, and so is its session.
        b.restart_with(&[]);
        loop {
            match c.info("arm").await {
                Ok(info) => {
                    assert_eq!(info.session, "arm");
                    break;
                }
                Err(e) => {
                    let (code, _) = refused(Err::<(), _>(e));
                    assert_eq!(code, ErrorCode::Unavailable);
                }
            }
            assert!(t.elapsed() < Duration::from_secs(60), "{}", b.log_text());
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
}
