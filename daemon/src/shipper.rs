//! The owner's side of a standby: one thread that sends the daemon's log records, snapshots
//! and deletions to the daemon that follows it (its token `<prefix>/node/<me>/standby/<it>/
//! <mode>/<zid>`), in batches on `<prefix>/node/<it>/replica`, one batch in flight at a time:
//! records and snapshots first, then the whole copies due, at most 8 (or 16 MiB) a batch.
//! After the standby appears, changes or fails to answer, the first batch lists every
//! session, so that it drops the copies of sessions deleted meanwhile.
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

/// How long a batch may take to send on top of [`ACK_TIMEOUT`]: a second per this many bytes,
/// and [`COPY_TIME`] per whole copy (the standby's fsyncs of its files).
const BYTES_PER_SECOND: usize = 10_000_000;
const COPY_TIME: Duration = Duration::from_millis(100);

/// What the writers and snapshotters hand the shipper. Each carries its session's log
/// state, so that what an earlier session of the same id left queued is told apart.
enum ToShip {
    /// Records `first..` of a session, framed, as committed.
    Records {
        session: Arc<str>,
        log: Arc<LogState>,
        first: u64,
        frames: Vec<u8>,
    },
    /// A snapshot written.
    Snapshot {
        session: Arc<str>,
        log: Arc<LogState>,
        bytes: Vec<u8>,
    },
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

/// The standby, as its token says (`zid`: which run of it).
#[derive(Debug, Clone, PartialEq, Eq)]
struct Follower {
    node: String,
    mode: StandbyMode,
    zid: String,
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
    pub(crate) fn records(
        &self,
        session: &Arc<str>,
        first: u64,
        frames: Vec<u8>,
        log: &Arc<LogState>,
    ) {
        let m = ToShip::Records {
            session: session.clone(),
            log: log.clone(),
            first,
            frames,
        };
        if let Err(TrySendError::Full(_)) = self.tx.try_send(m) {
            log.unshipped.store(true, Ordering::Release);
        }
    }

    /// A snapshot written (dropped if the queue is full: the records go on all the same).
    pub(crate) fn snapshot(&self, session: &Arc<str>, bytes: Vec<u8>, log: &Arc<LogState>) {
        let _ = self.tx.try_send(ToShip::Snapshot {
            session: session.clone(),
            log: log.clone(),
            bytes,
        });
    }

    /// A standby token (of run `zid`) appeared or went.
    pub(crate) fn follower(&self, node: &str, mode: &str, zid: &str, up: bool) {
        let Some(mode) = StandbyMode::of(mode) else {
            return;
        };
        let f = Follower {
            node: node.to_string(),
            mode,
            zid: zid.to_string(),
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
            all.sort_by(|a, b| (&a.node, &a.zid).cmp(&(&b.node, &b.zid)));
            if all.len() > 1 {
                tracing::warn!(standbys = ?all.iter().map(|f| &f.node).collect::<Vec<_>>(), "more than one daemon follows this one: only the first by name gets the records");
            }
        } else {
            tracing::info!(standby = node, "the standby is gone");
        }
    }

    /// The standby that gets the records: the first by name (and Zenoh id, for two runs of
    /// one standby while the older one's token lingers).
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
                let mut s = Shipper::new(owner);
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
    /// The standby the last batch went to; another one gets every copy anew.
    last: Option<String>,
    /// The next batch carries the list of this daemon's sessions, so that the standby drops
    /// the copies of sessions deleted while it could not be told (set when a standby
    /// appears, changes or fails to answer).
    resync: bool,
}

/// Whole copies one batch carries at most, by count and by bytes (at least one copy): a
/// batch stays within what the standby answers in time, and the next round sends the rest.
const COPIES_PER_BATCH: usize = 8;
const COPY_BYTES_PER_BATCH: usize = 16 << 20;

impl Shipper {
    /// A shipper sending as node `owner`.
    fn new(owner: String) -> Self {
        Self {
            owner,
            arch: arch(),
            failing: 0,
            last: None,
            resync: true,
        }
    }

