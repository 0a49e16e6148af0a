//! Controller tests: TT against dense, metric decay, time fractions.

use super::*;
use crate::density::{Density, Gmm};
use crate::spectral::{CosineBasis, Domain, dense_quadrature, method2_quadrature};
use crate::tt::CrossOptions;

/// A 2- or 3-component mixture on [0, 1]^d.
pub(super) fn mixture(d: usize) -> Gmm {
    let means = vec![
        (0..d).map(|i| 0.3 + 0.05 * i as f64).collect::<Vec<_>>(),
        (0..d).map(|i| 0.7 - 0.1 * i as f64).collect(),
        (0..d)
            .map(|i| if i % 2 == 0 { 0.25 } else { 0.75 })
            .collect(),
    ];
    Gmm::isotropic(vec![0.4, 0.35, 0.25], means, 0.01).unwrap()
}

pub(super) struct Setup {
    pub(super) basis: CosineBasis,
    pub(super) dense_what: Vec<f64>,
    pub(super) tt_what: crate::tt::TensorTrain,
    pub(super) motion: Motion,
}

/// Every W(t) update, for the tests that hold for all of them.
pub(super) const EVERY_UPDATE: [WUpdate; 4] = [
    WUpdate::Reference,
    WUpdate::Fast,
    WUpdate::Splitting,
    WUpdate::Batched,
];

pub(super) fn setup(
    d: usize,
    k: usize,
    density: &(dyn Fn(&[f64]) -> f64 + Sync),
    tol: f64,
) -> Setup {
    let basis = CosineBasis::new(vec![k; d]).unwrap();
    let nodes = 24;
    let dense_what = dense_quadrature(density, &basis, nodes, 1 << 30).unwrap();
    let opts = CrossOptions {
        tolerance: tol,
        ..Default::default()
    };
    let (tt_what, _) = method2_quadrature(density, &basis, nodes, &opts).unwrap();
    let motion = Motion::new(Domain::unit(d), 0.2, 0.01).unwrap();
    Setup {
        basis,
        dense_what,
        tt_what,
        motion,
    }
}

impl Setup {
    pub(super) fn dense(&self) -> DenseController {
        DenseController::new(
            self.motion.clone(),
            &self.basis,
            self.dense_what.clone(),
            1 << 30,
        )
        .unwrap()
    }

    pub(super) fn tt(&self, opts: &TtControllerOptions) -> TtController {
        TtController::new(self.motion.clone(), &self.basis, self.tt_what.clone(), opts).unwrap()
    }
}

pub(super) fn run(c: &mut dyn Controller, x0: &[f64], steps: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
    let mut x = x0.to_vec();
    let mut path = Vec::with_capacity(steps);
    let mut metric = Vec::with_capacity(steps);
    for _ in 0..steps {
        let s = c.step(&x).unwrap();
        metric.push(s.metric);
        x = s.next.to_vec();
        path.push(x.clone());
    }
    (path, metric)
}

