//! The crate graph points one way: engine <- protocol <- daemon / sim-bridge / tools, and the
//! engine pulls in no I/O, async or network crate (it stays pure computation, testable and
//! embeddable anywhere; everything that touches the world sits above it).
#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn dependencies_point_down_the_stack() {
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let deps = |name: &str| -> Vec<String> {
        meta["packages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("no package {name}"))["dependencies"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|d| d["kind"].is_null()) // normal dependencies only
            .map(|d| d["name"].as_str().unwrap().to_string())
            .collect()
    };
    let engine = deps("ergodic-engine");
    for forbidden in [
        "ergodic-protocol",
        "ergodic-tools",
        "zenoh",
        "tokio",
        "rerun",
        "serde_json",
        "toml",
    ] {
        assert!(
            !engine.iter().any(|d| d == forbidden),
            "engine depends on {forbidden}"
        );
    }
    let protocol = deps("ergodic-protocol");
    assert!(protocol.iter().any(|d| d == "ergodic-engine"));
    for forbidden in ["ergodic-tools", "zenoh", "tokio"] {
        assert!(
            !protocol.iter().any(|d| d == forbidden),
            "protocol depends on {forbidden}"
        );
    }
    // The client speaks the protocol and nothing of the daemon; no library depends on the
    // daemon, so its internals stay its own.
    let client = deps("ergodic-client");
    assert!(client.iter().any(|d| d == "ergodic-protocol"));
    for name in [
        "ergodic-client",
        "ergodic-tools",
        "ergodic-protocol",
        "ergodic-engine",
    ] {
        assert!(
            !deps(name).iter().any(|d| d == "ergodic-daemon"),
            "{name} depends on the daemon"
        );
    }
    let daemon = deps("ergodic-daemon");
    for needed in ["ergodic-engine", "ergodic-protocol", "zenoh"] {
        assert!(daemon.iter().any(|d| d == needed), "daemon lacks {needed}");
    }
}
