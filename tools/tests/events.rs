//! `ergodic explore` with a spec file's `[[events]]`: a look that saw nothing changes the
//! path after its step and not before, a fresh start on a new reference runs as a new run
//! from where the agent was, TT and dense agree across events, and bad events are refused
//! with the file and the field named.

use std::path::Path;

use crate::common::{GOOD, bin, explore_cmd, read_csv, tmpdir, write};

/// A look at the first component's mean, before step 150.
const LOOK: &str = r#"
[[events]]
step = 150
kind = "absence"
center = [0.5, 0.3]
sigma = [0.1, 0.05]
p_detect = 0.9
"#;

/// The moved mixture of [`UPDATE`], as a `[reference]` table.
const MOVED: &str = r#"kind = "gmm"
weights = [0.6, 0.4]
means = [[1.5, 0.3], [0.4, 0.8]]
covariances = [[[0.02, 0.0], [0.0, 0.01]], [[0.04, 0.0], [0.0, 0.008]]]"#;

/// A new reference before step 200, no history kept.
const UPDATE: &str = r#"
[[events]]
step = 200
kind = "update"
keep_history = false
reference = { kind = "gmm", weights = [0.6, 0.4], means = [[1.5, 0.3], [0.4, 0.8]], covariances = [[[0.02, 0.0], [0.0, 0.01]], [[0.04, 0.0], [0.0, 0.008]]] }
"#;

/// Runs explore; its stdout, and the CSV's lines (header first).
fn explore(spec: &Path, steps: usize, dense: bool) -> (String, Vec<String>) {
    let out = spec.with_extension(format!("{dense}.csv"));
    let mut cmd = explore_cmd(spec, steps, &out);
    if dense {
        cmd.arg("--dense");
    }
    let o = cmd.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        text.lines().map(str::to_string).collect(),
    )
}

#[test]
fn an_absence_changes_the_path_after_its_step_and_not_before() {
    let dir = tmpdir("events-absence");
    let plain = write(&dir, "plain.toml", GOOD);
    let looked = write(&dir, "looked.toml", &format!("{GOOD}{LOOK}"));
    for dense in [false, true] {
        let (_, a) = explore(&plain, 400, dense);
        let (stdout, b) = explore(&looked, 400, dense);
        assert!(
            stdout.contains("events[0] at step 150: nothing seen at [0.5, 0.3]"),
            "{stdout}"
        );
        // line 0 is the header; row s is line s + 1. Row 150 holds the state observed at
        // step 150 (before that step's command: the same in both runs) and the metric after
        // it, against the belief after the look (not the same); row 151 is a new point.
        assert_eq!(a[..=150], b[..=150], "dense {dense}");
        let cut = |l: &str| l.rsplit_once(',').unwrap().0.to_string();
        assert_eq!(cut(&a[151]), cut(&b[151]), "dense {dense}");
        assert_ne!(
            a[151], b[151],
            "dense {dense}: the metric did not see the look"
        );
        assert_ne!(
            cut(&a[152]),
            cut(&b[152]),
            "dense {dense}: the look changed nothing"
        );
    }
}

/// keep_history = false: from the event on, the run is a plain run of the new reference
/// started at the point reached. The CSV keeps 9 decimals, so the second run starts up to
/// 5e-10 away; over 100 steps (the chaotic loop amplifies the difference) the two stay
/// within 1e-6 in position and metric (relative), the engine's own test holds them to the
/// bit (`ergodic_engine::events`).
#[test]
fn a_fresh_start_on_a_new_reference_is_a_new_run_from_where_the_agent_was() {
    let dir = tmpdir("events-update");
    let spec = write(&dir, "update.toml", &format!("{GOOD}{UPDATE}"));
    let (stdout, _) = explore(&spec, 400, false);
    assert!(stdout.contains("new reference (fresh start)"), "{stdout}");
    let (_, rows) = read_csv(&spec.with_extension("false.csv"));
    let at = &rows[200];
    let reference = GOOD.split("[reference]").nth(1).unwrap();
    let old_reference = &reference[..reference.find("[controller]").unwrap()];
    let moved = GOOD
        .replace(old_reference, &format!("\n{MOVED}\n\n"))
        .replace("x0 = [1.0, 0.5]", &format!("x0 = [{}, {}]", at[2], at[3]));
    let fresh = write(&dir, "fresh.toml", &moved);
    explore(&fresh, 200, false);
    let (_, again) = read_csv(&fresh.with_extension("false.csv"));
    for k in 0..100 {
        let (a, b) = (&rows[200 + k], &again[k]);
        for i in 2..4 {
            assert!((a[i] - b[i]).abs() < 1e-6, "step {k}: {a:?} vs {b:?}");
        }
        assert!(
            (a[4] - b[4]).abs() <= 1e-6 * b[4],
            "step {k}: {a:?} vs {b:?}"
        );
    }
}