#[test]
fn tight_tt_and_dense_trajectories_agree_step_by_step() {
    for (d, update) in [
        (2, WUpdate::Fast),
        (3, WUpdate::Fast),
        (2, WUpdate::Reference),
        (3, WUpdate::Reference),
        (2, WUpdate::Splitting),
        (3, WUpdate::Splitting),
        (2, WUpdate::Batched),
        (3, WUpdate::Batched),
    ] {
        let g = mixture(d);
        let pdf = |y: &[f64]| g.pdf(y);
        let s = setup(d, 8, &pdf, 1e-12);
        let mut dense = s.dense();
        let opts = TtControllerOptions {
            w_max_rank: Some(64),
            w_tolerance: 1e-14,
            lambda_tolerance: 1e-13,
            product_tolerance: 1e-14,
            update,
            ..TtControllerOptions::default()
        };
        let mut tt = s.tt(&opts);
        let x0 = vec![0.5; d];
        // Not a multiple of BATCH_STEPS: the batched controller ends holding samples.
        let steps = 2003;
        let (pd, md) = run(&mut dense, &x0, steps);
        let (pt, mt) = run(&mut tt, &x0, steps);
        if matches!(update, WUpdate::Splitting | WUpdate::Batched) {
            // The bonds reached their full rank (8), so the splitting update took the steps
            // from then on (it keeps the ranks; below full rank the fast one steps), and the
            // batched one held samples and folded them.
            assert_eq!(
                tt.w_ranks(),
                vec![8; d - 1],
                "d {d}: splitting never engaged"
            );
        }
        let mut worst = 0.0f64;
        for (a, b) in pd.iter().zip(&pt) {
            for (x, y) in a.iter().zip(b) {
                worst = worst.max((x - y).abs());
            }
        }
        // Both algorithms compute the same quantities; with tolerances at 1e-13..1e-14 the
        // per-step difference is roundoff, which the chaotic loop amplifies. 1e-6 over 2000
        // steps (20 s at speed 0.2 in a unit box) means the two paths are the same path.
        assert!(worst < 1e-6, "d {d}, {update:?}: paths differ by {worst}");
        // W(t) recovered from the TT controller's scaled state equals the dense W(t).
        let wt = tt.w(1e-12).unwrap().to_full();
        let err = wt
            .iter()
            .zip(dense.w())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-8, "d {d}, {update:?}: W(t) differs by {err}");
        // Y(t) as displayed, the held samples included, is Lambda^(1/2) (.) the dense W(t).
        if update == WUpdate::Batched {
            assert_eq!(tt.state().held.len(), 3, "d {d}: three samples held");
        }
        let half = tt.lambda_half().0.to_full();
        let yt = tt.y().unwrap().to_full();
        let err = yt
            .iter()
            .zip(half.iter().zip(dense.w()))
            .map(|(a, (h, w))| (a - h * w).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-8, "d {d}, {update:?}: Y(t) differs by {err}");
        for (k, b) in mt.iter().enumerate() {
            // The batched update reports W(t)'s metric as of its last fold, at most
            // BATCH_STEPS - 1 steps back; the others each step's own.
            let back = if update == WUpdate::Batched {
                BATCH_STEPS - 1
            } else {
                0
            };
            let close = |a: &f64| (a - b).abs() <= 1e-8 * (1.0 + a.abs());
            assert!(
                md[k.saturating_sub(back)..=k].iter().any(close),
                "d {d}, {update:?}, step {k}: metric {b} vs {}",
                md[k]
            );
        }
    }
}

/// Runs `steps` steps and returns the metric curve.
fn metric_curve(c: &mut dyn Controller, x0: &[f64], steps: usize) -> Vec<f64> {
    run(c, x0, steps).1
}

/// The true metric of a path (exact Lambda, no truncation): the path's states fed through a
/// fresh dense controller, whose metric is computed on full tensors. The TT controller's own
/// metric is that of its rounded W(t), which can read lower than the path deserves.
pub(super) fn true_metric(s: &Setup, x0: &[f64], path: &[Vec<f64>]) -> Vec<f64> {
    let mut dense = s.dense();
    std::iter::once(x0)
        .chain(path.iter().map(|p| p.as_slice()))
        .take(path.len())
        .map(|x| dense.step(x).unwrap().metric)
        .collect()
}

