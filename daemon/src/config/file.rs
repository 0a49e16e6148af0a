//! The whole `ergodicd.toml`: read, parsed into the file's schema (every key optional), then
//! checked table by table into a [`Config`].

use std::path::{Path, PathBuf};
use std::time::Duration;

use ergodic_protocol::Keys;
use ergodic_protocol::ros::RosKeys;
use serde::Deserialize;

use super::durability::{Durability, LogFailure};
use super::error::{ConfigError, bad, seconds};
use super::limits::{DaemonLimits, RawLimits};
use super::recording::RawRecording;
use super::ros2::RawRos2;
use super::standby::{RawStandby, Standby};
use super::zenoh_settings::{RawZenoh, ZenohSettings};
use crate::recording::RecordingSettings;

/// The file as written (every key optional).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    node: Option<String>,
    claim_window_s: Option<f64>,
    prefix: Option<String>,
    state_dir: Option<PathBuf>,
    snapshot_interval_s: Option<f64>,
    shutdown_timeout_s: Option<f64>,
    record: Option<bool>,
    durability: Option<String>,
    log_failure: Option<String>,
    step_in_callback: Option<bool>,
    log_level: Option<String>,
    rerun: Option<String>,
    rerun_recording_id: Option<String>,
    #[serde(default)]
    zenoh: RawZenoh,
    #[serde(default)]
    limits: RawLimits,
    #[serde(default)]
    recording: RawRecording,
    #[serde(default)]
    ros2: RawRos2,
    #[serde(default)]
    standby: RawStandby,
}

/// A checked configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// This daemon's name on the network (default: the host's name).
    pub node: String,
    /// How long a create holds its claim on a session id before it answers, so that of two
    /// daemons creating one id at once exactly one keeps it.
    pub claim_window: Duration,
    /// The key prefix.
    pub keys: Keys,
    /// Where sessions, snapshots, logs and recordings live.
    pub state_dir: PathBuf,
    /// Time between a session's snapshots while it steps.
    pub snapshot_interval: Duration,
    /// Longest a clean shutdown may take before the daemon exits anyway.
    pub shutdown_timeout: Duration,
    /// Record every session (states in, commands out, timestamps) for replay.
    pub record: bool,
    /// How recordings are rotated, compressed and pruned (`[recording]`).
    pub recording: RecordingSettings,
    /// What a command's log record must survive before the command is sent.
    pub durability: Durability,
    /// What a session does while its log cannot be written.
    pub log_failure: LogFailure,
    /// A state may be stepped on the Zenoh thread that received it while its session's
    /// worker is idle (with `durability = "process"` and no standby), instead of waking the
    /// worker's thread.
    pub step_in_callback: bool,
    /// A tracing filter (`info`, `ergodic_daemon=debug`, ...).
    pub log_level: String,
    /// Where the Rerun views go: off, an `.rrd` file, or a viewer's URL.
    pub rerun: ergodic_viz::Target,
    /// The Rerun recording id; a process logging under the same id (`sim-bridge --rerun-recording-id`)
    /// is merged with this one into one recording.
    pub rerun_recording_id: Option<String>,
    /// Zenoh settings.
    pub zenoh: ZenohSettings,
    /// Limits.
    pub limits: DaemonLimits,
    /// The ROS 2 face's keys, when `[ros2] enabled = true`.
    pub ros2: Option<RosKeys>,
    /// The daemon this one follows as a standby, when `[standby] follow` names one.
    pub standby: Option<Standby>,
}

