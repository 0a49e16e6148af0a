//! The batched update in the controller: when it folds, what a restore between two folds
//! continues, what the metric reports and which states it refuses. (Against the dense
//! controller and the metric's decay: the shared tests in `tests.rs`, run for each update.)

use super::tests::{mean, mixture, run, setup, true_metric};
use super::*;
use crate::density::Density;

fn opts(update: WUpdate) -> TtControllerOptions {
    TtControllerOptions {
        w_max_rank: Some(30),
        update,
        ..TtControllerOptions::default()
    }
}

/// 4D, K = 6, cap 30, default tolerances (below the full ranks for hundreds of steps, as in
/// the splitting tests): after the first 100 steps the samples are held (Y's ranks fixed,
/// the metric unchanged) and folded every tenth step, the ranks changing only at each
/// hundredth (the folds that take their last sample with the fast update); a state taken
/// with seven samples held restores into a new controller that continues bit for bit,
/// commands and metric; the path's true metric over the last quarter of 4000 steps is
/// within 2x of the dense controller's own, as the shared metric-curve test asks.
#[test]
fn batched_holds_nine_samples_and_folds_the_tenth() {
    let g = mixture(4);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(4, 6, &pdf, 1e-3);
    let x0 = [0.5; 4];
    let steps = 4000;
    let mut c = s.tt(&opts(WUpdate::Batched));
    let mut x = x0.to_vec();
    let mut path = Vec::with_capacity(steps);
    let mut metric = f64::NAN;
    let mut grew = 0;
    for k in 1..=steps as u64 {
        let before = c.w_ranks();
        let st = c.step(&x).unwrap();
        let m = st.metric;
        x = st.next.to_vec();
        path.push(x.clone());
        let held = c.state().held.len() as u64;
        if k > SPLIT_ROUNDS_FIRST {
            assert_eq!(held, k % BATCH_STEPS as u64, "step {k}");
            if held > 0 {
                assert_eq!(m.to_bits(), metric.to_bits(), "step {k}: metric moved");
            }
            if before != c.w_ranks() {
                assert!(
                    k.is_multiple_of(SPLIT_ROUND_EVERY * BATCH_STEPS as u64),
                    "step {k}: ranks changed"
                );
                grew += 1;
            }
        } else {
            assert_eq!(held, 0, "step {k}");
        }
        metric = m;
    }
    assert!(grew >= 3, "the ranks grew at {grew} folds");

    let mut a = s.tt(&opts(WUpdate::Batched));
    let (p, _) = run(&mut a, &x0, 1237);
    assert_eq!(a.state().held.len(), 7);
    let mut b = s.tt(&opts(WUpdate::Batched));
    b.restore(a.state()).unwrap();
    let mut x = p[p.len() - 1].clone();
    for _ in 0..40 {
        let (sa, sb) = (a.step(&x).unwrap(), b.step(&x).unwrap());
        assert_eq!(sa.next, sb.next, "bit for bit after restore");
        assert_eq!(sa.metric.to_bits(), sb.metric.to_bits());
        x = sa.next.to_vec();
    }

    let tail = steps - steps / 4..;
    let batched = mean(&true_metric(&s, &x0, &path)[tail.clone()]);
    let (_, dense) = run(&mut s.dense(), &x0, steps);
    let dense_own = mean(&dense[tail]);
    assert!(
        batched < 2.0 * dense_own,
        "{batched:.3e} against dense {dense_own:.3e}"
    );
}

/// The metric of a batched session is W(t)'s as of its last fold, recomputed at a fold
/// when one of the batch's steps was due: with `metric_every = 25` (due steps 101, 126,
/// 151, 176, ...) it changes, after step 100, at the folds of the batches that hold them,
/// 110, 130, 160 and 180, and at no other step up to 200.
#[test]
fn a_fold_recomputes_the_metric_when_its_batch_was_due() {
    let g = mixture(4);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(4, 6, &pdf, 1e-3);
    let mut c = s.tt(&TtControllerOptions {
        metric_every: 25,
        ..opts(WUpdate::Batched)
    });
    let mut x = vec![0.5; 4];
    let mut changed = Vec::new();
    let mut last = f64::NAN;
    for k in 1..=200u64 {
        let st = c.step(&x).unwrap();
        let m = st.metric;
        x = st.next.to_vec();
        if k > 100 && m.to_bits() != last.to_bits() {
            changed.push(k);
        }
        last = m;
    }
    assert_eq!(changed, vec![110, 130, 160, 180]);
}

/// A restore refuses held samples it cannot continue: as many as a batch, any for another
/// update, a wrong shape or a value that is not finite, and a Y a fold could not sweep; a
/// good state restores as it was.
#[test]
fn a_restore_refuses_held_samples_it_cannot_continue() {
    let g = mixture(4);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = setup(4, 6, &pdf, 1e-3);
    let mut c = s.tt(&opts(WUpdate::Batched));
    run(&mut c, &[0.5; 4], 105);
    let good = c.state();
    assert_eq!(good.held.len(), 5);
    let mut bad = Vec::new();
    let mut full = good.clone();
    while full.held.len() < BATCH_STEPS {
        full.held.push(full.held[0].clone());
    }
    bad.push(("a full batch", full));
    let mut shape = good.clone();
    shape.held[1].phi[2].pop();
    bad.push(("a short axis", shape));
    let mut nan = good.clone();
    nan.held[0].weight = f64::NAN;
    bad.push(("a NaN weight", nan));
    for (what, st) in bad {
        let mut t = s.tt(&opts(WUpdate::Batched));
        assert!(t.restore(st).is_err(), "{what}");
    }
    // Y with its first bond (7) above its unfolding's rank (1 x 6), within the cap: the
    // fold's sweep could not take it.
    let mut rng = crate::rng::Rng::new(2);
    let mut wide = good.clone();
    wide.y = crate::tt::tests::random_tt(&mut rng, &[6; 4], &[7, 7, 7]);
    wide.reversed = false;
    let mut t = s.tt(&opts(WUpdate::Batched));
    assert!(t.restore(wide).is_err(), "a bond above its unfolding");
    let mut fast = s.tt(&opts(WUpdate::Fast));
    assert!(
        fast.restore(good.clone()).is_err(),
        "held samples for the fast update"
    );
    let mut t = s.tt(&opts(WUpdate::Batched));
    t.restore(good.clone()).unwrap();
    assert_eq!(t.state(), good);
}
