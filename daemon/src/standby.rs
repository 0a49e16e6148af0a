//! A standby (`[standby] follow = "<owner>"`): this daemon keeps a copy of each of the owner's
//! sessions under `<state_dir>/follow/<owner>/<id>/`, made of what the owner's shipper sends
//! it on `<prefix>/node/<me>/replica`, and announces itself with the token
//! `<prefix>/node/<owner>/standby/<me>/<mode>`. When the owner's name has been gone from the
//! network for longer than the grace, it moves the copies into its own sessions and restores
//! them, as a restart would, and serves them from then on (it follows nobody after that).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::sync_channel;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use ergodic_protocol::{StandbyStats, check_session};
use zenoh::Wait;

use crate::config::Standby;
use crate::context::Context;
use crate::error::DaemonError;
use crate::registry::read;
use crate::replica::{Ack, Batch, Item, arch, decode, encode};
use crate::store::{CopyError, SessionDir, sessions_dir};
use crate::stored::restore_one;

/// Batches the standby's queue holds before the owner's further batches wait in Zenoh.
const QUEUE: usize = 64;

/// What the copies are at.
#[derive(Debug, Default)]
struct Copies {
    /// The record each copy needs next; `None` until the owner sends it whole (a copy found
    /// on disk at start is kept for a takeover, but may be behind).
    next: HashMap<String, Option<u64>>,
    /// The copies were taken over: nothing more is taken.
    taken: bool,
}

