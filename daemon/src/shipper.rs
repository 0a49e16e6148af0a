//! The owner's side of a standby: one thread that sends the daemon's log records, snapshots
//! and deletions to the daemon that follows it (its token `<prefix>/node/<me>/standby/<it>/
//! <mode>`), in batches on `<prefix>/node/<it>/replica`, one batch in flight at a time.
//!
//! A session's writer hands over the records of each commit (only while a standby is there),
//! its snapshotter each snapshot written. A session the standby has no up-to-date copy of
//! (it just appeared, the session is new, a record was lost on the way) gets a whole copy,
//! read from its directory. In `sync` mode a session's commands wait for the standby's answer
//! once its copy is up to date ([`LogState::sync`]); a batch unanswered within
//! [`ACK_TIMEOUT`] (plus a second per 10 MB it carries) puts every session out of step
//! (commands go on at once) until a new copy is answered; the shipper tries again after
//! [`RETRY`], doubling up to [`RETRY_MAX`] while the standby does not answer. A copy the
//! standby refuses is offered again after [`REFUSED_AGAIN`]. Nothing here is on a step's
//! thread.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use ergodic_protocol::{Keys, StandbyStats};
use zenoh::Wait;

use crate::config::StandbyMode;
use crate::log_state::LogState;
use crate::replica::{Ack, Batch, Item, arch, decode, encode};
use crate::store::SessionDir;

/// How long a batch waits for the standby's answer before the sessions go out of step.
pub(crate) const ACK_TIMEOUT: Duration = Duration::from_millis(500);

/// Messages the shipper's queue holds before a writer's records are dropped (the session then
/// gets a whole copy).
const QUEUE: usize = 16_384;

/// How long the shipper waits after a failed batch before it tries again (doubled after each
/// failure in a row, up to [`RETRY_MAX`]).
const RETRY: Duration = Duration::from_millis(200);

/// The longest wait between two batches the standby does not answer.
const RETRY_MAX: Duration = Duration::from_secs(5);

/// How long a session whose copy the standby refused (it holds as many as it may) waits
/// before it is offered again.
const REFUSED_AGAIN: Duration = Duration::from_secs(5);

/// How long a batch may take to send on top of [`ACK_TIMEOUT`]: a second per this many bytes.
const BYTES_PER_SECOND: usize = 10_000_000;

/// What the writers and snapshotters hand the shipper.
enum ToShip {
    /// Records `first..` of a session, framed, as committed.
    Records {
        session: Arc<str>,
        first: u64,
        frames: Vec<u8>,
    },
    /// A snapshot written.
    Snapshot { session: Arc<str>, bytes: Vec<u8> },
}

/// Where a session's copy on the standby is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Copy {
    /// It needs the whole copy.
    Needed,
    /// The whole copy is on its way (records go after it).
    Sent,
    /// Up to date until this record.
    At(u64),
}

/// A session the shipper follows.
struct Shipped {
    dir: SessionDir,
    log: Arc<LogState>,
    copy: Copy,
    /// A copy refused by the standby is not offered again before this.
    not_before: Option<Instant>,
}

/// The standby, as its token says.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Follower {
    node: String,
    mode: StandbyMode,
}