impl Config {
    /// Reads and checks a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
            path: path.to_path_buf(),
            error,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and checks config text; `path` names it in errors and anchors relative paths.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let raw: RawConfig = toml::from_str(text).map_err(|e| ConfigError::Syntax {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::check(raw, base)
    }

    /// The embedded defaults (peer on `tcp/127.0.0.1:7447`, state in `./ergodicd-state`).
    pub fn defaults() -> Self {
        // The defaults are checked by a unit test, so this cannot fail.
        #[allow(clippy::expect_used)]
        Self::check(RawConfig::default(), Path::new(".")).expect("embedded defaults are valid")
    }

    /// Checks every key, in the file's order of tables (the first error found is returned).
    fn check(raw: RawConfig, base: &Path) -> Result<Self, ConfigError> {
        let node = super::node::node(raw.node)?;
        let claim_window = seconds("claim_window_s", raw.claim_window_s, 0.3, 10.0)?;
        let prefix = raw.prefix.unwrap_or_else(|| "ergodic".into());
        let keys = Keys::new(&prefix).map_err(|e| bad("prefix", &prefix, e.to_string()))?;
        let state_dir = base.join(raw.state_dir.unwrap_or_else(|| "ergodicd-state".into()));
        let snapshot_interval = seconds(
            "snapshot_interval_s",
            raw.snapshot_interval_s,
            10.0,
            86_400.0,
        )?;
        let shutdown_timeout = seconds("shutdown_timeout_s", raw.shutdown_timeout_s, 10.0, 600.0)?;
        let log_level = raw.log_level.unwrap_or_else(|| "info".into());
        check_log_level(&log_level)?;
        let rerun = match raw.rerun.as_deref().unwrap_or("off").parse() {
            Ok(ergodic_viz::Target::Save(p)) => ergodic_viz::Target::Save(base.join(p)),
            Ok(ergodic_viz::Target::Both(p, u)) => ergodic_viz::Target::Both(base.join(p), u),
            Ok(t) => t,
            Err(e) => return Err(bad("rerun", raw.rerun.unwrap_or_default(), e.to_string())),
        };
        if cfg!(not(feature = "viz")) && rerun != ergodic_viz::Target::Off {
            return Err(bad(
                "rerun",
                raw.rerun.unwrap_or_default(),
                "this ergodicd was built without Rerun (cargo's --no-default-features): only \"off\"",
            ));
        }
        if let Some(id) = &raw.rerun_recording_id
            && !ergodic_viz::valid_recording_id(id)
        {
            return Err(bad(
                "rerun_recording_id",
                id.clone(),
                "use 1-64 letters, digits, '-', '_' or '.'",
            ));
        }
        let zenoh = raw.zenoh.check(base)?;
        let (request, max_preprocess) = raw.limits.request()?;
        let durability = Durability::parse(raw.durability.as_deref())?;
        let log_failure = LogFailure::parse(raw.log_failure.as_deref())?;
        let (max_sessions, queue_depth) = raw.limits.capacity()?;
        let ros2 = raw.ros2.check(&keys)?;
        let standby = raw.standby.check(&node)?;
        Ok(Self {
            node,
            claim_window,
            keys,
            state_dir,
            snapshot_interval,
            shutdown_timeout,
            record: raw.record.unwrap_or(false),
            recording: raw.recording.check()?,
            durability,
            log_failure,
            step_in_callback: raw.step_in_callback.unwrap_or(true),
            log_level,
            rerun,
            rerun_recording_id: raw.rerun_recording_id,
            zenoh,
            limits: DaemonLimits {
                request,
                max_preprocess,
                max_sessions,
                queue_depth,
            },
            ros2,
            standby,
        })
    }

    /// The keys of `new` that differ from this configuration's and that a reload (SIGHUP)
    /// does not apply: all but `log_level` and `[limits]`, which need a restart.
    pub fn needs_restart(&self, new: &Config) -> Vec<&'static str> {
        // Every field named, so that a new one fails to compile here until it is sorted into
        // the reloaded or the restart-only keys.
        let Config {
            node,
            claim_window,
            keys: prefix,
            state_dir,
            snapshot_interval,
            shutdown_timeout,
            record,
            recording,
            durability,
            log_failure,
            step_in_callback,
            log_level: _,
            rerun,
            rerun_recording_id,
            zenoh,
            limits: _,
            ros2,
            standby,
        } = self;
        let mut keys = Vec::new();
        let mut differs = |key, changed: bool| {
            if changed {
                keys.push(key);
            }
        };
        differs("node", *node != new.node);
        differs("claim_window_s", *claim_window != new.claim_window);
        differs("prefix", *prefix != new.keys);
        differs("state_dir", *state_dir != new.state_dir);
        differs(
            "snapshot_interval_s",
            *snapshot_interval != new.snapshot_interval,
        );
        differs(
            "shutdown_timeout_s",
            *shutdown_timeout != new.shutdown_timeout,
        );
        differs("record", *record != new.record);
        differs("[recording]", *recording != new.recording);
        differs("durability", *durability != new.durability);
        differs("log_failure", *log_failure != new.log_failure);
        differs(
            "step_in_callback",
            *step_in_callback != new.step_in_callback,
        );
        differs("rerun", *rerun != new.rerun);
        differs(
            "rerun_recording_id",
            *rerun_recording_id != new.rerun_recording_id,
        );
        differs("[zenoh]", *zenoh != new.zenoh);
        differs("[ros2]", *ros2 != new.ros2);
        differs("[standby]", *standby != new.standby);
        keys
    }

