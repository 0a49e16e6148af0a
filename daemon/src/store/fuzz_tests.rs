//! The store's readers on arbitrary bytes: every input is a value or an error, never a panic
//! or an allocation the input does not justify. Regression tests of what `fuzz/` found come
//! first, then property tests (proptest) of the same readers, which `cargo test` runs every
//! time (`scripts/fuzz.sh` fuzzes them for longer, coverage-guided).

use std::fs;
use std::path::PathBuf;

use ergodic_engine::spec::ReferenceSpec;
use ergodic_protocol::recording::ReferenceChange;
use ergodic_protocol::{Command, Observation, ObserveAbsence, Pose, UpdateReference};
use proptest::prelude::*;

use super::codec::{bincode_config, decode_bounded};
use super::snapshot::{
    AgentLast, SNAPSHOT_MAGIC, SNAPSHOT_MAGIC_V2, SNAPSHOT_MAGIC_V3, SNAPSHOT_MAGIC_V5,
    SnapshotError, SnapshotLayout,
};
use super::wal::parse_record;
use super::{
    SessionDir, SnapshotFile, StoreError, StoredHeld, StoredReference, TrainData, WalRecord, frame,
};

/// An empty directory for one test (cleared at every call).
fn tmpdir(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("ergodicd-storefuzz-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&p);
    fs::create_dir_all(&p).unwrap();
    p
}

/// A version-6 snapshot (the layout written) with one agent whose command's session id
/// claims `len` bytes (and has four). Versions 5, 4, 3, 2 and 1 share these first fields.
fn snapshot_claiming(len: u64) -> Vec<u8> {
    let mut b = SNAPSHOT_MAGIC.to_vec();
    b.extend(0u64.to_le_bytes()); // next_index
    b.extend(0u64.to_le_bytes()); // y: no cores
    b.extend(0u64.to_le_bytes()); // steps
    b.extend([0, 0]); // reversed, canonical
    b.extend(1u64.to_le_bytes()); // one agent
    b.extend(0u32.to_le_bytes()); // agent 0
    b.extend(len.to_le_bytes()); // its command's session id: `len` bytes
    b.extend(b"arm1");
    b
}

/// `what.bin` with no cores and a recording path that claims `len` bytes (and has four).
fn what_claiming(len: u64) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(0u64.to_le_bytes()); // what: no cores
    b.extend(1234u64.to_le_bytes()); // preprocess_us
    b.push(1); // recording present
    b.extend(len.to_le_bytes());
    b.extend(b"a.rec");
    b
}

const CREATE_JSON: &str = r#"{"session":"arm1","spec":{"domain":{"lower":[0.0,0.0],"upper":[1.0,1.0]},"basis":{"k":4},"reference":{"kind":"uniform"},"controller":{"u_max":0.2,"dt":0.1,"x0":[0.5,0.5]}},"orientation":null}"#;

#[test]
fn a_snapshot_claiming_a_huge_string_is_corrupt_not_an_abort() {
    // Found by fuzz/fuzz_targets/store_files.rs: bincode allocated the claimed 2^62 bytes
    // before reading them, and the allocation failure aborted the process.
    let limit_exceeded = |r: Result<SnapshotFile, SnapshotError>, layout: SnapshotLayout| {
        matches!(
            r,
            Err(SnapshotError::Decode {
                layout: l,
                error: bincode::error::DecodeError::LimitExceeded,
            }) if l == layout
        )
    };
    for len in [1u64 << 62, 1 << 33, 2 << 20] {
        let r = SnapshotFile::from_bytes(&snapshot_claiming(len));
        assert!(limit_exceeded(r, SnapshotLayout::V6), "{len}");
        let mut v5 = snapshot_claiming(len);
        v5[..8].copy_from_slice(&SNAPSHOT_MAGIC_V5);
        assert!(
            limit_exceeded(SnapshotFile::from_bytes(&v5), SnapshotLayout::V5),
            "{len}"
        );
        let mut v3 = snapshot_claiming(len);
        v3[..8].copy_from_slice(&SNAPSHOT_MAGIC_V3);
        assert!(
            limit_exceeded(SnapshotFile::from_bytes(&v3), SnapshotLayout::V3),
            "{len}"
        );
        let mut v2 = snapshot_claiming(len);
        v2[..8].copy_from_slice(&SNAPSHOT_MAGIC_V2);
        assert!(
            limit_exceeded(SnapshotFile::from_bytes(&v2), SnapshotLayout::V2),
            "{len}"
        );
        // The version-1 layout (no magic) goes through the same decoder.
        let r = SnapshotFile::from_bytes(&snapshot_claiming(len)[8..]);
        assert!(limit_exceeded(r, SnapshotLayout::V1), "{len}");
    }
    // A length that the file does hold gets past the limit (to the end of the input).
    let snap = SnapshotFile::from_bytes(&snapshot_claiming(4));
    assert!(
        matches!(
            snap,
            Err(SnapshotError::Decode {
                error: bincode::error::DecodeError::UnexpectedEnd { .. },
                ..
            })
        ),
        "{snap:?}"
    );
}

