//! The directory of one session (`<state_dir>/sessions/<id>/`): created whole or not at all,
//! its `create.json` and `what.bin` read back, its snapshot written atomically and read.

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use ergodic_protocol::CreateSession;
use serde::{Deserialize, Serialize};

use super::codec::{bincode_config, decode_bounded};
use super::error::{StoreError, io_err};
use super::snapshot::SnapshotFile;
use super::train::TrainData;

/// `what.bin`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WhatFile {
    /// W-hat.
    pub what: TrainData,
    /// Preprocessing wall time, microseconds.
    pub preprocess_us: u64,
    /// The recording file, if the session is recorded.
    pub recording: Option<PathBuf>,
}

/// Writes `bytes` to `path` atomically: temp file, fsync, rename, fsync of the directory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let tmp = path.with_extension("tmp");
    {
        let mut f = File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(bytes).map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
    }
    fs::rename(&tmp, path).map_err(io_err(path))?;
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

pub(super) fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}

/// The directory of one session.
#[derive(Debug, Clone)]
pub struct SessionDir {
    path: PathBuf,
}

/// Where sessions live under the state directory.
pub fn sessions_dir(state_dir: &Path) -> PathBuf {
    state_dir.join("sessions")
}

impl SessionDir {
    /// The directory of session `id`.
    pub fn new(state_dir: &Path, id: &str) -> Self {
        Self {
            path: sessions_dir(state_dir).join(id),
        }
    }

    /// An existing directory.
    pub fn at(path: PathBuf) -> Self {
        Self { path }
    }

    /// The path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes a new session's files into a temp directory and renames it into place, so a
    /// crash leaves either the whole session or none of it.
    pub fn create(&self, req: &CreateSession, what: &WhatFile) -> Result<(), StoreError> {
        let parent = self.path.parent().unwrap_or(Path::new("."));
        fs::create_dir_all(parent).map_err(io_err(parent))?;
        let name = self
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = parent.join(format!(".{name}.creating"));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
        }
        fs::create_dir(&tmp).map_err(io_err(&tmp))?;
        let json = serde_json::to_vec(req).map_err(|error| StoreError::Json {
            path: tmp.clone(),
            error,
        })?;
        write_atomic(&tmp.join("create.json"), &json)?;
        let bin = bincode::serde::encode_to_vec(what, bincode_config()).map_err(|error| {
            StoreError::Encode {
                path: tmp.clone(),
                error,
            }
        })?;
        write_atomic(&tmp.join("what.bin"), &bin)?;
        fs::rename(&tmp, &self.path).map_err(io_err(&self.path))?;
        sync_dir(parent)
    }

    /// Reads the create request and W-hat.
    pub fn load(&self) -> Result<(CreateSession, WhatFile), StoreError> {
        let p = self.path.join("create.json");
        let text = fs::read(&p).map_err(io_err(&p))?;
        let req: CreateSession =
            serde_json::from_slice(&text).map_err(|error| StoreError::Json {
                path: p.clone(),
                error,
            })?;
        let p = self.path.join("what.bin");
        let bytes = fs::read(&p).map_err(io_err(&p))?;
        let (what, _): (WhatFile, usize) =
            decode_bounded(&bytes).map_err(|error| StoreError::Decode {
                path: p.clone(),
                error,
            })?;
        Ok((req, what))
    }

    /// Writes a snapshot atomically.
    pub fn write_snapshot(&self, snap: &SnapshotFile) -> Result<(), StoreError> {
        let p = self.path.join("snapshot.bin");
        let bytes = snap.to_bytes().map_err(|error| StoreError::Encode {
            path: p.clone(),
            error,
        })?;
        write_atomic(&p, &bytes)
    }

    /// The last snapshot, if one was written.
    pub fn read_snapshot(&self) -> Result<Option<SnapshotFile>, StoreError> {
        let p = self.path.join("snapshot.bin");
        match fs::read(&p) {
            Ok(bytes) => SnapshotFile::from_bytes(&bytes)
                .map(Some)
                .map_err(|error| StoreError::Snapshot { path: p, error }),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io_err(&p)(e)),
        }
    }

    /// Deletes the session's files.
    pub fn remove(&self) -> Result<(), StoreError> {
        fs::remove_dir_all(&self.path).map_err(io_err(&self.path))
    }
}

#[cfg(test)]
mod tests {
    use ergodic_engine::tt::TensorTrain;
    use ergodic_protocol::{Command, Observation};

    use super::super::snapshot::{
        AgentLast, SNAPSHOT_MAGIC, SNAPSHOT_MAGIC_V2, SNAPSHOT_MAGIC_V3, SnapshotError,
        SnapshotFileV1, SnapshotFileV2, SnapshotFileV3, SnapshotLayout,
    };
    use super::super::snapshot_old::{AgentV3, CommandV3};
    use super::*;

