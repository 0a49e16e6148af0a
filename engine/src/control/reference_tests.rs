//! A controller handed another reference mid-run: a new W-hat (a reference update) or W-hat
//! after a look that saw nothing, each continuing the old controller's history.

use super::tests::{EVERY_UPDATE, mixture, setup};
use super::*;
use crate::density::Density;
use crate::spectral::{Absence, Domain, absence_dense, absence_tt};
use crate::tt::Truncation;

fn tight(update: WUpdate) -> TtControllerOptions {
    TtControllerOptions {
        w_max_rank: Some(64),
        w_tolerance: 1e-14,
        lambda_tolerance: 1e-13,
        product_tolerance: 1e-14,
        update,
        ..TtControllerOptions::default()
    }
}

fn steps(c: &mut dyn Controller, x: &mut Vec<f64>, n: usize) -> Vec<(Vec<f64>, u64)> {
    (0..n)
        .map(|_| {
            let s = c.step(x).unwrap();
            *x = s.next.to_vec();
            (s.next.to_vec(), s.metric.to_bits())
        })
        .collect()
}

#[test]
fn an_update_on_an_empty_history_is_a_fresh_controller_bit_for_bit() {
    let (a, b) = (mixture(3), mixture(3).affine(&[0.1; 3], &[0.8; 3]).unwrap());
    let (pa, pb) = (|y: &[f64]| a.pdf(y), |y: &[f64]| b.pdf(y));
    let (sa, sb) = (setup(3, 6, &pa, 1e-6), setup(3, 6, &pb, 1e-6));
    let opts = TtControllerOptions::default();
    let mut old = sa.tt(&opts);
    let mut swapped = sb.tt(&opts);
    swapped.take_history(&mut old).unwrap();
    let mut fresh = sb.tt(&opts);
    let (mut x, mut y) = (vec![0.5; 3], vec![0.5; 3]);
    assert_eq!(
        steps(&mut swapped, &mut x, 300),
        steps(&mut fresh, &mut y, 300)
    );
}

#[test]
fn tt_and_dense_agree_step_by_step_across_an_update_and_an_absence() {
    tt_and_dense_across_an_update_and_an_absence(WUpdate::Fast, 400);
}

/// The batched update, its changes made with samples held (after steps 397 and 794): they
/// fold at the change, and the metric then is W(t)'s against the new reference.
#[test]
fn a_batched_controller_agrees_with_the_dense_one_across_an_update_and_an_absence() {
    tt_and_dense_across_an_update_and_an_absence(WUpdate::Batched, 397);
}

fn tt_and_dense_across_an_update_and_an_absence(update: WUpdate, n: usize) {
    // 2D, tolerances at roundoff: n steps on one mixture, then another (history kept), then
    // a look that saw nothing around the current point, n steps each. As in
    // `tight_tt_and_dense_trajectories_agree_step_by_step`, 1e-6 means the same path.
    let (a, b) = (
        mixture(2),
        mixture(2).affine(&[0.2, -0.1], &[0.7, 1.1]).unwrap(),
    );
    let (pa, pb) = (|y: &[f64]| a.pdf(y), |y: &[f64]| b.pdf(y));
    let (sa, sb) = (setup(2, 8, &pa, 1e-12), setup(2, 8, &pb, 1e-12));
    let (mut tt, mut dense) = (sa.tt(&tight(update)), sa.dense());
    let (mut xt, mut xd) = (vec![0.5; 2], vec![0.5; 2]);
    let mut worst = 0.0f64;
    let mut compare = |t: &[(Vec<f64>, u64)], d: &[(Vec<f64>, u64)]| {
        for ((p, _), (q, _)) in t.iter().zip(d) {
            for (u, v) in p.iter().zip(q) {
                worst = worst.max((u - v).abs());
            }
        }
    };
    compare(&steps(&mut tt, &mut xt, n), &steps(&mut dense, &mut xd, n));
    let (mut tt2, mut dense2) = (sb.tt(&tight(update)), sb.dense());
    if update == WUpdate::Batched {
        assert!(!tt.state().held.is_empty(), "samples held at the change");
    }
    tt2.take_history(&mut tt).unwrap();
    assert!(tt2.state().held.is_empty());
    dense2.take_history(&mut dense).unwrap();
    assert_eq!(tt2.time(), dense2.time());
    assert!((tt2.metric() - dense2.metric()).abs() < 1e-8 * dense2.metric());
    compare(
        &steps(&mut tt2, &mut xt, n),
        &steps(&mut dense2, &mut xd, n),
    );
    let domain = Domain::unit(2);
    let look = Absence::new(xt.clone(), vec![0.08, 0.08], 0.9, &domain).unwrap();
    let what = absence_tt(
        tt2.what(),
        &look,
        &domain,
        &sb.basis,
        Truncation::tolerance(1e-13),
    );
    let mut tt3 =
        TtController::new(sb.motion.clone(), &sb.basis, what.unwrap(), &tight(update)).unwrap();
    let dw = absence_dense(dense2.what(), &look, &domain, &sb.basis).unwrap();
    let mut dense3 = DenseController::new(sb.motion.clone(), &sb.basis, dw, 1 << 30).unwrap();
    if update == WUpdate::Batched {
        assert!(!tt2.state().held.is_empty(), "samples held at the look");
    }
    tt3.take_history(&mut tt2).unwrap();
    dense3.take_history(&mut dense2).unwrap();
    compare(
        &steps(&mut tt3, &mut xt, n),
        &steps(&mut dense3, &mut xd, n),
    );
    assert!(worst < 1e-6, "paths differ by {worst}");
}

