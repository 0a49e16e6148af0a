//! The end-to-end tests: the real `ergodicd`, `ergodic` and `sim-bridge` binaries (built by
//! `cargo build --profile test --workspace --bins`), real Zenoh, real files and signals. One
//! test binary for the crate, one module per subject: each extra binary would cost a link.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

mod acl;
mod adapt;
mod agents;
mod clients;
mod cluster;
mod daemon;
mod demo;
mod durability;
mod dynamics;
mod hosts;
mod network;
mod rerun;
mod ros2;
mod sim_bridge;
mod stages;
mod standby;
mod store_compat;
