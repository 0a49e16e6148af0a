//! The control step allocates nothing after construction (a counting global allocator).
//! A global allocator needs `unsafe`; this test file is the one place the workspace allows it.
#![allow(unsafe_code, clippy::unwrap_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use ergodic_engine::control::{
    Controller, DenseController, Dynamics, Motion, TtController, TtControllerOptions, WUpdate,
};
use ergodic_engine::density::{Density, Gmm};
use ergodic_engine::spectral::{CosineBasis, Domain, dense_quadrature, method2_quadrature};
use ergodic_engine::tt::CrossOptions;

struct Counting;

thread_local! {
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards every call unchanged to the system allocator; it only counts them.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        COUNT.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        COUNT.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

fn allocations() -> u64 {
    COUNT.with(|c| c.get())
}

fn steps_allocate(c: &mut dyn Controller, x0: &[f64], n: usize) -> u64 {
    let mut x = x0.to_vec();
    let mut v = vec![0.0; x0.len()];
    // warm-up: ranks grow to the cap in the first steps
    for _ in 0..50 {
        let s = c.step_moving(&x, Some(&v)).unwrap();
        x.copy_from_slice(s.next);
        v.copy_from_slice(s.velocity);
    }
    let before = allocations();
    for _ in 0..n {
        let s = c.step_moving(&x, Some(&v)).unwrap();
        x.copy_from_slice(s.next);
        v.copy_from_slice(s.velocity);
    }
    allocations() - before
}

#[test]
fn tt_and_dense_steps_do_not_allocate() {
    let d = 4;
    let g = Gmm::isotropic(vec![0.5, 0.5], vec![vec![0.3; d], vec![0.7; d]], 0.01).unwrap();
    let pdf = |y: &[f64]| g.pdf(y);
    let basis = CosineBasis::new(vec![8; d]).unwrap();
    let (what, _) = method2_quadrature(&pdf, &basis, 16, &CrossOptions::default()).unwrap();
    let motion = Motion::new(Domain::unit(d), 0.2, 0.01).unwrap();
    for (update, metric_every) in [
        (WUpdate::Fast, 1),
        (WUpdate::Fast, 7),
        (WUpdate::Reference, 1),
        (WUpdate::Splitting, 1),
        (WUpdate::Batched, 1),
    ] {
        let opts = TtControllerOptions {
            update,
            metric_every,
            ..TtControllerOptions::default()
        };
        let mut tt = TtController::new(motion.clone(), &basis, what.clone(), &opts).unwrap();
        assert_eq!(
            steps_allocate(&mut tt, &[0.5; 4], 500),
            0,
            "TT step allocated ({update:?}, metric every {metric_every})"
        );
        if matches!(update, WUpdate::Splitting | WUpdate::Batched) {
            // every bond at the cap (6): the splitting sweep took the counted steps (the
            // batched update's folds and the steps that hold a sample)
            assert_eq!(tt.w_ranks(), vec![6; 3]);
        }
    }
    // Below the cap (40: the middle bond grows for hundreds of steps), with ranks that grow
    // during the counted steps: the fast update, and the splitting one's steps with the
    // fast ones between; the batched one's held samples and folds among them.
    for update in [WUpdate::Fast, WUpdate::Splitting, WUpdate::Batched] {
        let opts = TtControllerOptions {
            update,
            w_max_rank: Some(40),
            ..TtControllerOptions::default()
        };
        let mut tt = TtController::new(motion.clone(), &basis, what.clone(), &opts).unwrap();
        assert_eq!(
            steps_allocate(&mut tt, &[0.5; 4], 500),
            0,
            "{update:?} below the cap"
        );
        // After the 50 warm-up steps the middle bond is at 6-7; it grew in the counted ones.
        assert!((10..40).contains(&tt.w_ranks()[1]), "{:?}", tt.w_ranks());
    }
    let second = motion
        .clone()
        .with_dynamics(Dynamics::second_order(2.0, 1.0).unwrap());
    for update in [WUpdate::Batched, WUpdate::Fast] {
        let opts = TtControllerOptions {
            update,
            ..TtControllerOptions::default()
        };
        let mut tt = TtController::new(second.clone(), &basis, what.clone(), &opts).unwrap();
        assert_eq!(
            steps_allocate(&mut tt, &[0.5; 4], 500),
            0,
            "second-order TT step allocated ({update:?})"
        );
    }
    let dw = dense_quadrature(&pdf, &basis, 16, 1 << 30).unwrap();
    let mut dense = DenseController::new(motion, &basis, dw, 1 << 30).unwrap();
    assert_eq!(
        steps_allocate(&mut dense, &[0.5; 4], 50),
        0,
        "dense step allocated"
    );
}
