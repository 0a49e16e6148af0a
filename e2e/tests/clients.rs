//! The clients end to end: `ergodic session|drive|replay` and the Python client, against a
//! real ergodicd.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::{Command, Output};

use crate::common::{Daemon, bin, free_port, ok, python_with, scratch, workspace};

fn ergodic(d: &Daemon, args: &[&str]) -> Output {
    Command::new(bin("ergodic"))
        .args(args)
        .args(["--connect", &d.endpoint, "--prefix", &d.prefix])
        .output()
        .unwrap()
}

fn recordings(d: &Daemon) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(d.state_dir().join("recordings"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

#[test]
fn session_commands_drive_and_a_recording_that_replays_exactly() {
    let dir = scratch("cli");
    let mut d = Daemon::start(&dir, "record = true\n");
    let spec = workspace().join("examples/gmm-2d.toml");
    let spec = spec.to_str().unwrap();
    let info = ok(ergodic(&d, &["session", "create", "arm1", spec]));
    assert!(
        info.contains("\"session\": \"arm1\"") && info.contains("\"dims\": 2"),
        "{info}"
    );
    // Mistakes name what is wrong.
    let dup = ergodic(&d, &["session", "create", "arm1", spec]);
    assert!(!dup.status.success());
    assert!(String::from_utf8_lossy(&dup.stderr).contains("refused (session_exists)"));
    let ghost = ergodic(&d, &["session", "info", "ghost"]);
    assert!(String::from_utf8_lossy(&ghost.stderr).contains("refused (unknown_session)"));
    // A new reference from a spec for another box is refused before anything is sent.
    let other = workspace().join("examples/uniform-3d.toml");
    let moved = ergodic(
        &d,
        &[
            "session",
            "update-reference",
            "arm1",
            other.to_str().unwrap(),
        ],
    );
    let err = String::from_utf8_lossy(&moved.stderr);
    assert!(
        !moved.status.success() && err.contains("is not session arm1's"),
        "{err}"
    );

    let csv = dir.join("drive.csv");
    let out = ok(ergodic(
        &d,
        &[
            "drive",
            "--session",
            "arm1",
            "--steps",
            "120",
            "--out",
            csv.to_str().unwrap(),
        ],
    ));
    assert!(out.contains("120 steps"), "{out}");
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(rows.lines().count(), 121);
    // Publish/subscribe, JSON, continuing the sequence.
    let out = ok(ergodic(
        &d,
        &[
            "drive",
            "--session",
            "arm1",
            "--steps",
            "30",
            "--first-seq",
            "120",
            "--mode",
            "pubsub",
            "--json",
        ],
    ));
    assert!(out.contains("30 steps"), "{out}");
    ok(ergodic(&d, &["session", "reset", "arm1"]));
    ok(ergodic(
        &d,
        &["drive", "--session", "arm1", "--steps", "20"],
    ));
    let list = ok(ergodic(&d, &["session", "list"]));
    assert!(
        list.lines().any(|l| {
            let cols: Vec<&str> = l.split_whitespace().collect();
            cols.len() == 4 && cols[0] == "arm1" && cols[2] == "20"
        }),
        "{list}"
    );
    ok(ergodic(&d, &["session", "snapshot", "arm1"]));
    let stats = ok(ergodic(&d, &["session", "stats"]));
    assert!(stats.contains("\"states\": 170"), "{stats}");

    // Kill -9 and restart: the recording continues, and still replays exactly.
    d.kill9();
    d.restart_with(&[]);
    ok(ergodic(
        &d,
        &[
            "drive",
            "--session",
            "arm1",
            "--steps",
            "15",
            "--first-seq",
            "20",
        ],
    ));
    let rec = recordings(&d);
    assert_eq!(rec.len(), 1, "{rec:?}");
    let rec = rec[0].to_str().unwrap().to_string();
    let out = Command::new(bin("ergodic"))
        .args(["replay", &rec, "--verify"])
        .output()
        .unwrap();
    let text = ok(out);
    assert!(text.contains("185 steps and 1 resets replayed"), "{text}");

    // A recording with one number changed fails verification, naming the line.
    let body = std::fs::read_to_string(&rec).unwrap();
    let lines: Vec<&str> = body.lines().collect();
    let target = lines[50];
    let v: serde_json::Value = serde_json::from_str(target).unwrap();
    let metric = v["step"]["command"]["metric"].as_f64().unwrap();
    let changed = target.replace(
        &serde_json::to_string(&metric).unwrap(),
        &serde_json::to_string(&(metric * (1.0 + 1e-15))).unwrap(),
    );
    assert_ne!(changed, target);
    let tampered = dir.join("tampered.jsonl");
    let mut new = lines.clone();
    new[50] = &changed;
    std::fs::write(&tampered, new.join("\n")).unwrap();
    let out = Command::new(bin("ergodic"))
        .args(["replay", tampered.to_str().unwrap(), "--verify"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 51"));

    ok(ergodic(&d, &["session", "delete", "arm1"]));
    assert!(!d.state_dir().join("sessions/arm1").exists());
    let list = ok(ergodic(&d, &["session", "list"]));
    assert!(!list.contains("arm1"));
}

/// The Python example client's step, against a fake daemon (in the script) that holds the
/// first query without answering it, as a daemon that died would: it asks again with the
/// same seq after about a second and gets its command, well within its 6 s timeout.
#[test]
fn the_python_clients_step_is_asked_again_after_a_second_without_a_reply() {
    let dir = scratch("python-retry");
    let env = python_with(&dir, "zenoh", "zenoh", &["eclipse-zenoh==1.10.2"]);
    let script = workspace().join("e2e/tests/fixtures/python/step_retry.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(format!("tcp/127.0.0.1:{}", free_port()))
        .envs(env)
        .output()
        .unwrap();
    let text = ok(out);
    let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(v["seq"], 41);
    assert_eq!(
        v["seqs"],
        serde_json::json!([41, 41]),
        "the same seq, twice"
    );
    let waited = v["waited_s"].as_f64().unwrap();
    assert!((1.0..4.0).contains(&waited), "{waited} s");
}

#[test]
fn the_python_client_drives_a_session_over_json() {
    let dir = scratch("python");
    let env = python_with(&dir, "zenoh", "zenoh", &["eclipse-zenoh==1.10.2"]);
    let d = Daemon::start(&dir, "");
    let script = workspace().join("examples/python/client.py");
    let out = Command::new("python3")
        .arg(script)
        .args([
            "--connect",
            &d.endpoint,
            "--prefix",
            &d.prefix,
            "--session",
            "py",
            "--steps",
            "300",
        ])
        .envs(env)
        .output()
        .unwrap();
    let text = ok(out);
    let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(v["steps"], 300);
    assert_eq!(v["steps_after"], 300, "a refused state was applied: {v}");
    assert_eq!(v["refused"]["wrong_size"], "invalid_state");
    assert_eq!(v["refused"]["infinite"], "malformed");
    assert!(v["metric"].as_f64().unwrap() > 0.0);
}