#[test]
fn a_what_file_claiming_a_huge_path_is_corrupt_not_an_abort() {
    // As above, for the recording path in what.bin (read by `load` on every restore).
    let dir = SessionDir::at(tmpdir("what"));
    fs::write(dir.path().join("create.json"), CREATE_JSON).unwrap();
    for len in [1u64 << 62, 1 << 33] {
        fs::write(dir.path().join("what.bin"), what_claiming(len)).unwrap();
        match dir.load() {
            Err(StoreError::Decode { path, error }) => {
                assert!(path.ends_with("what.bin"), "{path:?}");
                assert!(
                    matches!(error, bincode::error::DecodeError::LimitExceeded),
                    "{error}"
                );
            }
            other => panic!("{len}: {other:?}"),
        }
    }
    fs::write(dir.path().join("what.bin"), what_claiming(5)).unwrap();
    let (_, what) = dir.load().unwrap();
    assert_eq!(what.recording, Some(PathBuf::from("a.rec")));
    fs::remove_dir_all(dir.path()).unwrap();
}

#[test]
fn a_stored_core_whose_size_overflows_is_an_error() {
    // Found by fuzz/fuzz_targets/store_files.rs: a core of shape 2^31 x 2^31 x 4 with no
    // entries panicked in the engine's shape check (engine/src/tt/core.rs has the fix).
    let snap = SnapshotFile {
        next_index: 0,
        y: TrainData {
            cores: vec![(1 << 31, 1 << 31, 4, Vec::new())],
        },
        steps: 0,
        reversed: false,
        canonical: false,
        agents: Vec::new(),
        metric: None,
        reference: None,
        held: Vec::new(),
    };
    let back = SnapshotFile::from_bytes(&snap.to_bytes().unwrap()).unwrap();
    assert!(back.tt_state().is_err());
}

#[test]
fn the_decode_limit_admits_every_valid_size_around_its_steps() {
    // A valid input claims exactly its size, so each limit step must take an input of that
    // size: a string of n - 8 bytes encodes to n bytes.
    const MIB: usize = 1 << 20;
    for n in [8, MIB - 1, MIB, MIB + 1, 16 * MIB, 16 * MIB + 1] {
        let s = "x".repeat(n - 8);
        let bytes = bincode::serde::encode_to_vec(&s, bincode_config()).unwrap();
        assert_eq!(bytes.len(), n);
        let (back, used): (String, usize) = decode_bounded(&bytes).unwrap();
        assert_eq!((back.len(), used), (n - 8, n));
    }
}

fn frames(records: &[WalRecord]) -> Vec<Vec<u8>> {
    records
        .iter()
        .map(|r| {
            let mut buf = Vec::new();
            frame(r, &mut buf);
            buf
        })
        .collect()
}

/// Gives every complete frame in `bytes` its correct CRC unless `keep` names it (bit k for
/// the k-th frame), so that arbitrary payloads reach the record decoder.
fn fix_crcs(bytes: &mut [u8], keep: u8) {
    let mut at = 0;
    let mut k = 0;
    while at + 8 <= bytes.len() {
        let len = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let Some(end) = (at + 8).checked_add(len).filter(|&e| e <= bytes.len()) else {
            break;
        };
        if k >= 8 || keep & (1 << k) == 0 {
            let crc = crc32fast::hash(&bytes[at + 8..end]);
            bytes[at + 4..at + 8].copy_from_slice(&crc.to_le_bytes());
        }
        at = end;
        k += 1;
    }
}

fn observation() -> impl Strategy<Value = Observation> {
    prop_oneof![
        prop::collection::vec(any::<f64>(), 0..8).prop_map(Observation::Point),
        (any::<[f64; 3]>(), any::<[f64; 4]>()).prop_map(|(position, orientation)| {
            Observation::Pose(Pose {
                position,
                orientation,
            })
        }),
    ]
}