    /// The Zenoh configuration: `config_file` first, then this file's keys over it.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, ConfigError> {
        self.zenoh.zenoh_config()
    }
}

/// Checks a tracing filter without installing it.
pub fn check_log_level(level: &str) -> Result<(), ConfigError> {
    tracing_subscriber::EnvFilter::try_new(level)
        .map(|_| ())
        .map_err(|e| bad("log_level", level, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ZenohMode;
    use ergodic_protocol::Limits;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, Path::new("/etc/ergodicd/ergodicd.toml"))
    }

    #[test]
    fn defaults_listen_on_loopback_only_with_scouting_off() {
        let c = Config::defaults();
        assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7447".to_string()]);
        assert!(!c.zenoh.multicast_scouting);
        assert_eq!(c.zenoh.mode, ZenohMode::Peer);
        assert_eq!(c.keys.prefix(), "ergodic");
        assert!(c.zenoh_config().is_ok());
    }

    /// A reload names every changed key it cannot apply (it said nothing of `node`).
    #[test]
    fn a_reload_names_the_keys_that_need_a_restart() {
        let old = parse("node = \"a\"\nlog_level = \"info\"").unwrap();
        let same =
            parse("node = \"a\"\nlog_level = \"debug\"\n[limits]\nmax_sessions = 3").unwrap();
        assert!(old.needs_restart(&same).is_empty());
        let new = parse("node = \"b\"\nrecord = true\nsnapshot_interval_s = 3").unwrap();
        assert_eq!(
            old.needs_restart(&new),
            ["node", "snapshot_interval_s", "record"]
        );
    }

    #[test]
    fn relative_state_dir_is_beside_the_file() {
        let c = parse("state_dir = \"state\"").unwrap();
        assert_eq!(c.state_dir, PathBuf::from("/etc/ergodicd/state"));
    }

    #[test]
    fn a_rerun_target_needs_the_viz_feature() {
        let r = parse("rerun = \"live.rrd\"");
        if cfg!(feature = "viz") {
            assert!(r.is_ok(), "{r:?}");
        } else {
            match r {
                Err(ConfigError::Value { key, why, .. }) => {
                    assert_eq!(key, "rerun");
                    assert!(why.contains("without Rerun"), "{why}");
                }
                other => panic!("expected a refusal of rerun, got {other:?}"),
            }
        }
        assert!(parse("rerun = \"off\"").is_ok());
    }

    #[test]
    fn errors_name_the_key() {
        for (text, key) in [
            ("prefix = \"a//b\"", "prefix"),
            ("snapshot_interval_s = -1", "snapshot_interval_s"),
            ("log_level = \"[[[\"", "log_level"),
            ("[zenoh]\nmode = \"router\"", "zenoh.mode"),
            ("[zenoh]\nlisten = [\"udp/1.2.3.4:5\"]", "zenoh.listen[0]"),
            ("[zenoh]\nlisten = [\"tcp/127.0.0.1\"]", "zenoh.listen[0]"),
            ("[zenoh]\nmode = \"client\"", "zenoh.connect"),
            ("[zenoh]\nconfig_file = \"nope.json5\"", "zenoh.config_file"),
            ("[limits]\nmax_dim = 0", "limits.max_dim"),
            ("rerun = \"viewer\"", "rerun"),
            ("rerun_recording_id = \"a b\"", "rerun_recording_id"),
            ("[limits]\nqueue_depth = 1000000", "limits.queue_depth"),
            ("durability = \"disk\"", "durability"),
            ("log_failure = \"ignore\"", "log_failure"),
            (
                "[recording]\nretain_files = 2000000",
                "recording.retain_files",
            ),
        ] {
            match parse(text) {
                Err(ConfigError::Value { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: expected an error on {key}, got {other:?}"),
            }
        }
    }

    #[test]
    fn the_first_error_in_the_order_of_the_checks_is_the_one_reported() {
        for (text, key) in [
            (
                "durability = \"disk\"\n[limits]\nmax_dim = 0",
                "limits.max_dim",
            ),
            (
                "durability = \"disk\"\n[limits]\nqueue_depth = 0",
                "durability",
            ),
            ("log_failure = \"x\"\n[zenoh]\nmode = \"x\"", "zenoh.mode"),
        ] {
            match parse(text) {
                Err(ConfigError::Value { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: expected an error on {key}, got {other:?}"),
            }
        }
    }

    #[test]
    fn work_memory_and_time_limits_default_and_are_read() {
        let c = Config::defaults();
        let d = Limits::default();
        assert_eq!(c.limits.request.max_work, d.max_work);
        assert_eq!(c.limits.max_preprocess, Duration::from_secs(120));
        let c = parse("[limits]\nmax_work = 1_000_000\nmax_preprocess_s = 2.5").unwrap();
        assert_eq!(c.limits.request.max_work, 1_000_000);
        assert_eq!(c.limits.max_preprocess, Duration::from_millis(2500));
    }

    #[test]
    fn durability_defaults_to_process_and_refuse() {
        let c = Config::defaults();
        assert_eq!(c.durability, Durability::Process);
        assert_eq!(c.log_failure, LogFailure::Refuse);
        assert!(c.step_in_callback);
        let c = parse("durability = \"power\"\nlog_failure = \"continue\"").unwrap();
        assert_eq!(c.durability, Durability::Power);
        assert_eq!(c.log_failure, LogFailure::Continue);
        assert!(!parse("step_in_callback = false").unwrap().step_in_callback);
    }

    #[test]
    fn unknown_keys_and_wrong_types_are_refused_with_the_key() {
        for (text, needle) in [
            ("prefx = \"x\"", "prefx"),
            ("[limits]\nmax_dim = \"six\"", "max_dim"),
            ("[recording]\nmax_bytes = 1", "max_bytes"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{e}");
        }
    }

    #[test]
    fn the_shipped_config_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/ergodicd.toml");
        let c = Config::load(&path).unwrap();
        assert!(c.zenoh.listen.iter().all(|e| e.contains("127.0.0.1")));
        assert_eq!(c.ros2, None, "the ROS 2 face is off unless asked for");
    }

    #[test]
    fn recording_keys_default_and_are_read() {
        assert_eq!(Config::defaults().recording, RecordingSettings::default());
        let c = parse("[recording]\nretain_files = 3\ncompress = false").unwrap();
        assert_eq!((c.recording.retain_files, c.recording.compress), (3, false));
    }
}
