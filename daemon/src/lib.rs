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
//! - a reference change (`update_reference`, `observe_absence`) is computed off the step
//!   thread and swapped in between two steps, and logged: a restore computes it again to the
//!   same bits;
//! - bad input of any kind gets an error reply where one is possible, is counted, and changes
//!   no session;
//! - a daemon may follow another's sessions (`[standby]`): it keeps a copy of each and takes
//!   them over when the other's name has been gone for the grace; in `sync` mode a command is
//!   sent only once the standby has its record, so the commands after a takeover are bit for
//!   bit the owner's.
//!
//! The session model itself (applying a state, the retry rule) is the `ergodic-session`
//! crate; the threads of a session and the persistence format are described in
//! docs/ARCHITECTURE.md. The public API is [`run`] with its [`Config`] and clock.

// The daemon's API.
pub mod config;
mod error;
mod service;
pub mod stats;

// Its files: the recorder is public for the tools' replay tests, which record with it.
pub mod recording;
mod restore;
mod store;
mod stored;

// The wire and the daemon's side of Zenoh (the native keys, and the ROS 2 face's).
mod admin;
mod answer;
mod cluster;
mod context;
mod ingress;
mod registry;
mod ros2;
mod wire;

// A standby: the owner's shipper, the standby's copies and takeover, what goes between them.
mod follow;
mod replica;
mod shipper;
mod standby;

// A running session's threads and what they share, and its reference changes' queue.
mod change_queue;
mod changes;
mod job;
mod log_state;
mod snapshotter;
mod worker;
mod writer;

pub use config::{Config, ConfigError};
pub use error::DaemonError;
pub use service::{Daemon, run};
pub use stats::{Clock, SystemClock};
