//! The splitting update in the controller: its spec name, and its steps against the fast
//! update's where both must give the same tensor. (Against the dense controller, restore
//! and the metric's decay: the shared tests in `tests.rs`, run for each update.)

use super::tests::{mixture, run};
use super::*;
use crate::density::Density;
use crate::spectral::{CosineBasis, Domain, method2_quadrature};
use crate::tt::CrossOptions;

/// The spec's `[controller] update` names: `fast`, `reference` and `splitting` (serde's
/// snake_case of the variants); another name is refused.
#[test]
fn update_names_parse() {
    use serde::Deserialize;
    use serde::de::IntoDeserializer;
    use serde::de::value::{Error, StrDeserializer};
    let parse = |name: &str| {
        let de: StrDeserializer<'_, Error> = name.into_deserializer();
        WUpdate::deserialize(de)
    };
    assert_eq!(parse("fast"), Ok(WUpdate::Fast));
    assert_eq!(parse("reference"), Ok(WUpdate::Reference));
    assert_eq!(parse("splitting"), Ok(WUpdate::Splitting));
    assert_eq!(parse("batched"), Ok(WUpdate::Batched));
    assert!(parse("ksl").is_err());
}

/// Mode sizes that differ ([3, 8, 8]: bonds of full rank 3 and 8, stored in the other order
/// every other step) with no effective cap: the splitting update, which is exact only at
/// full ranks, follows the fast update's path (tight tolerances: the same tensor to
/// roundoff; 1e-6 over 1000 steps as in the TT-against-dense test, the loop amplifying
/// roundoff), so it never stepped on a bond below its full rank in either order.
#[test]
fn splitting_follows_the_fast_update_on_unequal_mode_sizes() {
    let g = mixture(3);
    let pdf = |y: &[f64]| g.pdf(y);
    let basis = CosineBasis::new(vec![3, 8, 8]).unwrap();
    let opts = CrossOptions {
        tolerance: 1e-12,
        ..Default::default()
    };
    let (what, _) = method2_quadrature(&pdf, &basis, 24, &opts).unwrap();
    let motion = Motion::new(Domain::unit(3), 0.2, 0.01).unwrap();
    let make = |update| {
        let o = TtControllerOptions {
            w_max_rank: Some(64),
            w_tolerance: 1e-14,
            lambda_tolerance: 1e-13,
            product_tolerance: 1e-14,
            update,
            ..TtControllerOptions::default()
        };
        TtController::new(motion.clone(), &basis, what.clone(), &o).unwrap()
    };
    let (mut fast, mut split) = (make(WUpdate::Fast), make(WUpdate::Splitting));
    let x0 = [0.5; 3];
    let (pf, _) = run(&mut fast, &x0, 1000);
    let (ps, _) = run(&mut split, &x0, 1000);
    assert_eq!(split.w_ranks(), vec![3, 8], "splitting never engaged");
    let worst = pf
        .iter()
        .zip(&ps)
        .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "paths differ by {worst}");
}

/// Each step's (whether it was a splitting step, whether Y was at its full ranks before it,
/// the ranks before, the ranks after), over `steps` closed-loop steps; and the path.
type StepLog = Vec<(bool, bool, Vec<usize>, Vec<usize>)>;

fn log_steps(c: &mut TtController, x0: &[f64], steps: usize) -> (StepLog, Vec<Vec<f64>>) {
    let mut x = x0.to_vec();
    let (mut log, mut path) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
    for _ in 0..steps {
        let (split, full, before) = (c.splits_at(c.steps() + 1), c.at_full_bonds(), c.w_ranks());
        x = c.step(&x).unwrap().next.to_vec();
        log.push((split, full, before, c.w_ranks()));
        path.push(x.clone());
    }
    (log, path)
}

