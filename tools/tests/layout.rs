//! The workspace's shape as docs/ARCHITECTURE.md ("The crates") draws it: the arrows between
//! crates point one way (the engine at the ground, pure computation with no I/O, async or
//! network crate; protocol and session above it; the binaries on top), every package is
//! `ergodic-` + its folder's name, no two source files import each other, and no file in
//! daemon/, sim-bridge/ or tools/ is over 600 lines without saying why at its top.

mod circles;
mod facts;
mod lex;

use std::path::{Path, PathBuf};
use std::process::Command;

/// The workspace's root folder.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// One workspace package: its name, its folder (relative to the root) and the names of its
/// normal (not dev or build) dependencies.
struct Package {
    name: String,
    folder: PathBuf,
    deps: Vec<String>,
}

fn packages() -> Vec<Package> {
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let root = PathBuf::from(meta["workspace_root"].as_str().unwrap());
    meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let manifest = PathBuf::from(p["manifest_path"].as_str().unwrap());
            Package {
                name: p["name"].as_str().unwrap().to_string(),
                folder: manifest
                    .parent()
                    .unwrap()
                    .strip_prefix(&root)
                    .unwrap()
                    .to_path_buf(),
                deps: p["dependencies"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter(|d| d["kind"].is_null())
                    .map(|d| d["name"].as_str().unwrap().to_string())
                    .collect(),
            }
        })
        .collect()
}

#[test]
fn dependencies_point_down_the_stack() {
    let all = packages();
    let deps = |name: &str| -> &[String] {
        &all.iter()
            .find(|p| p.name == name)
            .unwrap_or_else(|| panic!("no package {name}"))
            .deps
    };
    let has = |name: &str, dep: &str| deps(name).iter().any(|d| d == dep);
    for forbidden in [
        "ergodic-protocol",
        "ergodic-session",
        "ergodic-tools",
        "zenoh",
        "tokio",
        "rerun",
        "serde_json",
        "toml",
    ] {
        assert!(
            !has("ergodic-engine", forbidden),
            "engine depends on {forbidden}"
        );
    }
    assert!(has("ergodic-protocol", "ergodic-engine"));
    for forbidden in ["ergodic-session", "ergodic-tools", "zenoh", "tokio"] {
        assert!(
            !has("ergodic-protocol", forbidden),
            "protocol depends on {forbidden}"
        );
    }
    // The session model is computation on the protocol's values, shared by the daemon and
    // `ergodic replay`: no network, async runtime or viewer.
    for needed in ["ergodic-engine", "ergodic-protocol"] {
        assert!(has("ergodic-session", needed), "session lacks {needed}");
    }
    for forbidden in ["zenoh", "tokio", "rerun", "ergodic-viz", "ergodic-client"] {
        assert!(
            !has("ergodic-session", forbidden),
            "session depends on {forbidden}"
        );
    }
    for user in ["ergodic-daemon", "ergodic-tools"] {
        assert!(has(user, "ergodic-session"), "{user} lacks the session");
    }
    // The client speaks the protocol and nothing of the daemon; no library depends on the
    // daemon, so its internals stay its own.
    assert!(has("ergodic-client", "ergodic-protocol"));
    for name in [
        "ergodic-client",
        "ergodic-tools",
        "ergodic-protocol",
        "ergodic-session",
        "ergodic-engine",
        "ergodic-sim-bridge",
    ] {
        assert!(!has(name, "ergodic-daemon"), "{name} depends on the daemon");
    }
    for needed in ["ergodic-engine", "ergodic-protocol", "zenoh"] {
        assert!(has("ergodic-daemon", needed), "daemon lacks {needed}");
    }
}

#[test]
fn every_package_is_named_for_its_folder() {
    let wrong: Vec<String> = packages()
        .iter()
        .filter(|p| p.name != format!("ergodic-{}", p.folder.display()))
        .map(|p| format!("{} in {}/", p.name, p.folder.display()))
        .collect();
    assert!(
        wrong.is_empty(),
        "packages not named ergodic-<folder>: {}",
        wrong.join(", ")
    );
}

#[test]
fn no_two_source_files_import_each_other() {
    let root = root();
    let found: Vec<String> = packages()
        .iter()
        .flat_map(|p| circles::in_crate(&root.join(&p.folder).join("src"), &root))
        .collect();
    assert!(
        found.is_empty(),
        "files that import each other:\n{}",
        found.join("\n")
    );
}

/// How a file over [`MAX_LINES`] says why, on one of its first five lines.
const LONG_MARKER: &str = "//! Long file:";
/// The most lines a file in daemon/, sim-bridge/ or tools/ has without [`LONG_MARKER`].
const MAX_LINES: usize = 600;

/// Whether `text` is short enough or says at its top why it is not: a line
/// `//! Long file: <the reason>` among its first five.
fn length_ok(text: &str) -> bool {
    text.lines().count() <= MAX_LINES
        || text.lines().take(5).any(|l| {
            l.trim_start()
                .strip_prefix(LONG_MARKER)
                .is_some_and(|why| !why.trim().is_empty())
        })
}

/// Every `.rs` file under `dir`, recursively.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries {
        let p = e.unwrap().path();
        if p.is_dir() {
            if p.file_name().is_some_and(|n| n != "target") {
                rust_files(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn no_long_file_without_a_reason_at_its_top() {
    let root = root();
    let mut files = Vec::new();
    for dir in ["daemon", "sim-bridge", "tools"] {
        rust_files(&root.join(dir), &mut files);
    }
    assert!(files.len() > 10, "found only {files:?}");
    let mut long: Vec<String> = files
        .iter()
        .filter_map(|p| {
            let text = std::fs::read_to_string(p).unwrap();
            (!length_ok(&text)).then(|| {
                let rel = p.strip_prefix(&root).unwrap_or(p);
                format!("{} ({} lines)", rel.display(), text.lines().count())
            })
        })
        .collect();
    long.sort();
    assert!(
        long.is_empty(),
        "over {MAX_LINES} lines without a `{LONG_MARKER} <reason>` line among the first five: {}",
        long.join(", ")
    );
}

#[test]
fn the_length_rule_counts_lines_and_reads_the_marker() {
    let body = "fn f() {}\n".repeat(MAX_LINES);
    assert!(length_ok(&body));
    let over = format!("{body}fn g() {{}}\n");
    assert!(!length_ok(&over));
    let why = format!("//! The thing.\n{LONG_MARKER} one table of cases, read top down.\n{over}");
    assert!(length_ok(&why));
    // A marker without a reason, or below the fifth line, does not count.
    assert!(!length_ok(&format!("{LONG_MARKER}\n{over}")));
    let late = format!("//!\n//!\n//!\n//!\n//!\n{LONG_MARKER} too late.\n{over}");
    assert!(!length_ok(&late));
}