fn record() -> impl Strategy<Value = WalRecord> {
    let point = || prop::collection::vec(any::<f64>(), 0..8);
    prop_oneof![
        (any::<(u64, u64, u32, u64, u64)>(), point()).prop_map(
            |((index, daemon_ns, agent, seq, stamp_ns), point)| WalRecord::State {
                index,
                daemon_ns,
                agent,
                seq,
                stamp_ns,
                point,
            }
        ),
        any::<(u64, u64)>().prop_map(|(index, daemon_ns)| WalRecord::Reset { index, daemon_ns }),
        (any::<(u64, u64, u32, u64, u64)>(), observation(), point()).prop_map(
            |((index, daemon_ns, agent, seq, stamp_ns), observation, point)| {
                WalRecord::Observed {
                    index,
                    daemon_ns,
                    agent,
                    seq,
                    stamp_ns,
                    observation,
                    point,
                }
            }
        ),
        (
            any::<(u64, u64)>(),
            prop::collection::vec((point(), point(), any::<f64>()), 0..3),
        )
            .prop_map(|((index, daemon_ns), looks)| WalRecord::Reference {
                index,
                daemon_ns,
                change: ReferenceChange::Absences(
                    looks
                        .into_iter()
                        .map(|(center, sigma, p_detect)| ObserveAbsence {
                            session: "s".into(),
                            center,
                            sigma,
                            p_detect,
                        })
                        .collect(),
                ),
            }),
        (any::<(u64, u64, bool)>()).prop_map(|(index, daemon_ns, keep_history)| {
            WalRecord::Reference {
                index,
                daemon_ns,
                change: ReferenceChange::Update(UpdateReference {
                    session: "s".into(),
                    reference: ReferenceSpec::Uniform {},
                    keep_history,
                }),
            }
        }),
    ]
}