/// Mean of a slice of the curve.
pub(super) fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn default_tt_metric_curve_follows_the_dense_one() {
    for (d, update) in [
        (2, WUpdate::Fast),
        (3, WUpdate::Fast),
        (2, WUpdate::Splitting),
        (3, WUpdate::Splitting),
        (2, WUpdate::Batched),
        (3, WUpdate::Batched),
    ] {
        let g = mixture(d);
        let pdf = |y: &[f64]| g.pdf(y);
        let s = setup(d, 10, &pdf, 1e-3);
        let mut dense = s.dense();
        let mut tt = s.tt(&TtControllerOptions {
            update,
            ..TtControllerOptions::default()
        });
        let x0 = vec![0.5; d];
        let steps = 4000;
        let md = metric_curve(&mut dense, &x0, steps);
        let (path, _) = run(&mut tt, &x0, steps);
        let mt = true_metric(&s, &x0, &path);
        // With default tolerances the paths part after a few hundred steps (the loop is
        // chaotic), so compare the curves window by window: each 10 s window's mean true metric
        // of the TT path within a factor 2 of the dense one's (shorter windows fluctuate by up
        // to 2x in 2D, for either controller). A starved TT controller (the paper's cap d x
        // rank(W-hat) on a rank-1 reference such as the uniform one) sits 2-13x above, as a
        // Python reimplementation measured before this crate existed, so this bound separates
        // the two cases.
        for w in (0..steps).step_by(1000).skip(1) {
            let (a, b) = (mean(&md[w..w + 1000]), mean(&mt[w..w + 1000]));
            assert!(
                b / a < 2.0 && a / b < 2.0,
                "d {d}, {update:?}, window {w}: dense {a:.3e} tt {b:.3e}"
            );
        }
    }
}

#[test]
fn metric_decays_for_every_reference_kind() {
    let d = 3;
    let g = mixture(d);
    let gmm_pdf = |y: &[f64]| g.pdf(y);
    // Samples drawn from the mixture and fitted back by EM: the `samples` reference kind.
    let mut rng = crate::rng::Rng::new(3);
    let samples = g.sample(&mut rng, 400);
    let fit_opts = crate::density::FitOptions {
        components: 3,
        regularization: 1e-3,
        ..Default::default()
    };
    let (fitted, _) = Gmm::fit(&samples, &fit_opts).unwrap();
    let fit_pdf = |y: &[f64]| fitted.pdf(y);
    let uniform = |_: &[f64]| 1.0;
    type Pdf<'a> = &'a (dyn Fn(&[f64]) -> f64 + Sync);
    let kinds: [(&str, Pdf); 3] = [
        ("gmm", &gmm_pdf),
        ("samples", &fit_pdf),
        ("uniform", &uniform),
    ];
    for ((name, pdf), update) in kinds
        .into_iter()
        .flat_map(|k| [(k, WUpdate::Fast), (k, WUpdate::Splitting)])
    {
        let s = setup(d, 10, pdf, 1e-3);
        let mut tt = s.tt(&TtControllerOptions {
            update,
            ..TtControllerOptions::default()
        });
        let mut dense = s.dense();
        // The paper's 3D start, on the face z = 0.
        let x0 = [0.5, 0.5, 0.0];
        let steps = 20_000;
        let (path, _) = run(&mut tt, &x0, steps);
        let mt = true_metric(&s, &x0, &path);
        let md = metric_curve(&mut dense, &x0, steps);
        let early = mean(&mt[900..1100]);
        let late = mean(&mt[steps - 2000..]);
        // Ergodic control drives the metric down roughly like 1/t; over a 20x longer horizon
        // a factor 4 is a conservative bound for "decays". It must keep decaying, not stall
        // after the first seconds: the last tenth below the window at 15-25 % of the run (the
        // curve fluctuates by tens of percent from one window to the next, for dense too).
        assert!(
            late < early / 4.0,
            "{name}, {update:?}: early {early:.3e} late {late:.3e}"
        );
        let mid = mean(&mt[3000..5000]);
        assert!(
            late < mid,
            "{name}, {update:?}: stalled at {mid:.3e} -> {late:.3e}"
        );
        // Not starved: within 2x of the dense controller at the end.
        let dl = mean(&md[steps - 2000..]);
        assert!(
            late < 2.0 * dl,
            "{name}, {update:?}: tt {late:.3e} dense {dl:.3e}"
        );
    }
}

