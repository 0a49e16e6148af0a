//! `ergodicd.toml`: read, defaulted and checked at start, with errors that name the key.

use std::path::{Path, PathBuf};
use std::time::Duration;

use ergodic_protocol::{Keys, Limits};
use serde::Deserialize;
use thiserror::Error;

use crate::recording::RecordingSettings;

/// A configuration that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read {path}: {error}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The TOML does not parse, or has an unknown key or a wrong type.
    #[error("{path}: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message (it names the key and line).
        message: String,
    },
    /// A key has a value that cannot be used.
    #[error("{key} = {value}: {why}")]
    Value {
        /// The key, dotted (`zenoh.listen[0]`).
        key: String,
        /// The value.
        value: String,
        /// What is wrong.
        why: String,
    },
}

fn bad(key: impl Into<String>, value: impl std::fmt::Debug, why: impl Into<String>) -> ConfigError {
    ConfigError::Value {
        key: key.into(),
        value: format!("{value:?}"),
        why: why.into(),
    }
}

/// The file as written (every key optional).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    prefix: Option<String>,
    state_dir: Option<PathBuf>,
    snapshot_interval_s: Option<f64>,
    shutdown_timeout_s: Option<f64>,
    record: Option<bool>,
    durability: Option<String>,
    log_failure: Option<String>,
    log_level: Option<String>,
    rerun: Option<String>,
    rerun_recording_id: Option<String>,
    #[serde(default)]
    zenoh: RawZenoh,
    #[serde(default)]
    limits: RawLimits,
    #[serde(default)]
    recording: RawRecording,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawZenoh {
    mode: Option<String>,
    listen: Option<Vec<String>>,
    connect: Option<Vec<String>>,
    multicast_scouting: Option<bool>,
    config_file: Option<PathBuf>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLimits {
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

/// Zenoh mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZenohMode {
    /// A peer: works alone on one machine, no router needed.
    Peer,
    /// A client of a router (`connect` names it).
    Client,
}

/// How the daemon joins Zenoh.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohSettings {
    /// Peer or client.
    pub mode: ZenohMode,
    /// Endpoints to listen on (default `tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Endpoints to connect to (a router, other peers).
    pub connect: Vec<String>,
    /// Multicast scouting (off by default: nothing is announced on the LAN).
    pub multicast_scouting: bool,
    /// A Zenoh JSON5 configuration applied first: TLS, user/password, access control.
    pub config_file: Option<PathBuf>,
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

/// A checked configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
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

    fn check(raw: RawConfig, base: &Path) -> Result<Self, ConfigError> {
        let prefix = raw.prefix.unwrap_or_else(|| "ergodic".into());
        let keys = Keys::new(&prefix).map_err(|e| bad("prefix", &prefix, e.to_string()))?;
        let state_dir = base.join(raw.state_dir.unwrap_or_else(|| "ergodicd-state".into()));
        let seconds = |key: &str, v: Option<f64>, default: f64, max: f64| {
            let v = v.unwrap_or(default);
            if v.is_finite() && v > 0.0 && v <= max {
                Ok(Duration::from_secs_f64(v))
            } else {
                Err(bad(
                    key,
                    v,
                    format!("must be a number of seconds in (0, {max}]"),
                ))
            }
        };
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

        let z = raw.zenoh;
        let mode = match z.mode.as_deref().unwrap_or("peer") {
            "peer" => ZenohMode::Peer,
            "client" => ZenohMode::Client,
            other => return Err(bad("zenoh.mode", other, "must be \"peer\" or \"client\"")),
        };
        let listen = z
            .listen
            .unwrap_or_else(|| vec!["tcp/127.0.0.1:7447".into()]);
        let connect = z.connect.unwrap_or_default();
        for (name, list) in [("zenoh.listen", &listen), ("zenoh.connect", &connect)] {
            for (i, e) in list.iter().enumerate() {
                check_endpoint(e).map_err(|why| bad(format!("{name}[{i}]"), e, why))?;
            }
        }
        if mode == ZenohMode::Client && connect.is_empty() {
            return Err(bad(
                "zenoh.connect",
                &connect,
                "client mode needs the router's endpoint to connect to",
            ));
        }
        let config_file = z.config_file.map(|p| base.join(p));
        if let Some(p) = &config_file
            && !p.is_file()
        {
            return Err(bad("zenoh.config_file", p, "no such file"));
        }

        let l = raw.limits;
        let d = Limits::default();
        let limit = |key: &str, v: Option<usize>, default: usize, max: usize| {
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
        };
        let positive = |key: &str, v: Option<u64>, default: u64| match v.unwrap_or(default) {
            0 => Err(bad(format!("limits.{key}"), 0, "must be at least 1")),
            v => Ok(v),
        };
        let request = Limits {
            max_dim: limit("max_dim", l.max_dim, d.max_dim, 32)?,
            max_k: limit("max_k", l.max_k, d.max_k, 256)?,
            max_nodes: limit("max_nodes", l.max_nodes, d.max_nodes, 512)?,
            max_rank: limit("max_rank", l.max_rank, d.max_rank, 512)?,
            max_components: limit("max_components", l.max_components, d.max_components, 256)?,
            max_samples: limit("max_samples", l.max_samples, d.max_samples, 1_000_000)?,
            max_work: positive("max_work", l.max_work, d.max_work)?,
            max_memory_bytes: positive("max_memory_bytes", l.max_memory_bytes, d.max_memory_bytes)?,
        };
        let max_preprocess = seconds(
            "limits.max_preprocess_s",
            l.max_preprocess_s,
            120.0,
            86_400.0,
        )?;
        let durability = match raw.durability.as_deref().unwrap_or("process") {
            "process" => Durability::Process,
            "power" => Durability::Power,
            other => {
                return Err(bad(
                    "durability",
                    other,
                    "must be \"process\" (survives a crash of the daemon) or \"power\" (fsync \
                     before each command: survives a power cut)",
                ));
            }
        };
        let log_failure = match raw.log_failure.as_deref().unwrap_or("refuse") {
            "refuse" => LogFailure::Refuse,
            "continue" => LogFailure::Continue,
            other => {
                return Err(bad(
                    "log_failure",
                    other,
                    "must be \"refuse\" (no command while the log cannot be written) or \
                     \"continue\" (commands go on, counted as unlogged)",
                ));
            }
        };
        let limits = DaemonLimits {
            request,
            max_preprocess,
            max_sessions: limit("max_sessions", l.max_sessions, 64, 10_000)?,
            queue_depth: limit("queue_depth", l.queue_depth, 64, 65_536)?,
        };
        Ok(Self {
            keys,
            state_dir,
            snapshot_interval,
            shutdown_timeout,
            record: raw.record.unwrap_or(false),
            recording: check_recording(raw.recording)?,
            durability,
            log_failure,
            log_level,
            rerun,
            rerun_recording_id: raw.rerun_recording_id,
            zenoh: ZenohSettings {
                mode,
                listen,
                connect,
                multicast_scouting: z.multicast_scouting.unwrap_or(false),
                config_file,
            },
            limits,
        })
    }

    /// The Zenoh configuration: `config_file` first, then this file's keys over it.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, ConfigError> {
        let z = &self.zenoh;
        let mut c = match &z.config_file {
            Some(p) => {
                let mut c = zenoh::Config::from_file(p)
                    .map_err(|e| bad("zenoh.config_file", p, e.to_string()))?;
                anchor_zenoh_paths(&mut c, p)?;
                c
            }
            None => zenoh::Config::default(),
        };
        let list = |v: &[String]| {
            let q: Vec<String> = v.iter().map(|e| format!("{e:?}")).collect();
            format!("[{}]", q.join(","))
        };
        let mode = match z.mode {
            ZenohMode::Peer => "\"peer\"",
            ZenohMode::Client => "\"client\"",
        };
        for (key, value, name) in [
            ("mode", mode.to_string(), "zenoh.mode"),
            ("listen/endpoints", list(&z.listen), "zenoh.listen"),
            ("connect/endpoints", list(&z.connect), "zenoh.connect"),
            (
                "scouting/multicast/enabled",
                z.multicast_scouting.to_string(),
                "zenoh.multicast_scouting",
            ),
        ] {
            c.insert_json5(key, &value)
                .map_err(|e| bad(name, &value, e.to_string()))?;
        }
        // Zenoh would reassemble messages of up to 1 GiB before the protocol's own 16 MiB cap
        // could refuse them; a peer must not make the daemon allocate that much.
        let max = (ergodic_protocol::codec::MAX_MESSAGE_BYTES + (1 << 20)).to_string();
        c.insert_json5("transport/link/rx/max_message_size", &max)
            .map_err(|e| bad("zenoh", &max, e.to_string()))?;
        Ok(c)
    }
}