/// What the daemon's parts share with the shipper.
pub(crate) struct Ship {
    tx: SyncSender<ToShip>,
    rx: Mutex<Option<Receiver<ToShip>>>,
    /// A standby is there: writers hand their records over.
    active: AtomicBool,
    sessions: Mutex<HashMap<Arc<str>, Shipped>>,
    /// Sessions deleted, to tell the standby.
    deleted: Mutex<Vec<String>>,
    /// Every standby token seen, by node (normally one).
    followers: Mutex<Vec<Follower>>,
    batches: AtomicU64,
    copies: AtomicU64,
    failures: AtomicU64,
    /// The daemon stops: the thread ends.
    stopped: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Ship {
    /// A shipper with nothing to ship yet; [`Ship::start`] starts its thread.
    pub(crate) fn new() -> Self {
        let (tx, rx) = sync_channel(QUEUE);
        Self {
            tx,
            rx: Mutex::new(Some(rx)),
            active: AtomicBool::new(false),
            sessions: Mutex::new(HashMap::new()),
            deleted: Mutex::new(Vec::new()),
            followers: Mutex::new(Vec::new()),
            batches: AtomicU64::new(0),
            copies: AtomicU64::new(0),
            failures: AtomicU64::new(0),
            stopped: AtomicBool::new(false),
        }
    }

    /// Ends the shipper's thread (the daemon stops; what is queued is not sent).
    pub(crate) fn stop(&self) {
        self.stopped.store(true, Ordering::Release);
        self.active.store(false, Ordering::Release);
    }

    /// Whether a standby is there (a writer hands its records over only then).
    pub(crate) fn active(&self) -> bool {
        self.active.load(Ordering::Acquire)
    }

    /// A session starts: the standby gets a copy of it.
    pub(crate) fn open(&self, session: &str, dir: SessionDir, log: Arc<LogState>) {
        lock(&self.sessions).insert(
            session.into(),
            Shipped {
                dir,
                log,
                copy: Copy::Needed,
                not_before: None,
            },
        );
    }

    /// A session stops (`deleted`: its files are gone, and the standby's copy goes too).
    pub(crate) fn close(&self, session: &str, deleted: bool) {
        lock(&self.sessions).remove(session);
        if deleted && self.active() {
            lock(&self.deleted).push(session.to_string());
        }
    }

    /// A writer's commit; if the queue is full the session's copy is sent again instead.
    pub(crate) fn records(&self, session: &Arc<str>, first: u64, frames: Vec<u8>, log: &LogState) {
        let m = ToShip::Records {
            session: session.clone(),
            first,
            frames,
        };
        if let Err(TrySendError::Full(_)) = self.tx.try_send(m) {
            log.unshipped.store(true, Ordering::Release);
        }
    }

    /// A snapshot written (dropped if the queue is full: the records go on all the same).
    pub(crate) fn snapshot(&self, session: &Arc<str>, bytes: Vec<u8>) {
        let _ = self.tx.try_send(ToShip::Snapshot {
            session: session.clone(),
            bytes,
        });
    }

    /// A standby token appeared or went.
    pub(crate) fn follower(&self, node: &str, mode: &str, up: bool) {
        let Some(mode) = StandbyMode::of(mode) else {
            return;
        };
        let f = Follower {
            node: node.to_string(),
            mode,
        };
        let mut all = lock(&self.followers);
        all.retain(|g| *g != f);
        if up {
            tracing::info!(
                standby = node,
                mode = mode.name(),
                "a standby follows this daemon"
            );
            all.push(f);
            all.sort_by(|a, b| a.node.cmp(&b.node));
            if all.len() > 1 {
                tracing::warn!(standbys = ?all.iter().map(|f| &f.node).collect::<Vec<_>>(), "more than one daemon follows this one: only the first by name gets the records");
            }
        } else {
            tracing::info!(standby = node, "the standby is gone");
        }
    }

    /// The standby that gets the records: the first by name.
    fn standby(&self) -> Option<Follower> {
        lock(&self.followers).first().cloned()
    }

    /// The owner's part of the counters.
    pub(crate) fn stats(&self, into: &mut StandbyStats) {
        if let Some(f) = self.standby() {
            into.followed_by = f.node;
            into.followed_mode = f.mode.name().into();
        }
        into.in_step = lock(&self.sessions)
            .values()
            .filter(|s| matches!(s.copy, Copy::At(_)))
            .count() as u64;
        into.batches = self.batches.load(Ordering::Relaxed);
        into.copies = self.copies.load(Ordering::Relaxed);
        into.failures = self.failures.load(Ordering::Relaxed);
    }

    /// Starts the shipper's thread, sending as node `owner` on `zenoh`; it ends at
    /// [`Ship::stop`].
    pub(crate) fn start(
        self: &Arc<Self>,
        zenoh: zenoh::Session,
        keys: Keys,
        owner: String,
    ) -> std::io::Result<()> {
        let Some(rx) = lock(&self.rx).take() else {
            return Ok(());
        };
        let ship = Arc::downgrade(self);
        std::thread::Builder::new()
            .name("shipper".into())
            .spawn(move || {
                let mut s = Shipper {
                    owner,
                    arch: arch(),
                    failing: 0,
                };
                let mut send = |standby: &str, batch: &Batch| send(&zenoh, &keys, standby, batch);
                while let Some(ship) = ship.upgrade() {
                    if ship.stopped.load(Ordering::Acquire) || !s.round(&ship, &rx, &mut send) {
                        return;
                    }
                }
            })
            .map(|_| ())
    }
}

/// A standby's answers to a batch: the record each session's copy needs next (`None`: the
/// whole copy), or why it took nothing.
type Answers = Result<Vec<(String, Option<u64>)>, String>;

/// The shipper thread's own state.
struct Shipper {
    owner: String,
    arch: String,
    /// Batches failed in a row (the first of them is warned of).
    failing: u32,
}

impl Shipper {
    /// Takes what is queued (waiting up to 100 ms for it), sends it as one batch with `send`
    /// and applies the answer. False once the queue is closed.
    fn round(
        &mut self,
        ship: &Ship,
        rx: &Receiver<ToShip>,
        send: &mut dyn FnMut(&str, &Batch) -> Answers,
    ) -> bool {
        let mut msgs = Vec::new();
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(m) => msgs.push(m),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return false,
        }
        while msgs.len() < 4096
            && let Ok(m) = rx.try_recv()
        {
            msgs.push(m);
        }
        let Some(standby) = ship.standby() else {
            ship.active.store(false, Ordering::Release);
            let mut sessions = lock(&ship.sessions);
            for s in sessions.values_mut() {
                s.copy = Copy::Needed;
                out_of_step(&s.log);
            }
            lock(&ship.deleted).clear();
            return true;
        };
        ship.active.store(true, Ordering::Release);
        let mut items = Vec::new();
        {
            let mut sessions = lock(&ship.sessions);
            for session in lock(&ship.deleted).drain(..) {
                items.push(Item::Delete { session });
            }
            // Whole copies first: records queued behind them that the copy holds are skipped.
            for (id, s) in sessions.iter_mut() {
                if s.log.unshipped.swap(false, Ordering::AcqRel) {
                    s.copy = Copy::Needed;
                    out_of_step(&s.log);
                }
                if s.copy == Copy::Needed && s.not_before.is_none_or(|t| Instant::now() >= t) {
                    match s.dir.copy_out() {
                        Ok(copy) => {
                            s.copy = Copy::Sent;
                            ship.copies.fetch_add(1, Ordering::Relaxed);
                            items.push(Item::Copy {
                                session: id.to_string(),
                                copy,
                            });
                        }
                        // A snapshot pruned the log meanwhile: tried again next round.
                        Err(e) => tracing::debug!(session = %id, "copy for the standby: {e}"),
                    }
                }
            }
            for m in msgs {
                let (session, item) = match m {
                    ToShip::Records {
                        session,
                        first,
                        frames,
                    } => {
                        let item = Item::Records {
                            session: session.to_string(),
                            first,
                            frames,
                        };
                        (session, item)
                    }
                    ToShip::Snapshot { session, bytes } => {
                        let item = Item::Snapshot {
                            session: session.to_string(),
                            bytes,
                        };
                        (session, item)
                    }
                };
                if sessions
                    .get(&session)
                    .is_some_and(|s| s.copy != Copy::Needed)
                {
                    items.push(item);
                }
            }
        }
        if items.is_empty() {
            return true;
        }
        let batch = Batch {
            owner: self.owner.clone(),
            arch: self.arch.clone(),
            items,
        };
        match send(&standby.node, &batch) {
            Ok(answers) => {
                ship.batches.fetch_add(1, Ordering::Relaxed);
                if self.failing > 0 {
                    self.failing = 0;
                    tracing::info!(standby = standby.node, "the standby answers again");
                }
                let mut sessions = lock(&ship.sessions);
                for (id, next) in answers {
                    let Some(s) = sessions.get_mut(id.as_str()) else {
                        continue;
                    };
                    match next {
                        Some(n) => {
                            s.copy = Copy::At(n);
                            s.not_before = None;
                            s.log.replicated.fetch_max(n, Ordering::AcqRel);
                            s.log
                                .sync
                                .store(standby.mode == StandbyMode::Sync, Ordering::Release);
                            s.log.wake();
                        }
                        None => {
                            if s.copy == Copy::Sent {
                                s.not_before = Some(Instant::now() + REFUSED_AGAIN);
                            }
                            s.copy = Copy::Needed;
                            out_of_step(&s.log);
                        }
                    }
                }
            }
            Err(why) => {
                ship.failures.fetch_add(1, Ordering::Relaxed);
                self.failing += 1;
                if self.failing == 1 {
                    tracing::warn!(
                        standby = standby.node,
                        "the standby did not take a batch: {why}; its copies are sent again once it answers (commands do not wait for it meanwhile)"
                    );
                }
                for s in lock(&ship.sessions).values_mut() {
                    s.copy = Copy::Needed;
                    out_of_step(&s.log);
                }
                let doubled = RETRY.saturating_mul(1 << (self.failing - 1).min(5));
                std::thread::sleep(doubled.min(RETRY_MAX));
            }
        }
        true
    }
}