#[test]
fn time_fractions_approach_the_reference_masses() {
    // Two components, one in each half of the unit square along x: masses 0.7 and 0.3.
    let g = Gmm::isotropic(
        vec![0.7, 0.3],
        vec![vec![0.25, 0.5], vec![0.75, 0.5]],
        0.006,
    )
    .unwrap();
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(2, 12, &pdf, 1e-4);
    let mut tt = s.tt(&TtControllerOptions::default());
    let (path, _) = run(&mut tt, &[0.5, 0.5], 30_000);
    let left = path.iter().filter(|p| p[0] < 0.5).count() as f64 / path.len() as f64;
    // The reference's mass left of x = 0.5 (the tails across the line are < 1e-4).
    // 300 s of exploration at 0.2 units/s: time fractions within 0.03 of the mass.
    assert!((left - 0.7).abs() < 0.03, "time left of x = 0.5: {left}");
    let near = |c: &[f64]| {
        path.iter()
            .filter(|p| (p[0] - c[0]).hypot(p[1] - c[1]) < 0.1)
            .count() as f64
            / path.len() as f64
    };
    // Mass of a disc of radius 0.1 around each mean: 1 - exp(-0.1^2 / (2 * 0.006)) = 0.565.
    let disc = 1.0 - (-0.01f64 / 0.012).exp();
    assert!((near(&[0.25, 0.5]) - 0.7 * disc).abs() < 0.05);
    assert!((near(&[0.75, 0.5]) - 0.3 * disc).abs() < 0.05);
}

#[test]
fn dense_controller_refuses_more_than_seven_dimensions() {
    let basis = CosineBasis::new(vec![2; 8]).unwrap();
    let motion = Motion::new(Domain::unit(8), 0.1, 0.01).unwrap();
    let err = DenseController::new(motion, &basis, vec![0.0; 256], 1 << 30).unwrap_err();
    assert!(matches!(
        err,
        ControlError::TooManyDimensions { d: 8, max: 7 }
    ));
    assert!(err.to_string().contains("d <= 7"));
}

#[test]
fn bad_states_are_errors_and_change_nothing() {
    let g = mixture(2);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(2, 6, &pdf, 1e-3);
    let mut tt = s.tt(&TtControllerOptions::default());
    tt.step(&[0.3, 0.3]).unwrap();
    let t = tt.time();
    assert!(matches!(
        tt.step(&[0.3]),
        Err(ControlError::Dimension {
            expected: 2,
            got: 1
        })
    ));
    assert!(matches!(
        tt.step(&[f64::NAN, 0.3]),
        Err(ControlError::NonFinite { index: 0, .. })
    ));
    assert_eq!(tt.time(), t);
}

#[test]
fn restoring_a_state_reproduces_the_next_commands_exactly() {
    let g = mixture(3);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(3, 8, &pdf, 1e-3);
    // The splitting update chooses its sweep from the ranks alone, so a restored state
    // continues it bit for bit too (its bonds are at the cap, 5, by step 500).
    for update in [WUpdate::Fast, WUpdate::Splitting] {
        let opts = TtControllerOptions {
            update,
            ..TtControllerOptions::default()
        };
        let mut a = s.tt(&opts);
        let (path, _) = run(&mut a, &[0.2, 0.4, 0.6], 500);
        if update == WUpdate::Splitting {
            assert_eq!(a.w_ranks(), vec![5, 5]);
        }
        let state = a.state();
        let mut b = s.tt(&opts);
        b.restore(state).unwrap();
        let mut x = path[path.len() - 1].clone();
        for _ in 0..200 {
            let na = a.step(&x).unwrap().next.to_vec();
            let nb = b.step(&x).unwrap().next.to_vec();
            assert_eq!(na, nb, "{update:?}: bit-for-bit after restore");
            x = na;
        }
        // And reset forgets the trajectory.
        a.reset();
        assert_eq!(a.time(), 0.0);
        assert_eq!(a.w_ranks(), vec![1, 1]);
    }
}