/// The keys of a Zenoh 1.10 configuration whose values name files (zenoh-config's `UsrPwdConf`,
/// `PubKeyConf` and `TLSConf`).
const ZENOH_PATH_KEYS: [&str; 9] = [
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/public_key_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/known_keys_file",
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_private_key",
    "transport/link/tls/connect_certificate",
];

/// Resolves the relative file paths in a Zenoh configuration read from `file` against `file`'s
/// directory, and checks that each names a file. Zenoh itself would resolve them against the
/// working directory, which under systemd is `/`.
fn anchor_zenoh_paths(c: &mut zenoh::Config, file: &Path) -> Result<(), ConfigError> {
    let dir = std::path::absolute(file)
        .map_err(|e| bad("zenoh.config_file", file, e.to_string()))?
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    for key in ZENOH_PATH_KEYS {
        let name = || format!("{} in {}", key.replace('/', "."), file.display());
        let json = c
            .get_json(key)
            .map_err(|e| bad(name(), key, e.to_string()))?;
        let Ok(serde_json::Value::String(value)) = serde_json::from_str(&json) else {
            continue; // null: not set
        };
        let path = dir.join(&value);
        if !path.is_file() {
            return Err(bad(name(), &path, "no such file"));
        }
        let text = path
            .to_str()
            .ok_or_else(|| bad(name(), &path, "the path is not UTF-8"))?;
        let quoted = serde_json::Value::String(text.to_string()).to_string();
        c.insert_json5(key, &quoted)
            .map_err(|e| bad(name(), &path, e.to_string()))?;
    }
    Ok(())
}

