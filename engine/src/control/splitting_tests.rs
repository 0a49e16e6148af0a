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
