//! A session's recording (`record = true`), written as a series of parts so that it cannot
//! fill the disk: the open part is closed once it would grow past `max_file_bytes` or is
//! `max_file_age_s` old (checked at each record), closed parts are gzipped, and the oldest
//! closed parts beyond `retain_bytes` or `retain_files` are deleted, each deletion counted in
//! `stats.recordings_pruned`. The format and the part names are in
//! `protocol/src/recording.rs`.
//!
//! Only the session's writer thread appends. A rotation writes the new part's header to a
//! temporary file and renames it into place before the record that opens it is written, so
//! after a crash at any instant the last part is whole up to a possibly torn last line, and
//! the series holds every record up to the last one in its last part exactly once. Syncing,
//! compressing and pruning closed parts run on a thread of their own, never the writer's; a
//! compression writes `<part>.jsonl.gz.tmp`, syncs it, renames it and only then removes the
//! plain part, so a crash leaves the plain part, or both (equal), never neither.
//!
//! Files: `settings.rs` (the `[recording]` values), `recorder.rs` (creating, reopening and
//! appending to a recording, the rotation), `closer.rs` (syncing, gzipping and pruning closed
//! parts, on the closer's thread), `parts.rs` (a part's header, its tail after a crash, and
//! the leftovers of an interrupted rotation), `error.rs`.

mod closer;
mod error;
mod parts;
mod recorder;
mod settings;
#[cfg(test)]
mod tests;

pub use error::RecordingError;
pub use recorder::{Recorder, Recordings};
pub use settings::RecordingSettings;
