//! A standby's copies of its owner's sessions (`<state_dir>/follow/<owner>/<id>/`): each
//! batch the owner sends applied to them, item by item, with the record each copy needs next
//! as the answer; the owner's name watched for a takeover, and the copies handed out for it.
//! No Zenoh here: `standby.rs` is the standby's side of the network.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::Instant;

use ergodic_protocol::{StandbyStats, check_session};

use crate::config::Standby;
use crate::replica::{Ack, Batch, Item, arch};
use crate::store::{CopyError, SessionDir, StoreError};

/// What the copies are at.
#[derive(Debug, Default)]
pub(crate) struct Copies {
    /// The record each copy needs next; `None` until the owner sends it whole (a copy found
    /// on disk at start is kept for a takeover, but may be behind).
    pub(crate) next: HashMap<String, Option<u64>>,
    /// The copies were taken over: nothing more is taken.
    taken: bool,
}

/// This daemon as a standby.
pub(crate) struct Follow {
    pub(crate) config: Standby,
    /// `<state_dir>/follow/<owner>`.
    dir: PathBuf,
    pub(crate) copies: Mutex<Copies>,
    /// Since when the owner's name has been gone (`None` while it is up).
    pub(crate) down_since: Mutex<Option<Instant>>,
    /// This daemon's arithmetic ([`arch`]), to compare the owner's with.
    ours: String,
    other_arch: AtomicBool,
    pub(crate) taken_over: AtomicU64,
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Follow {
    /// A standby of `config.follow`, its copies in `state_dir`: those on disk are kept (a
    /// takeover restores them) and asked for again, whole, once the owner sends.
    pub(crate) fn new(config: Standby, state_dir: &Path) -> Self {
        let dir = state_dir.join("follow").join(&config.follow);
        let mut copies = Copies::default();
        for (id, _) in copy_dirs(&dir) {
            copies.next.insert(id, None);
        }
        Self {
            config,
            dir,
            copies: Mutex::new(copies),
            down_since: Mutex::new(Some(Instant::now())),
            ours: arch(),
            other_arch: AtomicBool::new(false),
            taken_over: AtomicU64::new(0),
        }
    }

    /// The standby's part of the counters.
    pub(crate) fn stats(&self, into: &mut StandbyStats) {
        let c = lock(&self.copies);
        if !c.taken {
            into.follows = self.config.follow.clone();
        }
        into.held = c.next.len() as u64;
        into.taken_over = self.taken_over.load(Ordering::Relaxed);
        into.other_arch = self.other_arch.load(Ordering::Relaxed);
    }

    /// The owner's name token appeared or went.
    pub(crate) fn owner_token(&self, up: bool) {
        let mut d = lock(&self.down_since);
        match (up, d.is_some()) {
            (true, _) => *d = None,
            (false, false) => {
                tracing::warn!(
                    owner = self.config.follow,
                    grace_s = self.config.grace.as_secs_f64(),
                    "the daemon this one follows is gone: taking its sessions over unless it \
                     is back within the grace"
                );
                *d = Some(Instant::now());
            }
            (false, true) => {}
        }
    }

    /// Whether a takeover is due: the owner gone for longer than the grace, copies held, and
    /// none taken over yet.
    pub(crate) fn due(&self) -> bool {
        let gone = lock(&self.down_since).is_some_and(|t| t.elapsed() >= self.config.grace);
        let c = lock(&self.copies);
        gone && !c.taken && !c.next.is_empty()
    }

    /// Applies a batch from the owner: each item to its session's copy, in order, answering
    /// the record each copy needs next. At most `max_copies` copies are held; `sync` makes
    /// the appended records durable first (`durability = "power"`).
    pub(crate) fn apply(&self, batch: Batch, max_copies: usize, sync: bool) -> Ack {
        if batch.owner != self.config.follow {
            return Ack::Refused(format!(
                "this daemon follows {:?}, not {:?}",
                self.config.follow, batch.owner
            ));
        }
        if batch.arch != self.ours && !self.other_arch.swap(true, Ordering::Relaxed) {
            tracing::warn!(
                owner = batch.owner,
                theirs = batch.arch,
                ours = self.ours,
                "the owner computes with other vector kernels: after a takeover its sessions' \
                 commands will be close to, not bit for bit, what it would have sent"
            );
        }
        if let Some(bad) = batch
            .items
            .iter()
            .find(|i| check_session(i.session()).is_err())
        {
            return Ack::Refused(format!("{:?} is not a session id", bad.session()));
        }
        let mut c = lock(&self.copies);
        if c.taken {
            return Ack::Refused("this daemon took the sessions over".into());
        }
        if let Some(list) = &batch.sessions {
            self.keep_only(&mut c, list);
        }
        let mut answers = Vec::with_capacity(batch.items.len());
        for item in batch.items {
            let id = item.session().to_string();
            let dir = SessionDir::at(self.dir.join(&id));
            let next = c.next.get(&id).copied().flatten();
            let result = match item {
                Item::Delete { .. } => {
                    c.next.remove(&id);
                    if let Err(e) = std::fs::remove_dir_all(dir.path())
                        && e.kind() != std::io::ErrorKind::NotFound
                    {
                        tracing::warn!(session = id, "removing the copy of a deleted session: {e}");
                    }
                    continue;
                }
                Item::Copy { copy, .. } => {
                    if !c.next.contains_key(&id) && c.next.len() >= max_copies {
                        tracing::warn!(
                            session = id,
                            "not copied: this standby holds {max_copies} copies already \
                             ([limits] max_sessions)"
                        );
                        answers.push((id, None));
                        continue;
                    }
                    std::fs::create_dir_all(&self.dir)
                        .map_err(|error| {
                            CopyError::Store(StoreError::Io {
                                path: self.dir.clone(),
                                error,
                            })
                        })
                        .and_then(|()| dir.write_copy(&copy))
                        .map(Some)
                }
                // Without an up-to-date copy, records and snapshots wait for the whole copy.
                Item::Records { first, frames, .. } => next
                    .map(|n| dir.append_copy(n, (first, &frames), sync))
                    .transpose(),
                Item::Snapshot { bytes, .. } => {
                    next.map(|n| dir.snapshot_copy(n, &bytes)).transpose()
                }
            };
            let n = match result {
                Ok(n) => n,
                Err(CopyError::Gap { .. }) => None,
                Err(e) => {
                    tracing::warn!(session = id, "the copy is not updated: {e}");
                    None
                }
            };
            if n.is_some() || c.next.contains_key(&id) || dir.path().exists() {
                c.next.insert(id.clone(), n);
            }
            answers.push((id, n));
        }
        Ack::Taken(answers)
    }

    /// Drops the copies of sessions the owner no longer has (deleted while it could not tell
    /// this standby).
    fn keep_only(&self, c: &mut Copies, list: &[String]) {
        for (id, path) in copy_dirs(&self.dir) {
            if !list.contains(&id) {
                c.next.remove(&id);
                match std::fs::remove_dir_all(&path) {
                    Ok(()) => {
                        tracing::info!(session = id, "copy dropped: the owner has no such session")
                    }
                    Err(e) => {
                        tracing::warn!(session = id, "dropping the copy of a deleted session: {e}")
                    }
                }
            }
        }
    }

    /// Follows on after a takeover given up: the copies are taken again (and asked for whole,
    /// as at start).
    pub(crate) fn untake(&self) {
        let mut c = lock(&self.copies);
        c.taken = false;
        for (id, _) in copy_dirs(&self.dir) {
            c.next.insert(id, None);
        }
    }

    /// Marks the copies taken over (no batch is taken after this) and hands their
    /// directories out.
    pub(crate) fn take(&self) -> Vec<(String, PathBuf)> {
        let mut c = lock(&self.copies);
        c.taken = true;
        c.next.clear();
        copy_dirs(&self.dir)
    }
}

/// The session directories under `dir` (an unfinished copy, `.<id>.copying`, is not one).
fn copy_dirs(dir: &Path) -> Vec<(String, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut out: Vec<(String, PathBuf)> = entries
        .flatten()
        .filter(|e| e.path().is_dir())
        .map(|e| (e.file_name().to_string_lossy().into_owned(), e.path()))
        .filter(|(n, _)| check_session(n).is_ok())
        .collect();
    out.sort();
    out
}

#[cfg(test)]
pub(crate) mod fixtures;
#[cfg(test)]
mod tests;
