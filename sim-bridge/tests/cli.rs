//! The `sim-bridge` binary's flags are checked before anything starts. Having an integration
//! test here also makes `cargo test --workspace` build `sim-bridge` for the tests in `e2e/`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

/// Runs `sim-bridge trials` with `args` against a port nothing listens on: a bad flag must be
/// refused before the bridge tries to reach a daemon.
fn refused(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_sim-bridge"))
        .arg("trials")
        .args(["--connect", "tcp/127.0.0.1:9"])
        .args(args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{args:?} accepted: {err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

#[test]
fn bad_numbers_are_refused_naming_the_flag() {
    for (args, flag) in [
        (&["--trials", "0"][..], "--trials"),
        (&["--max-time=-1"], "--max-time"),
        (&["--max-time", "NaN"], "--max-time"),
        (&["--u-max", "0"], "--u-max"),
        (&["--prior", "inf"], "--prior"),
        (&["--grasps", "0"], "--grasps"),
        (&["--grasps", "205"], "--grasps"),
        (&["--leash-position=-0.01"], "--leash-position"),
        (&["--success-depth", "0.5"], "--success-depth"),
        (&["--box-pad", "0"], "--box-pad"),
        (&["--approach-radius=-1"], "--approach-radius"),
        (&["--approach-lift", "NaN"], "--approach-lift"),
        (&["--grasp-stiffness", "1,2"], "--grasp-stiffness"),
        (&["--grasp-stiffness", "0,2,2"], "--grasp-stiffness"),
        (&["--grasp", "wobbly"], "--grasp"),
        (&["--plunge-patience", "0"], "--plunge-patience"),
        (&["--plunge-margin", "NaN"], "--plunge-margin"),
    ] {
        let err = refused(args);
        assert!(err.contains(flag), "{args:?}: {err}");
    }
}

#[test]
fn an_unknown_strategy_lists_the_known_ones() {
    let err = refused(&["--strategy", "teleport"]);
    assert!(
        err.contains("closed-loop") && err.contains("sampling"),
        "{err}"
    );
}
