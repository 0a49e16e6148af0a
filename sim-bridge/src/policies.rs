//! The policies that need no daemon: the open loop (a precomputed trajectory tracked),
//! sampling (samples of the reference tracked one after another), and the scripted ones the
//! tests use (a fixed pose, an oracle that knows the grasp error). The closed loop through
//! the daemon is [`crate::closed_loop`].

use ergodic_engine::control::SpeedUnits;
use ergodic_engine::rng::Rng;
use nalgebra::{Isometry3, Translation3};

use crate::geometry::Geometry;
use crate::grasp::Reference;
use crate::trial::{Offer, Policy, TrialError};

/// Tracks a precomputed trajectory of R^6 points, one per policy period (open loop).
pub struct Trajectory {
    points: Vec<[f64; 6]>,
    reference: Reference,
    k: usize,
}

impl Trajectory {
    /// The trajectory to track.
    pub fn new(points: Vec<[f64; 6]>, reference: Reference) -> Self {
        Self {
            points,
            reference,
            k: 0,
        }
    }
}

impl Policy for Trajectory {
    fn start(&mut self) -> Result<(), TrialError> {
        self.k = 0;
        Ok(())
    }

    fn command(
        &mut self,
        now_ns: u64,
        _observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        let Some(x) = self
            .points
            .get(self.k.min(self.points.len().saturating_sub(1)))
        else {
            return Ok(None);
        };
        self.k += 1;
        Ok(Some(Offer::of(now_ns, &self.reference.to_pose(x))))
    }
}

/// Tracks samples of the reference one after another at `u_max` (`units` per second: the
/// straight line is measured in domain units or in box sides), drawing the next when the
/// desired point reaches the current one.
pub struct Sampling {
    reference: Reference,
    rng: Rng,
    seed: u64,
    u_max: f64,
    dt: f64,
    /// What a unit of distance is on each axis.
    unit: [f64; 6],
    desired: Option<[f64; 6]>,
    goal: [f64; 6],
}

impl Sampling {
    /// A sampler seeded with `seed`.
    pub fn new(reference: Reference, seed: u64, u_max: f64, units: SpeedUnits, dt: f64) -> Self {
        let unit = match units {
            SpeedUnits::Domain => [1.0; 6],
            SpeedUnits::UnitBox => std::array::from_fn(|i| reference.upper[i] - reference.lower[i]),
        };
        Self {
            unit,
            reference,
            rng: Rng::new(seed),
            seed,
            u_max,
            dt,
            desired: None,
            goal: [0.0; 6],
        }
    }

    fn draw(&mut self) -> [f64; 6] {
        let s = self.reference.gmm.sample(&mut self.rng, 1);
        let x: [f64; 6] = std::array::from_fn(|i| s.first().map_or(0.0, |v| v[i]));
        self.reference.clamp(&x)
    }
}

impl Policy for Sampling {
    fn start(&mut self) -> Result<(), TrialError> {
        self.seed = self.seed.wrapping_add(1);
        self.rng = Rng::new(self.seed);
        self.desired = None;
        self.goal = self.draw();
        Ok(())
    }

