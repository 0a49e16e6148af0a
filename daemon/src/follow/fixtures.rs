//! What the standby's tests share (the copies' here, the shipper's): a temp directory, log
//! records, an owner's session directory, a standby.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Duration;

use ergodic_engine::tt::TensorTrain;
use ergodic_protocol::CreateSession;

use super::Follow;
use crate::config::{Standby, StandbyMode};
use crate::store::{SessionDir, TrainData, WalRecord, WhatFile, frame};

/// An empty temp directory for test `name` of `what`.
pub(crate) fn tmpdir(what: &str, name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("ergodicd-{what}-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&p);
    fs::create_dir_all(&p).unwrap();
    p
}

/// Reset records `range`, framed as in the log.
pub(crate) fn frames(range: std::ops::Range<u64>) -> Vec<u8> {
    let mut out = Vec::new();
    for index in range {
        let mut b = Vec::new();
        frame(
            &WalRecord::Reset {
                index,
                daemon_ns: 1,
            },
            &mut b,
        );
        out.extend(b);
    }
    out
}

/// The owner's session `id` under `root/owner/`, its log holding records 0..3.
pub(crate) fn owner_session(root: &Path, id: &str) -> SessionDir {
    let dir = SessionDir::at(root.join("owner").join(id));
    let req: CreateSession = serde_json::from_str(&format!(
        r#"{{"session": "{id}", "orientation": null, "spec": {{"domain": {{"lower": [0, 0],
            "upper": [1, 1]}}, "basis": {{"k": 4}}, "reference": {{"kind": "uniform"}},
            "controller": {{"u_max": 0.5, "dt": 0.1, "x0": [0.5, 0.5]}}}}}}"#
    ))
    .unwrap();
    let what = WhatFile {
        what: TrainData::of(&TensorTrain::zeros(&[4, 4]).unwrap()),
        preprocess_us: 1,
        recording: None,
    };
    dir.create(&req, &what).unwrap();
    fs::write(
        dir.path().join("wal-00000000000000000000.log"),
        frames(0..3),
    )
    .unwrap();
    dir
}

/// A standby of node `owner` in `mode`, its state directory `state_dir`.
pub(crate) fn standby(state_dir: &Path, mode: StandbyMode, grace: Duration) -> Follow {
    Follow::new(
        Standby {
            follow: "owner".into(),
            mode,
            grace,
        },
        state_dir,
    )
}
