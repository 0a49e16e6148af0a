//! The Rerun views: a live daemon's .rrd and a replayed recording's, read back by the `rerun`
//! command line of the matching `rerun-sdk` (installed under target/ with pip if missing).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

use crate::common::{Daemon, bin, entities, rerun_cli, runtime, scratch, spec_2d};
use ergodic_protocol::{CreateSession, Encoding, Observation, State};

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
                velocity: None,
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

    let rec = d.recording();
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