/// `[recording]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRecording {
    max_file_bytes: Option<u64>,
    max_file_age_s: Option<f64>,
    retain_bytes: Option<u64>,
    retain_files: Option<u64>,
    compress: Option<bool>,
}

/// Checks `[recording]`, defaults from [`RecordingSettings::default`].
fn check_recording(r: RawRecording) -> Result<RecordingSettings, ConfigError> {
    let d = RecordingSettings::default();
    let within = |key: &str, v: Option<u64>, default: u64, lo: u64, hi: u64| {
        let v = v.unwrap_or(default);
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(bad(
                format!("recording.{key}"),
                v,
                format!("must be in {lo}..={hi}"),
            ))
        }
    };
    let age = r.max_file_age_s.unwrap_or(d.max_file_age.as_secs_f64());
    if !(age.is_finite() && age > 0.0 && age <= 31_536_000.0) {
        return Err(bad(
            "recording.max_file_age_s",
            age,
            "must be a number of seconds in (0, 31536000] (a year)",
        ));
    }
    Ok(RecordingSettings {
        // A part must hold at least a create request or a 32-dimensional step.
        max_file_bytes: within(
            "max_file_bytes",
            r.max_file_bytes,
            d.max_file_bytes,
            4096,
            1 << 40,
        )?,
        max_file_age: Duration::from_secs_f64(age),
        retain_bytes: within("retain_bytes", r.retain_bytes, d.retain_bytes, 0, 1 << 50)?,
        retain_files: within("retain_files", r.retain_files, d.retain_files, 0, 1_000_000)?,
        compress: r.compress.unwrap_or(d.compress),
    })
}

