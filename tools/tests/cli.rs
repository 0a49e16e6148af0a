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
