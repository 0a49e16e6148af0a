//! # ergodic-daemon
//!
//! `ergodicd`: a long-running service that holds ergodic-control sessions (W-hat, Lambda and
//! the running W(t), in tensor-train form) and serves control steps over Zenoh, to robots
//! written in any language (`protocol/README.md`).
//!
//! Guarantees:
//! - a step validates the state, updates W(t) and computes the command on the session's own
//!   thread, without touching the disk; the write-ahead log is appended by a writer thread
//!   before the command is sent, so every command a robot has seen is in the log;
//! - after `kill -9` at any instant and a restart, every session is restored from its last
//!   snapshot plus the log, and its next commands are bit for bit those of a daemon that never
//!   stopped (`compute_us`, a measurement, excepted);
//! - bad input of any kind gets an error reply where one is possible, is counted, and changes
//!   no session.

pub mod config;
pub mod recording;
pub mod restore;
pub mod service;
pub mod stats;
pub mod store;
pub mod worker;

pub use config::{Config, ConfigError};
pub use service::{Daemon, DaemonError};