    fn tmpdir(name: &str) -> PathBuf {
        let p =
            std::env::temp_dir().join(format!("ergodicd-store-dir-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&p);
        fs::create_dir_all(&p).unwrap();
        p
    }

    fn command(seq: u64) -> Command {
        Command {
            session: "s".into(),
            agent: 3,
            seq,
            stamp_ns: 9,
            velocity: vec![0.5, -0.25],
            next: vec![0.125, 1.0],
            pose: None,
            metric: 0.75,
            compute_us: 11,
            acceleration: None,
        }
    }

    /// The same command in the layout snapshots before version 4 stored.
    fn command_v3(seq: u64) -> CommandV3 {
        let c = command(seq);
        CommandV3 {
            session: c.session,
            agent: c.agent,
            seq: c.seq,
            stamp_ns: c.stamp_ns,
            velocity: c.velocity,
            next: c.next,
            pose: c.pose,
            metric: c.metric,
            compute_us: c.compute_us,
        }
    }

    #[test]
    fn snapshots_of_versions_1_to_3_still_read_and_version_6_keeps_velocities_references_and_held_samples()
     {
        let dir = SessionDir::at(tmpdir("snapv1"));
        let y = TrainData::of(&TensorTrain::zeros(&[2, 3]).unwrap());
        // The bytes version 1 wrote: its struct, no magic.
        let v1 = SnapshotFileV1 {
            next_index: 42,
            y: y.clone(),
            steps: 40,
            reversed: true,
            canonical: false,
            agents: vec![(3, command_v3(41))],
        };
        let bytes = bincode::serde::encode_to_vec(&v1, bincode_config()).unwrap();
        assert_ne!(bytes[..8], SNAPSHOT_MAGIC);
        fs::write(dir.path().join("snapshot.bin"), &bytes).unwrap();
        let got = dir.read_snapshot().unwrap().unwrap();
        assert_eq!((got.next_index, got.steps, got.reversed), (42, 40, true));
        let agent = |observation| AgentLast {
            agent: 3,
            command: command(41),
            observation,
            velocity: None,
        };
        assert_eq!(got.agents, vec![agent(None)]);
        assert_eq!(got.metric, None);
        // Version 2's bytes (its magic, its struct: observations, no metric) still read.
        let seen = Some(Observation::Point(vec![0.25, 0.5]));
        let old_agents = vec![AgentV3 {
            agent: 3,
            command: command_v3(41),
            observation: seen.clone(),
        }];
        let v2 = SnapshotFileV2 {
            next_index: 42,
            y: y.clone(),
            steps: 40,
            reversed: true,
            canonical: false,
            agents: old_agents.clone(),
        };
        let mut bytes = SNAPSHOT_MAGIC_V2.to_vec();
        bytes.extend(bincode::serde::encode_to_vec(&v2, bincode_config()).unwrap());
        fs::write(dir.path().join("snapshot.bin"), &bytes).unwrap();
        let got = dir.read_snapshot().unwrap().unwrap();
        assert_eq!((got.agents, got.metric), (vec![agent(seen.clone())], None));
        // Version 3's (the metric, agents without velocity or acceleration) too.
        let v3 = SnapshotFileV3 {
            next_index: 42,
            y: y.clone(),
            steps: 40,
            reversed: true,
            canonical: false,
            agents: old_agents,
            metric: Some(0.5),
        };
        let mut bytes = SNAPSHOT_MAGIC_V3.to_vec();
        bytes.extend(bincode::serde::encode_to_vec(&v3, bincode_config()).unwrap());
        fs::write(dir.path().join("snapshot.bin"), &bytes).unwrap();
        let got = dir.read_snapshot().unwrap().unwrap();
        assert_eq!((got.agents, got.metric), (vec![agent(seen)], Some(0.5)));
        // Version 6, the one written, round-trips observations, velocities, accelerations,
        // the metric, a changed reference and held samples, magic first.
        let mut v5 = dir.read_snapshot().unwrap().unwrap();
        v5.held = vec![super::super::StoredHeld {
            weight: 0.25,
            phi: vec![vec![1.0, -0.0], vec![1.0, 0.5]],
        }];
        v5.agents[0].observation = Some(Observation::Point(vec![-0.0, 0.5]));
        v5.agents[0].velocity = Some(vec![0.125, -0.0]);
        v5.agents[0].command.acceleration = Some(vec![1.5, -2.0]);
        v5.metric = Some(0.125);
        v5.reference = Some(super::super::StoredReference {
            reference: r#"{"kind":"uniform"}"#.into(),
            what: y.clone(),
        });
        dir.write_snapshot(&v5).unwrap();
        let written = fs::read(dir.path().join("snapshot.bin")).unwrap();
        assert_eq!(written[..8], SNAPSHOT_MAGIC);
        let back = dir.read_snapshot().unwrap().unwrap();
        assert_eq!((back.agents, back.metric), (v5.agents, Some(0.125)));
        assert_eq!((back.reference, back.held), (v5.reference, v5.held));
        // A damaged version-6 payload is an error naming the file, not a version-1 read.
        fs::write(
            dir.path().join("snapshot.bin"),
            &written[..written.len() - 1],
        )
        .unwrap();
        match dir.read_snapshot() {
            Err(StoreError::Snapshot { path, error }) => {
                assert!(path.ends_with("snapshot.bin"), "{path:?}");
                assert!(
                    matches!(
                        error,
                        SnapshotError::Decode {
                            layout: SnapshotLayout::V6,
                            ..
                        }
                    ),
                    "{error}"
                );
            }
            other => panic!("{other:?}"),
        }
        fs::remove_dir_all(dir.path()).unwrap();
    }
}
