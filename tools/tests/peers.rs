//! `ergodic bench peers`: the ttpy CSV it reads (a bad one fails at once, naming the file and
//! the line) and what one short run prints and writes.

use std::path::Path;
use std::process::Output;

use crate::common::{bin, tmpdir, write};

const HEADER: &str = "case,dims,k,nodes,what_ranks,w_rmax,steps,median_s,p99_s,max_s";

fn peers(csv: &Path, out: &Path) -> Output {
    bin()
        .args([
            "bench",
            "peers",
            "--steps",
            "3",
            "--dense-steps",
            "1",
            "--warmup",
            "0",
        ])
        .arg("--ttpy")
        .arg(csv)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn a_bad_ttpy_csv_fails_naming_the_file_and_the_line() {
    let dir = tmpdir("peers-bad");
    let good_row = "6d-gmm2,6,10,10,1-2-1,24,3000,7.5e-4,5.2e-3,5.3e-3";
    let cases: Vec<(&str, String, &[&str])> = vec![
        (
            "number",
            format!("# ttpy\n{HEADER}\n{good_row}\n6d-gmm4,6,10,10,1-4-1,36,3000,fast,5e-3,6e-3\n"),
            &["line 4", "median_s = 'fast'"],
        ),
        (
            "negative",
            format!("{HEADER}\n6d-gmm4,6,10,10,1-4-1,36,3000,8e-4,-5e-3,6e-3\n"),
            &["line 2", "p99_s", "positive"],
        ),
        (
            "column",
            "case,median_s,p99_s\n6d-gmm2,1e-3,2e-3\n".to_string(),
            &["line 1", "no column 'max_s'"],
        ),
        (
            "fields",
            format!("{HEADER}\n{good_row},7\n"),
            &["line 2", "11 fields", "10"],
        ),
        (
            "case",
            format!("{HEADER}\n{}\n", good_row.replace("6d-gmm2", "7d-gmm2")),
            &["line 2", "unknown case '7d-gmm2'", "6d-uniform"],
        ),
        (
            "twice",
            format!("{HEADER}\n{good_row}\n\n{good_row}\n"),
            &["line 4", "twice"],
        ),
        (
            "empty",
            "# only a comment\n".to_string(),
            &["line 1", "no header"],
        ),
    ];
    for (name, text, wants) in cases {
        let csv = write(&dir, &format!("{name}.csv"), &text);
        let t0 = std::time::Instant::now();
        let o = peers(&csv, &dir.join("out.csv"));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name}: should fail");
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
        assert!(
            stderr.contains(&csv.display().to_string()),
            "{name}: {stderr}"
        );
        for w in wants {
            assert!(stderr.contains(w), "{name}: no '{w}' in {stderr}");
        }
        // It fails before measuring anything.
        assert!(
            t0.elapsed().as_secs() < 5,
            "{name}: took {:?}",
            t0.elapsed()
        );
        assert!(!dir.join("out.csv").exists(), "{name}: wrote its CSV");
    }
    let missing = dir.join("missing.csv");
    let o = peers(&missing, &dir.join("out.csv"));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(stderr.contains("cannot read the ttpy CSV"), "{stderr}");
    assert!(stderr.contains(&missing.display().to_string()), "{stderr}");
}

#[test]
fn a_short_run_prints_every_case_beside_ttpy_and_writes_its_csv() {
    let dir = tmpdir("peers-run");
    // Only two cases given: the others print dashes in ttpy's columns.
    let csv = write(
        &dir,
        "ttpy.csv",
        &format!(
            "# ttpy 1.2.1\n{HEADER}\n6d-gmm2,6,10,10,1-2-1,24,3000,7.5e-4,5.2e-3,5.3e-3\n\
             15d-gauss,15,5,10,1-1-1,45,3000,1.5e-3,7e-3,1e-2\n"
        ),
    );
    let out = dir.join("peers.csv");
    let o = peers(&csv, &out);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("ttpy / TT splitting (median)"), "{stdout}");
    assert!(stdout.contains("ttpy / TT batched (median)"), "{stdout}");
    for case in ["6d-gmm2", "6d-gmm4", "6d-gmm6", "6d-uniform", "15d-gauss"] {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(&format!("| {case} |")))
            .unwrap_or_else(|| panic!("no row for {case}: {stdout}"));
        let given = case == "6d-gmm2" || case == "15d-gauss";
        assert_eq!(
            line.contains("750.0 us / 5.20 ms / 5.30 ms"),
            case == "6d-gmm2",
            "{line}"
        );
        assert_eq!(line.ends_with(" - | - | - | - | - |"), !given, "{line}");
    }
    for update in ["fast", "splitting", "batched"] {
        assert!(
            stdout.contains(&format!("6D: the {update} TT step is at least")),
            "{stdout}"
        );
    }
    assert!(stdout.contains("target >= 50x"), "{stdout}");
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("case,dims,k,nodes,what_max_rank,w_cap,controller,steps,mean_s,median_s,p99_s,max_s")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let count = |who: &str| rows.iter().filter(|r| r[6] == who).count();
    assert_eq!(count("tt-fast"), 5);
    assert_eq!(count("tt-reference"), 5);
    assert_eq!(count("tt-splitting"), 5);
    assert_eq!(count("tt-batched"), 5);
    assert_eq!(count("dense"), 4, "no dense controller in 15D");
    assert_eq!(count("ttpy"), 2);
    for r in &rows {
        // mean (NaN for ttpy here: the file has no mean_s), median, p99, max
        let v: Vec<f64> = r[8..].iter().map(|v| v.parse().unwrap()).collect();
        assert_eq!(v[0].is_nan(), r[6] == "ttpy", "{r:?}");
        assert!(v[1] > 0.0 && v[1] <= v[2] && v[2] <= v[3], "{r:?}");
    }
}
