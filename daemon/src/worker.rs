//! A session's worker thread: it validates a state, hands its log record to the writer,
//! steps the controller while the writer appends the record to the write-ahead log, and
//! sends the command once the record is in the log (the writer is normally done long before
//! the step is), so a command a robot has seen is always in the log and the worker never
//! touches the disk. The worker sits in a [`WorkerCell`]: while its thread is idle, the Zenoh
//! callback that received a state steps it in the thread's place. Snapshots are taken by the
//! worker (a copy of Y(t)) and written by the snapshotter; recordings are written by the
//! writer. Every queue is bounded. The threads of a session are described in
//! docs/ARCHITECTURE.md; what happens while the log cannot be written, in `writer.rs`.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::sync_channel;
use std::time::{Duration, Instant};

use ergodic_engine::control::Controller;
use ergodic_protocol::recording::RecordLine;
use ergodic_protocol::{ErrorCode, ErrorReply, Message, State};
use ergodic_session::record;
use ergodic_session::{Seen, Session};
use ergodic_viz::Frame;

use crate::answer::{answer, command_out, orientation_of, refusal};
use crate::config::{Durability, LogFailure};
use crate::job::{Arrival, Handle, Job, RosShape, Route, Shared, StepInPlace};
use crate::log_state::{HEAL_RETRY, LogState, PIPELINE, Status};
use crate::snapshotter::write_and_ship;
use crate::stats::{Counters, Stage};
use crate::store::{WalRecord, frame};
use crate::wire::{Out, Publishers, send};
use crate::writer::{Files, ToLog, ToWriter, start_writer};

mod cell;
mod missed;
mod session_jobs;
mod steps;

use cell::WorkerCell;
use missed::Missed;

/// How long the worker sleeps between looks at the log (the writer wakes it sooner).
const PARK: Duration = Duration::from_micros(500);

/// A message that waits for the log: behind a command whose record is being written, or a
/// command itself.
struct Pending {
    /// The record that must be logged first (a command's own); None for other messages.
    needs: Option<u64>,
    /// The state's seq (for a refusal).
    seq: Option<u64>,
    /// The message, encoded for where it goes.
    out: Out,
    /// A command's timing so far, for the stage timers.
    timing: Option<Timing>,
}

/// A command's times for the stage timers, until it is sent.
struct Timing {
    /// When its state reached the daemon.
    received: Instant,
    /// When it was encoded (the log wait starts).
    encoded: Instant,
    /// How long the engine's step took (not the daemon's own).
    engine: Duration,
}

/// Spins a little, then sleeps until the writer wakes this thread (or [`PARK`] passes). The
/// first pause makes this thread the one the writer wakes; the caller looks at the log again
/// before each pause, so a record logged meanwhile is not missed.
fn pause(log: &LogState, tries: &mut u32) {
    if *tries == 0 {
        log.wait_here();
    }
    *tries += 1;
    if *tries < 64 {
        std::thread::yield_now();
    } else {
        std::thread::park_timeout(PARK);
    }
}

/// A session whose last step took longer than this steps on its own thread: one of Zenoh's
/// two receiving threads is not held for longer (a 6D step takes about 0.2 ms).
const MAX_STEP_IN_CALLBACK: Duration = Duration::from_millis(1);

/// Coverage images are refreshed at most this often.
const COVERAGE_PERIOD: Duration = Duration::from_millis(250);

