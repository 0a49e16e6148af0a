//! The Rerun views: a live daemon's .rrd and a replayed recording's, read back by the `rerun`
//! command line of the matching `rerun-sdk` (installed under target/ with pip if missing).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::{Daemon, bin, runtime, scratch, spec_2d};
use ergodic_protocol::{CreateSession, Encoding, Observation, State};

/// The `rerun` CLI of rerun-sdk 0.36.3 (the version the crate is pinned to).
fn rerun_cli(dir: &Path) -> PathBuf {
    let ok = |p: &Path| {
        Command::new(p)
            .arg("--version")
            .output()
            .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains("0.36.3"))
    };
    if ok(Path::new("rerun")) {
        return PathBuf::from("rerun");
    }
    let target = dir.parent().unwrap().join("python-rerun");
    let cli = target.join("rerun_sdk/rerun_cli/rerun");
    if !ok(&cli) {
        let st = Command::new("python3")
            .args(["-m", "pip", "install", "--quiet", "--no-deps", "--target"])
            .arg(&target)
            .arg("rerun-sdk==0.36.3")
            .status()
            .unwrap();
        assert!(st.success(), "pip could not install rerun-sdk==0.36.3");
    }
    assert!(ok(&cli), "{} is not rerun 0.36.3", cli.display());
    cli
}

/// Entity path -> rows, from `rerun rrd print`.
fn entities(cli: &Path, rrd: &Path) -> BTreeMap<String, usize> {
    let v = Command::new(cli)
        .args(["rrd", "verify"])
        .arg(rrd)
        .output()
        .unwrap();
    assert!(
        v.status.success(),
        "rrd verify: {}",
        String::from_utf8_lossy(&v.stderr)
    );
    let out = Command::new(cli)
        .args(["rrd", "print"])
        .arg(rrd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let mut map = BTreeMap::new();
    for line in text.lines() {
        // Chunk headers look like: Chunk(<id>) with <n> rows (<bytes>) - <entity path> - columns: [...]
        if let Some(i) = line.find(" rows") {
            let head = &line[..i];
            let rows: usize = head
                .rsplit(' ')
                .next()
                .and_then(|n| n.parse().ok())
                .unwrap_or(0);
            if let Some(path) = line.split(" - ").nth(1) {
                *map.entry(path.trim().to_string()).or_insert(0) += rows;
            }
        }
    }
    assert!(
        !map.is_empty(),
        "no chunks found in:\n{}",
        &text[..text.len().min(3000)]
    );
    map
}

#[test]
fn a_live_daemon_and_a_replay_show_the_same_entities() {
    let dir = scratch("rerun");
    let cli = rerun_cli(&dir);
    let mut d = Daemon::start(&dir, "record = true\nrerun = \"live.rrd\"\n");
    let rt = runtime();
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(CreateSession {
            session: "s".into(),
            spec: spec_2d(),
            orientation: None,
        })
        .await
        .unwrap();
        let mut x = vec![0.5, 1.0];
        for seq in 0..200 {
            let st = State {
                session: "s".into(),
                agent: 0,
                seq,
                stamp_ns: seq,
                observation: Observation::Point(x.clone()),
            };
            x = c.step(st).await.unwrap().next;
            if seq == 120 {
                // Let the coverage refresh (at most 4 times a second) fire at least once.
                tokio::time::sleep(Duration::from_millis(300)).await;
            }
        }
    });
    d.signal("TERM");
    assert!(
        d.wait_exit(Duration::from_secs(15)).unwrap().success(),
        "{}",
        d.log_text()
    );
    let live = entities(&cli, &dir.join("live.rrd"));
    for e in [
        "path",
        "state",
        "desired",
        "metric",
        "compute_us",
        "w_rank",
        "coverage/0_1/reference",
        "coverage/0_1/trajectory",
    ] {
        assert!(
            live.contains_key(&format!("/sessions/s/{e}")),
            "no {e} in {live:?}"
        );
    }
    assert_eq!(live["/sessions/s/metric"], 200, "{live:?}");
    assert_eq!(live["/sessions/s/state"], 200, "{live:?}");

    let rec = std::fs::read_dir(d.state_dir().join("recordings"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let out = dir.join("replay.rrd");
    let st = Command::new(bin("ergodic"))
        .args([
            "replay",
            rec.to_str().unwrap(),
            "--verify",
            "--rrd",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let replay = entities(&cli, &out);
    let names = |m: &BTreeMap<String, usize>| {
        m.keys()
            .filter(|k| k.starts_with("/sessions/"))
            .cloned()
            .collect::<Vec<_>>()
    };
    assert_eq!(names(&live), names(&replay));
    assert_eq!(replay["/sessions/s/metric"], 200);
}