fn snapshot() -> impl Strategy<Value = SnapshotFile> {
    let core = || {
        (1u32..3, 1u32..4, 1u32..3).prop_flat_map(|(a, n, b)| {
            prop::collection::vec(any::<f64>(), (a * n * b) as usize)
                .prop_map(move |d| (a, n, b, d))
        })
    };
    let moving = || prop::option::of(prop::collection::vec(any::<f64>(), 2));
    let agent = (
        any::<u32>(),
        any::<u64>(),
        prop::option::of(observation()),
        moving(),
        moving(),
    )
        .prop_map(
            |(agent, seq, observation, velocity, acceleration)| AgentLast {
                agent,
                command: Command {
                    session: "s".into(),
                    agent,
                    seq,
                    stamp_ns: 9,
                    velocity: vec![0.5, -0.25],
                    next: vec![0.125, 1.0],
                    pose: None,
                    metric: 0.75,
                    compute_us: 11,
                    acceleration,
                },
                observation,
                velocity,
            },
        );
    (
        any::<(u64, u64, bool, bool)>(),
        prop::collection::vec(core(), 0..3),
        prop::collection::vec(agent, 0..3),
        any::<Option<f64>>(),
        prop::option::of(prop::collection::vec(core(), 0..3)),
        prop::collection::vec(
            (
                any::<f64>(),
                prop::collection::vec(prop::collection::vec(any::<f64>(), 0..3), 0..3),
            ),
            0..3,
        ),
    )
        .prop_map(
            |((next_index, steps, reversed, canonical), cores, agents, metric, what, held)| {
                SnapshotFile {
                    next_index,
                    y: TrainData { cores },
                    steps,
                    reversed,
                    canonical,
                    agents,
                    metric,
                    reference: what.map(|cores| StoredReference {
                        reference: r#"{"kind":"uniform"}"#.into(),
                        what: TrainData { cores },
                    }),
                    held: held
                        .into_iter()
                        .map(|(weight, phi)| StoredHeld { weight, phi })
                        .collect(),
                }
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any bytes, with or without the magic, are a snapshot or an error; a snapshot read
    /// writes back to bytes that read the same.
    #[test]
    fn any_bytes_are_a_snapshot_or_an_error(
        magic in any::<bool>(),
        body in prop::collection::vec(any::<u8>(), 0..400),
    ) {
        let mut bytes = if magic { SNAPSHOT_MAGIC.to_vec() } else { Vec::new() };
        bytes.extend(body);
        if let Ok(snap) = SnapshotFile::from_bytes(&bytes) {
            let _ = snap.tt_state();
            let again = snap.to_bytes().unwrap();
            let back = SnapshotFile::from_bytes(&again).unwrap();
            prop_assert_eq!(back.to_bytes().unwrap(), again);
        }
    }

    /// A snapshot survives its bytes, and any corruption of them is a snapshot or an error.
    #[test]
    fn a_snapshot_flipped_or_cut_anywhere_is_a_snapshot_or_an_error(
        snap in snapshot(),
        at in any::<prop::sample::Index>(),
        flip in any::<u8>(),
        cut in any::<bool>(),
    ) {
        let mut bytes = snap.to_bytes().unwrap();
        let back = SnapshotFile::from_bytes(&bytes).unwrap();
        prop_assert_eq!(back.to_bytes().unwrap(), bytes.clone());
        let i = at.index(bytes.len());
        if cut {
            bytes.truncate(i);
            prop_assert!(SnapshotFile::from_bytes(&bytes).is_err());
        } else {
            bytes[i] ^= flip;
            let _ = SnapshotFile::from_bytes(&bytes);
        }
    }

    /// Any payload in a frame with a correct CRC is a record or nothing; a record is the
    /// payload's only reading (it frames back to the same bytes).
    #[test]
    fn any_framed_payload_is_a_record_or_nothing(
        payload in prop::collection::vec(any::<u8>(), 0..200),
        keep_crc in any::<bool>(),
    ) {
        let mut bytes = (payload.len() as u32).to_le_bytes().to_vec();
        bytes.extend(0u32.to_le_bytes());
        bytes.extend(&payload);
        fix_crcs(&mut bytes, u8::from(keep_crc));
        if let Some((rec, used)) = parse_record(&bytes) {
            prop_assert_eq!(used, bytes.len());
            prop_assert_eq!(&frames(&[rec])[0], &bytes);
        }
        // And unframed bytes, too.
        let _ = parse_record(&payload);
    }

    /// A log of valid records cut anywhere (a crash mid-append) reads back exactly the
    /// records written whole, and the cut is made durable: the file then ends there.
    #[test]
    fn a_log_cut_anywhere_reads_back_its_whole_records(
        records in prop::collection::vec(record(), 0..6),
        at in any::<prop::sample::Index>(),
    ) {
        let framed = frames(&records);
        let all: Vec<u8> = framed.concat();
        let cut = at.index(all.len() + 1);
        let dir = SessionDir::at(tmpdir("cut"));
        let path = dir.path().join(format!("wal-{:020}.log", 0));
        fs::write(&path, &all[..cut]).unwrap();
        let got = dir.read_wal().unwrap();
        let mut whole = 0;
        let mut end = 0;
        for f in &framed {
            if end + f.len() > cut {
                break;
            }
            end += f.len();
            whole += 1;
        }
        prop_assert_eq!(frames(&got), framed[..whole].to_vec());
        prop_assert_eq!(fs::metadata(&path).unwrap().len(), end as u64);
        prop_assert_eq!(frames(&dir.read_wal().unwrap()), framed[..whole].to_vec());
    }

    /// Any bytes in one to three log files read as records or an error, and a log that read
    /// once reads again the same (the torn tail it cut off stays cut off).
    #[test]
    fn any_log_files_read_or_fail_and_read_the_same_twice(
        files in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..120), 1..4),
        keep in any::<u8>(),
    ) {
        let dir = SessionDir::at(tmpdir("any"));
        for (i, mut bytes) in files.into_iter().enumerate() {
            fix_crcs(&mut bytes, keep);
            fs::write(dir.path().join(format!("wal-{:020}.log", 10 * i)), bytes).unwrap();
        }
        if let Ok(first) = dir.read_wal() {
            prop_assert_eq!(frames(&dir.read_wal().unwrap()), frames(&first));
        }
    }

    /// Any bytes as `create.json` and `what.bin` are a session's files or an error.
    #[test]
    fn any_session_files_load_or_fail(
        create in prop_oneof![
            Just(CREATE_JSON.as_bytes().to_vec()),
            prop::collection::vec(any::<u8>(), 0..200),
        ],
        what in prop::collection::vec(any::<u8>(), 0..200),
    ) {
        let dir = SessionDir::at(tmpdir("load"));
        fs::write(dir.path().join("create.json"), create).unwrap();
        fs::write(dir.path().join("what.bin"), what).unwrap();
        if let Ok((_, what)) = dir.load() {
            let _ = what.what.train();
        }
    }
}
