//! The files on disk stay readable across versions: a state directory that the daemon of
//! the version before this layout wrote and left after `kill -9` (`fixtures/store-v2/`, its
//! README says how it was made) restores, answers the next states with the very commands
//! that daemon answered on the same files, bit for bit, and its recording replays with
//! `--verify`. The files were written in another directory than the test restores them
//! from (`what.bin` names the recording where it was made), as a moved or backed-up state
//! directory is.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::{Daemon, bin, key, runtime, scratch, state};
use ergodic_protocol::Encoding;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/store-v2")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

#[test]
fn files_written_by_the_previous_daemon_restore_to_the_same_commands() {
    let dir = scratch("store-compat");
    copy_dir(&fixture().join("state"), &dir.join("state"));
    let expected: serde_json::Value =
        serde_json::from_slice(&std::fs::read(fixture().join("expected.json")).unwrap()).unwrap();
    let d = Daemon::start(&dir, "record = true\n");
    let rt = runtime();
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        for id in ["fx", "fy"] {
            let e = &expected[id];
            let mut x: Vec<f64> = e["x_bits"]
                .as_array()
                .unwrap()
                .iter()
                .map(|b| f64::from_bits(b.as_u64().unwrap()))
                .collect();
            let first = e["first_seq"].as_u64().unwrap();
            let want = e["commands"].as_array().unwrap();
            assert_eq!(want.len(), 5);
            for (i, w) in want.iter().enumerate() {
                let w: ergodic_protocol::Command = serde_json::from_value(w.clone()).unwrap();
                let got = c.step(state(id, first + i as u64, &x)).await.unwrap();
                assert_eq!(key(&got), key(&w), "session {id}, seq {}", got.seq);
                x.clone_from(&got.next);
            }
        }
    });
    let log = d.log_text();
    assert!(log.contains("restored"), "{log}");
}

#[test]
fn a_recording_written_by_the_previous_daemon_replays_with_verify() {
    let recordings = fixture().join("state/recordings");
    let first_parts: Vec<PathBuf> = std::fs::read_dir(&recordings)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".jsonl"))
        .collect();
    assert_eq!(first_parts.len(), 2, "{first_parts:?}");
    for part in first_parts {
        let out = Command::new(bin("ergodic"))
            .arg("replay")
            .arg(&part)
            .arg("--verify")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}: {}{}",
            part.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
