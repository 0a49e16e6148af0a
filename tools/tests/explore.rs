//! `ergodic explore` and `ergodic preprocess` on a good spec: the trajectory, the speed
//! units, the NumPy cores, the closed-form method.

use crate::common::{GOOD, bin, explore_cmd, ok, read_csv, tmpdir, write};

#[test]
fn explore_writes_the_trajectory_for_both_controllers() {
    let dir = tmpdir("explore");
    let spec = write(&dir, "spec.toml", GOOD);
    for dense in [false, true] {
        let out = dir.join(format!("traj-{dense}.csv"));
        let mut cmd = explore_cmd(&spec, 300, &out);
        if dense {
            cmd.arg("--dense");
        }
        let o = cmd.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(stdout.contains("mean step"), "{stdout}");
        if !dense {
            assert!(
                stdout.contains("W-hat by quadrature, 16 nodes per axis: ranks")
                    && stdout.contains("preprocessing"),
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
    let o = explore_cmd(&spec, 300, &out).output().unwrap();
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
        let o = explore_cmd(&spec, 200, &out).output().unwrap();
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

/// Nodes that miss most of the mixture's mass are the user's choice, but said: explore runs
/// and warns, naming the nodes given and those that would do; the nodes it used are printed.
#[test]
fn explore_warns_of_quadrature_nodes_that_miss_the_mixture() {
    let dir = tmpdir("quadrature-warning");
    for (nodes, warned) in [(2, true), (16, false)] {
        let text = GOOD.replace("quadrature = 16", &format!("quadrature = {nodes}"));
        let spec = write(&dir, &format!("q{nodes}.toml"), &text);
        let o = explore_cmd(&spec, 5, &dir.join("t.csv")).output().unwrap();
        let (out, err) = (
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr),
        );
        assert!(o.status.success(), "{err}");
        let line = format!("W-hat by quadrature, {nodes} nodes per axis");
        assert!(out.contains(&line), "{out}");
        assert_eq!(
            err.contains("warning: ") && err.contains("q2.toml: basis.quadrature = 2:"),
            warned,
            "{err}"
        );
        if warned {
            assert!(
                err.contains("mass on axis 0 wrong") && err.contains("= 20 resolves"),
                "{err}"
            );
        }
    }
}

/// Samples outside the box run (a demonstration strays past an edge) but are said, with
/// how many and the first; samples inside are not.
#[test]
fn explore_warns_of_samples_outside_the_domain() {
    let dir = tmpdir("samples-outside");
    let reference = GOOD
        .split("[reference]")
        .nth(1)
        .and_then(|r| r.split("[controller]").next())
        .unwrap();
    for (name, rows, warned) in [
        ("inside", "0.4,0.3\n1.5,0.7\n0.6,0.2\n1.3,0.8\n", false),
        ("outside", "0.4,0.3\n1500,700\n0.6,0.2\n1.3,0.8\n", true),
    ] {
        std::fs::write(dir.join(format!("{name}.csv")), rows).unwrap();
        let text = GOOD.replace(
            reference,
            &format!("\nkind = \"samples\"\nfile = \"{name}.csv\"\ncomponents = 2\n\n"),
        );
        let spec = write(&dir, &format!("{name}.toml"), &text);
        let o = explore_cmd(&spec, 5, &dir.join("t.csv")).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{err}");
        assert_eq!(err.contains("warning: "), warned, "{name}: {err}");
        if warned {
            assert!(
                err.contains("reference.samples: 1 of 4 rows lies outside the domain")
                    && err.contains("samples[1], has x0 = 1500 against [0, 2]"),
                "{err}"
            );
        }
    }
}

/// A box of 1e-6 and a time step of 1e-7 keep their digits in the CSV: t rises every row
/// and x has nine significant digits of its side (with fixed 6 and 9 decimals, t read 0 for
/// the first rows and x kept three digits).
#[test]
fn a_tiny_box_and_time_step_keep_their_digits_in_the_csv() {
    let dir = tmpdir("tiny-box");
    let spec = write(
        &dir,
        "tiny.toml",
        "[domain]\nlower = [0.0, 0.0]\nupper = [1e-6, 2e-6]\n[basis]\nk = 4\n\
         [reference]\nkind = \"uniform\"\n[controller]\nu_max = 0.5\n\
         speed_units = \"unit_box\"\ndt = 1e-7\nx0 = [5e-7, 1e-6]\n",
    );
    let out = dir.join("t.csv");
    ok(explore_cmd(&spec, 20, &out).output().unwrap());
    let (_, rows) = read_csv(&out);
    for w in rows.windows(2) {
        assert!(w[1][1] > w[0][1], "t: {} then {}", w[0][1], w[1][1]);
        assert!(
            (w[1][1] - w[0][1] - 1e-7).abs() < 1e-9,
            "t step {}",
            w[1][1] - w[0][1]
        );
    }
    // x0 moves 0.5 sides a second: 5e-8 of a side a step, which nine digits of the side show.
    let x0: std::collections::BTreeSet<u64> = rows.iter().map(|r| r[2].to_bits()).collect();
    assert!(x0.len() > 10, "{} distinct x0 in 20 rows", x0.len());
}

/// Output read by a pipe that closes early (`ergodic explore ... | head -1`) ends the run as
/// SIGPIPE ends other tools, status 141, without a panic's message and backtrace.
#[test]
fn explore_into_a_closed_pipe_exits_quietly() {
    use std::io::{BufRead, BufReader};
    let dir = tmpdir("pipe");
    let spec = write(&dir, "spec.toml", GOOD);
    // Enough steps that the summary is printed well after the reader has gone.
    let mut child = explore_cmd(&spec, 20_000, &dir.join("traj.csv"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert!(!first.is_empty());
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(o.status.code(), Some(141), "{stderr}");
}

/// `controller.product_tolerance` reaches the controller: tighter, the reference products the
/// law steers by keep more of W-hat (a larger rank of Lambda (.) W-hat than the default's).
#[test]
fn the_product_tolerance_of_a_spec_sets_the_reference_products_ranks() {
    let dir = tmpdir("product-tolerance");
    let g_rank = |name: &str, extra: &str| -> usize {
        let spec = write(
            &dir,
            name,
            &GOOD.replace("dt = 0.01", &format!("dt = 0.01\n{extra}")),
        );
        let o = explore_cmd(&spec, 5, &dir.join("t.csv")).output().unwrap();
        let out = String::from_utf8_lossy(&o.stdout).to_string();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let line = out
            .lines()
            .find(|l| l.starts_with("max ranks:"))
            .unwrap_or_else(|| panic!("{out}"));
        line.rsplit(' ').next().unwrap().parse().unwrap()
    };
    let default = g_rank("default.toml", "");
    let named = g_rank("same.toml", "product_tolerance = 1e-3");
    let tight = g_rank("tight.toml", "product_tolerance = 1e-8");
    assert_eq!(default, named);
    assert!(tight > default, "{tight} against {default}");
}
