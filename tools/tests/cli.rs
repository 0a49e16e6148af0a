//! The `ergodic` binary end to end: explore, preprocess, and every kind of bad spec.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ergodic"))
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ergodic-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

const GOOD: &str = r#"
[domain]
lower = [0.0, 0.0]
upper = [2.0, 1.0]

[basis]
k = 8
quadrature = 16

[reference]
kind = "gmm"
weights = [0.6, 0.4]
means = [[0.5, 0.3], [1.4, 0.7]]
covariances = [[[0.02, 0.0], [0.0, 0.01]], [[0.04, 0.0], [0.0, 0.008]]]

[controller]
u_max = 0.2
dt = 0.01
x0 = [1.0, 0.5]
"#;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn read_csv(p: &Path) -> (String, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    (header, rows)
}

#[test]
fn explore_writes_the_trajectory_for_both_controllers() {
    let dir = tmpdir("explore");
    let spec = write(&dir, "spec.toml", GOOD);
    for dense in [false, true] {
        let out = dir.join(format!("traj-{dense}.csv"));
        let mut cmd = bin();
        cmd.arg("explore")
            .arg(&spec)
            .args(["--steps", "300", "--out"])
            .arg(&out);
        if dense {
            cmd.arg("--dense");
        }
        let o = cmd.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(stdout.contains("mean step"), "{stdout}");
        if !dense {
            assert!(
                stdout.contains("W-hat: ranks") && stdout.contains("preprocessing"),
                "{stdout}"
            );
        }
        let (header, rows) = read_csv(&out);
        assert_eq!(header, "step,t,x0,x1,metric");
        assert_eq!(rows.len(), 300);
        assert_eq!(rows[0][2..4], [1.0, 0.5]);
        for (s, r) in rows.iter().enumerate() {
            assert_eq!(r[0], s as f64);
            assert!((r[1] - s as f64 * 0.01).abs() < 1e-9);
            assert!((0.0..=2.0).contains(&r[2]) && (0.0..=1.0).contains(&r[3]));
            assert!(r[4].is_finite() && r[4] >= 0.0);
        }
        // consecutive points are u_max * dt apart (or less, at a face); the CSV keeps 9
        // decimals, hence the 1e-8 slack
        for w in rows.windows(2) {
            let step = (w[1][2] - w[0][2]).hypot(w[1][3] - w[0][3]);
            assert!(step <= 0.2 * 0.01 + 1e-8, "step {step}");
        }
    }
}

