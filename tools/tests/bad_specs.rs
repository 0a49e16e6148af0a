//! `ergodic explore` on every kind of bad spec: it fails, naming the field and the value,
//! and never panics.

use std::path::Path;
use std::process::Output;

use crate::common::{GOOD, bin, explore_cmd, tmpdir, write};

fn run_bad(dir: &Path, name: &str, text: &str, extra: &[&str]) -> Output {
    let spec = write(dir, name, text);
    let out = dir.join("t.csv");
    let o = explore_cmd(&spec, 10, &out).args(extra).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{name}: should fail");
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    // Refused before a step, it leaves no trajectory (not even an empty one).
    assert!(!out.exists(), "{name}: left {}", out.display());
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
            "default-damping-out-of-range",
            GOOD.replace(
                "x0 = [1.0, 0.5]",
                "x0 = [1.0, 0.5]\ndynamics = \"second_order\"\na_max = 1e-9",
            ),
            &[],
            &[
                "controller.a_max = 0.000000001",
                "default damping",
                "a damping",
            ],
        ),
        (
            "empty-mixture",
            GOOD.replace("weights = [0.6, 0.4]", "weights = []")
                .replace("means = [[0.5, 0.3], [1.4, 0.7]]", "means = []")
                .replace(
                    "covariances = [[[0.02, 0.0], [0.0, 0.01]], [[0.04, 0.0], [0.0, 0.008]]]",
                    "covariances = []",
                ),
            &[],
            &["reference.weights = []", "no components"],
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
            "metric-every",
            GOOD.replace("dt = 0.01", "dt = 0.01\nmetric_every = 0"),
            &[],
            &["controller.metric_every", "0", ">= 1"],
        ),
        (
            "product-tolerance",
            GOOD.replace("dt = 0.01", "dt = 0.01\nproduct_tolerance = 0.5"),
            &[],
            &["controller.product_tolerance", "0.5", "[1e-12, 1e-1]"],
        ),
        (
            "product-tolerance-zero",
            GOOD.replace("dt = 0.01", "dt = 0.01\nproduct_tolerance = 0.0"),
            &[],
            &["controller.product_tolerance", "0", "[1e-12, 1e-1]"],
        ),
        (
            "update",
            GOOD.replace("dt = 0.01", "dt = 0.01\nupdate = \"quick\""),
            &[],
            &["update", "quick", "reference"],
        ),
        (
            "second-order-without-a-max",
            GOOD.replace("dt = 0.01", "dt = 0.01\ndynamics = \"second_order\""),
            &[],
            &["controller.a_max", "missing", "second_order"],
        ),
        (
            "a-max-with-first-order",
            GOOD.replace("dt = 0.01", "dt = 0.01\na_max = 2.0"),
            &[],
            &["controller.a_max", "2", "only with dynamics"],
        ),
        (
            "negative-damping",
            GOOD.replace(
                "dt = 0.01",
                "dt = 0.01\ndynamics = \"second_order\"\na_max = 2.0\ndamping = -1.0",
            ),
            &[],
            &["controller.damping", "-1", ">= 0"],
        ),
        (
            "dynamics",
            GOOD.replace("dt = 0.01", "dt = 0.01\ndynamics = \"third_order\""),
            &[],
            &["dynamics", "third_order", "second_order"],
        ),
        (
            "uniform-with-fields",
            GOOD.replace("kind = \"gmm\"", "kind = \"uniform\""),
            &[],
            &["unknown field", "[reference]"],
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
        // Values as the spec writes them, not as Rust prints its types.
        assert!(!e.contains("Some(") && !e.contains(" = :"), "{name}: {e}");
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
    // An output that cannot be created is said before preprocessing, not after.
    let spec = write(&dir, "good.toml", GOOD);
    let o = explore_cmd(&spec, 10, Path::new("/nonexistent/t.csv"))
        .output()
        .unwrap();
    assert!(!o.status.success() && stderr(&o).contains("cannot create /nonexistent/t.csv"));
    assert!(
        !String::from_utf8_lossy(&o.stdout).contains("W-hat"),
        "preprocessed first"
    );
    let o = bin()
        .args(["preprocess"])
        .arg(&spec)
        .args(["--out", "/nonexistent/w.npz"])
        .output()
        .unwrap();
    assert!(!o.status.success() && stderr(&o).contains("cannot create /nonexistent/w.npz"));
    assert!(
        !String::from_utf8_lossy(&o.stdout).contains("W-hat"),
        "preprocessed first"
    );
    // A run that fails in preprocessing leaves an earlier output as it was.
    let kept = dir.join("kept.csv");
    std::fs::write(&kept, "an earlier run\n").unwrap();
    let big = write(&dir, "big.toml", &GOOD.replace("k = 8", "k = 200"));
    let o = explore_cmd(&big, 10, &kept)
        .args(["--dense", "--dense-limit-mib", "1"])
        .output()
        .unwrap();
    assert!(
        !o.status.success() && stderr(&o).contains("limit"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read_to_string(&kept).unwrap(), "an earlier run\n");
    // A spec file that does not exist.
    let o = bin()
        .args(["explore", "/nonexistent/spec.toml"])
        .output()
        .unwrap();
    assert!(!o.status.success() && stderr(&o).contains("/nonexistent/spec.toml"));
}