    /// Takes what is queued (waiting up to 100 ms for it) and sends it with `send`: first the
    /// records and snapshots (what a sync command waits for), then the whole copies due, in
    /// a batch of their own. False once the queue is closed.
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
            self.reset(ship);
            return true;
        };
        ship.active.store(true, Ordering::Release);
        if self.last.as_deref() != Some(standby.node.as_str()) {
            self.reset(ship);
            self.last = Some(standby.node.clone());
        }
        let (items, list) = self.records(ship, msgs);
        if (!items.is_empty() || list.is_some())
            && !self.exchange(ship, &standby, items, list, send)
        {
            return true;
        }
        let copies = self.copies(ship);
        if !copies.is_empty() {
            self.exchange(ship, &standby, copies, None, send);
        }
        true
    }

    /// Every session needs a whole copy, and the next batch the list of sessions.
    fn reset(&mut self, ship: &Ship) {
        for s in lock(&ship.sessions).values_mut() {
            s.copy = Copy::Needed;
            out_of_step(&s.log);
        }
        lock(&ship.deleted).clear();
        self.resync = true;
    }

    /// The deletions, records and snapshots to send, for sessions whose copy is up to date
    /// or on its way (of the same session: one deleted and made again under its id meanwhile
    /// is another); and the list of sessions, when a resync is due.
    fn records(&self, ship: &Ship, msgs: Vec<ToShip>) -> (Vec<Item>, Option<Vec<String>>) {
        let sessions = lock(&ship.sessions);
        let mut items: Vec<Item> = lock(&ship.deleted)
            .drain(..)
            .map(|session| Item::Delete { session })
            .collect();
        for m in msgs {
            let (session, log, item) = match m {
                ToShip::Records {
                    session,
                    log,
                    first,
                    frames,
                } => {
                    let item = Item::Records {
                        session: session.to_string(),
                        first,
                        frames,
                    };
                    (session, log, item)
                }
                ToShip::Snapshot {
                    session,
                    log,
                    bytes,
                } => {
                    let item = Item::Snapshot {
                        session: session.to_string(),
                        bytes,
                    };
                    (session, log, item)
                }
            };
            if sessions
                .get(&session)
                .is_some_and(|s| s.copy != Copy::Needed && Arc::ptr_eq(&s.log, &log))
            {
                items.push(item);
            }
        }
        let list = self
            .resync
            .then(|| sessions.keys().map(|k| k.to_string()).collect());
        (items, list)
    }

    /// Whole copies of the sessions that need one, up to a batch's worth, read from their
    /// directories outside the lock (a copy that a snapshot's pruning raced is read again
    /// next round).
    fn copies(&self, ship: &Ship) -> Vec<Item> {
        let due: Vec<(Arc<str>, SessionDir, Arc<LogState>)> = {
            let mut sessions = lock(&ship.sessions);
            let now = Instant::now();
            sessions
                .iter_mut()
                .filter_map(|(id, s)| {
                    if s.log.unshipped.swap(false, Ordering::AcqRel) {
                        s.copy = Copy::Needed;
                        out_of_step(&s.log);
                    }
                    (s.copy == Copy::Needed && s.not_before.is_none_or(|t| now >= t))
                        .then(|| (id.clone(), s.dir.clone(), s.log.clone()))
                })
                .collect()
        };
        let (mut items, mut bytes) = (Vec::new(), 0);
        for (id, dir, log) in due {
            if items.len() >= COPIES_PER_BATCH
                || (bytes >= COPY_BYTES_PER_BATCH && !items.is_empty())
            {
                break;
            }
            match dir.copy_out() {
                Ok(copy) => {
                    let mut sessions = lock(&ship.sessions);
                    let Some(s) = sessions
                        .get_mut(&id)
                        .filter(|s| Arc::ptr_eq(&s.log, &log) && s.copy == Copy::Needed)
                    else {
                        continue;
                    };
                    s.copy = Copy::Sent;
                    ship.copies.fetch_add(1, Ordering::Relaxed);
                    bytes += copy.create.len()
                        + copy.what.len()
                        + copy.snapshot.as_ref().map_or(0, Vec::len)
                        + copy.frames.len();
                    items.push(Item::Copy {
                        session: id.to_string(),
                        copy,
                    });
                }
                Err(e) => tracing::debug!(session = %id, "copy for the standby: {e}"),
            }
        }
        items
    }

    /// Sends one batch and applies the answer; false if it failed (every session is then
    /// out of step and needs a whole copy, and the shipper waits before it tries again).
    fn exchange(
        &mut self,
        ship: &Ship,
        standby: &Follower,
        items: Vec<Item>,
        sessions: Option<Vec<String>>,
        send: &mut dyn FnMut(&str, &Batch) -> Answers,
    ) -> bool {
        let batch = Batch {
            owner: self.owner.clone(),
            arch: self.arch.clone(),
            sessions,
            items,
        };
        match send(&standby.node, &batch) {
            Ok(answers) => {
                ship.batches.fetch_add(1, Ordering::Relaxed);
                if batch.sessions.is_some() {
                    self.resync = false;
                }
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
                true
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
                self.reset(ship);
                let doubled = RETRY.saturating_mul(1 << (self.failing - 1).min(5));
                std::thread::sleep(doubled.min(RETRY_MAX));
                false
            }
        }
    }
}

/// Sends a batch to `standby` over Zenoh and waits for its answer, up to [`ACK_TIMEOUT`] and
/// a second per [`BYTES_PER_SECOND`] it carries.
fn send(zenoh: &zenoh::Session, keys: &Keys, standby: &str, batch: &Batch) -> Answers {
    let bytes = encode(batch);
    let copies = batch
        .items
        .iter()
        .filter(|i| matches!(i, Item::Copy { .. }))
        .count() as u32;
    let timeout = ACK_TIMEOUT
        + COPY_TIME * copies
        + Duration::from_secs_f64(bytes.len() as f64 / BYTES_PER_SECOND as f64);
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