/// This daemon as a standby.
pub(crate) struct Follow {
    config: Standby,
    /// `<state_dir>/follow/<owner>`.
    dir: PathBuf,
    copies: Mutex<Copies>,
    /// Since when the owner's name has been gone (`None` while it is up).
    down_since: Mutex<Option<Instant>>,
    other_arch: AtomicBool,
    taken_over: AtomicU64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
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
    fn owner_token(&self, up: bool) {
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
    fn due(&self) -> bool {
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
        if batch.arch != arch() && !self.other_arch.swap(true, Ordering::Relaxed) {
            tracing::warn!(
                owner = batch.owner,
                theirs = batch.arch,
                ours = arch(),
                "the owner computes with other vector kernels: after a takeover its sessions' \
                 commands will be close to, not bit for bit, what it would have sent"
            );
        }
        let mut c = lock(&self.copies);
        if c.taken {
            return Ack::Refused("this daemon took the sessions over".into());
        }
        let mut answers = Vec::with_capacity(batch.items.len());
        for item in batch.items {
            let id = item.session().to_string();
            if check_session(&id).is_err() {
                return Ack::Refused(format!("{id:?} is not a session id"));
            }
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
                        .map_err(|e| CopyError::Bad {
                            part: "follow",
                            message: e.to_string(),
                        })
                        .and_then(|()| dir.write_copy(&copy))
                }
                Item::Records { first, frames, .. } => match next {
                    Some(n) => dir.append_copy(n, (first, &frames), sync),
                    None => Err(CopyError::Gap {
                        expected: 0,
                        found: first,
                    }),
                },
                Item::Snapshot { bytes, .. } => match next {
                    Some(n) => dir.snapshot_copy(n, &bytes),
                    None => Err(CopyError::Gap {
                        expected: 0,
                        found: 0,
                    }),
                },
            };
            let n = match result {
                Ok(n) => Some(n),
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

    /// Marks the copies taken over (no batch is taken after this) and hands their
    /// directories out.
    fn take(&self) -> Vec<(String, PathBuf)> {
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

/// A running standby's declarations and its takeover task.
pub(crate) struct Following {
    _replica: zenoh::query::Queryable<()>,
    _owner: zenoh::pubsub::Subscriber<()>,
    task: tokio::task::JoinHandle<()>,
}

impl Following {
    /// Stops following (the daemon shuts down).
    pub(crate) fn stop(self) {
        self.task.abort();
    }
}

/// Starts following, if `[standby]` says so: the replica queryable (answered on a thread of
/// its own, which writes the copies), the watch on the owner's name, the standby token and
/// the task that takes over.
pub(crate) async fn start(ctx: &Arc<Context>) -> Result<Option<Following>, DaemonError> {
    let Some(follow) = ctx.standby.clone() else {
        return Ok(None);
    };
    let owner = follow.config.follow.clone();
    let (tx, rx) = sync_channel::<zenoh::query::Query>(QUEUE);
    let replica = ctx
        .zenoh
        .declare_queryable(ctx.keys.replica(ctx.cluster.node()))
        .callback(move |q| {
            let _ = tx.try_send(q);
        })
        .await
        .map_err(DaemonError::Zenoh)?;
    let (c, f) = (ctx.clone(), follow.clone());
    std::thread::Builder::new()
        .name("standby".into())
        .spawn(move || {
            while let Ok(q) = rx.recv() {
                let max = read(&c.limits).max_sessions;
                let power = c.durability == crate::config::Durability::Power;
                let ack = match q.payload().map(|p| p.to_bytes()) {
                    Some(bytes) => match decode::<Batch>(&bytes) {
                        Ok(batch) => f.apply(batch, max, power),
                        Err(e) => Ack::Refused(format!("a batch that does not decode: {e}")),
                    },
                    None => Ack::Refused("an empty batch".into()),
                };
                let _ = q.reply(q.key_expr().clone(), encode(&ack)).wait();
            }
        })
        .map_err(DaemonError::Thread)?;
    let f = follow.clone();
    let watch = ctx
        .zenoh
        .liveliness()
        .declare_subscriber(ctx.keys.node_tokens(&owner))
        .history(true)
        .callback(move |s| f.owner_token(s.kind() == zenoh::sample::SampleKind::Put))
        .await
        .map_err(DaemonError::Zenoh)?;
    let token = ctx
        .zenoh
        .liveliness()
        .declare_token(ctx.keys.standby_token(
            &owner,
            ctx.cluster.node(),
            follow.config.mode.name(),
        ))
        .await
        .map_err(DaemonError::Zenoh)?;
    tracing::info!(
        owner,
        mode = follow.config.mode.name(),
        copies = lock(&follow.copies).next.len(),
        "following"
    );
    let c = ctx.clone();
    let task = tokio::spawn(async move {
        loop {
            tokio::time::sleep(Duration::from_millis(100)).await;
            if !follow.due() {
                continue;
            }
            match owner_up(&c, &owner).await {
                Ok(false) => {}
                _ => {
                    follow.owner_token(true);
                    continue;
                }
            }
            drop(token);
            take_over(&c, &follow).await;
            return;
        }
    });
    Ok(Some(Following {
        _replica: replica,
        _owner: watch,
        task,
    }))
}

/// Whether the owner's name is on the network, asked now (the watch could lag).
async fn owner_up(ctx: &Context, owner: &str) -> Result<bool, zenoh::Error> {
    let replies = ctx
        .zenoh
        .liveliness()
        .get(ctx.keys.node_tokens(owner))
        .timeout(ctx.claim_window)
        .await?;
    while let Ok(reply) = replies.recv_async().await {
        if reply.result().is_ok() {
            return Ok(true);
        }
    }
    Ok(false)
}

/// Moves every copy into this daemon's sessions and restores it; a session another node
/// owns (or this one holds already) is left where it is, and said so.
async fn take_over(ctx: &Arc<Context>, follow: &Follow) {
    let owner = &follow.config.follow;
    let gone = lock(&follow.down_since).map(|t| t.elapsed());
    let started = Instant::now();
    let mut taken = 0;
    for (id, path) in follow.take() {
        if let Some(other) = ctx.cluster.owners(&id).first() {
            tracing::error!(
                session = id,
                other,
                "not taken over: node {other:?} owns it; the copy stays in {}",
                path.display()
            );
            continue;
        }
        let to = sessions_dir(&ctx.state_dir).join(&id);
        if to.exists() || read(&ctx.registry).holds(&id) {
            tracing::error!(
                session = id,
                "not taken over: this daemon has a session of that id; the copy stays in {}",
                path.display()
            );
            continue;
        }
        if let Err(e) = std::fs::rename(&path, &to) {
            tracing::error!(session = id, "not taken over: {e}");
            continue;
        }
        match restore_one(ctx, &id, to, true).await {
            Ok(true) => taken += 1,
            Ok(false) => {}
            Err(e) => tracing::error!(session = id, "not taken over: {e}"),
        }
    }
    follow.taken_over.fetch_add(taken, Ordering::Relaxed);
    tracing::warn!(
        owner,
        sessions = taken,
        owner_gone_ms = gone.map(|d| d.as_millis() as u64),
        restore_ms = started.elapsed().as_millis() as u64,
        "took over the sessions of the daemon this one followed; it follows nobody now"
    );
}

#[cfg(test)]
mod tests;