/// TT and dense across a look, an update with history and one without: with the engine's
/// default tolerances the paths part after a few hundred steps (the loop is chaotic), so,
/// as `control::tests::default_tt_metric_curve_follows_the_dense_one` holds them, each
/// window's mean metric within a factor 2 of the other's.
#[test]
fn tt_and_dense_agree_across_events() {
    let dir = tmpdir("events-tt-dense");
    let events = format!(
        "{LOOK}{}{}",
        UPDATE
            .replace("step = 200", "step = 1000")
            .replace("keep_history = false", "keep_history = true"),
        UPDATE.replace("step = 200", "step = 2000")
    );
    let spec = write(&dir, "spec.toml", &format!("{GOOD}{events}"));
    explore(&spec, 3000, false);
    explore(&spec, 3000, true);
    let (_, tt) = read_csv(&spec.with_extension("false.csv"));
    let (_, dense) = read_csv(&spec.with_extension("true.csv"));
    for w in (0..3000).step_by(250).skip(1) {
        let mean = |rows: &[Vec<f64>]| rows[w..w + 250].iter().map(|r| r[4]).sum::<f64>() / 250.0;
        let (a, b) = (mean(&tt), mean(&dense));
        assert!(
            a / b < 2.0 && b / a < 2.0,
            "window {w}: tt {a:.3e} dense {b:.3e}"
        );
    }
}

#[test]
fn an_update_reads_its_samples_file_beside_the_spec() {
    let dir = tmpdir("events-samples");
    let mut csv = String::from("x,y\n");
    for i in 0..200 {
        let t = i as f64 / 200.0;
        csv.push_str(&format!(
            "{},{}\n",
            1.2 + 0.3 * (7.0 * t).sin(),
            0.5 + 0.2 * (11.0 * t).cos()
        ));
    }
    write(&dir, "demos.csv", &csv);
    let ev = "\n[[events]]\nstep = 20\nkind = \"update\"\nreference = { kind = \"samples\", file = \"demos.csv\", components = 2 }\n";
    let spec = write(&dir, "spec.toml", &format!("{GOOD}{ev}"));
    let (stdout, rows) = explore(&spec, 50, false);
    assert!(stdout.contains("new reference (history kept)"), "{stdout}");
    assert_eq!(rows.len(), 51);
}