/// Starts a session's worker and writer.
pub(crate) fn spawn(
    session: Session,
    files: Files,
    publishers: Publishers,
    shape: RosShape,
    shared: Shared,
    queue_depth: usize,
    changes: crate::change_queue::Changes,
) -> std::io::Result<Handle> {
    let (tx, rx) = sync_channel(queue_depth);
    let dims = session.request().spec.domain.lower.len() as u32;
    let steps = shared.steps.clone();
    let busy_since = shared.busy_since.clone();
    steps.store(session.steps(), Ordering::Relaxed);
    let recording = files.recording.is_some();
    let dt = session.dt();
    let name = session.id().to_string();
    let log = Arc::new(LogState::new(session.next_index()));
    shared.ship.open(&name, files.dir.clone(), log.clone());
    let id: Arc<str> = name.as_str().into();
    let (to_log, wrx) = ToLog::channel(1024);
    let writer = start_writer(
        &name,
        files,
        (&to_log, wrx),
        log.clone(),
        (shared.durability, shared.log_failure),
        session.next_index(),
        write_and_ship(shared.ship.clone(), id.clone(), log.clone()),
        (shared.ship.clone(), id),
    )
    .inspect_err(|_| shared.ship.close(&name, false))?;
    let missed = Missed::of(&session, shared.taken_over);
    let pipeline = shared.durability == Durability::Power;
    let refuse = shared.log_failure == LogFailure::Refuse;
    let in_callback = shared.step_in_callback;
    let interval = shared.snapshot_interval;
    let w = Worker {
        session,
        shared,
        writer: to_log,
        frame_buf: Vec::new(),
        dt,
        publishers,
        log,
        pending: VecDeque::with_capacity(PIPELINE + 1),
        pipeline,
        refuse,
        unlogged: 0,
        last_heal: None,
        last_snapshot: Instant::now(),
        last_coverage: Instant::now(),
        dirty: false,
        recording,
        missed,
        last_engine: Duration::ZERO,
    };
    w.show_session();
    let cell = Arc::new(WorkerCell::new(w, in_callback));
    let worker = {
        let cell = cell.clone();
        std::thread::Builder::new()
            .name(format!("step-{name}"))
            .spawn(move || cell::run(&cell, &rx, interval))?
    };
    Ok(Handle {
        tx,
        dims,
        shape,
        steps,
        busy_since,
        threads: vec![worker, writer],
        changes,
        cell: Some(cell as Arc<dyn StepInPlace>),
    })
}

/// A session's worker: the session and what its steps need (see the module's header).
struct Worker {
    session: Session,
    shared: Shared,
    writer: ToLog,
    /// A log record's bytes, kept for the next when it was written here.
    frame_buf: Vec<u8>,
    /// The session's step, for the ROS 2 face's twist.
    dt: f64,
    publishers: Publishers,
    /// What the writer has logged, refused, and why.
    log: Arc<LogState>,
    /// Messages waiting for the log, in the order they were made.
    pending: VecDeque<Pending>,
    /// Step the next states while commands wait for their fsync (`durability = "power"`).
    pipeline: bool,
    /// Refuse states while the log cannot be written (`log_failure = "refuse"`).
    refuse: bool,
    /// Commands sent whose record could not be logged (this daemon's run).
    unlogged: u64,
    /// When the last snapshot to heal a broken log was asked for.
    last_heal: Option<Instant>,
    last_snapshot: Instant,
    last_coverage: Instant,
    dirty: bool,
    recording: bool,
    /// A session taken over from a standby's copy, until each agent's first state here.
    missed: Option<Missed>,
    /// How long the engine's last step took (a slow session's states keep off Zenoh's threads).
    last_engine: Duration,
}

impl Worker {
    fn show_session(&self) {
        if self.shared.viz.enabled() {
            self.shared.viz.send(Frame::Session {
                session: self.session.id().to_string(),
                dt: self.session.dt(),
                what: self.session.controller().what().clone(),
            });
        }
    }

