//! `ergodic demo`: the recording holds both processes' views with the expected rows, and the
//! exit status says when an insertion failed or a process died.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{bin, entities, rerun_cli, scratch};

/// The pids of `parent`'s children named `name` (from /proc).
fn children(parent: u32, name: &str) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // pid (comm) state ppid ...
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let comm = &stat[open + 1..close];
        let ppid: u32 = stat[close + 2..]
            .split(' ')
            .nth(1)
            .and_then(|p| p.parse().ok())
            .unwrap_or(0);
        if ppid == parent && comm == name {
            out.push(pid);
        }
    }
    out
}

#[test]
fn a_short_demo_records_both_processes_and_exits_non_zero_when_nothing_is_inserted() {
    let dir = scratch("demo");
    let cli = rerun_cli(&dir);
    let rrd = dir.join("demo.rrd");
    // 1.5 simulated seconds cannot insert: the peg starts 30 mm above the mouth, off axis.
    let out = Command::new(bin("ergodic"))
        .args(["demo", "--max-time", "1.5", "--out"])
        .arg(&rrd)
        .current_dir(&dir)
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(!out.status.success(), "{stdout}\n{stderr}");
    assert!(
        stdout.contains("trial 0: not inserted"),
        "{stdout}\n{stderr}"
    );
    assert!(stderr.contains("1 of 1 insertions failed"), "{stderr}");
    let e = entities(&cli, &rrd);
    for path in [
        "/sim/world/panda",
        "/sim/world/peg",
        "/sim/world/hole",
        "/sim/world/ee",
        "/sim/world/path/actual",
        "/sim/world/path/desired",
        "/sim/world/path/frames",
        "/sim/world/reference/demos",
        "/sim/world/reference/gmm",
        "/sim/orientation/reference/demos",
        "/sim/orientation/reference/gmm",
        "/sim/orientation/path/actual",
        "/sim/orientation/path/desired",
        "/sim/depth_mm",
        "/sim/lateral_mm",
        "/sim/round_trip_ms",
        "/sim/log",
        "/sessions/demo/metric",
        "/sessions/demo/compute_us",
        "/sessions/demo/w_rank",
        "/sessions/demo/coverage/0_1/reference",
        "/sessions/demo/coverage/0_1/trajectory",
        "/sessions/demo/coverage/3_4/reference",
    ] {
        assert!(e.contains_key(path), "no {path} in {e:?}");
    }
    // 1.5 s at 100 Hz: 150 policy ticks, each one daemon step; the arm every 4th tick.
    assert_eq!(e["/sim/depth_mm"], 150, "{e:?}");
    assert_eq!(e["/sim/round_trip_ms"], 150, "{e:?}");
    assert_eq!(e["/sessions/demo/metric"], 150, "{e:?}");
    assert_eq!(e["/sim/world/panda"], 38, "{e:?}");
    // The demonstrations and the mixture are logged once, statically.
    assert_eq!(e["/sim/world/reference/gmm"], 1, "{e:?}");
    // The blueprint travels in the recording.
    assert!(
        e.keys().any(|k| k.starts_with("/view/")),
        "no blueprint in {e:?}"
    );

    // The daemon's recording of the trial replays exactly, into the same session views.
    let replayed = dir.join("replay.rrd");
    let r = Command::new(bin("ergodic"))
        .arg("replay")
        .arg(dir.join("demo.jsonl"))
        .arg("--verify")
        .arg("--rrd")
        .arg(&replayed)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let sessions = |m: &std::collections::BTreeMap<String, usize>| {
        m.keys()
            .filter(|k| k.starts_with("/sessions/"))
            .cloned()
            .collect::<Vec<_>>()
    };
    let again = entities(&cli, &replayed);
    assert_eq!(sessions(&e), sessions(&again));
    assert_eq!(again["/sessions/demo/metric"], 150, "{again:?}");
}

#[test]
fn the_demo_exits_non_zero_when_the_daemon_dies() {
    let dir = scratch("demo-kill");
    // Ten trials paced by the wall clock last at least the sum of their insertion times (in
    // lockstep the first alone takes 10.8 simulated seconds), so the daemon is still serving
    // when it is killed, however fast the machine.
    let mut demo = Command::new(bin("ergodic"))
        .args(["demo", "--trials", "10", "--realtime", "--out"])
        .arg(dir.join("demo.rrd"))
        .current_dir(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = demo.id();
    // Wait until the bridge runs (so the daemon is serving it), then kill the daemon.
    let deadline = Instant::now() + Duration::from_secs(60);
    let (daemon, bridge) = loop {
        let (d, b) = (children(pid, "ergodicd"), children(pid, "sim-bridge"));
        if let (Some(&d), Some(&b)) = (d.first(), b.first()) {
            break (d, b);
        }
        assert!(
            Instant::now() < deadline,
            "the demo did not start both processes"
        );
        assert!(demo.try_wait().unwrap().is_none(), "the demo ended early");
        std::thread::sleep(Duration::from_millis(100));
    };
    std::thread::sleep(Duration::from_secs(3));
    assert!(
        Command::new("kill")
            .args(["-KILL", &daemon.to_string()])
            .status()
            .unwrap()
            .success()
    );
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(st) = demo.try_wait().unwrap() {
            break st;
        }
        assert!(
            Instant::now() < deadline,
            "the demo did not notice the dead daemon"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = demo.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!status.success());
    assert!(stderr.contains("ergodicd died"), "{stderr}");
    assert!(stderr.contains("signal 9"), "{stderr}");
    // The bridge does not outlive the demo.
    std::thread::sleep(Duration::from_millis(200));
    let alive = std::fs::read_to_string(format!("/proc/{bridge}/stat"))
        .map(|s| !s.contains(") Z "))
        .unwrap_or(false);
    assert!(!alive, "sim-bridge {bridge} still runs");
}
