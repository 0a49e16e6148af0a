//! `[standby]`: this daemon follows another's sessions (`follow = "node-a"`), keeps a copy of
//! each, and takes them over when that daemon's name has been gone from the network for
//! longer than `grace_s`. `mode` says whether the owner waits for the copy before it sends a
//! command (`sync`) or not (`async`).

use std::time::Duration;

use ergodic_protocol::check_node;
use serde::Deserialize;

use super::error::{ConfigError, bad, seconds};

/// `[standby]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawStandby {
    follow: Option<String>,
    mode: Option<String>,
    grace_s: Option<f64>,
}

/// When the owner sends a command, relative to its standby's copy of the record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StandbyMode {
    /// Once the standby has the record (one network round trip per step): after a takeover
    /// the commands go on bit for bit as the owner's would have.
    Sync,
    /// At once: no cost on the step; a takeover goes on from the last record the standby
    /// had, and the states it missed are counted (`stats.standby.states_lost`).
    Async,
}

impl StandbyMode {
    /// The mode's name, as written and as its token says it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sync => "sync",
            Self::Async => "async",
        }
    }

    /// The mode a standby token names.
    pub fn of(name: &str) -> Option<Self> {
        match name {
            "sync" => Some(Self::Sync),
            "async" => Some(Self::Async),
            _ => None,
        }
    }
}

/// A checked `[standby]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Standby {
    /// The node whose sessions this daemon follows.
    pub follow: String,
    /// Sync or async.
    pub mode: StandbyMode,
    /// How long the owner's name must be gone before this daemon takes its sessions over.
    pub grace: Duration,
}

impl RawStandby {
    /// `None` without `follow`; the other keys need it.
    pub(super) fn check(self, node: &str) -> Result<Option<Standby>, ConfigError> {
        let Some(follow) = self.follow else {
            if self.mode.is_some() || self.grace_s.is_some() {
                return Err(bad(
                    "standby.follow",
                    "",
                    "[standby] needs follow = \"<node>\", the daemon whose sessions this one \
                     keeps a copy of",
                ));
            }
            return Ok(None);
        };
        check_node(&follow).map_err(|e| bad("standby.follow", &follow, e.to_string()))?;
        if follow == node {
            return Err(bad(
                "standby.follow",
                &follow,
                "is this daemon's own node name: a standby follows another daemon",
            ));
        }
        let mode = match self.mode.as_deref() {
            None => StandbyMode::Sync,
            Some(m) => StandbyMode::of(m).ok_or_else(|| {
                bad(
                    "standby.mode",
                    m,
                    "must be \"sync\" (the owner waits for the copy before each command) or \
                     \"async\" (it does not; a takeover may miss the last states)",
                )
            })?,
        };
        let grace = seconds("standby.grace_s", self.grace_s, 2.0, 3600.0)?;
        Ok(Some(Standby {
            follow,
            mode,
            grace,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(follow: Option<&str>, mode: Option<&str>, grace_s: Option<f64>) -> RawStandby {
        RawStandby {
            follow: follow.map(String::from),
            mode: mode.map(String::from),
            grace_s,
        }
    }

    #[test]
    fn a_standby_names_another_node_and_its_keys_are_checked() {
        assert_eq!(RawStandby::default().check("a").unwrap(), None);
        let s = raw(Some("b"), None, None).check("a").unwrap().unwrap();
        assert_eq!(
            (s.follow.as_str(), s.mode, s.grace),
            ("b", StandbyMode::Sync, Duration::from_secs(2))
        );
        let s = raw(Some("b"), Some("async"), Some(0.5)).check("a").unwrap();
        assert_eq!(s.unwrap().mode, StandbyMode::Async);
        for (r, key) in [
            (raw(None, Some("sync"), None), "standby.follow"),
            (raw(Some("a"), None, None), "standby.follow"),
            (raw(Some("b/c"), None, None), "standby.follow"),
            (raw(Some("b"), Some("lazy"), None), "standby.mode"),
            (raw(Some("b"), None, Some(0.0)), "standby.grace_s"),
        ] {
            match r.check("a") {
                Err(ConfigError::Value { key: k, .. }) => assert_eq!(k, key),
                other => panic!("expected an error on {key}, got {other:?}"),
            }
        }
    }
}