#[test]
fn bad_events_are_refused_naming_the_file_and_the_field() {
    let dir = tmpdir("events-bad");
    let absence = |body: &str| format!("\n[[events]]\nstep = 5\nkind = \"absence\"\n{body}\n");
    let good_look = absence("center = [0.4, 0.5]\nsigma = [0.05, 0.05]\np_detect = 0.9");
    let cases: Vec<(&str, String, &[&str])> = vec![
        (
            "sigma",
            absence("center = [0.4, 0.5]\nsigma = [0.05, -1.0]\np_detect = 0.9"),
            &["events[1].sigma[1]", "-1", ">="],
        ),
        (
            "sigma-type",
            absence("center = [0.4, 0.5]\nsigma = [0.05, \"wide\"]\np_detect = 0.9"),
            &["events[1].sigma[1]", "\"wide\"", "number"],
        ),
        (
            "center-outside",
            absence("center = [0.4, 1.5]\nsigma = [0.05, 0.05]\np_detect = 0.9"),
            &["events[1].center[1]", "1.5", "outside"],
        ),
        (
            "center-dims",
            absence("center = [0.4]\nsigma = [0.05, 0.05]\np_detect = 0.9"),
            &["events[1].center", "1 entries"],
        ),
        (
            "p-detect",
            absence("center = [0.4, 0.5]\nsigma = [0.05, 0.05]\np_detect = 2"),
            &["events[1].p_detect", "2", "[0, 1]"],
        ),
        (
            "missing",
            absence("center = [0.4, 0.5]\nsigma = [0.05, 0.05]"),
            &["events[1].p_detect", "missing"],
        ),
        (
            "unknown-key",
            absence("center = [0.4, 0.5]\nsigma = [0.05, 0.05]\np_detect = 0.9\nradius = 3"),
            &["events[1].radius", "unknown key"],
        ),
        (
            "kind",
            "\n[[events]]\nstep = 5\nkind = \"teleport\"\n".into(),
            &["events[1].kind", "teleport"],
        ),
        (
            "negative-step",
            absence("center = [0.4, 0.5]\nsigma = [0.05, 0.05]\np_detect = 0.9")
                .replace("step = 5", "step = -1"),
            &["events[1].step", "-1", ">= 0"],
        ),
        (
            "beyond",
            absence("center = [0.4, 0.5]\nsigma = [0.05, 0.05]\np_detect = 0.9")
                .replace("step = 5", "step = 10"),
            &["events[1].step", "10", "--steps 10"],
        ),
        (
            "weights",
            UPDATE.replace("weights = [0.6, 0.4]", "weights = [0.6, 0.6]"),
            &["events[1].reference.weights", "sum"],
        ),
        (
            "reference-kind",
            UPDATE.replace("kind = \"gmm\"", "kind = \"blob\""),
            &["events[1].reference", "blob"],
        ),
        (
            "keep-history",
            UPDATE.replace("keep_history = false", "keep_history = \"no\""),
            &["events[1].keep_history", "true or false"],
        ),
        (
            "samples-file",
            UPDATE.replace(
                "reference = { kind = \"gmm\"",
                "reference = { kind = \"samples\", file = \"nowhere.csv\" }\n#",
            ),
            &["events[1].reference.file", "nowhere.csv"],
        ),
    ];
    for (name, bad, needles) in &cases {
        let spec = write(
            &dir,
            &format!("{name}.toml"),
            &format!("{GOOD}{good_look}{bad}"),
        );
        let o = explore_cmd(&spec, 10, &dir.join("t.csv")).output().unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name}: should fail");
        assert!(!e.contains("panicked"), "{name}: {e}");
        assert!(
            e.contains(&format!("{name}.toml")),
            "{name}: no file in {e}"
        );
        for n in *needles {
            assert!(e.contains(n), "{name}: stderr lacks {n:?}: {e}");
        }
    }
    // A new reference with no mass in the box is refused when the event is applied, the
    // file and the event named and the reason said once (it was said twice, without the file).
    let far = UPDATE
        .replace("step = 200", "step = 5")
        .replace("[[1.5, 0.3], [0.4, 0.8]]", "[[90.0, 90.0], [80.0, 80.0]]");
    let spec = write(&dir, "no-mass.toml", &format!("{GOOD}{good_look}{far}"));
    let o = explore_cmd(&spec, 10, &dir.join("t.csv")).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{e}");
    assert!(e.contains("no-mass.toml: events[1]: "), "{e}");
    assert_eq!(e.matches("no mass on the domain").count(), 1, "{e}");
    // The commands that read the spec alone refuse a file with events, saying why.
    let spec = write(&dir, "with-events.toml", &format!("{GOOD}{good_look}"));
    let o = bin()
        .arg("preprocess")
        .arg(&spec)
        .arg("--out")
        .arg(dir.join("c.npz"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("only `ergodic explore`"),
        "{e}"
    );
}

/// An update keeps the run's quadrature nodes; a new mixture they miss is warned of at load,
/// naming the event, as a spec's own reference is (it was not).
#[test]
fn an_update_whose_mixture_the_nodes_miss_is_warned_of() {
    let dir = tmpdir("events-narrow");
    let narrow = UPDATE.replace(
        "covariances = [[[0.02, 0.0], [0.0, 0.01]], [[0.04, 0.0], [0.0, 0.008]]]",
        "covariances = [[[0.00001, 0.0], [0.0, 0.00001]], [[0.00001, 0.0], [0.0, 0.00001]]]",
    );
    assert_ne!(narrow, UPDATE);
    let spec = write(&dir, "narrow.toml", &format!("{GOOD}{narrow}"));
    let o = explore_cmd(&spec, 201, &dir.join("t.csv"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("warning: ") && e.contains("narrow.toml: events[0]: basis.quadrature = 16"),
        "{e}"
    );
    // The spec's own reference is resolved: no warning for it.
    assert_eq!(e.matches("warning: ").count(), 1, "{e}");
}
