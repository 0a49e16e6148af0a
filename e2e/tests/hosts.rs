//! ergodicd across hosts, for real: Linux network namespaces as hosts, `ergodic router` on one,
//! daemons and robots on the others as its clients, over QUIC with mutual TLS authentication
//! (certificates from `config/make-test-certs.sh`). Then faults between hosts, each with its
//! measured recovery: a robot's link down, the router restarted, a daemon host's link cut, a
//! daemon killed and restarted; no command is lost or applied twice. And a standby taking
//! over from a daemon whose host died, its commands bit for bit the uninterrupted ones.

mod net;

use std::path::{Path, PathBuf};
use std::time::Duration;

use net::{Lab, Proc, run};

/// The round trip's maximum and the periods without a command, from `ergodic drive --rate`'s
/// summary line.
fn outage(summary: &str) -> (Duration, u64) {
    let num = |after: &str, until: &str| -> u64 {
        let i = summary
            .find(after)
            .unwrap_or_else(|| panic!("no {after:?} in {summary}"));
        let rest = &summary[i + after.len()..];
        rest[..rest.find(until).unwrap()].trim().parse().unwrap()
    };
    (
        Duration::from_micros(num("max ", " us")),
        num(" late, ", " periods"),
    )
}

/// The commands a drive wrote (`--commands`), less what differs between two runs of the same
/// states: the session's name, the state's stamp, the compute time.
fn commands(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            let o = v.as_object_mut().unwrap();
            for k in ["session", "stamp_ns", "compute_us"] {
                o.remove(k);
            }
            v
        })
        .collect()
}

/// `ergodic drive` on host r1: `steps` states of session `id` from seq `first` (paced at
/// 100 Hz with `rate`), each command written to a file; the process and the file.
fn drive(lab: &Lab, id: &str, (first, steps): (u64, u64), rate: bool) -> (Proc, PathBuf) {
    let out = lab.dir.join(format!("{id}-{first}.jsonl"));
    let mut c = lab.ergodic("r1", &["drive", "--session", id, "--timeout", "30"]);
    c.args([
        "--steps",
        &steps.to_string(),
        "--first-seq",
        &first.to_string(),
    ])
    .arg("--commands")
    .arg(&out);
    if rate {
        c.args(["--rate", "100"]);
    }
    (
        Proc::spawn(c, &lab.dir.join(format!("drive-{id}-{first}.log"))),
        out,
    )
}

/// The commands in `out` are `reference`'s bit for bit, `steps` of them, seqs `first..` in
/// order: none lost or applied twice.
fn same_commands(out: &Path, reference: &Path, (first, steps): (u64, u64), what: &str) {
    let (got, want) = (commands(out), commands(reference));
    assert_eq!(got.len() as u64, steps, "{what}");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g["seq"], first + i as u64, "{what}: step {i}");
        assert_eq!(g, w, "{what}: step {i}");
    }
}

#[test]
fn a_router_two_daemon_hosts_and_two_robot_hosts_over_mutual_tls() {
    let test = "a_router_two_daemon_hosts_and_two_robot_hosts_over_mutual_tls";
    let Some(lab) = Lab::or_skip(test, "tls", &["da", "db", "r1", "r2"]) else {
        return;
    };
    let _router = lab.router();
    let daemons = [lab.daemon("da"), lab.daemon("db")];
    // Each robot host has a session on each daemon host.
    let sessions = [
        ("r1", "a1", "da"),
        ("r1", "b1", "db"),
        ("r2", "a2", "da"),
        ("r2", "b2", "db"),
    ];
    for (robot, id, node) in sessions {
        run(&mut lab.ergodic(
            robot,
            &[
                "session",
                "create",
                id,
                "examples/gmm-2d.toml",
                "--node",
                node,
            ],
        ));
    }
    let steps = 300;
    let drives: Vec<Proc> = sessions
        .iter()
        .map(|(robot, id, _)| {
            let mut c = lab.ergodic(robot, &["drive", "--session", id, "--rate", "100"]);
            c.args(["--steps", &steps.to_string()]);
            Proc::spawn(c, &lab.dir.join(format!("drive-{id}.log")))
        })
        .collect();
    for (d, (_, id, _)) in drives.into_iter().zip(sessions) {
        let (status, log) = d.finish(Duration::from_secs(60));
        assert!(status.success(), "drive {id}:\n{log}");
        assert!(log.contains(&format!("{steps} steps in")), "{log}");
    }
    // Listed from either robot host: each session on its daemon, every step applied once.
    let list = run(&mut lab.ergodic("r2", &["session", "list"]));
    for (_, id, node) in sessions {
        let row = list
            .lines()
            .find(|l| l.split_whitespace().next() == Some(id))
            .unwrap_or_else(|| panic!("{id} not listed:\n{list}"));
        let cols: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(cols[2], steps.to_string(), "{row}");
        assert_eq!(cols[3], node, "{row}");
    }
    for d in &daemons {
        assert!(d.log_text().contains("listen=[]"), "{}", d.log_text());
    }

    // A host whose certificate is not from the lab's CA is refused by the router, though it
    // trusts the router: the daemons stay out of its reach.
    let rogue = lab.dir.join("rogue");
    run(
        std::process::Command::new(crate::common::workspace().join("config/make-test-certs.sh"))
            .arg(&rogue)
            .arg(net::ROUTER_IP)
            .arg("r2"),
    );
    std::fs::copy(lab.certs("r2").join("ca.pem"), rogue.join("r2/ca.pem")).unwrap();
    let out = lab
        .ergodic_as(
            "r2",
            &rogue.join("r2/zenoh.json5"),
            &["session", "list", "--timeout", "3"],
        )
        .output()
        .unwrap();
    assert!(!out.status.success(), "a rogue certificate was let in");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("Unable to connect"), "{err}");
}

