//! The one integration-test binary of `ergodic-tools`, a module per job: each test binary
//! links the whole Rerun stack, so one binary saves a link per module (Cargo.toml sets
//! `autotests = false`; a new file here is a `mod` below, not a binary of its own).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod bad_specs;
mod common;
mod events;
mod explore;
mod layout;
mod mcap_export;
mod mcap_read;
mod peers;
mod replay;
mod study;
