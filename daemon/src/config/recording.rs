//! `[recording]`: when a recording's parts are closed, and how many closed parts are kept.

use std::time::Duration;

use serde::Deserialize;

use super::error::{ConfigError, bad};
use crate::recording::RecordingSettings;

/// `[recording]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRecording {
    max_file_bytes: Option<u64>,
    max_file_age_s: Option<f64>,
    retain_bytes: Option<u64>,
    retain_files: Option<u64>,
    compress: Option<bool>,
}

impl RawRecording {
    /// Checks `[recording]`, defaults from [`RecordingSettings::default`].
    pub(super) fn check(self) -> Result<RecordingSettings, ConfigError> {
        let r = self;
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
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<RecordingSettings, ConfigError> {
        toml::from_str::<RawRecording>(text).unwrap().check()
    }

    #[test]
    fn recording_keys_default_to_a_bounded_recording_and_are_checked() {
        assert_eq!(parse("").unwrap(), RecordingSettings::default());
        let c = parse(
            "max_file_bytes = 1048576\nmax_file_age_s = 60\nretain_bytes = 0\n\
             retain_files = 3\ncompress = false",
        )
        .unwrap();
        assert_eq!(
            c,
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
            match parse(text) {
                Err(ConfigError::Value { key: k, .. }) => assert_eq!(k, format!("recording.{key}")),
                other => panic!("{text}: expected an error on {key}, got {other:?}"),
            }
        }
        let e = toml::from_str::<RawRecording>("max_bytes = 1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_bytes"), "{e}");
    }
}