#[test]
fn a_look_that_saw_nothing_sends_the_agent_elsewhere() {
    // One component at the centre; the point starts on it. After a sure look (p = 1) of the
    // component's own width there, the agent spends under two thirds of the steps within 0.1
    // of the centre that a controller that did not look spends there (0.53 measured).
    let g = crate::density::Gmm::isotropic(vec![1.0], vec![vec![0.5, 0.5]], 0.01).unwrap();
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(2, 10, &pdf, 1e-8);
    let opts = TtControllerOptions::default();
    let domain = Domain::unit(2);
    let look = Absence::new(vec![0.5, 0.5], vec![0.1, 0.1], 1.0, &domain).unwrap();
    let after = absence_tt(
        &s.tt_what,
        &look,
        &domain,
        &s.basis,
        Truncation::tolerance(1e-8),
    );
    let mut looked = TtController::new(s.motion.clone(), &s.basis, after.unwrap(), &opts).unwrap();
    let mut plain = s.tt(&opts);
    let (mut x, mut y) = (vec![0.5, 0.5], vec![0.5, 0.5]);
    let near = |path: &[(Vec<f64>, u64)]| {
        path.iter()
            .filter(|(p, _)| (p[0] - 0.5).hypot(p[1] - 0.5) < 0.1)
            .count()
    };
    let (l, p) = (
        near(&steps(&mut looked, &mut x, 2000)),
        near(&steps(&mut plain, &mut y, 2000)),
    );
    assert!(
        3 * l < 2 * p,
        "steps near the centre: {l} after the look, {p} without"
    );
}

#[test]
fn a_reference_of_another_basis_or_motion_is_refused_and_nothing_moves() {
    let g = mixture(2);
    let pdf = |y: &[f64]| g.pdf(y);
    let (s6, s8) = (setup(2, 6, &pdf, 1e-6), setup(2, 8, &pdf, 1e-6));
    let opts = TtControllerOptions::default();
    let mut old = s6.tt(&opts);
    old.step(&[0.5, 0.5]).unwrap();
    let mut other = s8.tt(&opts);
    assert!(other.take_history(&mut old).is_err());
    assert_eq!((old.steps(), other.steps()), (1, 0));
    let mut faster = TtController::new(
        Motion::new(Domain::unit(2), 0.3, 0.01).unwrap(),
        &s6.basis,
        s6.tt_what.clone(),
        &opts,
    )
    .unwrap();
    assert!(faster.take_history(&mut old).is_err());
    let (mut d6, mut d8) = (s6.dense(), s8.dense());
    d6.step(&[0.5, 0.5]).unwrap();
    assert!(d8.take_history(&mut d6).is_err());
    assert_eq!(d6.time(), 0.01);
}

/// A state restored and handed a new reference before its next step (a daemon's recovery
/// replaying a reference change right after its snapshot) has, at that change, the metric
/// the controller it came from has, bit for bit, and steps on alike, for every update: the
/// norm of Y a restore computes is the one the last step left.
#[test]
fn a_restored_state_given_a_new_reference_has_the_metric_bits_of_its_original() {
    let (a, b) = (mixture(3), mixture(3).affine(&[0.1; 3], &[0.8; 3]).unwrap());
    let (pa, pb) = (|y: &[f64]| a.pdf(y), |y: &[f64]| b.pdf(y));
    let (sa, sb) = (setup(3, 6, &pa, 1e-6), setup(3, 6, &pb, 1e-6));
    for update in EVERY_UPDATE {
        let opts = TtControllerOptions {
            update,
            ..TtControllerOptions::default()
        };
        // Steps of every kind last: rounding ones, splitting ones, folds and held samples.
        for n in [1, 9, 60, 101, 150, 203, 240, 331] {
            let mut x = vec![0.5; 3];
            let mut old = sa.tt(&opts);
            steps(&mut old, &mut x, n);
            let mut restored = sa.tt(&opts);
            restored.restore(old.state()).unwrap();
            let (mut na, mut nb) = (sb.tt(&opts), sb.tt(&opts));
            na.take_history(&mut old).unwrap();
            nb.take_history(&mut restored).unwrap();
            assert_eq!(
                na.metric().to_bits(),
                nb.metric().to_bits(),
                "{update:?}, a change after {n} steps: {} vs {}",
                na.metric(),
                nb.metric()
            );
            let mut y = x.clone();
            assert_eq!(steps(&mut na, &mut x, 30), steps(&mut nb, &mut y, 30));
        }
    }
}
