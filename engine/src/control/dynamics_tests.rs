//! Second-order dynamics: TT against dense, the law against its closed form at rest, the
//! bounds, the damping, and the metric's decay.

use super::tests::{Setup, mixture, setup};
use super::*;
use crate::density::Density;

const A_MAX: f64 = 2.0;

fn second(s: &Setup, a_max: f64, damping: f64) -> Motion {
    s.motion
        .clone()
        .with_dynamics(Dynamics::second_order(a_max, damping).unwrap())
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// A robot that does what it is told: its next position and velocity are the command's.
fn follow(c: &mut dyn Controller, x0: &[f64], steps: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
    let (mut x, mut v) = (x0.to_vec(), vec![0.0; x0.len()]);
    let (mut path, mut metric) = (Vec::new(), Vec::new());
    for _ in 0..steps {
        let s = c.step_moving(&x, Some(&v)).unwrap();
        metric.push(s.metric);
        x = s.next.to_vec();
        v = s.velocity.to_vec();
        path.push(x.clone());
    }
    (path, metric)
}

#[test]
fn second_order_tt_and_dense_trajectories_agree_step_by_step() {
    for (d, update) in [
        (2, WUpdate::Batched),
        (3, WUpdate::Batched),
        (2, WUpdate::Fast),
        (3, WUpdate::Fast),
    ] {
        let g = mixture(d);
        let pdf = |y: &[f64]| g.pdf(y);
        let mut s = setup(d, 8, &pdf, 1e-12);
        s.motion = second(&s, A_MAX, default_damping(0.2, A_MAX));
        let opts = TtControllerOptions {
            w_max_rank: Some(64),
            w_tolerance: 1e-14,
            lambda_tolerance: 1e-13,
            product_tolerance: 1e-14,
            update,
            ..TtControllerOptions::default()
        };
        let (pd, _) = follow(&mut s.dense(), &[0.5; 3][..d], 2000);
        let (pt, _) = follow(&mut s.tt(&opts), &[0.5; 3][..d], 2000);
        let worst = pd
            .iter()
            .zip(&pt)
            .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
            .fold(0.0, f64::max);
        // As for first order (the same tolerance and why): the law is shared arithmetic on
        // b, which the two algorithms compute to roundoff.
        assert!(worst < 1e-6, "d {d}, {update:?}: paths differ by {worst}");
    }
}

#[test]
fn from_rest_the_acceleration_is_the_full_bound_down_the_first_order_direction() {
    let g = mixture(2);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(2, 8, &pdf, 1e-10);
    let opts = TtControllerOptions::default();
    let mut first = s.tt(&opts);
    let mut s2 = setup(2, 8, &pdf, 1e-10);
    s2.motion = second(&s, A_MAX, default_damping(0.2, A_MAX));
    let mut second = s2.tt(&opts);
    let x = [0.42, 0.61];
    let u = first.step(&x).unwrap().velocity.to_vec();
    let st = second.step(&x).unwrap();
    assert!(st.acceleration.is_some() && first.step(&x).unwrap().acceleration.is_none());
    let a = st.acceleration.unwrap().to_vec();
    // At rest c v = 0, so a = -a_max B/|B| with B = t b: the first-order direction, scaled.
    let (nu, na) = (norm(&u), norm(&a));
    assert!((na - A_MAX).abs() < 1e-12 * A_MAX, "|a| = {na}");
    for i in 0..2 {
        assert!((a[i] / na - u[i] / nu).abs() < 1e-12, "{a:?} vs {u:?}");
        // a_max dt = 0.02 < u_max = 0.2: the velocity is not capped.
        assert_eq!(st.velocity[i].to_bits(), (a[i] * 0.01).to_bits());
        assert!((st.next[i] - (x[i] + st.velocity[i] * 0.01)).abs() < 1e-15);
    }
}

#[test]
fn the_speed_stays_under_u_max_and_the_acceleration_at_a_max() {
    let g = mixture(3);
    let pdf = |y: &[f64]| g.pdf(y);
    let mut s = setup(3, 6, &pdf, 1e-6);
    // a_max dt = 1 is five times u_max: without the cap the speed would pass it at once.
    s.motion = second(&s, 100.0, default_damping(0.2, 100.0));
    let mut c = s.tt(&TtControllerOptions::default());
    let (mut x, mut v) = (vec![0.5; 3], vec![0.0; 3]);
    let mut at_cap = 0;
    for _ in 0..500 {
        let st = c.step_moving(&x, Some(&v)).unwrap();
        let (speed, acc) = (norm(st.velocity), norm(st.acceleration.unwrap()));
        // The bounds hold exactly, as a client summing the squares in order checks them.
        assert!(speed <= 0.2, "speed {speed}");
        assert!(acc <= 100.0 && acc > 100.0 * (1.0 - 1e-12), "|a| = {acc}");
        at_cap += usize::from(speed > 0.2 * (1.0 - 1e-12));
        assert!(st.next.iter().all(|&y| (0.0..=1.0).contains(&y)));
        x = st.next.to_vec();
        v = st.velocity.to_vec();
    }
    assert!(at_cap > 450, "{at_cap} of 500 steps at the speed cap");
}

#[test]
fn a_heavily_damped_agent_brakes_against_its_velocity() {
    let g = mixture(2);
    let pdf = |y: &[f64]| g.pdf(y);
    let mut s = setup(2, 8, &pdf, 1e-10);
    s.motion = second(&s, A_MAX, 1e9);
    let mut c = s.tt(&TtControllerOptions::default());
    let v = [0.12, -0.05];
    let st = c.step_moving(&[0.3, 0.7], Some(&v)).unwrap();
    let a = st.acceleration.unwrap();
    let cos = -(a[0] * v[0] + a[1] * v[1]) / (norm(a) * norm(&v));
    assert!(cos > 1.0 - 1e-9, "a = {a:?} against v = {v:?}: cos {cos}");
    // And braking from 0.13 m/s by a_max dt = 0.02 leaves 0.11 in the same direction.
    let speed = norm(st.velocity);
    assert!((speed - (norm(&v) - A_MAX * 0.01)).abs() < 1e-9, "{speed}");
}

#[test]
fn a_second_order_agent_lowers_the_metric() {
    let g = mixture(2);
    let pdf = |y: &[f64]| g.pdf(y);
    let mut s = setup(2, 8, &pdf, 1e-10);
    s.motion = second(&s, A_MAX, default_damping(0.2, A_MAX));
    let (_, m) = follow(
        &mut s.tt(&TtControllerOptions::default()),
        &[0.5, 0.5],
        6000,
    );
    // 60 s at 0.2 units/s: the metric falls by more than an order of magnitude from where it
    // stood after the first second (as the first-order agent's does, see tests.rs).
    assert!(
        m[5999] < m[99] / 10.0,
        "metric {} after 1 s, {} after 60 s",
        m[99],
        m[5999]
    );
}

#[test]
fn a_bad_velocity_is_an_error_and_changes_nothing() {
    let g = mixture(2);
    let pdf = |y: &[f64]| g.pdf(y);
    let mut s = setup(2, 8, &pdf, 1e-10);
    s.motion = second(&s, A_MAX, default_damping(0.2, A_MAX));
    let mut c = s.tt(&TtControllerOptions::default());
    assert_eq!(
        c.step_moving(&[0.5, 0.5], Some(&[0.1])).unwrap_err(),
        ControlError::VelocityDimension {
            expected: 2,
            got: 1
        }
    );
    assert!(matches!(
        c.step_moving(&[0.5, 0.5], Some(&[0.1, f64::NAN])),
        Err(ControlError::NonFiniteVelocity { index: 1, .. })
    ));
    assert_eq!(c.steps(), 0);
    // A first-order controller ignores a velocity.
    let mut f = setup(2, 8, &pdf, 1e-10).tt(&TtControllerOptions::default());
    let a = f
        .step_moving(&[0.5, 0.5], Some(&[0.1, 0.1]))
        .unwrap()
        .next
        .to_vec();
    let mut f2 = setup(2, 8, &pdf, 1e-10).tt(&TtControllerOptions::default());
    assert_eq!(a, f2.step(&[0.5, 0.5]).unwrap().next);
    assert!(Dynamics::second_order(0.0, 1.0).is_err());
    assert!(Dynamics::second_order(1.0, -1.0).is_err());
}

#[test]
fn in_unit_box_units_a_stretched_box_runs_the_unit_box_path() {
    // As for first order (tests.rs): with speeds in box sides, the path on a stretched box is
    // the unit box's path (where domain units are sides) mapped by the affine map; the
    // velocity and acceleration are the unit box's times the sides.
    let g = mixture(2);
    let pdf = |y: &[f64]| g.pdf(y);
    let mut s = setup(2, 8, &pdf, 1e-10);
    let dy = Dynamics::second_order(A_MAX, default_damping(0.2, A_MAX)).unwrap();
    s.motion = s.motion.clone().with_dynamics(dy);
    let (lo, len) = ([1.0, -0.05], [2.0, 0.1]);
    let stretched = Domain::new(vec![lo[0], lo[1]], vec![lo[0] + len[0], lo[1] + len[1]]).unwrap();
    let motion = Motion::new(stretched, 0.2, 0.01)
        .unwrap()
        .with_units(SpeedUnits::UnitBox)
        .with_dynamics(dy);
    let opts = TtControllerOptions::default();
    let mut unit = s.tt(&opts);
    let mut wide = TtController::new(motion, &s.basis, s.tt_what.clone(), &opts).unwrap();
    let (mut x, mut v) = (vec![0.2, 0.6], vec![0.0; 2]);
    let (mut xw, mut vw) = (vec![lo[0] + 0.4, lo[1] + 0.06], vec![0.0; 2]);
    for step in 0..500 {
        let a = unit.step_moving(&x, Some(&v)).unwrap();
        let (na, va, aa) = (
            a.next.to_vec(),
            a.velocity.to_vec(),
            a.acceleration.unwrap().to_vec(),
        );
        let b = wide.step_moving(&xw, Some(&vw)).unwrap();
        for i in 0..2 {
            // Rounding only: the same arithmetic up to the affine map's.
            let tol = 1e-9 * len[i];
            assert!(
                (b.next[i] - (lo[i] + len[i] * na[i])).abs() < tol,
                "step {step}"
            );
            assert!(
                (b.velocity[i] - len[i] * va[i]).abs() < 1e-7 * len[i],
                "step {step}"
            );
            let ab = b.acceleration.unwrap()[i];
            assert!(
                (ab - len[i] * aa[i]).abs() < 1e-6 * len[i] * A_MAX,
                "step {step}"
            );
        }
        (x, v) = (na, va);
        xw = b.next.to_vec();
        vw = b.velocity.to_vec();
    }
}

#[test]
fn a_face_stops_an_agent_with_inertia() {
    // Heading into the face x0 = 0 at full speed from next to it: the step ends on the face's
    // margin, and the velocity is what the step moved (no motion into the face carried on).
    let g = mixture(2);
    let pdf = |y: &[f64]| g.pdf(y);
    let mut s = setup(2, 8, &pdf, 1e-10);
    s.motion = second(&s, A_MAX, default_damping(0.2, A_MAX));
    let mut c = s.tt(&TtControllerOptions::default());
    let x = [FACE_MARGIN + 1e-4, 0.5];
    let st = c.step_moving(&x, Some(&[-0.2, 0.0])).unwrap();
    assert_eq!(st.next[0], FACE_MARGIN);
    assert!(
        (st.velocity[0] - (FACE_MARGIN - x[0]) / 0.01).abs() < 1e-12,
        "{:?}",
        st.velocity
    );
    // The settings' bounds.
    assert!(Dynamics::second_order(2e9, 1.0).is_err());
    assert!(Dynamics::second_order(1.0, 2e9).is_err());
}
