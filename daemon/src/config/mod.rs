//! `ergodicd.toml`: read, defaulted and checked at start, with errors that name the key.
//!
//! [`Config`] is the whole file (`file.rs` checks it table by table); each table or
//! group of keys has its own file: `[zenoh]`, `[limits]`, `[recording]`, `[ros2]`, `[standby]`, and `durability` /
//! `log_failure`. The errors are in `error.rs`.

mod durability;
mod error;
mod file;
mod limits;
mod node;
mod recording;
mod ros2;
mod standby;
mod zenoh_settings;

pub use durability::{Durability, LogFailure};
pub use error::ConfigError;
pub use file::{Config, check_log_level};
pub use limits::DaemonLimits;
pub use standby::{Standby, StandbyMode};
pub use zenoh_settings::{ZenohMode, ZenohSettings};
