//! The daemon's counters (atomics, shared by every thread), the per-stage timers of the
//! control path (fixed-bucket histograms of atomics: recording a step neither allocates nor
//! waits), and its clock, a trait so that [`crate::run`] takes it as an argument and a test
//! can set the time its records carry.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use ergodic_protocol::{StageBucket, StageTimes, Stats};

/// Counters, all monotone.
#[derive(Debug, Default)]
pub struct Counters {
    /// States accepted.
    pub states: AtomicU64,
    /// Commands sent.
    pub commands: AtomicU64,
    /// Inputs refused, all reasons.
    pub rejected: AtomicU64,
    /// Inputs that did not decode.
    pub malformed: AtomicU64,
    /// States dropped because a queue was full.
    pub dropped: AtomicU64,
    /// States answered as retries.
    pub retries: AtomicU64,
    /// Commands sent whose state could not be logged (degraded mode).
    pub unlogged: AtomicU64,
    /// Closed recording files deleted by the retention.
    pub recordings_pruned: AtomicU64,
    /// States that sessions taken over from a standby's copy missed (see
    /// `StandbyStats::states_lost`).
    pub states_lost: AtomicU64,
    /// States stepped on the Zenoh thread that received them (`step_in_callback`; not in
    /// `stats`: the `queue` stage's near-zero times show them there).
    pub in_callback: AtomicU64,
    /// How long each stage of the control path took.
    pub stages: StageTimers,
}

impl Counters {
    /// Adds one to a counter.
    pub fn bump(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// The counters as a message.
    pub fn snapshot(&self, sessions: usize) -> Stats {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        Stats {
            sessions: sessions as u64,
            states: get(&self.states),
            commands: get(&self.commands),
            rejected: get(&self.rejected),
            malformed: get(&self.malformed),
            dropped: get(&self.dropped),
            retries: get(&self.retries),
            unlogged: get(&self.unlogged),
            recordings_pruned: get(&self.recordings_pruned),
            stages: self.stages.snapshot(),
            node: String::new(),
            standby: ergodic_protocol::StandbyStats {
                states_lost: get(&self.states_lost),
                ..Default::default()
            },
        }
    }
}

/// The stages of a step's path through the daemon, in order: from the Zenoh callback's
/// start to the command's hand-back, each ending where the next begins (so that their sum is
/// the daemon's whole path), then two totals.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// The callback: decoding the payload, the key and envelope checks, the queue hand-off.
    Ingress,
    /// Until the session's worker picks the state up: the thread wake-up, or only the lock
    /// when the state steps on the callback's thread.
    Queue,
    /// The log's state, the retry rule and the state's validation.
    Check,
    /// Framing the log record and handing it to the writer.
    LogRecord,
    /// The controller's step (the engine; not the daemon's own).
    Engine,
    /// Making the command and encoding it.
    Encode,
    /// Waiting for the record to be logged, so that the command may go out.
    LogWait,
    /// Publishing the command or replying to the query.
    Send,
    /// The sum of the stages above but the engine's, per step: the daemon's own path.
    Own,
    /// After the command is out: the Rerun frame and the recording line (on the worker,
    /// before its next state; not on the command's path).
    After,
}

impl Stage {
    /// Every stage, in the order the stats list them.
    pub const ALL: [Stage; 10] = [
        Stage::Ingress,
        Stage::Queue,
        Stage::Check,
        Stage::LogRecord,
        Stage::Engine,
        Stage::Encode,
        Stage::LogWait,
        Stage::Send,
        Stage::Own,
        Stage::After,
    ];

    /// Its name in the stats.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Ingress => "ingress",
            Stage::Queue => "queue",
            Stage::Check => "check",
            Stage::LogRecord => "log_record",
            Stage::Engine => "engine",
            Stage::Encode => "encode",
            Stage::LogWait => "log_wait",
            Stage::Send => "send",
            Stage::Own => "own",
            Stage::After => "after",
        }
    }
}

/// Sub-buckets per power of two (6 % wide: about 2 us at 30 us).
const SUB_BITS: u32 = 4;
/// Durations below 2^FIRST_EXP ns share bucket 0.
const FIRST_EXP: u32 = 8;
/// Durations from 2^LAST_EXP ns up share the last bucket.
const LAST_EXP: u32 = 32;
/// Buckets per stage.
const BUCKETS: usize = 2 + ((LAST_EXP - FIRST_EXP) << SUB_BITS) as usize;

/// The bucket of a duration in nanoseconds.
fn bucket(ns: u64) -> usize {
    if ns < 1 << FIRST_EXP {
        return 0;
    }
    let e = 63 - ns.leading_zeros();
    if e >= LAST_EXP {
        return BUCKETS - 1;
    }
    let sub = (ns >> (e - SUB_BITS)) & ((1 << SUB_BITS) - 1);
    1 + (((e - FIRST_EXP) << SUB_BITS) as u64 + sub) as usize
}

