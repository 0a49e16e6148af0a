//! What the bridge does with a command before the arm gets it, as a real arm needs: a
//! command older than the limit, with a non-finite number, or outside the workspace box is
//! not applied; the arm holds its last safe desired pose and the event is counted (and
//! logged by the caller once per trial, never silently dropped).

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// Why a command was not applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Older than the limit.
    Stale,
    /// A NaN or infinite number, or a zero quaternion.
    NonFinite,
    /// The position is outside the workspace box.
    OutsideWorkspace,
}

/// Counters of refused commands.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SafetyCounters {
    /// Commands older than the limit.
    pub stale: u64,
    /// Commands with non-finite numbers.
    pub non_finite: u64,
    /// Commands outside the workspace.
    pub outside: u64,
}

impl SafetyCounters {
    /// All refusals.
    pub fn total(&self) -> u64 {
        self.stale + self.non_finite + self.outside
    }
}

/// The gate between the daemon and the arm's desired pose.
#[derive(Debug, Clone)]
pub struct Watchdog {
    max_age_ns: u64,
    lower: Vector3<f64>,
    upper: Vector3<f64>,
    safe: Isometry3<f64>,
    counters: SafetyCounters,
}

impl Watchdog {
    /// Commands older than `max_age_ns` or outside `[lower, upper]` are refused; `start` is
    /// the pose held until a command is accepted.
    pub fn new(
        max_age_ns: u64,
        lower: Vector3<f64>,
        upper: Vector3<f64>,
        start: Isometry3<f64>,
    ) -> Self {
        Self {
            max_age_ns,
            lower,
            upper,
            safe: start,
            counters: SafetyCounters::default(),
        }
    }

    /// A command for a state stamped `stamp_ns` with pose `position` / `orientation`
    /// (`[w, x, y, z]`), checked at `now_ns` (same clock). Returns the pose to hold.
    pub fn offer(
        &mut self,
        now_ns: u64,
        stamp_ns: u64,
        position: [f64; 3],
        orientation: [f64; 4],
    ) -> Result<Isometry3<f64>, Refusal> {
        let refusal = if now_ns.saturating_sub(stamp_ns) > self.max_age_ns {
            Some(Refusal::Stale)
        } else if !position.iter().chain(&orientation).all(|v| v.is_finite())
            || orientation.iter().all(|v| *v == 0.0)
        {
            Some(Refusal::NonFinite)
        } else if (0..3).any(|i| position[i] < self.lower[i] || position[i] > self.upper[i]) {
            Some(Refusal::OutsideWorkspace)
        } else {
            None
        };
        match refusal {
            Some(r) => {
                match r {
                    Refusal::Stale => self.counters.stale += 1,
                    Refusal::NonFinite => self.counters.non_finite += 1,
                    Refusal::OutsideWorkspace => self.counters.outside += 1,
                }
                Err(r)
            }
            None => {
                let [w, x, y, z] = orientation;
                let q = UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z));
                self.safe = Isometry3::from_parts(
                    Translation3::new(position[0], position[1], position[2]),
                    q,
                );
                Ok(self.safe)
            }
        }
    }

    /// The pose the arm holds now.
    pub fn safe_pose(&self) -> &Isometry3<f64> {
        &self.safe
    }

    /// The counters so far.
    pub fn counters(&self) -> SafetyCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn dog() -> Watchdog {
        Watchdog::new(
            100_000_000,
            Vector3::repeat(-1.0),
            Vector3::repeat(1.0),
            Isometry3::identity(),
        )
    }

    #[test]
    fn a_fresh_finite_command_inside_is_applied() {
        let mut w = dog();
        let p = w
            .offer(50_000_000, 0, [0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0])
            .unwrap();
        assert_eq!(p.translation.vector, Vector3::new(0.1, 0.2, 0.3));
        assert_eq!(w.safe_pose(), &p);
        assert_eq!(w.counters().total(), 0);
    }

    #[test]
    fn bad_commands_hold_the_last_safe_pose_and_are_counted() {
        let mut w = dog();
        let good = w
            .offer(0, 0, [0.1, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
            .unwrap();
        // 100 ms + 1 ns old.
        assert_eq!(
            w.offer(
                200_000_001,
                100_000_000,
                [0.2, 0.0, 0.0],
                [1.0, 0.0, 0.0, 0.0]
            ),
            Err(Refusal::Stale)
        );
        // Exactly 100 ms is still fresh: the limit is "older than".
        assert!(
            w.offer(100_000_000, 0, [0.1, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
                .is_ok()
        );
        assert_eq!(
            w.offer(0, 0, [f64::NAN, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
            Err(Refusal::NonFinite)
        );
        assert_eq!(
            w.offer(0, 0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]),
            Err(Refusal::NonFinite)
        );
        assert_eq!(
            w.offer(0, 0, [0.0, 0.0, 1.5], [1.0, 0.0, 0.0, 0.0]),
            Err(Refusal::OutsideWorkspace)
        );
        assert_eq!(w.safe_pose(), &good);
        assert_eq!(
            w.counters(),
            SafetyCounters {
                stale: 1,
                non_finite: 2,
                outside: 1
            }
        );
    }
}