/// Feeds the same states to two controllers and returns the largest difference of their
/// velocities (relative to u_max) and of their Y(t) (relative to its norm) over the steps.
fn same_states_gap(a: &mut TtController, b: &mut TtController, path: &[Vec<f64>]) -> (f64, f64) {
    let (mut dv, mut dy) = (0.0f64, 0.0f64);
    for x in path {
        let va = a.step(x).unwrap().velocity.to_vec();
        let vb = b.step(x).unwrap().velocity.to_vec();
        for (p, q) in va.iter().zip(&vb) {
            dv = dv.max((p - q).abs() / 0.2);
        }
        let (ya, yb) = (a.y().unwrap(), b.y().unwrap());
        dy = dy.max(ya.sub(&yb).unwrap().norm() / ya.norm());
    }
    (dv, dy)
}

#[test]
fn fast_update_rounds_to_the_reference_train() {
    // Default tolerances and the default cap, so every step truncates by the cap (the case
    // the fast kernels exist for); the same states go into both, so the loop's chaos does not
    // enter. Both keep the same leading singular directions and differ by roundoff in the
    // Gram matrix (relative 1e-16 of sigma_1^2, hence about 1e-8 of the smallest kept
    // sigma): 1e-6 relative in Y(t) and in the command leaves room for that, and is a
    // thousand times below what a wrong truncation (a dropped direction) would show.
    for d in [2, 4] {
        let g = mixture(d);
        let pdf = |y: &[f64]| g.pdf(y);
        let s = setup(d, 8, &pdf, 1e-3);
        let (path, _) = run(
            &mut s.tt(&TtControllerOptions::default()),
            &vec![0.5; d],
            600,
        );
        let fast = TtControllerOptions {
            update: WUpdate::Fast,
            ..TtControllerOptions::default()
        };
        let reference = TtControllerOptions {
            update: WUpdate::Reference,
            ..fast.clone()
        };
        let (mut a, mut b) = (s.tt(&fast), s.tt(&reference));
        let (dv, dy) = same_states_gap(&mut a, &mut b, &path);
        assert_eq!(a.w_ranks(), b.w_ranks());
        assert!(dy < 1e-6, "d {d}: Y(t) differs by {dy:e}");
        assert!(dv < 1e-6, "d {d}: commands differ by {dv:e}");
    }
}

/// For every update the metric's schedule changes no command; for those that hold no
/// samples (reference, fast, splitting) it is recomputed after steps 1, 6, 11, ... and
/// carried between (the batched update's schedule, tied to its folds, has its own test in
/// `batched_tests.rs`).
#[test]
fn metric_every_n_steps_changes_nothing_else() {
    let g = mixture(3);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(3, 8, &pdf, 1e-3);
    for update in EVERY_UPDATE {
        let every = TtControllerOptions {
            update,
            ..TtControllerOptions::default()
        };
        let sparse = TtControllerOptions {
            metric_every: 5,
            ..every.clone()
        };
        let (mut a, mut b) = (s.tt(&every), s.tt(&sparse));
        let mut x = vec![0.3, 0.5, 0.7];
        let mut last = f64::NAN;
        for step in 1..=60u64 {
            let sa = a.step(&x).unwrap();
            let (na, ma) = (sa.next.to_vec(), sa.metric);
            let sb = b.step(&x).unwrap();
            // The control law never reads the metric: the same command, bit for bit.
            assert_eq!(na, sb.next, "{update:?}, step {step}");
            if update != WUpdate::Batched {
                let bits = sb.metric.to_bits();
                if (step - 1).is_multiple_of(5) {
                    assert_eq!(bits, ma.to_bits(), "{update:?}, step {step}: recomputed");
                    last = ma;
                } else {
                    assert_eq!(bits, last.to_bits(), "{update:?}, step {step}: carried");
                }
            }
            x = na;
        }
    }
    let every = TtControllerOptions::default();
    assert!(
        TtController::new(
            s.motion.clone(),
            &s.basis,
            s.tt_what.clone(),
            &TtControllerOptions {
                metric_every: 0,
                ..every
            }
        )
        .is_err()
    );
}

