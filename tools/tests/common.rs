//! What the tests of the `ergodic` binary share: the binary, a scratch directory, a good spec.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `ergodic` binary built for these tests.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ergodic"))
}

/// `ergodic explore SPEC --steps STEPS --out OUT`, to add to and run.
pub fn explore_cmd(spec: &Path, steps: usize, out: &Path) -> Command {
    let mut cmd = bin();
    cmd.arg("explore")
        .arg(spec)
        .args(["--steps", &steps.to_string(), "--out"])
        .arg(out);
    cmd
}

/// The stdout of a run that must succeed (its output and errors in the message if not).
pub fn ok(out: Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// A scratch directory for one test, unique to this run.
pub fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ergodic-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A valid 2D spec on a 2 x 1 box.
pub const GOOD: &str = r#"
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

/// Writes `text` to `dir/name`; its path.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A CSV file's header and its rows as numbers.
pub fn read_csv(p: &Path) -> (String, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    (header, rows)
}
