//! Controller tests: TT against dense, metric decay, time fractions.

use super::*;
use crate::density::{Density, Gmm};
use crate::spectral::{CosineBasis, Domain, dense_quadrature, method2_quadrature};
use crate::tt::CrossOptions;

/// A 2- or 3-component mixture on [0, 1]^d.
fn mixture(d: usize) -> Gmm {
    let means = vec![
        (0..d).map(|i| 0.3 + 0.05 * i as f64).collect::<Vec<_>>(),
        (0..d).map(|i| 0.7 - 0.1 * i as f64).collect(),
        (0..d).map(|i| if i % 2 == 0 { 0.25 } else { 0.75 }).collect(),
    ];
    Gmm::isotropic(vec![0.4, 0.35, 0.25], means, 0.01).unwrap()
}

struct Setup {
    basis: CosineBasis,
    dense_what: Vec<f64>,
    tt_what: crate::tt::TensorTrain,
    motion: Motion,
}

fn setup(d: usize, k: usize, density: &(dyn Fn(&[f64]) -> f64 + Sync), tol: f64) -> Setup {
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

fn run(c: &mut dyn Controller, x0: &[f64], steps: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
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
    for d in [2, 3] {
        let g = mixture(d);
        let pdf = |y: &[f64]| g.pdf(y);
        let s = setup(d, 8, &pdf, 1e-12);
        let mut dense = DenseController::new(s.motion.clone(), &s.basis, s.dense_what.clone(), 1 << 30).unwrap();
        let opts = TtControllerOptions {
            w_max_rank: Some(64),
            w_tolerance: 1e-14,
            lambda_tolerance: 1e-13,
            product_tolerance: 1e-14,
        };
        let mut tt = TtController::new(s.motion.clone(), &s.basis, s.tt_what.clone(), &opts).unwrap();
        let x0 = vec![0.5; d];
        let steps = 2000;
        let (pd, md) = run(&mut dense, &x0, steps);
        let (pt, mt) = run(&mut tt, &x0, steps);
        let mut worst = 0.0f64;
        for (a, b) in pd.iter().zip(&pt) {
            for (x, y) in a.iter().zip(b) {
                worst = worst.max((x - y).abs());
            }
        }
        // Both algorithms compute the same quantities; with tolerances at 1e-13..1e-14 the
        // per-step difference is roundoff, which the chaotic loop amplifies. 1e-6 over 2000
        // steps (20 s at speed 0.2 in a unit box) means the two paths are the same path.
        assert!(worst < 1e-6, "d {d}: paths differ by {worst}");
        for (a, b) in md.iter().zip(&mt) {
            assert!((a - b).abs() <= 1e-8 * (1.0 + a.abs()), "d {d}: metric {a} vs {b}");
        }
    }
}