    /// Sends the step (and, a few times a second, the coverage) to the Rerun sink.
    fn show_step(&mut self, index: u64, point: &[f64], cmd: &ergodic_protocol::Command) {
        let viz = &self.shared.viz;
        if !viz.enabled() {
            return;
        }
        let ctrl = self.session.controller();
        let steps = ctrl.steps();
        viz.send(Frame::Step {
            session: self.session.id().to_string(),
            index,
            steps,
            point: point.to_vec(),
            next: cmd.next.clone(),
            metric: cmd.metric,
            compute_us: cmd.compute_us,
            w_rank: ctrl.w_ranks().into_iter().max().unwrap_or(1),
        });
        if self.last_coverage.elapsed() >= COVERAGE_PERIOD {
            self.last_coverage = Instant::now();
            // Y's trains have matching shapes, so this cannot fail; if it did, the view
            // would miss one coverage frame, nothing else.
            if let Ok(y) = ctrl.y() {
                viz.send(Frame::Coverage {
                    session: self.session.id().to_string(),
                    index,
                    steps,
                    y,
                });
            }
        }
    }

    /// Sends the waiting messages whose records are logged (or refused), in order; false
    /// while some still wait.
    fn flush(&mut self) -> bool {
        while let Some(p) = self.pending.front() {
            let refused = match p.needs.map(|i| self.log.status(i)) {
                Some(Status::Waiting) => return false,
                Some(Status::Refused) => true,
                Some(Status::Logged) | None => false,
            };
            let Some(p) = self.pending.pop_front() else {
                break;
            };
            let command = p.needs.is_some();
            if refused && self.refuse {
                Counters::bump(&self.shared.counters.rejected);
                let e = self.log.unavailable(p.seq);
                send(&self.publishers, refusal(p.out, e));
                continue;
            }
            if refused {
                // Degraded mode: sent, and counted.
                Counters::bump(&self.shared.counters.unlogged);
                self.unlogged += 1;
            }
            let sending = p.timing.as_ref().map(|_| Instant::now());
            if send(&self.publishers, p.out) && command {
                Counters::bump(&self.shared.counters.commands);
            }
            if let (Some(t), Some(sending)) = (p.timing, sending) {
                let sent = Instant::now();
                let timers = &self.shared.counters.stages;
                timers.record(Stage::LogWait, sending.duration_since(t.encoded));
                timers.record(Stage::Send, sent.duration_since(sending));
                timers.record(
                    Stage::Own,
                    sent.duration_since(t.received).saturating_sub(t.engine),
                );
            }
        }
        true
    }

    /// Waits until every waiting message is sent.
    fn flush_all(&mut self) {
        let mut tries = 0;
        while !self.flush() {
            pause(&self.log, &mut tries);
        }
    }

    /// Sends a state's command once its record `index` is logged: at once in process mode
    /// (the write is normally done before the step), later with `power` (the worker steps
    /// the next states while the fsync runs). The command comes back, for the recording.
    fn command(
        &mut self,
        index: u64,
        cmd: ergodic_protocol::Command,
        (route, orientation): (Route, Option<[f64; 4]>),
        (received, engine, stepped): (Instant, Duration, Instant),
    ) -> ergodic_protocol::Command {
        let seq = cmd.seq;
        let (out, cmd) = command_out(cmd, route, orientation, self.dt);
        let encoded = Instant::now();
        self.shared
            .counters
            .stages
            .record(Stage::Encode, encoded.duration_since(stepped));
        self.pending.push_back(Pending {
            needs: Some(index),
            seq: Some(seq),
            out,
            timing: Some(Timing {
                received,
                encoded,
                engine,
            }),
        });
        if self.pipeline {
            self.flush();
        } else {
            self.flush_all();
        }
        cmd
    }

    /// While the log cannot be written: asks for the snapshot that heals it (at most every
    /// [`HEAL_RETRY`]) and, in refuse mode, returns the refusal for a state or reset.
    fn log_check(&mut self, seq: Option<u64>) -> Option<ErrorReply> {
        if !self.log.broken() {
            return None;
        }
        if self.last_heal.is_none_or(|t| t.elapsed() >= HEAL_RETRY) {
            self.last_heal = Some(Instant::now());
            self.snapshot(None);
        }
        self.refuse.then(|| self.log.unavailable(seq))
    }

