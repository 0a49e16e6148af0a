//! `durability` and `log_failure`: what a command's log record survives before the command
//! is sent, and what a session does while its log cannot be written.

use super::error::{ConfigError, bad};

/// What a command's log record survives before the command is sent (`durability`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Durability {
    /// Written to the kernel: survives a crash or `kill -9` of the daemon, not of the machine.
    #[default]
    Process,
    /// On the disk (fdatasync, one per group of records): survives a power cut or a kernel
    /// crash too.
    Power,
}

/// What a session does while its log cannot be written, a full disk say (`log_failure`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogFailure {
    /// States are refused with `unavailable` and no command is sent.
    #[default]
    Refuse,
    /// Degraded: commands are sent all the same, counted in `stats.unlogged` and the
    /// session's `info`; a crash loses them.
    Continue,
}

impl Durability {
    /// The `durability` key's value (`"process"` when absent).
    pub(super) fn parse(value: Option<&str>) -> Result<Self, ConfigError> {
        match value.unwrap_or("process") {
            "process" => Ok(Self::Process),
            "power" => Ok(Self::Power),
            other => Err(bad(
                "durability",
                other,
                "must be \"process\" (survives a crash of the daemon) or \"power\" (fsync \
                 before each command: survives a power cut)",
            )),
        }
    }
}

impl LogFailure {
    /// The `log_failure` key's value (`"refuse"` when absent).
    pub(super) fn parse(value: Option<&str>) -> Result<Self, ConfigError> {
        match value.unwrap_or("refuse") {
            "refuse" => Ok(Self::Refuse),
            "continue" => Ok(Self::Continue),
            other => Err(bad(
                "log_failure",
                other,
                "must be \"refuse\" (no command while the log cannot be written) or \
                 \"continue\" (commands go on, counted as unlogged)",
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absent_values_are_process_and_refuse_and_unknown_ones_name_the_key() {
        assert_eq!(Durability::parse(None).unwrap(), Durability::Process);
        assert_eq!(LogFailure::parse(None).unwrap(), LogFailure::Refuse);
        assert_eq!(Durability::parse(Some("power")).unwrap(), Durability::Power);
        assert_eq!(
            LogFailure::parse(Some("continue")).unwrap(),
            LogFailure::Continue
        );
        for (r, key) in [
            (Durability::parse(Some("disk")).map(|_| ()), "durability"),
            (LogFailure::parse(Some("ignore")).map(|_| ()), "log_failure"),
        ] {
            match r {
                Err(ConfigError::Value { key: k, .. }) => assert_eq!(k, key),
                other => panic!("expected an error on {key}, got {other:?}"),
            }
        }
    }
}
