//! The belief strategy's tests: its plan, its looks, what a look does to the belief, its
//! determinism, and (ignored) what a look costs.

use super::*;
use crate::study::sim::{Config, Setting, Strategy, TABLE_VOLUME, U_MAX, table};
use ergodic_engine::spectral::CosineBasis;

fn tiny() -> Config {
    Config {
        gmms: 2,
        targets: 3,
        seed: 42,
        horizon: 300.0,
        belief: true,
        ..Config::default()
    }
}

/// The density a belief's coefficients give at `x` (unit box), the truncated series
/// sum_k W_k f_k(x).
fn density(what: &TensorTrain, x: &[f64]) -> f64 {
    let phis: Vec<Vec<f64>> = what
        .shape()
        .iter()
        .zip(x)
        .map(|(&k, &xi)| {
            let mut phi = vec![0.0; k];
            CosineBasis::eval(xi, &mut phi);
            phi
        })
        .collect();
    what.dot(&TensorTrain::rank1(&phis).unwrap()).unwrap()
}

#[test]
fn the_plan_follows_the_sensor_radius() {
    // 2D: the tube's width is 2r; at r = 0.04 and 0.01 a step, a look every 8 steps.
    let p = LookPlan::new(2, 0.04, 0.01, 0.5);
    assert_eq!(p.every, 8);
    assert!((p.sigma - 0.08 / (2.0 * std::f64::consts::PI).sqrt()).abs() < 1e-15);
    // a look every 2 steps: four per stretch, each leaving (1 - 0.5)^(1/4)
    let t = p.clone().tuned(0.5, Some(2));
    assert_eq!(t.every, 2);
    assert!((t.sigma - 0.5 * p.sigma).abs() < 1e-15);
    assert!(((1.0 - t.p).powi(4) - 0.5).abs() < 1e-12);
    assert_eq!(p.clone().tuned(1.0, None), p);
    // the footprints' cross-section is the tube's: (2 pi)^((d-1)/2) sigma^(d-1) = V r^(d-1)
    for d in [2, 3, 6, 10] {
        let r = 0.1;
        let p = LookPlan::new(d, r, 0.01, 1.0);
        let k = (d - 1) as i32;
        let gauss = (2.0 * std::f64::consts::PI).powf(k as f64 / 2.0) * p.sigma.powi(k);
        let tube = unit_ball_volume(d - 1) * r.powi(k);
        assert!(
            (gauss / tube - 1.0).abs() < 1e-12,
            "{d}D: {gauss} vs {tube}"
        );
    }
}

/// It runs in 2D, 3D and 6D: in the box, at the set speed, one look per stretch, and the
/// looks are those `observe_absence` makes at the stretches' middles.
#[test]
fn the_belief_strategy_runs_and_looks_once_per_stretch() {
    let cfg = tiny();
    for d in [2, 3, 6] {
        let mut s = Setting::new(d, 0, &cfg, TABLE_VOLUME, 1).unwrap();
        let r = s.targets[0].radius;
        let plan = LookPlan::new(d, r, U_MAX * cfg.dt, 0.5);
        let x0 = crate::study::sim::start(d);
        let mut m = Belief::new(&s.spec, &s.ctrl, plan.clone(), &x0).unwrap();
        let mut path = vec![x0.clone()];
        let n = 3 * plan.every + 1;
        for _ in 0..n {
            m.advance().unwrap();
            let x = m.position();
            assert!(x.iter().all(|v| (0.0..=1.0).contains(v)), "{d}D {x:?}");
            path.push(x.to_vec());
        }
        assert_eq!(m.looks(), 3, "{d}D");
        // replay the three looks by hand: look j covers positions j every ..= (j + 1)
        // every, centred on the middle one (the later of two middles)
        let mut what = s.ctrl.what().clone();
        for j in 0..3 {
            let centre = path[j * plan.every + plan.every.div_ceil(2)].clone();
            let look = absence(&s.spec, centre, vec![plan.sigma; d], 0.5).unwrap();
            what = observe_absence(&s.spec, &what, &look).unwrap();
        }
        assert!(what == *m.what(), "{d}D: the looks are not those replayed");
        drop(m);
        // the mover the study builds is this one
        let mut a = s
            .mover(
                Strategy::ErgodicBelief,
                0,
                &Config {
                    p_detect: 0.5,
                    ..cfg.clone()
                },
            )
            .unwrap();
        for (k, want) in path.iter().enumerate().skip(1) {
            a.advance().unwrap();
            assert_eq!(a.position(), &want[..], "{d}D step {k}");
        }
    }
}

