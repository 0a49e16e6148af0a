//! End-to-end tests of the real binaries live in `tests/tests/`; this crate has no code.
