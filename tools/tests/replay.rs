//! `ergodic replay` over recordings written by the session model and the daemon's recorder.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::Arc;

use ergodic_daemon::recording::{RecordingSettings, Recordings};
use ergodic_daemon::stats::{Counters, SystemClock};
use ergodic_protocol::recording::{RecordLine, RecordReset, RecordStep, parse_part_name};
use ergodic_protocol::{CreateSession, Limits, Observation, State, check_create};
use ergodic_session::{Seen, Session, compute_what};

use crate::common::{bin, ok, tmpdir};

/// The metric every 3rd step, so a replay must follow the schedule across the reset too.
fn request() -> CreateSession {
    request_with(None)
}

/// [`request`] with its `[controller] update` set.
fn request_with(update: Option<ergodic_engine::control::WUpdate>) -> CreateSession {
    let mut req: CreateSession = serde_json::from_str(
        r#"{"session": "arm", "orientation": null, "spec": {
            "domain": {"lower": [0.0, 0.0], "upper": [2.0, 1.0]},
            "basis": {"k": 6, "quadrature": 12},
            "reference": {"kind": "gmm", "weights": [0.6, 0.4],
                "means": [[0.5, 0.3], [1.4, 0.7]],
                "covariances": [[[0.02, 0.0], [0.0, 0.01]], [[0.04, 0.0], [0.0, 0.008]]]},
            "controller": {"u_max": 0.2, "dt": 0.01, "x0": [1.0, 0.5], "metric_every": 3}}}"#,
    )
    .unwrap();
    req.spec.controller.update = update;
    req
}

/// Runs a session as the daemon's worker does (two agents taking turns, a reset after
/// `steps / 2`), recording it in `dir` in parts of `max_file_bytes`, gzipped; part 0.
fn record(dir: &Path, steps: u64, max_file_bytes: u64) -> PathBuf {
    record_with(dir, steps, max_file_bytes, request())
}

/// [`record`] of a given request.
fn record_with(dir: &Path, steps: u64, max_file_bytes: u64, request: CreateSession) -> PathBuf {
    let _ = std::fs::remove_dir_all(dir);
    // Stored as the daemon stores a new request: with its update method named.
    let req = ergodic_session::pin_new(request);
    let checked = check_create(&req, &Limits::default()).unwrap();
    let (what, us) = compute_what(&checked, &ergodic_engine::cancel::Cancel::new()).unwrap();
    let mut session = Session::new(checked, req.clone(), what, us).unwrap();
    let settings = RecordingSettings {
        max_file_bytes,
        compress: true,
        ..RecordingSettings::default()
    };
    let recs = Recordings::new(
        dir.to_path_buf(),
        settings,
        Arc::new(SystemClock),
        Arc::new(Counters::default()),
    );
    let mut rec = recs.create(&req).unwrap();
    let mut x = [vec![1.0, 0.5], vec![0.4, 0.2]];
    let mut index = 0;
    let put = |rec: &mut ergodic_daemon::recording::Recorder, line: RecordLine| {
        let mut v = serde_json::to_vec(&line).unwrap();
        v.push(b'\n');
        rec.append(line.index().unwrap(), &v).unwrap();
    };
    for i in 0..steps {
        if i == steps / 2 {
            session.reset();
            put(
                &mut rec,
                RecordLine::Reset(RecordReset {
                    index,
                    daemon_ns: 1,
                }),
            );
            index += 1;
        }
        let agent = (i % 2) as u32;
        let state = State {
            session: "arm".into(),
            agent,
            seq: i / 2,
            stamp_ns: 1_000 + i,
            observation: Observation::Point(x[agent as usize].clone()),
            velocity: None,
        };
        assert!(matches!(session.seen(&state), Seen::New));
        let point = session.check(&state).unwrap();
        let mut command = session
            .apply(
                agent,
                state.seq,
                state.stamp_ns,
                Some(&state.observation),
                &point,
            )
            .unwrap()
            .clone();
        command.compute_us = 7;
        x[agent as usize] = command.next.clone();
        let daemon_ns = 1_700_000_000_000_000_000 + i;
        put(
            &mut rec,
            RecordLine::Step(RecordStep {
                index,
                daemon_ns,
                state,
                point,
                command,
            }),
        );
        index += 1;
    }
    let first = rec.first_part();
    rec.finish();
    first
}

fn replay(first: &Path) -> Output {
    bin()
        .args(["replay", first.to_str().unwrap(), "--verify"])
        .output()
        .unwrap()
}

