//! End-to-end tests of the real binaries live in `tests/`, one binary (`tests/main.rs`) with a
//! module per subject; this crate has no code.
