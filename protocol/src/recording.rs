//! The recording format: one JSON object per line, so any language can read it and a
//! session can be replayed (`ergodic replay`) to the same commands, bit for bit.
//!
//! A recording is a series of *parts* (files), so that it can be rotated, compressed and
//! pruned. Part 0, `<base>.jsonl`, starts with `{"create": {...}}` (the request that made the
//! session); part n >= 1, `<base>.<n as 6 digits>.jsonl`, starts with `{"part": {...}}`
//! naming its number and its first record. Then, in the order the daemon applied them,
//! `{"step": {...}}`, `{"reset": {...}}` and `{"reference": {...}}` lines (a reference change:
//! an update, or looks that saw nothing). A closed part may be gzipped (`.jsonl.gz`).
//! `index` counts every applied record from 0, continuous across parts; `daemon_ns` is the
//! daemon's wall clock (Unix ns). `<base>` is `<session>-<ms>` (the create time, Unix ms).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::message::{Command, CreateSession, ObserveAbsence, State, UpdateReference};

/// One line of a recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordLine {
    /// The session's create request (the first line of part 0).
    Create(RecordCreate),
    /// The first line of every later part.
    Part(RecordPart),
    /// A state applied and the command it produced.
    Step(RecordStep),
    /// W(t) was reset.
    Reset(RecordReset),
    /// The reference changed between two steps.
    Reference(RecordReference),
}

/// A change of a session's reference, as it took effect: one update, or the looks that saw
/// nothing batched into one change (applied in order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceChange {
    /// A new reference.
    Update(UpdateReference),
    /// Looks that saw nothing, oldest first.
    Absences(Vec<ObserveAbsence>),
}

/// A reference change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordReference {
    /// Record index.
    pub index: u64,
    /// When the daemon applied it.
    pub daemon_ns: u64,
    /// The change.
    pub change: ReferenceChange,
}

/// The first line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordCreate {
    /// When the session was created.
    pub daemon_ns: u64,
    /// The request, as received.
    pub request: CreateSession,
}

/// The first line of part n >= 1: which part it is and where it continues the series.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordPart {
    /// The session recorded.
    pub session: String,
    /// This part's number (the one in its file name).
    pub part: u64,
    /// The index of the first record in this part (the previous part ends just before it).
    pub first_index: u64,
    /// When the part was opened.
    pub daemon_ns: u64,
}

/// A step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordStep {
    /// Record index.
    pub index: u64,
    /// When the daemon applied it.
    pub daemon_ns: u64,
    /// The state as received.
    pub state: State,
    /// The point the controller took (the observation in domain coordinates).
    pub point: Vec<f64>,
    /// The command sent.
    pub command: Command,
}

/// A reset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordReset {
    /// Record index.
    pub index: u64,
    /// When the daemon applied it.
    pub daemon_ns: u64,
}

impl RecordLine {
    /// The record index (`None` for the create and part lines).
    pub fn index(&self) -> Option<u64> {
        match self {
            Self::Create(_) | Self::Part(_) => None,
            Self::Step(s) => Some(s.index),
            Self::Reset(r) => Some(r.index),
            Self::Reference(r) => Some(r.index),
        }
    }
}

/// The extension of a part's file.
pub const EXTENSION: &str = ".jsonl";
/// What a compressed part's name ends with.
pub const COMPRESSED: &str = ".jsonl.gz";

/// The file name of part `part` of the series `base` (`compressed`: its gzipped form).
pub fn part_name(base: &str, part: u64, compressed: bool) -> String {
    let ext = if compressed { COMPRESSED } else { EXTENSION };
    if part == 0 {
        format!("{base}{ext}")
    } else {
        format!("{base}.{part:06}{ext}")
    }
}

/// A part's file name, taken apart.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PartName {
    /// The series (`<session>-<ms>`).
    pub base: String,
    /// The part number.
    pub part: u64,
    /// Gzipped.
    pub compressed: bool,
}