/// A bucket's bounds in nanoseconds, `[lo, hi)`.
fn bounds(i: usize) -> (u64, u64) {
    if i == 0 {
        return (0, 1 << FIRST_EXP);
    }
    if i >= BUCKETS - 1 {
        return (1 << LAST_EXP, u64::MAX);
    }
    let k = (i - 1) as u64;
    let e = FIRST_EXP as u64 + (k >> SUB_BITS);
    let sub = k & ((1 << SUB_BITS) - 1);
    let unit = 1u64 << (e - SUB_BITS as u64);
    (
        ((1 << SUB_BITS) + sub) * unit,
        ((1 << SUB_BITS) + sub + 1) * unit,
    )
}

/// One stage's histogram.
#[derive(Debug)]
struct Histogram {
    count: AtomicU64,
    sum_ns: AtomicU64,
    max_ns: AtomicU64,
    buckets: [AtomicU64; BUCKETS],
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
            buckets: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }
}

/// The control path's timers, one histogram per [`Stage`], shared by every session.
#[derive(Debug)]
pub struct StageTimers {
    stages: [Histogram; Stage::ALL.len()],
}

impl Default for StageTimers {
    fn default() -> Self {
        Self {
            stages: std::array::from_fn(|_| Histogram::default()),
        }
    }
}

impl StageTimers {
    /// Counts one step's time in `stage`.
    pub fn record(&self, stage: Stage, d: Duration) {
        let ns = d.as_nanos().min(u128::from(u64::MAX)) as u64;
        let Some(h) = self.stages.get(stage as usize) else {
            return;
        };
        h.count.fetch_add(1, Ordering::Relaxed);
        h.sum_ns.fetch_add(ns, Ordering::Relaxed);
        h.max_ns.fetch_max(ns, Ordering::Relaxed);
        if let Some(b) = h.buckets.get(bucket(ns)) {
            b.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The histograms as the stats carry them (only the buckets that hold a step).
    pub fn snapshot(&self) -> Vec<StageTimes> {
        Stage::ALL
            .iter()
            .zip(&self.stages)
            .map(|(s, h)| StageTimes {
                stage: s.name().to_string(),
                count: h.count.load(Ordering::Relaxed),
                sum_ns: h.sum_ns.load(Ordering::Relaxed),
                max_ns: h.max_ns.load(Ordering::Relaxed),
                buckets: h
                    .buckets
                    .iter()
                    .enumerate()
                    .filter_map(|(i, b)| {
                        let count = b.load(Ordering::Relaxed);
                        let (lo_ns, hi_ns) = bounds(i);
                        (count > 0).then_some(StageBucket {
                            lo_ns,
                            hi_ns,
                            count,
                        })
                    })
                    .collect(),
            })
            .collect()
    }
}

/// Wall-clock time for timestamps in logs and recordings; never read by control code.
pub trait Clock: Send + Sync {
    /// Nanoseconds since the Unix epoch.
    fn now_ns(&self) -> u64;
}

/// The system clock.
#[derive(Debug, Default, Clone, Copy)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now_ns(&self) -> u64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn every_duration_falls_in_the_bucket_whose_bounds_hold_it_and_buckets_tile() {
        for ns in (0..5000).chain([255, 256, 257, 30_000, 31_999, 1 << 31, (1 << 32) - 1]) {
            let (lo, hi) = bounds(bucket(ns));
            assert!(lo <= ns && ns < hi, "{ns} in [{lo}, {hi})");
        }
        assert_eq!(bucket(1 << 40), BUCKETS - 1);
        for i in 1..BUCKETS {
            assert_eq!(bounds(i - 1).1, bounds(i).0, "bucket {i}");
        }
        // About 6 % wide: a 30 us step is known to 2 us.
        let (lo, hi) = bounds(bucket(30_000));
        assert!(hi - lo <= 2048, "{lo}..{hi}");
    }

    #[test]
    fn the_stages_are_the_protocol_pages_table_in_its_order() {
        let page = include_str!("../../protocol/README.md");
        let section = page.split("### Stage timers").nth(1).unwrap();
        let table = section.split("\n## ").next().unwrap();
        let names: Vec<&str> = table
            .lines()
            .filter_map(|l| l.strip_prefix("| `"))
            .filter_map(|l| l.split('`').next())
            .collect();
        let ours: Vec<&str> = Stage::ALL.iter().map(|s| s.name()).collect();
        assert_eq!(names, ours);
    }

    #[test]
    fn a_stage_reports_its_count_sum_max_and_median() {
        let t = StageTimers::default();
        for us in [10, 20, 30, 40, 1000] {
            t.record(Stage::Queue, Duration::from_micros(us));
        }
        let s = t.snapshot();
        assert_eq!(s.len(), Stage::ALL.len());
        let q = s.iter().find(|s| s.stage == "queue").unwrap();
        assert_eq!((q.count, q.sum_ns, q.max_ns), (5, 1_100_000, 1_000_000));
        assert_eq!(q.buckets.iter().map(|b| b.count).sum::<u64>(), 5);
        let p50 = q.quantile_ns(0.5);
        assert!((28_000.0..32_000.0).contains(&p50), "{p50}");
        assert_eq!(q.quantile_ns(1.0), 1_000_000.0);
        // The other stages are there, empty.
        let e = s.iter().find(|s| s.stage == "engine").unwrap();
        assert_eq!((e.count, e.buckets.len()), (0, 0));
        assert_eq!(e.quantile_ns(0.5), 0.0);
    }
}
