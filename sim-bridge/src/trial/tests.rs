//! The trial loop against scripted and daemon-free policies: stale commands are not applied,
//! and a policy steers by the clock and the encoders' pose alone, whatever the true grasp.
#![allow(clippy::unwrap_used)]
use super::*;
use crate::closed_loop::{self, Steering};
use crate::grasp::test_reference as reference;
use crate::leash::Leash;
use crate::plunge::Plunge;
use ergodic_engine::rng::Rng;
use ergodic_protocol::Command;
use nalgebra::Translation3;

/// Offers poses from a clock that lags: every command is 150 ms old.
struct Late(Isometry3<f64>);
impl Policy for Late {
    fn start(&mut self) -> Result<(), TrialError> {
        Ok(())
    }
    fn command(&mut self, now_ns: u64, _o: &Isometry3<f64>) -> Result<Option<Offer>, TrialError> {
        Ok(Some(Offer::of(now_ns.saturating_sub(150_000_000), &self.0)))
    }
}

#[test]
fn stale_commands_are_not_applied_and_the_arm_holds() {
    // The late policy asks for a pose 5 cm lower and 2 cm to the side (onto the plate,
    // so that an arm that did follow could not end the trial by inserting); after the
    // first 150 ms every command is stale, so the arm holds the start pose (the first
    // ones are "fresh" because the clock saturates at 0 and are applied: that is the
    // lag, not the data).
    let config = TrialConfig {
        max_time: 1.0,
        ..TrialConfig::default()
    };
    let g = &config.geometry;
    let start = start_pose(g, config.start_height);
    let lower = Translation3::new(0.02, 0.0, -0.05) * start;
    let r = reference();
    let out = run_trial(
        &config,
        &r,
        &TrueGrasp::new(Isometry3::identity()),
        0,
        &mut Late(lower),
    )
    .unwrap();
    assert!(out.safety.stale >= 80, "{:?}", out.safety);
    assert!(out.time_s.is_none());
}

/// The closed loop's [`Steering`] with the daemon replaced by a fixed rule (a velocity from
/// the sequence number and the observed pose: a wobble about the box's centre), so a trial runs it without `ergodicd`.
struct Offline {
    steering: Steering,
    reference: Reference,
}

impl Policy for Offline {
    fn start(&mut self) -> Result<(), TrialError> {
        self.steering.restart();
        Ok(())
    }
    fn command(
        &mut self,
        now_ns: u64,
        observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        let state = self.steering.state(now_ns, observed);
        let x = self.reference.to_r6(observed);
        let r = &self.reference;
        let velocity: Vec<f64> = (0..6)
            .map(|i| {
                let (side, mid) = (r.upper[i] - r.lower[i], (r.upper[i] + r.lower[i]) / 2.0);
                0.5 * side * (state.seq as f64 * 0.37 + i as f64).sin() - (x[i] - mid)
            })
            .collect();
        let cmd = Command {
            session: state.session.clone(),
            agent: 0,
            seq: state.seq,
            stamp_ns: now_ns,
            velocity,
            next: x.to_vec(),
            pose: None,
            metric: 0.0,
            compute_us: 0,
            acceleration: None,
        };
        Ok(self.steering.target(now_ns, observed, &cmd))
    }
}

/// A policy and everything it was given and gave back.
struct Recorded<P> {
    inner: P,
    seen: Vec<(u64, Isometry3<f64>)>,
    offers: Vec<Option<Offer>>,
}

impl<P: Policy> Policy for Recorded<P> {
    fn start(&mut self) -> Result<(), TrialError> {
        self.inner.start()
    }
    fn command(
        &mut self,
        now_ns: u64,
        observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        let offer = self.inner.command(now_ns, observed)?;
        self.seen.push((now_ns, *observed));
        self.offers.push(offer);
        Ok(offer)
    }
}