#[test]
fn faults_between_hosts_lose_no_command_and_apply_none_twice() {
    let test = "faults_between_hosts_lose_no_command_and_apply_none_twice";
    let Some(lab) = Lab::or_skip(test, "faults", &["da", "r1"]) else {
        return;
    };
    let mut router = lab.router();
    let mut daemon = lab.daemon("da");
    for id in ["arm", "ref"] {
        run(&mut lab.ergodic("r1", &["session", "create", id, "examples/gmm-2d.toml"]));
    }
    let steps = 500u64;
    let faults = [
        "a robot's link down for 2 s",
        "the router restarted",
        "the daemon host's link cut for 2 s",
        "the daemon killed (-9) and restarted",
    ];
    println!("| fault | longest round trip | periods without a command (100 Hz) |");
    println!("|---|---|---|");
    for (k, fault) in faults.iter().enumerate() {
        let first = 1000 * k as u64;
        let (p, out) = drive(&lab, "arm", (first, steps), true);
        std::thread::sleep(Duration::from_millis(1500));
        match k {
            0 => {
                lab.link("r1", false);
                std::thread::sleep(Duration::from_secs(2));
                lab.link("r1", true);
            }
            1 => {
                router.kill9();
                router = lab.router();
            }
            2 => {
                lab.link("da", false);
                std::thread::sleep(Duration::from_secs(2));
                lab.link("da", true);
            }
            _ => {
                daemon.kill9();
                daemon = lab.daemon("da");
            }
        }
        let (status, log) = p.finish(Duration::from_secs(90));
        assert!(status.success(), "{fault}: the drive failed:\n{log}");
        let (longest, missed) = outage(&log);
        println!("| {fault} | {:.2} s | {missed} |", longest.as_secs_f64());
        // Recovered within a Zenoh lease (10 s) of the fault's end.
        assert!(longest < Duration::from_secs(12), "{fault}: {log}");
        assert!(
            missed > 0,
            "{fault}: no step was late, so the fault did nothing: {log}"
        );

        // The same states, uninterrupted, on a session created alike: the same commands bit
        // for bit, every seq once and in order, so none was lost or applied twice.
        let (p, reference) = drive(&lab, "ref", (first, steps), false);
        let (status, log) = p.finish(Duration::from_secs(60));
        assert!(status.success(), "{log}");
        same_commands(&out, &reference, (first, steps), fault);
    }
    // Every state applied once: as many steps as the reference's.
    let info = |id: &str| -> serde_json::Value {
        serde_json::from_str(&run(&mut lab.ergodic("r1", &["session", "info", id]))).unwrap()
    };
    assert_eq!(info("arm")["steps"], info("ref")["steps"]);
    assert_eq!(info("arm")["steps"], 4 * steps);
    drop(daemon);
}