/// Checks a tracing filter without installing it.
pub fn check_log_level(level: &str) -> Result<(), ConfigError> {
    tracing_subscriber::EnvFilter::try_new(level)
        .map(|_| ())
        .map_err(|e| bad("log_level", level, e.to_string()))
}

fn check_endpoint(e: &str) -> Result<(), String> {
    let (proto, addr) = e
        .split_once('/')
        .ok_or("an endpoint is <protocol>/<address>, like tcp/127.0.0.1:7447")?;
    match proto {
        "tcp" | "tls" => {
            let addr = addr.split('#').next().unwrap_or(addr);
            let (_, port) = addr.rsplit_once(':').ok_or("the address needs a :port")?;
            port.parse::<u16>()
                .map(|_| ())
                .map_err(|_| format!("port {port:?} is not a number in 0..=65535"))
        }
        "unixsock-stream" => {
            if addr.is_empty() {
                Err("a unixsock-stream endpoint needs a socket path".into())
            } else {
                Ok(())
            }
        }
        other => Err(format!(
            "protocol {other:?} is not built in: use tcp, tls or unixsock-stream"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        assert_eq!(c.limits.request.max_memory_bytes, d.max_memory_bytes);
        assert_eq!(c.limits.max_preprocess, Duration::from_secs(120));
        let c = parse(
            "[limits]\nmax_work = 1_000_000\nmax_memory_bytes = 4096\nmax_preprocess_s = 2.5",
        )
        .unwrap();
        assert_eq!(c.limits.request.max_work, 1_000_000);
        assert_eq!(c.limits.request.max_memory_bytes, 4096);
        assert_eq!(c.limits.max_preprocess, Duration::from_millis(2500));
        for (text, key) in [
            ("max_work = 0", "limits.max_work"),
            ("max_memory_bytes = 0", "limits.max_memory_bytes"),
            ("max_preprocess_s = 0", "limits.max_preprocess_s"),
            ("max_preprocess_s = 1e9", "limits.max_preprocess_s"),
        ] {
            match parse(&format!("[limits]\n{text}")) {
                Err(ConfigError::Value { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: expected an error on {key}, got {other:?}"),
            }
        }
    }

    #[test]
    fn durability_defaults_to_process_and_refuse() {
        let c = Config::defaults();
        assert_eq!(c.durability, Durability::Process);
        assert_eq!(c.log_failure, LogFailure::Refuse);
        let c = parse("durability = \"power\"\nlog_failure = \"continue\"").unwrap();
        assert_eq!(c.durability, Durability::Power);
        assert_eq!(c.log_failure, LogFailure::Continue);
    }

    #[test]
    fn unknown_keys_and_wrong_types_are_refused_with_the_key() {
        for (text, needle) in [
            ("prefx = \"x\"", "prefx"),
            ("[limits]\nmax_dim = \"six\"", "max_dim"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{e}");
        }
    }

    /// A fresh directory for one test.
    fn scratch(name: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("ergodic-config-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        p
    }

    fn zenoh_string(c: &zenoh::Config, key: &str) -> Option<String> {
        serde_json::from_str(&c.get_json(key).unwrap()).unwrap()
    }

    #[test]
    fn zenoh_file_paths_are_resolved_against_the_json5_file_not_the_working_directory() {
        let dir = scratch("anchor");
        std::fs::create_dir_all(dir.join("zenoh/certs")).unwrap();
        let absolute = dir.join("elsewhere.pem");
        for f in [
            "zenoh/users.txt",
            "zenoh/certs/ca.pem",
            "zenoh/certs/key.pem",
        ] {
            std::fs::write(dir.join(f), "x").unwrap();
        }
        std::fs::write(&absolute, "x").unwrap();
        std::fs::write(
            dir.join("zenoh/z.json5"),
            format!(
                "{{ transport: {{ auth: {{ usrpwd: {{ dictionary_file: \"users.txt\" }} }},
                   link: {{ tls: {{ root_ca_certificate: \"certs/ca.pem\",
                                    listen_private_key: \"./certs/key.pem\",
                                    listen_certificate: {:?} }} }} }} }}",
                absolute.to_str().unwrap()
            ),
        )
        .unwrap();
        let c = Config::parse(
            "[zenoh]\nconfig_file = \"zenoh/z.json5\"",
            &dir.join("ergodicd.toml"),
        )
        .unwrap()
        .zenoh_config()
        .unwrap();
        let z = dir.join("zenoh");
        for (key, want) in [
            ("transport/auth/usrpwd/dictionary_file", z.join("users.txt")),
            (
                "transport/link/tls/root_ca_certificate",
                z.join("certs/ca.pem"),
            ),
            (
                "transport/link/tls/listen_private_key",
                z.join("./certs/key.pem"),
            ),
            ("transport/link/tls/listen_certificate", absolute.clone()),
        ] {
            let got = zenoh_string(&c, key).unwrap();
            assert_eq!(Path::new(&got), want, "{key}");
        }
        // Unset keys stay unset.
        assert_eq!(
            zenoh_string(&c, "transport/link/tls/connect_certificate"),
            None
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_missing_file_in_the_zenoh_config_is_named_with_its_key_and_resolved_path() {
        let dir = scratch("missing");
        std::fs::write(
            dir.join("z.json5"),
            "{ transport: { auth: { usrpwd: { dictionary_file: \"nope.txt\" } } } }",
        )
        .unwrap();
        let e = Config::parse(
            "[zenoh]\nconfig_file = \"z.json5\"",
            &dir.join("ergodicd.toml"),
        )
        .unwrap()
        .zenoh_config()
        .unwrap_err();
        match e {
            ConfigError::Value { key, value, why } => {
                assert!(
                    key.starts_with("transport.auth.usrpwd.dictionary_file in "),
                    "{key}"
                );
                assert!(
                    value.contains(dir.join("nope.txt").to_str().unwrap()),
                    "{value}"
                );
                assert_eq!(why, "no such file");
            }
            other => panic!("{other:?}"),
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_shipped_secure_config_finds_its_credentials_beside_itself() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/ergodicd.toml");
        let c = Config::parse("[zenoh]\nconfig_file = \"zenoh-secure.json5\"", &path)
            .unwrap()
            .zenoh_config()
            .unwrap();
        let got = zenoh_string(&c, "transport/auth/usrpwd/dictionary_file").unwrap();
        let want = path.with_file_name("credentials.txt");
        assert_eq!(
            Path::new(&got).canonicalize().unwrap(),
            want.canonicalize().unwrap()
        );
    }

    #[test]
    fn the_shipped_config_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/ergodicd.toml");
        let c = Config::load(&path).unwrap();
        assert!(c.zenoh.listen.iter().all(|e| e.contains("127.0.0.1")));
    }

    #[test]
    fn recording_keys_default_to_a_bounded_recording_and_are_checked() {
        let c = Config::defaults();
        assert_eq!(c.recording, RecordingSettings::default());
        let c = parse(
            "[recording]\nmax_file_bytes = 1048576\nmax_file_age_s = 60\nretain_bytes = 0\n\
             retain_files = 3\ncompress = false",
        )
        .unwrap();
        assert_eq!(
            c.recording,
            RecordingSettings {
                max_file_bytes: 1 << 20,
                max_file_age: Duration::from_secs(60),
                retain_bytes: 0,
                retain_files: 3,
                compress: false,
            }
        );
        for (text, key) in [
            ("max_file_bytes = 1", "max_file_bytes"),
            ("max_file_age_s = 0", "max_file_age_s"),
            ("retain_files = 2000000", "retain_files"),
        ] {
            match parse(&format!("[recording]\n{text}")) {
                Err(ConfigError::Value { key: k, .. }) => assert_eq!(k, format!("recording.{key}")),
                other => panic!("{text}: expected an error on {key}, got {other:?}"),
            }
        }
        let e = parse("[recording]\nmax_bytes = 1").unwrap_err().to_string();
        assert!(e.contains("max_bytes"), "{e}");
    }
}