#[test]
fn unit_box_speed_measures_each_step_in_box_sides() {
    // GOOD's box is 2 x 1: in box sides every step is u_max * dt, so the long side's steps
    // are up to twice what domain units would allow.
    let dir = tmpdir("unit-box");
    let spec = write(
        &dir,
        "spec.toml",
        &GOOD.replace("dt = 0.01", "dt = 0.01\nspeed_units = \"unit_box\""),
    );
    let out = dir.join("traj.csv");
    let o = bin()
        .arg("explore")
        .arg(&spec)
        .args(["--steps", "300", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (_, rows) = read_csv(&out);
    let mut longest = 0.0f64;
    for w in rows.windows(2) {
        let in_sides = ((w[1][2] - w[0][2]) / 2.0).hypot(w[1][3] - w[0][3]);
        assert!(in_sides <= 0.2 * 0.01 + 1e-8, "step {in_sides} box sides");
        longest = longest.max((w[1][2] - w[0][2]).hypot(w[1][3] - w[0][3]));
    }
    assert!(
        longest > 0.2 * 0.01 * 1.5,
        "longest step {longest} in domain units"
    );
}

#[test]
fn preprocess_writes_numpy_cores_of_the_cosine_transform() {
    let dir = tmpdir("preprocess");
    let spec = write(&dir, "spec.toml", GOOD);
    let out = dir.join("coeffs.npz");
    let o = bin()
        .arg("preprocess")
        .arg(&spec)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut zip = zip::ZipArchive::new(std::fs::File::open(&out).unwrap()).unwrap();
    let mut cores = Vec::new();
    for i in 0..2 {
        let mut f = zip.by_name(&format!("core_{i}.npy")).unwrap();
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(&mut f, &mut bytes).unwrap();
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        let header = std::str::from_utf8(&bytes[10..10 + hlen])
            .unwrap()
            .to_string();
        let data: Vec<f64> = bytes[10 + hlen..]
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect();
        cores.push((header, data));
    }
    // shapes (1, 8, r) and (r, 8, 1)
    let r = cores[0].1.len() / 8;
    assert!(
        cores[0].0.contains(&format!("'shape': (1, 8, {r})")),
        "{}",
        cores[0].0
    );
    assert!(
        cores[1].0.contains(&format!("'shape': ({r}, 8, 1)")),
        "{}",
        cores[1].0
    );
    // W_(0,0) = integral of P over the box = 1; W_(1,0) = E[cos(pi x / 2)] for the mixture.
    let w = |k0: usize, k1: usize| -> f64 {
        (0..r)
            .map(|a| cores[0].1[k0 * r + a] * cores[1].1[a * 8 + k1])
            .sum()
    };
    assert!((w(0, 0) - 1.0).abs() < 1e-9, "W_00 = {}", w(0, 0));
    let pi = std::f64::consts::PI;
    // cos(pi x / L) with L = 2 along axis 0: E cos(a x) = cos(a mu) exp(-a^2 s^2 / 2).
    let a = pi / 2.0;
    let want = 0.6 * (a * 0.5).cos() * (-a * a * 0.02 / 2.0).exp()
        + 0.4 * (a * 1.4).cos() * (-a * a * 0.04 / 2.0).exp();
    // The mixture's tails outside the box are ~1e-3 of its mass, so 5e-3 absolute.
    assert!(
        (w(1, 0) - want).abs() < 5e-3,
        "W_10 = {} vs {want}",
        w(1, 0)
    );
}

fn run_bad(dir: &Path, name: &str, text: &str, extra: &[&str]) -> Output {
    let spec = write(dir, name, text);
    let o = bin()
        .arg("explore")
        .arg(&spec)
        .args(["--steps", "10", "--out"])
        .arg(dir.join("t.csv"))
        .args(extra)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{name}: should fail");
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    o
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn bad_specs_fail_with_the_field_and_the_value() {
    let dir = tmpdir("bad");
    let cases: Vec<(&str, String, &[&str], &[&str])> = vec![
        (
            "non-pd",
            GOOD.replace("[[0.02, 0.0], [0.0, 0.01]]", "[[0.01, 0.02], [0.02, 0.01]]"),
            &[],
            &["reference.covariances[0]", "positive-definite", "0.02"],
        ),
        (
            "nan",
            GOOD.replace("means = [[0.5, 0.3]", "means = [[nan, 0.3]"),
            &[],
            &["reference.means[0]", "finite"],
        ),
        (
            "dims",
            GOOD.replace("x0 = [1.0, 0.5]", "x0 = [1.0, 0.5, 0.1]"),
            &[],
            &["controller.x0", "3 entries"],
        ),
        (
            "mean-dims",
            GOOD.replace("[1.4, 0.7]]", "[1.4]]"),
            &[],
            &["reference.means[1]", "1 entries"],
        ),
        (
            "outside",
            GOOD.replace("x0 = [1.0, 0.5]", "x0 = [2.5, 0.5]"),
            &[],
            &["controller.x0[0]", "2.5", "outside"],
        ),
        (
            "k0",
            GOOD.replace("k = 8", "k = 0"),
            &[],
            &["basis.k[0]", "= 0"],
        ),
        (
            "weights",
            GOOD.replace("[0.6, 0.4]", "[0.6, 0.6]"),
            &[],
            &["reference.weights", "sum"],
        ),
        (
            "unknown-key",
            GOOD.replace("dt = 0.01", "dt = 0.01\nspeed = 3"),
            &[],
            &["speed"],
        ),
        (
            "speed-units",
            GOOD.replace("dt = 0.01", "dt = 0.01\nspeed_units = \"furlongs\""),
            &[],
            &["speed_units", "furlongs", "unit_box"],
        ),
        (
            "dense-limit",
            GOOD.replace("k = 8", "k = 200"),
            &["--dense", "--dense-limit-mib", "1"],
            &["bytes", "limit"],
        ),
    ];
    for (name, text, extra, needles) in &cases {
        let o = run_bad(&dir, &format!("{name}.toml"), text, extra);
        let e = stderr(&o);
        for n in *needles {
            assert!(e.contains(n), "{name}: stderr lacks {n:?}: {e}");
        }
    }
    // An unreadable samples file.
    let samples = GOOD.replace(
        "kind = \"gmm\"\nweights = [0.6, 0.4]\nmeans = [[0.5, 0.3], [1.4, 0.7]]\ncovariances = [[[0.02, 0.0], [0.0, 0.01]], [[0.04, 0.0], [0.0, 0.008]]]",
        "kind = \"samples\"\nfile = \"missing.csv\"",
    );
    let o = run_bad(&dir, "samples.toml", &samples, &[]);
    let e = stderr(&o);
    assert!(
        e.contains("reference.file") && e.contains("missing.csv"),
        "{e}"
    );
    // A samples file with a bad row names the line.
    std::fs::write(dir.join("bad.csv"), "x,y\n0.1,0.2\n0.3,abc\n").unwrap();
    let o = run_bad(
        &dir,
        "samples2.toml",
        &samples.replace("missing.csv", "bad.csv"),
        &[],
    );
    assert!(stderr(&o).contains("line 3"), "{}", stderr(&o));
    // A spec file that does not exist.
    let o = bin()
        .args(["explore", "/nonexistent/spec.toml"])
        .output()
        .unwrap();
    assert!(!o.status.success() && stderr(&o).contains("/nonexistent/spec.toml"));
}

mod replay {
    //! `ergodic replay` over recordings written by the daemon's own session and recorder.

    use super::*;
    use std::io::{Read, Write};
    use std::sync::Arc;

    use ergodic_daemon::recording::{RecordingSettings, Recordings};
    use ergodic_session::{Seen, Session, compute_what};
    use ergodic_daemon::stats::{Counters, SystemClock};
    use ergodic_protocol::recording::{RecordLine, RecordReset, RecordStep, parse_part_name};
    use ergodic_protocol::{CreateSession, Limits, Observation, State, check_create};

    fn request() -> CreateSession {
        serde_json::from_str(
            r#"{"session": "arm", "orientation": null, "spec": {
                "domain": {"lower": [0.0, 0.0], "upper": [2.0, 1.0]},
                "basis": {"k": 6, "quadrature": 12},
                "reference": {"kind": "gmm", "weights": [0.6, 0.4],
                    "means": [[0.5, 0.3], [1.4, 0.7]],
                    "covariances": [[[0.02, 0.0], [0.0, 0.01]], [[0.04, 0.0], [0.0, 0.008]]]},
                "controller": {"u_max": 0.2, "dt": 0.01, "x0": [1.0, 0.5]}}}"#,
        )
        .unwrap()
    }

    /// Runs a session as the daemon's worker does (two agents taking turns, a reset after
    /// `steps / 2`), recording it in `dir` in parts of `max_file_bytes`, gzipped; part 0.
    fn record(dir: &Path, steps: u64, max_file_bytes: u64) -> PathBuf {
        let _ = std::fs::remove_dir_all(dir);
        let req = request();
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

    /// A 2D session's recording of `steps` steps in 4 MiB parts, for measuring.
    pub fn record_for_measure(dir: &Path, steps: u64) -> PathBuf {
        record(dir, steps, 4 << 20)
    }

    /// A part's text, decompressed.
    pub fn text_of(p: &Path) -> String {
        text(p)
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
        let out = replay(&first);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{stdout}{}",
            String::from_utf8_lossy(&out.stderr)
        );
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
}

/// Issue 18, defect 2: `method = "closed_form"` with more quadrature nodes than K (GOOD has
/// K = 8, N = 16; the default max(2K, 16) always has more) failed with "seed pivot 1 = ...
/// does not fit shape [8, 8]". It now explores, and its W-hat agrees with method 2's: the
/// first step's metric (dominated by |W-hat|^2) is the same to 1 %.
#[test]
fn explore_works_with_the_closed_form_method() {
    let dir = tmpdir("closed-form");
    let closed = GOOD.replace(
        "quadrature = 16",
        "quadrature = 16\nmethod = \"closed_form\"",
    );
    assert_ne!(closed, GOOD);
    let mut first = Vec::new();
    for (name, text) in [("closed.toml", closed.as_str()), ("quad.toml", GOOD)] {
        let spec = write(&dir, name, text);
        let out = dir.join(format!("{name}.csv"));
        let o = bin()
            .arg("explore")
            .arg(&spec)
            .args(["--steps", "200", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let (_, rows) = read_csv(&out);
        assert_eq!(rows.len(), 200);
        assert!(rows.iter().all(|r| r[4].is_finite() && r[4] >= 0.0));
        first.push(rows[0][4]);
    }
    assert!(
        (first[0] - first[1]).abs() <= 1e-2 * first[1],
        "first metric: closed form {} vs quadrature {}",
        first[0],
        first[1]
    );
}

/// Recording sizes: `cargo test -p ergodic-tools --test cli measure_recording -- --ignored
/// --nocapture`.
#[test]
#[ignore]
fn measure_recording_sizes() {
    use std::io::Write;
    let dir = tmpdir("replay-measure");
    let steps = 20_000;
    let first = replay::record_for_measure(&dir.join("rec"), steps);
    let _ = first;
    let mut plain = Vec::new();
    let mut gz = 0u64;
    for p in std::fs::read_dir(dir.join("rec")).unwrap() {
        let p = p.unwrap().path();
        gz += std::fs::metadata(&p).unwrap().len();
        plain.extend_from_slice(replay::text_of(&p).as_bytes());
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