/// A number after `key=` in a log line that contains `line`.
fn logged_ms(log: &str, line: &str, key: &str) -> u64 {
    let l = log
        .lines()
        .find(|l| l.contains(line))
        .unwrap_or_else(|| panic!("no {line:?} in the log:\n{log}"));
    let rest = &l[l.find(key).unwrap_or_else(|| panic!("no {key} in {l}")) + key.len()..];
    rest.split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// The router, daemon `da` and its standby `db` in `mode` (grace 1 s), once `db` follows.
fn owner_and_standby(lab: &Lab, mode: &str) -> (Proc, Proc, Proc) {
    let router = lab.router();
    let owner = lab.daemon("da");
    let standby = lab.daemon_with(
        "db",
        &format!("[standby]\nfollow = \"da\"\nmode = \"{mode}\"\ngrace_s = 1.0\n"),
    );
    standby.wait_for_log("following", Duration::from_secs(30));
    (router, owner, standby)
}

#[test]
fn a_sync_standby_takes_over_when_its_owners_host_dies_and_the_commands_go_on_bit_for_bit() {
    let test =
        "a_sync_standby_takes_over_when_its_owners_host_dies_and_the_commands_go_on_bit_for_bit";
    let Some(lab) = Lab::or_skip(test, "standby", &["da", "db", "r1"]) else {
        return;
    };
    let (_router, _owner, standby) = owner_and_standby(&lab, "sync");
    for (id, node) in [("arm", "da"), ("ref", "db")] {
        run(&mut lab.ergodic(
            "r1",
            &[
                "session",
                "create",
                id,
                "examples/gmm-2d.toml",
                "--node",
                node,
            ],
        ));
    }
    let steps = 600u64;
    let (p, out) = drive(&lab, "arm", (0, steps), true);
    std::thread::sleep(Duration::from_millis(2000));
    lab.kill_host("da");
    let (status, log) = p.finish(Duration::from_secs(90));
    assert!(
        status.success(),
        "the drive failed (the standby's log, then the drive's, last since a long message \
         keeps its end):\n{}\n--- drive ---\n{log}",
        standby.log_text()
    );
    let (longest, missed) = outage(&log);
    let sb = standby.log_text();
    let gone = logged_ms(&sb, "took over the sessions", "owner_gone_ms=");
    let restore = logged_ms(&sb, "took over the sessions", "restore_ms=");
    println!(
        "owner's host killed: longest round trip {:.2} s, {missed} periods without a command \
         (100 Hz); the standby took over {gone} ms after the owner's name went and restored \
         in {restore} ms",
        longest.as_secs_f64()
    );
    // Within the grace (1 s) + 1 s of the owner's name going.
    assert!(gone + restore < 2000, "{sb}");
    assert!(
        missed > 0,
        "no step was late, so the owner's death did nothing: {log}"
    );
    // The same states on a session created alike, uninterrupted: the same commands bit for
    // bit, every seq once and in order.
    let (p, reference) = drive(&lab, "ref", (0, steps), false);
    let (status, log) = p.finish(Duration::from_secs(60));
    assert!(status.success(), "{log}");
    same_commands(&out, &reference, (0, steps), "after the takeover");
    let info: serde_json::Value =
        serde_json::from_str(&run(&mut lab.ergodic("r1", &["session", "info", "arm"]))).unwrap();
    assert_eq!(info["steps"], steps);
    let list = run(&mut lab.ergodic("r1", &["session", "list"]));
    let row = list.lines().find(|l| l.starts_with("arm")).unwrap();
    assert!(row.split_whitespace().any(|c| c == "db"), "{row}");
}

#[test]
fn an_async_standby_cut_off_before_its_owner_dies_counts_the_states_its_copy_missed() {
    let test = "an_async_standby_cut_off_before_its_owner_dies_counts_the_states_its_copy_missed";
    let Some(lab) = Lab::or_skip(test, "lost", &["da", "db", "r1"]) else {
        return;
    };
    let (_router, _owner, standby) = owner_and_standby(&lab, "async");
    run(&mut lab.ergodic(
        "r1",
        &[
            "session",
            "create",
            "arm",
            "examples/gmm-2d.toml",
            "--node",
            "da",
        ],
    ));
    let steps = 900u64;
    let (p, _) = drive(&lab, "arm", (0, steps), true);
    // The standby is cut off for 4 s (longer than the 3 s lease: the router drops it), and
    // the owner's host dies 3 s into that; the robot's steps meanwhile reach no copy.
    std::thread::sleep(Duration::from_millis(2000));
    lab.link("db", false);
    std::thread::sleep(Duration::from_millis(3000));
    lab.kill_host("da");
    std::thread::sleep(Duration::from_millis(1000));
    lab.link("db", true);
    let (status, log) = p.finish(Duration::from_secs(90));
    assert!(
        status.success(),
        "the drive failed (the standby's log, then the drive's, last since a long message \
         keeps its end):\n{}\n--- drive ---\n{log}",
        standby.log_text()
    );
    let stats: serde_json::Value = serde_json::from_str(&run(
        &mut lab.ergodic("r1", &["session", "stats", "--node", "db"])
    ))
    .unwrap();
    let lost = stats["standby"]["states_lost"].as_u64().unwrap();
    let info: serde_json::Value =
        serde_json::from_str(&run(&mut lab.ergodic("r1", &["session", "info", "arm"]))).unwrap();
    let applied = info["steps"].as_u64().unwrap();
    println!(
        "async standby cut off 3 s before its owner's host died (100 Hz): {lost} states lost, \
         {applied} of {steps} in the session"
    );
    assert_eq!(stats["standby"]["taken_over"], 1, "{}", standby.log_text());
    assert_eq!(
        applied + lost,
        steps,
        "each state applied once, but the ones counted lost"
    );
    // About the 3 s the owner stepped with no copy reaching the standby.
    assert!(lost > 100, "{lost}: the cut should have cost states");
}