#[test]
fn a_restore_between_two_metrics_carries_the_last_one() {
    let g = mixture(3);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(3, 8, &pdf, 1e-3);
    let opts = TtControllerOptions {
        metric_every: 10,
        ..TtControllerOptions::default()
    };
    let mut a = s.tt(&opts);
    let (path, _) = run(&mut a, &[0.2, 0.4, 0.6], 37);
    let mut b = s.tt(&opts);
    b.restore(a.state()).unwrap();
    assert_eq!(b.metric().to_bits(), a.metric().to_bits());
    let mut x = path[path.len() - 1].clone();
    for _ in 0..30 {
        let sa = a.step(&x).unwrap();
        let (na, ma) = (sa.next.to_vec(), sa.metric);
        let sb = b.step(&x).unwrap();
        assert_eq!(
            (na.as_slice(), ma.to_bits()),
            (sb.next, sb.metric.to_bits())
        );
        x = na;
    }
    // A state from before metric_every (no metric in it) recomputes the metric from Y(t).
    let mut legacy = a.state();
    legacy.metric = None;
    let mut c = s.tt(&TtControllerOptions::default());
    c.restore(legacy).unwrap();
    assert!(c.metric().is_finite());
}

#[test]
fn unit_box_speed_is_the_unit_domain_path_stretched() {
    // The unit-box steepest descent must not depend on the box's sides: on a stretched box
    // its path is the unit box's path (domain units there are box sides) mapped by the
    // affine map, for the dense and the TT controller alike. Domain units on the stretched
    // box are a different path: its short side gets most of the speed.
    let g = mixture(2);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(2, 8, &pdf, 1e-10);
    let (lo, len) = ([1.0, -0.05], [2.0, 0.1]);
    let stretched = Domain::new(vec![lo[0], lo[1]], vec![lo[0] + len[0], lo[1] + len[1]]).unwrap();
    let on = |units| {
        Motion::new(stretched.clone(), s.motion.u_max, s.motion.dt)
            .unwrap()
            .with_units(units)
    };
    let x0 = [0.2, 0.6];
    let x0_stretched: Vec<f64> = (0..2).map(|i| lo[i] + len[i] * x0[i]).collect();
    let unit = |p: &[Vec<f64>]| -> Vec<Vec<f64>> {
        p.iter()
            .map(|x| (0..2).map(|i| (x[i] - lo[i]) / len[i]).collect())
            .collect()
    };
    let max_gap = |a: &[Vec<f64>], b: &[Vec<f64>]| {
        a.iter()
            .zip(b)
            .flat_map(|(x, y)| x.iter().zip(y).map(|(u, v)| (u - v).abs()))
            .fold(0.0, f64::max)
    };
    let opts = TtControllerOptions::default();
    let (reference, _) = run(&mut s.dense(), &x0, 500);
    let (tt_reference, _) = run(&mut s.tt(&opts), &x0, 500);
    for (name, mut c, reference) in [
        (
            "dense",
            Box::new(
                DenseController::new(
                    on(SpeedUnits::UnitBox),
                    &s.basis,
                    s.dense_what.clone(),
                    1 << 30,
                )
                .unwrap(),
            ) as Box<dyn Controller>,
            &reference,
        ),
        (
            "tt",
            Box::new(
                TtController::new(on(SpeedUnits::UnitBox), &s.basis, s.tt_what.clone(), &opts)
                    .unwrap(),
            ),
            &tt_reference,
        ),
    ] {
        let (path, _) = run(c.as_mut(), &x0_stretched, 500);
        // Rounding only: the same arithmetic up to the affine map's.
        let gap = max_gap(&unit(&path), reference);
        assert!(gap < 1e-9, "{name}: {gap}");
    }
    let mut domain_units = DenseController::new(
        on(SpeedUnits::Domain),
        &s.basis,
        s.dense_what.clone(),
        1 << 30,
    )
    .unwrap();
    let (path, _) = run(&mut domain_units, &x0_stretched, 500);
    let gap = max_gap(&unit(&path), &reference);
    assert!(gap > 0.1, "domain units on a stretched box: {gap}");
}
