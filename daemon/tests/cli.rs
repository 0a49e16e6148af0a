//! The `ergodicd` binary's command line. Having an integration test here also makes
//! `cargo test --workspace` build `ergodicd`, which the end-to-end tests in `e2e/` start.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

fn ergodicd() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ergodicd"))
}

#[test]
fn a_missing_config_file_is_named_once_and_exits_non_zero() {
    let out = ergodicd()
        .args(["--config", "/nonexistent/ergodicd.toml"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/ergodicd.toml"), "{err}");
    // The OS error is said once, not repeated by the error chain.
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn an_unknown_flag_is_refused_with_usage() {
    let out = ergodicd().arg("--no-such-flag").output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--no-such-flag") && err.contains("Usage"),
        "{err}"
    );
}