    /// Whether a state may step on the thread that received it: with `durability =
    /// "process"` and a log that works its command waits only for the writer's append, not
    /// for an fsync or a standby's network round trip, which must not hold one of Zenoh's
    /// threads; nor may a step slower than [`MAX_STEP_IN_CALLBACK`].
    fn steps_in_callback(&self) -> bool {
        // A broken log's heal waits for a snapshot's fsync, which its next append queues behind.
        !self.pipeline
            && self.pending.is_empty()
            && !self.shared.ship.active()
            && !self.log.broken()
            && self.last_engine <= MAX_STEP_IN_CALLBACK
    }

    /// Handles one job; true when the session stops.
    fn run_job(&mut self, job: Job) -> bool {
        let since = self.shared.epoch.elapsed().as_nanos().max(1) as u64;
        self.shared.busy_since.store(since, Ordering::Relaxed);
        let stop = self.handle(job);
        self.shared.busy_since.store(0, Ordering::Relaxed);
        if stop {
            return true;
        }
        if self.dirty && self.last_snapshot.elapsed() >= self.shared.snapshot_interval {
            self.snapshot(None);
        }
        false
    }

    fn send(&self, w: ToWriter) {
        // The writer only goes away after a Stop, which ends this loop first (or after a
        // panic in an append, which stopped the session).
        let _ = self.writer.send(w);
    }

    fn handle(&mut self, job: Job) -> bool {
        match job {
            Job::State {
                state,
                route,
                arrival,
            } => self.step(state, route, arrival),
            Job::Info(tx) => {
                let mut info = self.session.info();
                info.unlogged = self.unlogged;
                let _ = tx.send(info);
            }
            Job::Reset(ack) => {
                if let Some(e) = self.log_check(None) {
                    let _ = ack.send(Err(e));
                    return false;
                }
                let index = self.session.next_index();
                self.session.reset();
                self.shared.steps.store(0, Ordering::Relaxed);
                let daemon_ns = self.shared.clock.now_ns();
                let mut buf = Vec::new();
                frame(&WalRecord::Reset { index, daemon_ns }, &mut buf);
                self.dirty = true;
                self.send(ToWriter::Append {
                    index,
                    frame: buf,
                    ack: Some(ack),
                });
                if let Some(line) = self.line(&record::reset(index, daemon_ns)) {
                    self.send(ToWriter::Record(index, line));
                }
            }
            Job::Change(prepared, ack) => self.change(*prepared, ack),
            Job::Snapshot(ack) => self.snapshot(Some(ack)),
            Job::Stop { delete, done } => {
                self.flush_all();
                if !delete {
                    self.snapshot(None);
                }
                self.send(ToWriter::Stop { delete, ack: done });
                return true;
            }
        }
        false
    }

    fn line(&self, line: &RecordLine) -> Option<Vec<u8>> {
        if !self.recording {
            return None;
        }
        record::to_bytes(line).ok()
    }

    /// Sends a message, behind any that wait for the log (replies keep their order, and a
    /// retry's command does not overtake its record's fsync).
    fn out(&mut self, message: Message, route: Route, orientation: Option<[f64; 4]>) -> bool {
        let out = answer(message, route, orientation, self.dt);
        if !self.pending.is_empty() {
            self.pending.push_back(Pending {
                needs: None,
                seq: None,
                out,
                timing: None,
            });
            return true;
        }
        send(&self.publishers, out)
    }

    /// After a takeover, counts the states the copy missed.
    fn count_missed(&mut self, state: &State) {
        if let Some(m) = self.missed.as_mut()
            && m.count(self.session.id(), state, &self.shared.counters)
        {
            self.missed = None;
        }
    }