#[test]
fn a_policy_steers_by_the_clock_and_the_encoders_alone_whatever_the_true_grasp() {
    // Two trials that differ only in the true grasp. The policy is the closed loop's
    // steering with its leash and plunge (a stand-in rule for the daemon), built as the run
    // builds it: from the reference, the geometry and the grasp's bounds. The grasp moves
    // the arm (the peg's mass sits elsewhere in the hand), so the two trials observe
    // different poses; yet replaying each trial's observations into a fresh policy, with no
    // trial and no grasp anywhere, gives the same commands bit for bit. Had the trial told
    // the policy anything else (the grasp through some other call, a shared value), the
    // replay would differ.
    let config = TrialConfig {
        max_time: 0.3,
        ..TrialConfig::default()
    };
    let r = reference();
    let settings = closed_loop::Settings {
        lead: closed_loop::Lead::Desired,
        leash: Leash::default(),
        transport: closed_loop::Transport::Query,
        plunge: Some(Plunge::new(&config.geometry, &config.grasp)),
        plunge_orientation: closed_loop::PlungeOrientation::Demonstrations,
    };
    let policy = || Recorded {
        inner: Offline {
            steering: Steering::new("s", r.clone(), config.policy_dt, settings.clone()),
            reference: r.clone(),
        },
        seen: Vec::new(),
        offers: Vec::new(),
    };
    let mut rng = Rng::new(21);
    let mut runs = Vec::new();
    for _ in 0..2 {
        let truth = TrueGrasp::new(grasp::sample_grasp(&mut rng, &config.grasp));
        let mut p = policy();
        run_trial(&config, &r, &truth, 0, &mut p).unwrap();
        runs.push(p);
    }
    assert_eq!(runs[0].seen.len(), 30);
    assert_ne!(runs[0].seen, runs[1].seen, "the grasp moved nothing");
    for run in &runs {
        let mut fresh = policy();
        fresh.start().unwrap();
        let again: Vec<Option<Offer>> = run
            .seen
            .iter()
            .map(|(t, o)| fresh.command(*t, o).unwrap())
            .collect();
        assert!(again.iter().all(Option::is_some));
        assert_eq!(again, run.offers);
    }
}

/// Offers the same pose at every tick, stamped now.
struct Still(Isometry3<f64>);
impl Policy for Still {
    fn start(&mut self) -> Result<(), TrialError> {
        Ok(())
    }
    fn command(&mut self, now_ns: u64, _o: &Isometry3<f64>) -> Result<Option<Offer>, TrialError> {
        Ok(Some(Offer::of(now_ns, &self.0)))
    }
}

#[test]
fn a_delayed_command_reaches_the_watchdog_as_old_as_its_delay() {
    // 1 s at 1 kHz, a command every 10 ms. Delayed 150 ms (more than the watchdog's 100 ms
    // shelf life) each command arrives stale: the ones sent at 0, 10, ..., 840 ms arrive
    // within the trial, 85 of them, all refused. Delayed 50 ms, none is.
    let r = reference();
    let truth = TrueGrasp::new(Isometry3::identity());
    let stale = |delay_ms: u64| {
        let config = TrialConfig {
            max_time: 1.0,
            disturbances: Disturbances {
                command_delay_ns: delay_ms * 1_000_000,
                ..Disturbances::default()
            },
            ..TrialConfig::default()
        };
        let start = start_pose(&config.geometry, config.start_height);
        let out = run_trial(&config, &r, &truth, 0, &mut Still(start)).unwrap();
        (out.safety.stale, out.safety.total())
    };
    assert_eq!(stale(150), (85, 85));
    assert_eq!(stale(50), (0, 0));
}

#[test]
fn the_noise_reaches_what_the_policy_sees_and_repeats_with_the_trial_seed() {
    // 0.2 s of the daemon-free steering. Encoder noise changes the poses the policy is
    // given (they are computed from the noisy joint positions); torque noise changes where
    // the arm goes, hence the poses too. Either repeats bit for bit with the same seed and
    // differs with another.
    let r = reference();
    let truth = TrueGrasp::new(Isometry3::identity());
    let seen = |d: Disturbances, seed: u64| {
        let config = TrialConfig {
            max_time: 0.2,
            disturbances: d,
            ..TrialConfig::default()
        };
        let settings = closed_loop::Settings {
            lead: closed_loop::Lead::Desired,
            leash: Leash::default(),
            transport: closed_loop::Transport::Query,
            plunge: None,
            plunge_orientation: closed_loop::PlungeOrientation::Hold,
        };
        let mut p = Recorded {
            inner: Offline {
                steering: Steering::new("s", r.clone(), config.policy_dt, settings),
                reference: r.clone(),
            },
            seen: Vec::new(),
            offers: Vec::new(),
        };
        run_trial(&config, &r, &truth, seed, &mut p).unwrap();
        p.seen
    };
    let quiet = seen(Disturbances::default(), 1);
    assert_eq!(quiet, seen(Disturbances::default(), 2), "no noise, no seed");
    for d in [
        Disturbances {
            encoder_noise: 1e-4,
            ..Disturbances::default()
        },
        Disturbances {
            torque_noise: 0.01,
            ..Disturbances::default()
        },
    ] {
        let a = seen(d, 1);
        assert_ne!(a, quiet, "{d:?}");
        assert_eq!(a, seen(d, 1), "{d:?}");
        assert_ne!(a, seen(d, 2), "{d:?}");
    }
}