    fn command(
        &mut self,
        now_ns: u64,
        observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        let mut x = self
            .desired
            .unwrap_or_else(|| self.reference.to_r6(observed));
        let d: [f64; 6] = std::array::from_fn(|i| self.goal[i] - x[i]);
        let n = (0..6)
            .map(|i| (d[i] / self.unit[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let step = self.u_max * self.dt;
        if n <= step {
            x = self.goal;
            self.goal = self.draw();
        } else {
            for i in 0..6 {
                x[i] += d[i] / n * step;
            }
        }
        self.desired = Some(x);
        Ok(Some(Offer::of(now_ns, &self.reference.to_pose(&x))))
    }
}

/// A fixed desired pose (scripted tests).
pub struct Hold(pub Isometry3<f64>);

impl Policy for Hold {
    fn start(&mut self) -> Result<(), TrialError> {
        Ok(())
    }
    fn command(
        &mut self,
        now_ns: u64,
        _observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        Ok(Some(Offer::of(now_ns, &self.0)))
    }
}

/// Moves the peg's desired tip straight down into the hole at 2 cm/s (a scripted insertion
/// that compensates the grasp error exactly: an oracle, for tests).
pub fn oracle_target(
    g: &Geometry,
    error: &Isometry3<f64>,
    t: f64,
    start_height: f64,
) -> Isometry3<f64> {
    let depth = (-start_height + 0.02 * t).min(g.bore_depth + 0.01);
    Translation3::identity() * g.tip_in_hole(depth) * error.inverse()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::grasp::{self, test_reference as reference};
    use crate::trial::{TrialConfig, TrueGrasp, run_trial, start_pose};

    #[test]
    fn sampling_moves_u_max_dt_per_period_in_its_units() {
        // In domain units each period's step is u_max dt long in metres and radians; in box
        // sides it is u_max dt long once every axis is divided by its side.
        let r = reference();
        let side: [f64; 6] = std::array::from_fn(|i| r.upper[i] - r.lower[i]);
        let start = start_pose(&Geometry::default(), 0.03);
        for (units, scale) in [(SpeedUnits::Domain, [1.0; 6]), (SpeedUnits::UnitBox, side)] {
            let mut s = Sampling::new(r.clone(), 3, 0.5, units, 0.01);
            s.start().unwrap();
            let mut full = 0;
            for k in 0..200 {
                let before = s.desired;
                let goal = s.goal;
                s.command(k, &start).unwrap();
                let (Some(a), Some(b)) = (before, s.desired) else {
                    continue;
                };
                if b == goal {
                    continue; // the step that reaches a sample may be shorter
                }
                let n = (0..6)
                    .map(|i| ((b[i] - a[i]) / scale[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!((n - 0.005).abs() < 1e-12, "{units:?} step {k}: {n}");
                full += 1;
            }
            assert!(full > 100, "{units:?}: {full} full steps");
        }
    }
    /// An oracle that knows the grasp error.
    struct Oracle(Geometry, Isometry3<f64>);
    impl Policy for Oracle {
        fn start(&mut self) -> Result<(), TrialError> {
            Ok(())
        }
        fn command(
            &mut self,
            now_ns: u64,
            _o: &Isometry3<f64>,
        ) -> Result<Option<Offer>, TrialError> {
            Ok(Some(Offer::of(
                now_ns,
                &oracle_target(&self.0, &self.1, now_ns as f64 * 1e-9, 0.03),
            )))
        }
    }

    #[test]
    fn an_oracle_that_knows_the_grasp_inserts_and_holding_above_does_not() {
        let config = TrialConfig {
            max_time: 5.0,
            ..TrialConfig::default()
        };
        let r = reference();
        let e = grasp::sample_grasp(&mut Rng::new(9), &config.grasp);
        // The oracle is told the grasp by the test; the trial gives it nothing.
        let oracle = &mut Oracle(config.geometry.clone(), e);
        let ok = run_trial(&config, &r, &TrueGrasp::new(e), 0, oracle).unwrap();
        assert!(ok.time_s.is_some(), "{ok:?}");
        assert_eq!(ok.safety.total(), 0);
        // A success has no failure kind; its tip went the success depth into the bore.
        assert_eq!(ok.failure, None);
        assert!(ok.reach.deepest >= config.success_depth, "{:?}", ok.reach);
        let hold = start_pose(&config.geometry, config.start_height);
        let miss = run_trial(
            &TrialConfig {
                max_time: 1.0,
                ..config
            },
            &r,
            &TrueGrasp::new(e),
            0,
            &mut Hold(hold),
        )
        .unwrap();
        assert!(miss.time_s.is_none());
        // Held 30 mm above the mouth, the tip never came within 3 mm of it.
        assert_eq!(miss.failure, Some(crate::failure::Failure::Missed));
        assert!(miss.reach.closest.is_infinite(), "{:?}", miss.reach);
    }
}