/// Splits a file name made by [`part_name`]; `None` for anything else.
pub fn parse_part_name(name: &str) -> Option<PartName> {
    let (rest, compressed) = match name.strip_suffix(COMPRESSED) {
        Some(r) => (r, true),
        None => (name.strip_suffix(EXTENSION)?, false),
    };
    let numbered = rest.rsplit_once('.').and_then(|(base, n)| {
        let digits = n.len() >= 6 && n.bytes().all(|b| b.is_ascii_digit());
        let part = n.parse::<u64>().ok().filter(|&p| digits && p > 0)?;
        Some((base, part))
    });
    let (base, part) = numbered.unwrap_or((rest, 0));
    if base.is_empty() {
        return None;
    }
    Some(PartName {
        base: base.to_string(),
        part,
        compressed,
    })
}

/// The files of one part: plain, gzipped, or both (a crash between writing the gzipped copy
/// and removing the plain one; both are then complete).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PartFiles {
    /// `<name>.jsonl`.
    pub plain: Option<PathBuf>,
    /// `<name>.jsonl.gz`.
    pub compressed: Option<PathBuf>,
}

impl PartFiles {
    /// The file to read: the plain one if there is one.
    pub fn read_from(&self) -> Option<(&Path, bool)> {
        match (&self.plain, &self.compressed) {
            (Some(p), _) => Some((p, false)),
            (None, Some(c)) => Some((c, true)),
            (None, None) => None,
        }
    }
}

/// The parts of the series `base` in `dir`, by part number.
pub fn series_parts(dir: &Path, base: &str) -> std::io::Result<BTreeMap<u64, PartFiles>> {
    let mut parts: BTreeMap<u64, PartFiles> = BTreeMap::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let Some(p) = name.to_str().and_then(parse_part_name) else {
            continue;
        };
        if p.base != base {
            continue;
        }
        let files = parts.entry(p.part).or_default();
        if p.compressed {
            files.compressed = Some(entry.path());
        } else {
            files.plain = Some(entry.path());
        }
    }
    Ok(parts)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn part_names_round_trip_and_part_zero_keeps_the_old_name() {
        assert_eq!(part_name("arm-1700", 0, false), "arm-1700.jsonl");
        assert_eq!(part_name("arm-1700", 3, true), "arm-1700.000003.jsonl.gz");
        for (part, compressed) in [
            (0, false),
            (0, true),
            (1, false),
            (12, true),
            (1_234_567, false),
        ] {
            let name = part_name("a-b_c-17", part, compressed);
            assert_eq!(
                parse_part_name(&name),
                Some(PartName {
                    base: "a-b_c-17".into(),
                    part,
                    compressed
                }),
                "{name}"
            );
        }
        // A file named by hand is a series of one part.
        assert_eq!(parse_part_name("tampered.jsonl").unwrap().part, 0);
        assert_eq!(parse_part_name("my.copy.jsonl").unwrap().base, "my.copy");
        for bad in ["x.json", ".jsonl", "a.000000.jsonl.gz.tmp", "a.jsonl.tmp"] {
            assert!(parse_part_name(bad).is_none_or(|p| p.base != "a"), "{bad}");
        }
    }

    #[test]
    fn the_part_line_is_tagged_and_strict() {
        let line = RecordLine::Part(RecordPart {
            session: "s".into(),
            part: 2,
            first_index: 40,
            daemon_ns: 7,
        });
        let text = serde_json::to_string(&line).unwrap();
        assert_eq!(
            text,
            r#"{"part":{"session":"s","part":2,"first_index":40,"daemon_ns":7}}"#
        );
        assert_eq!(serde_json::from_str::<RecordLine>(&text).unwrap(), line);
        assert!(
            serde_json::from_str::<RecordLine>(
                r#"{"part":{"session":"s","part":2,"first_index":40,"daemon_ns":7,"x":1}}"#
            )
            .is_err()
        );
        assert_eq!(line.index(), None);
    }
}