/// The files in `dir`, by part number.
fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort_by_key(|p| number(p));
    v
}

fn number(p: &Path) -> u64 {
    parse_part_name(p.file_name().unwrap().to_str().unwrap())
        .unwrap()
        .part
}

fn part0(dir: &Path) -> PathBuf {
    files(dir).into_iter().find(|p| number(p) == 0).unwrap()
}

fn text(p: &Path) -> String {
    let mut s = String::new();
    if p.extension().is_some_and(|e| e == "gz") {
        flate2::read::MultiGzDecoder::new(std::fs::File::open(p).unwrap())
            .read_to_string(&mut s)
            .unwrap();
    } else {
        s = std::fs::read_to_string(p).unwrap();
    }
    s
}

/// Rewrites record `index` with `change` (the part it is in is written back plain, its
/// gzipped form removed); the file it was in.
fn tamper(dir: &Path, index: u64, change: impl Fn(&mut serde_json::Value)) -> PathBuf {
    for p in files(dir) {
        let body = text(&p);
        let mut lines: Vec<String> = body.lines().map(str::to_string).collect();
        let Some(at) = lines.iter().position(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["step"]["index"] == index || v["reset"]["index"] == index
        }) else {
            continue;
        };
        let mut v: serde_json::Value = serde_json::from_str(&lines[at]).unwrap();
        change(&mut v);
        let changed = serde_json::to_string(&v).unwrap();
        assert_ne!(changed, lines[at], "the change changed nothing");
        lines[at] = changed;
        let plain = PathBuf::from(p.to_str().unwrap().trim_end_matches(".gz"));
        std::fs::remove_file(&p).unwrap();
        let mut f = std::fs::File::create(&plain).unwrap();
        f.write_all((lines.join("\n") + "\n").as_bytes()).unwrap();
        return plain;
    }
    panic!("no record {index}");
}

fn nudge(v: &mut serde_json::Value) {
    let x = v.as_f64().unwrap();
    *v = serde_json::json!(f64::from_bits(x.to_bits() + 1));
}

#[test]
fn a_rotated_gzipped_series_replays_as_one_recording_bit_for_bit() {
    let dir = tmpdir("replay-series");
    let first = record(&dir.join("rec"), 240, 8192);
    let parts = files(&dir.join("rec"));
    assert!(parts.len() >= 8, "{parts:?}");
    let gz = parts
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "gz"));
    assert_eq!(gz.count(), parts.len() - 1, "{parts:?}");
    let stdout = ok(replay(&first));
    assert!(
        stdout.contains(&format!(
            "240 steps and 1 resets replayed from {} parts",
            parts.len()
        )),
        "{stdout}"
    );
    // Any part names the series.
    assert!(replay(&parts[3]).status.success());
}

/// A batched session (the default: its samples held between folds, its metric as of the
/// last fold) and a fast one replay bit for bit: 300 steps, so that folds, held samples and
/// the reset all occur.
#[test]
fn batched_and_fast_recordings_replay_bit_for_bit() {
    use ergodic_engine::control::WUpdate;
    for update in [WUpdate::Batched, WUpdate::Fast] {
        let dir = tmpdir(&format!("replay-{update:?}"));
        let first = record_with(&dir.join("rec"), 300, 4 << 20, request_with(Some(update)));
        let stdout = ok(replay(&first));
        assert!(
            stdout.contains("300 steps and 1 resets replayed"),
            "{update:?}: {stdout}"
        );
    }
}

