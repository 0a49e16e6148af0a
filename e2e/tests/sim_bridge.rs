//! The simulated Panda against the real ergodicd: short closed-loop runs, lockstep over
//! publish/subscribe, then real time over queries.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;
use std::process::Command;

#[test]
fn the_bridge_closes_the_loop_through_the_daemon_in_lockstep_and_in_real_time() {
    let dir = common::scratch("sim-bridge");
    let daemon = common::Daemon::start(&dir, "");
    let csv = dir.join("trials.csv");
    // 2 s of simulated time per trial keeps the test short; what it checks is the loop:
    // the session is created, 200 steps go through the daemon, the table and CSV come out.
    let out = Command::new(common::bin("sim-bridge"))
        .args([
            "trials",
            "--strategy",
            "closed-loop",
            "--trials",
            "1",
            "--seed",
            "3",
            "--max-time",
            "2",
        ])
        .args([
            "--connect",
            &daemon.endpoint,
            "--prefix",
            &daemon.prefix,
            "--out",
        ])
        .arg(&csv)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{stdout}\n{stderr}\n--- daemon ---\n{}",
        daemon.log_text()
    );
    assert!(stdout.contains("| closed-loop | 1 |"), "{stdout}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "trial,strategy,success,time_s,failure,deepest_mm,closest_mm,least_tilt_deg,\
         grasp_dx,grasp_dy,grasp_dz,grasp_rx,grasp_ry,grasp_rz"
    );
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(row.len(), 14);
    assert_eq!(row[1], "closed-loop");
    // 2 s is too short to insert from the start 30 mm above the mouth: a failure, with its
    // kind in the CSV and the count by kind under the table.
    assert_eq!(row[2], "false", "{row:?}");
    assert!(
        ["missed", "tilted", "aligned", "entered"].contains(&row[4]),
        "{row:?}"
    );
    assert!(stdout.contains("failures: 1 "), "{stdout}");
    // The daemon stepped (over publish/subscribe, the default): the trial log says how long
    // it ran, and nothing was refused.
    assert!(stderr.contains("2.0 s simulated"), "{stderr}");
    assert!(stderr.contains(" 0 refused"), "{stderr}");

    // Then the real-time mode, after the lockstep run rather than beside it: its commands'
    // ages are wall-clock ages, which a second simulation competing for the 2 cores would
    // stretch.
    let started = std::time::Instant::now();
    let out = Command::new(common::bin("sim-bridge"))
        .args([
            "trials",
            "--trials",
            "1",
            "--seed",
            "3",
            "--max-time",
            "1.5",
        ])
        // Query steps here; the lockstep test above uses the default, publish/subscribe.
        .args(["--realtime", "--transport", "query"])
        .args(["--connect", &daemon.endpoint, "--prefix", &daemon.prefix])
        .output()
        .unwrap();
    let wall = started.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // "trial 0: fail (1.5 s simulated in W s, R refused, ...)": the trial took at least its
    // simulated time on the wall clock (lockstep runs this in a fraction of it), and every
    // command was younger than 100 ms by the wall clock, so none was refused.
    let line = stderr.lines().find(|l| l.starts_with("trial 0:")).unwrap();
    let w: f64 = line
        .split("simulated in ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no wall time in {line}"));
    assert!(line.contains("1.5 s simulated"), "{line}");
    assert!(w >= 1.45, "{line}");
    assert!(wall >= 1.5, "the process ran {wall} s");
    assert!(line.contains(" 0 refused"), "{line}");
}

#[test]
fn the_bridge_drives_a_second_order_session_with_acceleration_limited_poses() {
    let dir = common::scratch("sim-bridge-inertia");
    let daemon = common::Daemon::start(&dir, "record = true\n");
    let out = Command::new(common::bin("sim-bridge"))
        .args(["trials", "--trials", "1", "--seed", "4", "--max-time", "1"])
        .args(["--dynamics", "second-order", "--a-max", "20"])
        .args(["--connect", &daemon.endpoint, "--prefix", &daemon.prefix])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stderr.contains(" 0 refused"),
        "{stderr}\n--- daemon ---\n{}",
        daemon.log_text()
    );
    // Every command of the session was an acceleration.
    let rec = daemon.recording();
    let text = std::fs::read_to_string(&rec).unwrap();
    let mut steps = 0;
    for line in text.lines().skip(1) {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let Some(cmd) = v.get("step").map(|s| &s["command"]) else {
            continue;
        };
        let a: Vec<f64> = cmd["acceleration"]
            .as_array()
            .unwrap_or_else(|| panic!("no acceleration in {line}"))
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(a.len(), 6);
        steps += 1;
    }
    assert!(steps >= 90, "{steps} steps recorded");
}