/// Sends a batch to `standby` over Zenoh and waits for its answer, up to [`ACK_TIMEOUT`] and
/// a second per [`BYTES_PER_SECOND`] it carries.
fn send(zenoh: &zenoh::Session, keys: &Keys, standby: &str, batch: &Batch) -> Answers {
    let bytes = encode(batch);
    let timeout =
        ACK_TIMEOUT + Duration::from_secs_f64(bytes.len() as f64 / BYTES_PER_SECOND as f64);
    let replies = zenoh
        .get(keys.replica(standby))
        .payload(bytes)
        .timeout(timeout)
        .wait()
        .map_err(|e| e.to_string())?;
    let reply = replies
        .recv_timeout(timeout + Duration::from_millis(100))
        .map_err(|e| e.to_string())?
        .ok_or("no answer in time")?;
    let sample = reply
        .result()
        .map_err(|e| format!("{:?}", e.payload().to_bytes()))?;
    match decode::<Ack>(&sample.payload().to_bytes()) {
        Ok(Ack::Taken(answers)) => Ok(answers),
        Ok(Ack::Refused(why)) => Err(format!("refused: {why}")),
        Err(e) => Err(format!("an answer that does not decode: {e}")),
    }
}

/// A session's commands stop waiting for the standby.
fn out_of_step(log: &LogState) {
    if log.sync.swap(false, Ordering::AcqRel) {
        log.wake();
    }
}

#[cfg(test)]
mod tests;
