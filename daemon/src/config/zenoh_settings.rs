//! `[zenoh]`: how the daemon joins Zenoh, its endpoints checked, and the Zenoh configuration
//! built from them over an optional JSON5 file whose relative paths are resolved beside it.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use ergodic_client::{ZenohFileError, check_endpoint, endpoint_list, read_zenoh_file};

use super::error::{ConfigError, bad};

/// `[zenoh]` as written (every key optional).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawZenoh {
    mode: Option<String>,
    listen: Option<Vec<String>>,
    connect: Option<Vec<String>>,
    multicast_scouting: Option<bool>,
    config_file: Option<PathBuf>,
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
    /// Endpoints to listen on (default `tcp/127.0.0.1:7447` for a peer, none for a client).
    pub listen: Vec<String>,
    /// Endpoints to connect to (a router, other peers).
    pub connect: Vec<String>,
    /// Multicast scouting (off by default: nothing is announced on the LAN).
    pub multicast_scouting: bool,
    /// A Zenoh JSON5 configuration applied first: TLS, user/password, access control.
    pub config_file: Option<PathBuf>,
}

impl RawZenoh {
    /// Checks `[zenoh]`; `base` (the config file's directory) anchors `config_file`.
    pub(super) fn check(self, base: &Path) -> Result<ZenohSettings, ConfigError> {
        let z = self;
        let mode = match z.mode.as_deref().unwrap_or("peer") {
            "peer" => ZenohMode::Peer,
            "client" => ZenohMode::Client,
            other => {
                return Err(bad(
                    "zenoh.mode",
                    other,
                    "must be \"peer\" or \"client\" (a router is `ergodic router`, or zenohd)",
                ));
            }
        };
        // A client of a router is reached through the router: it listens nowhere by default.
        let listen = z.listen.unwrap_or_else(|| match mode {
            ZenohMode::Peer => vec!["tcp/127.0.0.1:7447".into()],
            ZenohMode::Client => Vec::new(),
        });
        let connect = z.connect.unwrap_or_default();
        for (name, list) in [("zenoh.listen", &listen), ("zenoh.connect", &connect)] {
            for (i, e) in list.iter().enumerate() {
                check_endpoint(e).map_err(|why| bad(format!("{name}[{i}]"), e, why.to_string()))?;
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
        Ok(ZenohSettings {
            mode,
            listen,
            connect,
            multicast_scouting: z.multicast_scouting.unwrap_or(false),
            config_file,
        })
    }
}

impl ZenohSettings {
    /// The Zenoh configuration: `config_file` first, then these settings over it.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, ConfigError> {
        let z = self;
        let mut c = match &z.config_file {
            Some(p) => read_zenoh_file(p).map_err(|e| match e {
                ZenohFileError::Read { file, why } => bad("zenoh.config_file", file, why),
                ZenohFileError::Path { key, path, why } => bad(key, path, why),
            })?,
            None => zenoh::Config::default(),
        };
        let mode = match z.mode {
            ZenohMode::Peer => "\"peer\"",
            ZenohMode::Client => "\"client\"",
        };
        for (key, value, name) in [
            ("mode", mode.to_string(), "zenoh.mode"),
            ("listen/endpoints", endpoint_list(&z.listen), "zenoh.listen"),
            (
                "connect/endpoints",
                endpoint_list(&z.connect),
                "zenoh.connect",
            ),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `[zenoh]` as if read from a config file in `base`.
    fn settings(text: &str, base: &Path) -> Result<ZenohSettings, ConfigError> {
        toml::from_str::<RawZenoh>(text).unwrap().check(base)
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
        let c = settings("config_file = \"zenoh/z.json5\"", &dir)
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
    fn quic_is_taken_with_the_tls_feature_and_refused_by_name_without_it() {
        let got = settings(
            "mode = \"client\"\nconnect = [\"tcp/10.0.0.1:7447\", \"quic/10.0.0.1:7447\"]",
            Path::new("."),
        );
        if cfg!(feature = "tls") {
            assert!(got.is_ok(), "{got:?}");
        } else {
            match got {
                Err(ConfigError::Value { key, why, .. }) => {
                    assert_eq!(key, "zenoh.connect[1]");
                    assert!(why.contains("`tls` feature"), "{why}");
                }
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn a_missing_file_in_the_zenoh_config_is_named_with_its_key_and_resolved_path() {
        let dir = scratch("missing");
        std::fs::write(
            dir.join("z.json5"),
            "{ transport: { auth: { usrpwd: { dictionary_file: \"nope.txt\" } } } }",
        )
        .unwrap();
        let e = settings("config_file = \"z.json5\"", &dir)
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
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let c = settings("config_file = \"zenoh-secure.json5\"", &dir)
            .unwrap()
            .zenoh_config()
            .unwrap();
        let got = zenoh_string(&c, "transport/auth/usrpwd/dictionary_file").unwrap();
        let want = dir.join("credentials.txt");
        assert_eq!(
            Path::new(&got).canonicalize().unwrap(),
            want.canonicalize().unwrap()
        );
    }
}