/// 4D, K = 6, cap 30 (full bonds 6, 30, 6), default tolerances: W(t)'s middle bond grows
/// for hundreds of steps. Below its full ranks and after its first 100 steps, the splitting
/// update takes a splitting step (which keeps the ranks) on every step but each tenth,
/// where the fast update lets the ranks follow the tolerance: they grow there, and only
/// there. A state restored between two rounding steps continues bit for bit. The path is
/// not starved: its true metric over the last quarter of 4000 steps within 2x of the dense
/// controller's own (the bound of the shared metric-curve test).
#[test]
fn below_its_full_ranks_splitting_rounds_every_tenth_step() {
    let g = super::tests::mixture(4);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = super::tests::setup(4, 6, &pdf, 1e-3);
    let opts = |update| TtControllerOptions {
        w_max_rank: Some(30),
        update,
        ..TtControllerOptions::default()
    };
    let x0 = [0.5; 4];
    let steps = 4000;
    let mut c = s.tt(&opts(WUpdate::Splitting));
    let (log, path) = log_steps(&mut c, &x0, steps);
    let mut grew = 0;
    for (i, (split, full, before, after)) in log.iter().enumerate() {
        let step = i as u64 + 1;
        assert_eq!(
            *split,
            step > 1
                && (*full
                    || (step > SPLIT_ROUNDS_FIRST && !step.is_multiple_of(SPLIT_ROUND_EVERY))),
            "step {step}"
        );
        if *split {
            assert_eq!(
                before, after,
                "step {step}: a splitting step keeps the ranks"
            );
        } else if step > 1 && before != after {
            grew += 1;
        }
    }
    let below = log
        .iter()
        .filter(|(split, full, ..)| *split && !*full)
        .count();
    assert!(below > 1000, "{below} splitting steps below the full ranks");
    assert!(grew >= 5, "the ranks changed at {grew} rounding steps");

    // Restore after step 1003, between two rounding steps. And what each step does, against
    // the fast update from the same state: a rounding step is the fast update's bit for bit,
    // a splitting step is not.
    let mut a = s.tt(&opts(WUpdate::Splitting));
    let (_, p) = log_steps(&mut a, &x0, 1003);
    assert!(!a.at_full_bonds());
    let mut b = s.tt(&opts(WUpdate::Splitting));
    b.restore(a.state()).unwrap();
    let mut fast = s.tt(&opts(WUpdate::Fast));
    let mut x = p[p.len() - 1].clone();
    for _ in 0..30 {
        fast.restore(a.state()).unwrap();
        let rounds = (a.steps() + 1).is_multiple_of(SPLIT_ROUND_EVERY);
        let na = a.step(&x).unwrap().next.to_vec();
        assert_eq!(na, b.step(&x).unwrap().next, "bit for bit after restore");
        let as_fast = fast.step(&x).unwrap().next == na.as_slice();
        assert_eq!(as_fast, rounds, "step {}", a.steps());
        x = na;
    }

    let tail = steps - steps / 4..;
    let split_true = super::tests::mean(&super::tests::true_metric(&s, &x0, &path)[tail.clone()]);
    let (_, dense) = run(&mut s.dense(), &x0, steps);
    let dense_own = super::tests::mean(&dense[tail]);
    assert!(
        split_true < 2.0 * dense_own,
        "{split_true:.3e} against dense {dense_own:.3e}"
    );
}

/// With `w_tolerance` under [`SPLIT_EXACT_TOLERANCE`] (W(t) wanted to roundoff) no step
/// below the full ranks is a splitting one: the same 4D case as above, 300 steps.
#[test]
fn a_tight_tolerance_waits_for_the_full_ranks() {
    let g = super::tests::mixture(4);
    let pdf = |y: &[f64]| g.pdf(y);
    let s = super::tests::setup(4, 6, &pdf, 1e-3);
    let mut c = s.tt(&TtControllerOptions {
        w_max_rank: Some(30),
        w_tolerance: SPLIT_EXACT_TOLERANCE / 10.0,
        update: WUpdate::Splitting,
        ..TtControllerOptions::default()
    });
    let (log, _) = log_steps(&mut c, &[0.5; 4], 300);
    assert!(log.iter().all(|(split, full, ..)| !split || *full));
    assert!(
        log.iter().any(|(_, full, ..)| !full),
        "it was below the full ranks"
    );
}
