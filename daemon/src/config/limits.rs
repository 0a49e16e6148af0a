//! `[limits]`: what a create request may ask for and how much the daemon holds at once.

use std::time::Duration;

use ergodic_protocol::Limits;
use serde::Deserialize;

use super::error::{ConfigError, bad, seconds};

/// `[limits]` as written (every key optional).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLimits {
    max_dim: Option<usize>,
    max_k: Option<usize>,
    max_nodes: Option<usize>,
    max_rank: Option<usize>,
    max_components: Option<usize>,
    max_samples: Option<usize>,
    max_work: Option<u64>,
    max_memory_bytes: Option<u64>,
    max_preprocess_s: Option<f64>,
    max_sessions: Option<usize>,
    queue_depth: Option<usize>,
}

/// Sizes and queues the daemon enforces; reloaded on SIGHUP.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DaemonLimits {
    /// What a create request may ask for (sizes, and the preprocessing's estimated work
    /// and memory).
    pub request: Limits,
    /// Longest a create's preprocessing may run before it is stopped and refused
    /// (`limits.max_preprocess_s`, default 120 s).
    pub max_preprocess: Duration,
    /// Most sessions alive at once.
    pub max_sessions: usize,
    /// States queued per session before new ones are dropped.
    pub queue_depth: usize,
}

/// `limits.<key>`, in 1..=`max`, `default` when absent.
fn limit(key: &str, v: Option<usize>, default: usize, max: usize) -> Result<usize, ConfigError> {
    let v = v.unwrap_or(default);
    if (1..=max).contains(&v) {
        Ok(v)
    } else {
        Err(bad(
            format!("limits.{key}"),
            v,
            format!("must be in 1..={max}"),
        ))
    }
}

/// `limits.<key>`, at least 1, `default` when absent.
fn positive(key: &str, v: Option<u64>, default: u64) -> Result<u64, ConfigError> {
    match v.unwrap_or(default) {
        0 => Err(bad(format!("limits.{key}"), 0, "must be at least 1")),
        v => Ok(v),
    }
}

impl RawLimits {
    /// What a create request may ask for, and how long its preprocessing may run (checked
    /// first: the file's other tables come between these and [`RawLimits::capacity`], in the
    /// order the errors have always been reported).
    pub(super) fn request(&self) -> Result<(Limits, Duration), ConfigError> {
        let d = Limits::default();
        let request = Limits {
            max_dim: limit("max_dim", self.max_dim, d.max_dim, 32)?,
            max_k: limit("max_k", self.max_k, d.max_k, 256)?,
            max_nodes: limit("max_nodes", self.max_nodes, d.max_nodes, 512)?,
            max_rank: limit("max_rank", self.max_rank, d.max_rank, 512)?,
            max_components: limit("max_components", self.max_components, d.max_components, 256)?,
            max_samples: limit("max_samples", self.max_samples, d.max_samples, 1_000_000)?,
            max_work: positive("max_work", self.max_work, d.max_work)?,
            max_memory_bytes: positive(
                "max_memory_bytes",
                self.max_memory_bytes,
                d.max_memory_bytes,
            )?,
        };
        let max_preprocess = seconds(
            "limits.max_preprocess_s",
            self.max_preprocess_s,
            120.0,
            86_400.0,
        )?;
        Ok((request, max_preprocess))
    }

    /// The most sessions alive at once and the states queued per session.
    pub(super) fn capacity(&self) -> Result<(usize, usize), ConfigError> {
        Ok((
            limit("max_sessions", self.max_sessions, 64, 10_000)?,
            limit("queue_depth", self.queue_depth, 64, 65_536)?,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every limit checked, in the order the whole file's check takes them.
    fn check(l: &RawLimits) -> Result<DaemonLimits, ConfigError> {
        let (request, max_preprocess) = l.request()?;
        let (max_sessions, queue_depth) = l.capacity()?;
        Ok(DaemonLimits {
            request,
            max_preprocess,
            max_sessions,
            queue_depth,
        })
    }

    fn parse(text: &str) -> Result<DaemonLimits, ConfigError> {
        check(&toml::from_str::<RawLimits>(text).unwrap())
    }

    #[test]
    fn work_memory_and_time_limits_default_and_are_read() {
        let c = check(&RawLimits::default()).unwrap();
        let d = Limits::default();
        assert_eq!(c.request.max_work, d.max_work);
        assert_eq!(c.request.max_memory_bytes, d.max_memory_bytes);
        assert_eq!(c.max_preprocess, Duration::from_secs(120));
        let c =
            parse("max_work = 1_000_000\nmax_memory_bytes = 4096\nmax_preprocess_s = 2.5").unwrap();
        assert_eq!(c.request.max_work, 1_000_000);
        assert_eq!(c.request.max_memory_bytes, 4096);
        assert_eq!(c.max_preprocess, Duration::from_millis(2500));
        for (text, key) in [
            ("max_work = 0", "limits.max_work"),
            ("max_memory_bytes = 0", "limits.max_memory_bytes"),
            ("max_preprocess_s = 0", "limits.max_preprocess_s"),
            ("max_preprocess_s = 1e9", "limits.max_preprocess_s"),
            ("max_dim = 0", "limits.max_dim"),
            ("queue_depth = 1000000", "limits.queue_depth"),
        ] {
            match parse(text) {
                Err(ConfigError::Value { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: expected an error on {key}, got {other:?}"),
            }
        }
    }

    #[test]
    fn sessions_and_queues_default_to_64() {
        let c = check(&RawLimits::default()).unwrap();
        assert_eq!((c.max_sessions, c.queue_depth), (64, 64));
        let c = parse("max_sessions = 3\nqueue_depth = 5").unwrap();
        assert_eq!((c.max_sessions, c.queue_depth), (3, 5));
    }
}
