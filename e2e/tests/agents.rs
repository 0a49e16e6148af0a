//! A team end to end: eight `ergodic drive` processes, agents 0-7, step one session of a
//! real ergodicd by publish/subscribe at the same time. The daemon applies their states in
//! the order they arrive, one W(t) for all, and records each with its command; the test
//! checks that every command each process received is the recording's for its agent and
//! seq, bit for bit (a state whose command was lost is published again, and the daemon
//! answers the retry without applying it), and that `ergodic replay --verify`, which
//! re-runs the session model on the recorded states in the recorded order, reproduces
//! every recorded command.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::path::Path;
use std::process::{Command, Stdio};

use ergodic_protocol::recording::RecordLine;

use crate::common::{Daemon, bin, key, ok, scratch};

const AGENTS: u32 = 8;
const STEPS: u64 = 1000;

/// Agent `i`'s start on the 2 m x 1 m table of examples/gmm-2d.toml: eight distinct points.
fn start(i: u32) -> String {
    format!("{},{}", 0.1 + 0.25 * i as f64, 0.2 + 0.08 * i as f64)
}

#[test]
fn eight_agents_in_eight_processes_share_one_session_bit_for_bit() {
    let dir = scratch("team-pubsub");
    let mut d = Daemon::start(&dir, "record = true\n");
    let connect = ["--connect", &d.endpoint, "--prefix", &d.prefix];
    let spec = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/gmm-2d.toml");
    ok(Command::new(bin("ergodic"))
        .args(["session", "create", "team", spec.to_str().unwrap()])
        .args(connect)
        .output()
        .unwrap());

    let file = |i: u32, ext: &str| dir.join(format!("agent-{i}.{ext}"));
    let children: Vec<_> = (0..AGENTS)
        .map(|i| {
            Command::new(bin("ergodic"))
                .args(["drive", "--session", "team", "--mode", "pubsub"])
                .args(["--agent", &i.to_string(), "--steps", &STEPS.to_string()])
                .args(["--start", &start(i)])
                // Pub/sub drops under congestion (8 processes and the daemon on 2 cores):
                // a state whose command is lost is published again, a retry the daemon
                // answers with the logged command.
                .args(["--retry-after", "0.5"])
                .arg("--out")
                .arg(file(i, "csv"))
                .arg("--commands")
                .arg(file(i, "jsonl"))
                .args(connect)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let mut again = 0;
    for c in children {
        let text = ok(c.wait_with_output().unwrap());
        assert!(text.contains(&format!("{STEPS} steps")), "{text}");
        let n = text
            .split("; ")
            .find_map(|p| p.strip_suffix(" states published again\n"));
        again += n.and_then(|n| n.parse::<u64>().ok()).expect(&text);
    }
    eprintln!("{again} states published again after a lost command");
    // SIGTERM: the daemon closes the recording before it exits.
    d.term();

    let recs: Vec<_> = std::fs::read_dir(d.state_dir().join("recordings"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(recs.len(), 1, "{recs:?}");
    let body = std::fs::read_to_string(&recs[0]).unwrap();
    let mut recorded = HashMap::new();
    let mut order = Vec::new();
    for line in body.lines() {
        if let RecordLine::Step(s) = serde_json::from_str(line).unwrap() {
            assert_eq!(
                (s.command.agent, s.command.seq),
                (s.state.agent, s.state.seq)
            );
            order.push(s.state.agent);
            let again = recorded.insert((s.state.agent, s.state.seq), s.command);
            assert!(
                again.is_none(),
                "agent {} seq {} twice",
                s.state.agent,
                s.state.seq
            );
        }
    }
    assert_eq!(order.len() as u64, AGENTS as u64 * STEPS);
    // At the same time: every agent's first state came before every agent's last one, and
    // the daemon took turns between them all along.
    let first = |a: u32| order.iter().position(|&x| x == a).unwrap();
    let last = |a: u32| order.iter().rposition(|&x| x == a).unwrap();
    let latest_first = (0..AGENTS).map(first).max().unwrap();
    let earliest_last = (0..AGENTS).map(last).min().unwrap();
    assert!(
        latest_first < earliest_last,
        "the agents did not overlap: an agent started at record {latest_first}, another had \
         finished at {earliest_last}"
    );
    let switches = order.windows(2).filter(|w| w[0] != w[1]).count();
    assert!(
        switches as u64 > STEPS,
        "{switches} changes of agent in the recording"
    );

    // Every command each process received is the recorded one, bit for bit: as JSON
    // (--commands: velocity, next, pose, metric) and as its CSV (--out: next, metric).
    for i in 0..AGENTS {
        let got = std::fs::read_to_string(file(i, "jsonl")).unwrap();
        let got: Vec<ergodic_protocol::Command> = got
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(got.len() as u64, STEPS);
        for (k, c) in got.iter().enumerate() {
            assert_eq!((c.agent, c.seq, c.session.as_str()), (i, k as u64, "team"));
            let r = &recorded[&(i, c.seq)];
            assert_eq!(key(c), key(r), "agent {i} seq {}", c.seq);
            assert_eq!(c.pose, r.pose);
        }
        let csv = std::fs::read_to_string(file(i, "csv")).unwrap();
        let rows: Vec<&str> = csv.lines().skip(1).collect();
        assert_eq!(rows.len() as u64, STEPS);
        for row in rows {
            let v: Vec<&str> = row.split(',').collect();
            let seq: u64 = v[0].parse().unwrap();
            let r = &recorded[&(i, seq)];
            let bits = |s: &str| s.parse::<f64>().unwrap().to_bits();
            let next: Vec<u64> = v[3..5].iter().map(|s| bits(s)).collect();
            let want: Vec<u64> = r.next.iter().map(|x| x.to_bits()).collect();
            assert_eq!(next, want, "agent {i} seq {seq}: next");
            assert_eq!(
                bits(v[5]),
                r.metric.to_bits(),
                "agent {i} seq {seq}: metric"
            );
        }
    }

    // The session model, re-run in-process on the recorded states in their order, gives
    // every recorded command.
    let text = ok(Command::new(bin("ergodic"))
        .args(["replay", recs[0].to_str().unwrap(), "--verify"])
        .output()
        .unwrap());
    let n = AGENTS as u64 * STEPS;
    assert!(
        text.contains(&format!("{n} steps and 0 resets replayed")),
        "{text}"
    );
}
