//! A session's files under `<state_dir>/sessions/<id>/`:
//!
//! - `create.json`: the create request, as received;
//! - `what.bin`: W-hat's TT cores and the preprocessing time (restores skip the cross);
//! - `snapshot.bin`: the controller state after `next_index` records (atomic: temp, fsync,
//!   rename, fsync of the directory). It starts with [`snapshot::SNAPSHOT_MAGIC`]
//!   (`ergsnap6`) and keeps each agent's last observation, velocity and command (with its
//!   acceleration), the last metric computed, the reference and W-hat when a change made
//!   them differ from `create.json` and `what.bin`, and a batched session's held samples;
//!   the layouts before it (`ergsnap5`: no held samples; `ergsnap4`: no changed reference
//!   either; `ergsnap3`: no velocity or acceleration either; `ergsnap2`: no metric either;
//!   no magic: no observations) still restore;
//! - `wal-<first index>.log`: the write-ahead log, one framed record per accepted state or
//!   reset or reference change: `u32 length | u32 crc32 | bincode payload`, little-endian. A torn last record
//!   (a crash mid-write) is cut off on restore; a bad record anywhere else is an error.
//!   Version-1 logs hold [`WalRecord::State`] records (the point only); this daemon writes
//!   [`WalRecord::Observed`] (the observation as received as well), or
//!   [`WalRecord::Moving`] for a state that carried a velocity, and reads all three;
//!   [`WalRecord::Reference`] logs a change of the reference (its W-hat is computed again
//!   on restore).
//!
//! Files: `dir.rs` (the directory, `create.json`, `what.bin`, writing and reading the
//! snapshot), `snapshot.rs` (its layout), `snapshot_old.rs` (the five before it) and
//! `stored.rs` (the changed reference and held samples they keep), `wal.rs` (the log's records, framing and
//! files), `train.rs` (a tensor train as stored), `codec.rs` (the bounded bincode decoder),
//! `error.rs`. docs/ARCHITECTURE.md describes the format with the rest of the persistence.

mod codec;
mod copy;
mod dir;
mod error;
mod snapshot;
mod snapshot_old;
mod stored;
mod train;
mod wal;

pub(crate) use codec::{bincode_config, decode_bounded};
pub use copy::{CopyError, SessionCopy};
pub use dir::{SessionDir, WhatFile, sessions_dir};
pub use error::StoreError;
pub use snapshot::{SnapshotFile, StoredHeld, StoredReference};
pub use train::TrainData;
pub use wal::{WalRecord, frame};

/// Property tests and regression tests of the store's readers on arbitrary bytes (issue 18,
/// item 11; `fuzz/` fuzzes the same readers with cargo-fuzz).
#[cfg(test)]
mod fuzz_tests;