    fn step(&mut self, state: State, route: Route, arrival: Arrival) {
        let orientation = orientation_of(&state);
        let started = Instant::now();
        let timers = &self.shared.counters.stages;
        timers.record(Stage::Queue, started.duration_since(arrival.queued));
        if let Some(e) = self.log_check(Some(state.seq)) {
            // The log cannot be written: nothing is applied, retries included.
            Counters::bump(&self.shared.counters.rejected);
            self.out(Message::Error(e), route, orientation);
            return;
        }
        self.count_missed(&state);
        match self.session.seen(&state) {
            Seen::New => {}
            Seen::Retry(cmd) => {
                // The last state again: the same command again, nothing applied.
                let cmd = cmd.clone();
                Counters::bump(&self.shared.counters.retries);
                self.out(Message::Command(cmd), route, orientation);
                return;
            }
            Seen::SeqReused => {
                Counters::bump(&self.shared.counters.rejected);
                let e = ErrorReply::new(
                    ErrorCode::SeqReused,
                    format!(
                        "agent {} already sent seq {} with another observation or velocity: a \
                         retry repeats both bit for bit, a new state takes a new seq",
                        state.agent, state.seq
                    ),
                )
                .with_field("seq")
                .with_seq(state.seq);
                self.out(Message::Error(e), route, orientation);
                return;
            }
        }
        let point = match self.session.check(&state) {
            Ok(p) => p,
            Err(e) => {
                Counters::bump(&self.shared.counters.rejected);
                self.out(Message::Error(e), route, orientation);
                return;
            }
        };
        let checked = Instant::now();
        // The record is written here or goes to the writer before the step (so that its write
        // overlaps the step), and the command waits for it.
        let index = self.session.next_index();
        let daemon_ns = self.shared.clock.now_ns();
        let mut buf = std::mem::take(&mut self.frame_buf);
        let record = match &state.velocity {
            None => WalRecord::Observed {
                index,
                daemon_ns,
                agent: state.agent,
                seq: state.seq,
                stamp_ns: state.stamp_ns,
                observation: state.observation.clone(),
                point: point.clone(),
            },
            Some(v) => WalRecord::Moving {
                index,
                daemon_ns,
                agent: state.agent,
                seq: state.seq,
                stamp_ns: state.stamp_ns,
                observation: state.observation.clone(),
                velocity: v.clone(),
                point: point.clone(),
            },
        };
        frame(&record, &mut buf);
        if self.writer.append_here(index, &buf) {
            self.frame_buf = buf;
        } else {
            self.send(ToWriter::Append {
                index,
                frame: buf,
                ack: None,
            });
        }
        self.dirty = true;
        let logged = Instant::now();
        let mut cmd = match self.session.apply_moving(
            state.agent,
            state.seq,
            state.stamp_ns,
            Some(&state.observation),
            state.velocity.as_deref(),
            &point,
        ) {
            Ok(c) => c.clone(),
            Err(e) => {
                // Checked states do not fail; if one did, the restore fails on it alike.
                Counters::bump(&self.shared.counters.rejected);
                self.out(Message::Error(e), route, orientation);
                return;
            }
        };
        let stepped = Instant::now();
        let timers = &self.shared.counters.stages;
        timers.record(Stage::Check, checked.duration_since(started));
        timers.record(Stage::LogRecord, logged.duration_since(checked));
        let engine = stepped.duration_since(logged);
        self.last_engine = engine;
        timers.record(Stage::Engine, engine);
        let us = started.elapsed().as_micros().min(u32::MAX as u128) as u32;
        self.session.set_compute_us(state.agent, us);
        cmd.compute_us = us;
        Counters::bump(&self.shared.counters.states);
        self.shared
            .steps
            .store(self.session.steps(), Ordering::Relaxed);
        let cmd = self.command(
            index,
            cmd,
            (route, orientation),
            (arrival.received, engine, stepped),
        );
        let after = Instant::now();
        self.show_step(index, &point, &cmd);
        if self.recording
            && let Some(line) = self.line(&record::step(index, daemon_ns, state, point, cmd))
        {
            self.send(ToWriter::Record(index, line));
        }
        self.shared
            .counters
            .stages
            .record(Stage::After, after.elapsed());
    }
}