#[test]
fn verify_names_the_record_and_field_of_every_kind_of_tampering() {
    let dir = tmpdir("replay-tamper");
    let good = dir.join("good");
    record(&good, 120, 8192);
    // Record 81 is agent 0's step 40 (after the reset at record 60); record 79 is agent
    // 0's step just before it.
    type Change = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, Change, &[&str])> = vec![
        (
            "observation",
            Box::new(|v| nudge(&mut v["step"]["state"]["observation"]["point"][1])),
            &["record 81", "state.observation", "point"],
        ),
        (
            "point",
            Box::new(|v| nudge(&mut v["step"]["point"][0])),
            &["record 81", "point"],
        ),
        (
            "seq",
            Box::new(|v| v["step"]["state"]["seq"] = serde_json::json!(99)),
            &["record 81", "state.seq = 99"],
        ),
        (
            "agent",
            Box::new(|v| v["step"]["state"]["agent"] = serde_json::json!(5)),
            &["record 81", "state.agent = 5"],
        ),
        (
            "stamp_ns",
            Box::new(|v| v["step"]["state"]["stamp_ns"] = serde_json::json!(1)),
            &["record 81", "state.stamp_ns = 1"],
        ),
        (
            "index",
            Box::new(|v| v["step"]["index"] = serde_json::json!(82)),
            &["record 81", "index = 82"],
        ),
        (
            // The seq of agent 0's previous state in state and command alike: the
            // daemon would have refused it as seq_reused.
            "reused seq",
            Box::new(|v| {
                let seq = v["step"]["state"]["seq"].as_u64().unwrap() - 1;
                v["step"]["state"]["seq"] = serde_json::json!(seq);
                v["step"]["command"]["seq"] = serde_json::json!(seq);
            }),
            &["record 81", "state.seq = 39", "seq_reused"],
        ),
        (
            "command",
            Box::new(|v| nudge(&mut v["step"]["command"]["metric"])),
            &["record 81", "the command differs"],
        ),
    ];
    for (what, change, needles) in cases {
        let d = dir.join(what.replace(' ', "-"));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for p in files(&good) {
            std::fs::copy(&p, d.join(p.file_name().unwrap())).unwrap();
        }
        let file = tamper(&d, 81, change);
        let first = part0(&d);
        let out = replay(&first);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{what}: verified after tampering");
        assert!(err.contains(file.to_str().unwrap()), "{what}: {err}");
        for n in needles {
            assert!(err.contains(n), "{what}: {n:?} not in {err}");
        }
    }
    // A retry recorded as a new state: agent 0's record 79 again, as record 81.
    let d = dir.join("retry");
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    for p in files(&good) {
        std::fs::copy(&p, d.join(p.file_name().unwrap())).unwrap();
    }
    let mut prev = serde_json::Value::Null;
    for p in files(&d) {
        for l in text(&p).lines() {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            if v["step"]["index"] == 79 {
                prev = v;
            }
        }
    }
    assert!(!prev.is_null());
    tamper(&d, 81, move |v| {
        *v = prev.clone();
        v["step"]["index"] = serde_json::json!(81);
    });
    let first = part0(&d);
    let out = replay(&first);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("record 81") && err.contains("as a retry"),
        "{err}"
    );
}

#[test]
fn a_series_whose_start_was_pruned_says_so_and_a_missing_part_is_named() {
    let dir = tmpdir("replay-pruned");
    let rec = dir.join("rec");
    let first = record(&rec, 120, 8192);
    let parts = files(&rec);
    // Retention deletes the oldest parts first: part 0 and part 1.
    std::fs::remove_file(&parts[0]).unwrap();
    std::fs::remove_file(&parts[1]).unwrap();
    let out = replay(&parts[2]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    let kept = text(&parts[2]);
    let head: serde_json::Value = serde_json::from_str(kept.lines().next().unwrap()).unwrap();
    let from = head["part"]["first_index"].as_u64().unwrap();
    for n in [
        "deleted by the retention",
        "parts 0 to 1 were deleted",
        &format!("starts at record {from}"),
        "can no longer be replayed or verified",
        first.to_str().unwrap(),
    ] {
        assert!(err.contains(n), "{n:?} not in {err}");
    }
    // A part missing in the middle is named.
    let rec = dir.join("gap");
    let first = record(&rec, 120, 8192);
    let parts = files(&rec);
    std::fs::remove_file(&parts[3]).unwrap();
    let out = replay(&first);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("part 3 of this recording is missing"), "{err}");
}

/// Recording sizes: `cargo test --workspace --test tools measure_recording -- --ignored
/// --nocapture`.
#[test]
#[ignore]
fn measure_recording_sizes() {
    let dir = tmpdir("replay-measure");
    let steps = 20_000;
    let first = record(&dir.join("rec"), steps, 4 << 20);
    let _ = first;
    let mut plain = Vec::new();
    let mut gz = 0u64;
    for p in std::fs::read_dir(dir.join("rec")).unwrap() {
        let p = p.unwrap().path();
        gz += std::fs::metadata(&p).unwrap().len();
        plain.extend_from_slice(text(&p).as_bytes());
    }
    let t = std::time::Instant::now();
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(&plain).unwrap();
    let out = enc.finish().unwrap();
    let s = t.elapsed().as_secs_f64();
    println!(
        "{steps} steps: {} bytes plain ({:.0} per step), {gz} bytes as parts on disk, \
         gzip {:.1}x, {:.0} MB/s to compress",
        plain.len(),
        plain.len() as f64 / steps as f64,
        plain.len() as f64 / out.len() as f64,
        plain.len() as f64 / s / 1e6
    );
}