/// A look that saw nothing lowers the belief where it looked, and leaves it nearly
/// unchanged far away; the mass stays (the belief is renormalised).
#[test]
fn a_look_lowers_the_belief_where_the_sensor_looked() {
    let cfg = tiny();
    let s = Setting::new(2, 0, &cfg, TABLE_VOLUME, 1).unwrap();
    let prior = s.ctrl.what().clone();
    // on the heaviest component's mean, a sure look of the study's footprint
    let c = s.gmm.means()[0].clone();
    let plan = LookPlan::new(2, 0.04, 0.01, 1.0);
    let look = absence(&s.spec, c.clone(), vec![plan.sigma; 2], 1.0).unwrap();
    let post = observe_absence(&s.spec, &prior, &look).unwrap();
    let (before, after) = (density(&prior, &c), density(&post, &c));
    assert!(after < 0.9 * before, "at the look: {before} -> {after}");
    assert!(
        (post.eval(&[0, 0]).unwrap() - prior.eval(&[0, 0]).unwrap()).abs() < 1e-9,
        "mass"
    );
    let far: Vec<f64> = c
        .iter()
        .map(|v| if *v < 0.5 { v + 0.45 } else { v - 0.45 })
        .collect();
    let (fb, fa) = (density(&prior, &far), density(&post, &far));
    assert!(
        (fa - fb).abs() < 0.1 * (before - after),
        "far away: {fb} -> {fa}"
    );
}

/// What a look costs, against a step: `cargo test --workspace --bin ergodic --
/// --ignored belief_cost --nocapture` (the test profile is optimised; docs/STUDY.md).
/// For 2D, 3D and 6D: the mean time of `observe_absence`, of a controller built by
/// `tt_controller` (a new Lambda^(1/2) cross) and by `with_reference`, of a plain step,
/// and of a belief step (looks included) over 100 looks' worth of path; W-hat's ranks
/// after them.
#[test]
#[ignore]
fn belief_cost() {
    use ergodic_engine::preprocess::tt_controller;
    use std::time::Instant;
    let cfg = tiny();
    for d in [2, 3, 6] {
        let s = Setting::new(d, 0, &cfg, TABLE_VOLUME, 1).unwrap();
        let plan = LookPlan::new(d, s.targets[0].radius, U_MAX * cfg.dt, 0.5);
        let x0 = crate::study::sim::start(d);
        let n = 100 * plan.every;
        let mut m = Belief::new(&s.spec, &s.ctrl, plan.clone(), &x0).unwrap();
        let t = Instant::now();
        for _ in 0..n {
            m.advance().unwrap();
        }
        let belief_step = t.elapsed().as_secs_f64() / n as f64;
        let what = m.what().clone();
        let mut plain = s.ctrl.with_reference(s.ctrl.what().clone()).unwrap();
        let mut x = x0.clone();
        let t = Instant::now();
        for _ in 0..n {
            x = plain.step(&x).unwrap().next.to_vec();
        }
        let plain_step = t.elapsed().as_secs_f64() / n as f64;
        let reps = 20;
        let look = absence(&s.spec, x.clone(), vec![plan.sigma; d], 0.5).unwrap();
        let t = Instant::now();
        for _ in 0..reps {
            observe_absence(&s.spec, &what, &look).unwrap();
        }
        let absence_s = t.elapsed().as_secs_f64() / reps as f64;
        let t = Instant::now();
        for _ in 0..reps {
            tt_controller(&s.spec, what.clone()).unwrap();
        }
        let new_s = t.elapsed().as_secs_f64() / reps as f64;
        let t = Instant::now();
        for _ in 0..reps {
            s.ctrl.with_reference(what.clone()).unwrap();
        }
        let reuse_s = t.elapsed().as_secs_f64() / reps as f64;
        println!(
            "{d}D: a look every {} steps (sigma {:.4}); observe_absence {:.3} ms, \
             tt_controller {:.3} ms, with_reference {:.3} ms; plain step {:.1} us, belief \
             step {:.1} us (looks included); W-hat ranks {:?} before, {:?} after {} looks",
            plan.every,
            plan.sigma,
            1e3 * absence_s,
            1e3 * new_s,
            1e3 * reuse_s,
            1e6 * plain_step,
            1e6 * belief_step,
            s.ctrl.what().ranks(),
            what.ranks(),
            m.looks()
        );
    }
}

#[test]
fn a_seeded_belief_study_gives_the_same_rows_twice() {
    let cfg = Config {
        p_detect: 0.5,
        ..tiny()
    };
    let a = table(&[2], &cfg, &mut || {}, &mut |_, _| {}).unwrap();
    let b = table(&[2], &cfg, &mut || {}, &mut |_, _| {}).unwrap();
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    let names: Vec<&str> = a.iter().map(|r| r.strategy.name()).collect();
    assert_eq!(names[..2], ["ergodic", "ergodic_belief"]);
    assert!(a[1].trials == 6 && a[1].successes <= 6);
    // --strategies: the same rows without the others
    let only = Config {
        only: Some(crate::study::sim::Strategies::of(&[
            Strategy::ErgodicBelief,
            Strategy::Ergodic,
        ])),
        belief: false,
        ..cfg
    };
    let c = table(&[2], &only, &mut || {}, &mut |_, _| {}).unwrap();
    assert_eq!(format!("{c:?}"), format!("{:?}", &a[..2]));
}
