//! From a validated spec to the objects a control loop needs: W-hat (TT or dense), and the
//! TT or dense controller, with timings and sizes for reporting.

use std::time::{Duration, Instant};

use crate::control::{ControlError, DenseController, Motion, TtController, TtControllerOptions};
use crate::density::Density;
use crate::spec::{Method, ValidReference, ValidSpec};
use crate::spectral::{
    CoefficientReport, SpectralError, dense_quadrature, gauss_legendre_unit, method1_closed_form,
    method2_quadrature,
};
use crate::tt::{CrossOptions, TensorTrain};

/// W-hat in TT form and how it was obtained.
#[derive(Debug, Clone)]
pub struct Preprocessed {
    /// Reference coefficients (orthonormal basis on the unit box).
    pub what: TensorTrain,
    /// The cross run behind them.
    pub report: CoefficientReport,
    /// Wall time of the preprocessing.
    pub elapsed: Duration,
}

/// A density on the unit box, as the quadrature and cross routines take it.
pub type UnitDensity<'a> = Box<dyn Fn(&[f64]) -> f64 + Sync + 'a>;

/// The reference density mapped to the unit box (times the Jacobian, so it integrates the same).
pub fn unit_density(spec: &ValidSpec) -> UnitDensity<'_> {
    match &spec.reference {
        ValidReference::Uniform => Box::new(|_: &[f64]| 1.0),
        ValidReference::Gmm(g) => {
            let lens = spec.domain.lengths();
            let jac: f64 = lens.iter().product();
            let lo = spec.domain.lower().to_vec();
            let d = lens.len();
            Box::new(move |y: &[f64]| {
                let mut x = [0.0f64; crate::density::MAX_DIM];
                for i in 0..d {
                    x[i] = lo[i] + y[i] * lens[i];
                }
                g.pdf(&x[..d]) * jac
            })
        }
    }
}

/// Cross options for W-hat: the spec's tolerance and cap, and the mixture means' nearest
/// nodes as seed pivots so no narrow component is missed.
pub fn cross_options(spec: &ValidSpec) -> CrossOptions {
    let (x, _) = gauss_legendre_unit(spec.nodes);
    let mut seeds = Vec::new();
    if let ValidReference::Gmm(g) = &spec.reference {
        for m in g.means() {
            let idx: Vec<usize> = m
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    let y = ((v - spec.domain.lower()[i]) / spec.domain.length(i)).clamp(0.0, 1.0);
                    nearest(&x, y)
                })
                .collect();
            seeds.push(idx);
        }
    }
    CrossOptions {
        tolerance: spec.tolerance,
        max_rank: spec.max_rank,
        seeds,
        ..CrossOptions::default()
    }
}

fn nearest(nodes: &[f64], y: f64) -> usize {
    let mut best = 0;
    for (j, &x) in nodes.iter().enumerate() {
        if (x - y).abs() < (nodes[best] - y).abs() {
            best = j;
        }
    }
    best
}

/// W-hat by the spec's method.
pub fn preprocess(spec: &ValidSpec) -> Result<Preprocessed, SpectralError> {
    let start = Instant::now();
    let opts = cross_options(spec);
    let (what, report) = match (&spec.reference, spec.method) {
        (ValidReference::Gmm(g), Method::ClosedForm) => {
            let unit = g
                .affine(spec.domain.lower(), &spec.domain.lengths())
                .map_err(|e| SpectralError::Reference(e.to_string()))?;
            method1_closed_form(&unit, &spec.basis, &opts)?
        }
        _ => method2_quadrature(&*unit_density(spec), &spec.basis, spec.nodes, &opts)?,
    };
    Ok(Preprocessed {
        what,
        report,
        elapsed: start.elapsed(),
    })
}

/// Dense W-hat by full quadrature (for the dense controller), under a memory limit.
pub fn preprocess_dense(spec: &ValidSpec, limit_bytes: u128) -> Result<Vec<f64>, SpectralError> {
    dense_quadrature(&*unit_density(spec), &spec.basis, spec.nodes, limit_bytes)
}

/// The point-mass settings of a spec.
pub fn motion(spec: &ValidSpec) -> Result<Motion, ControlError> {
    Ok(Motion::new(spec.domain.clone(), spec.u_max, spec.dt)?.with_units(spec.speed_units))
}

/// The TT controller for a spec, from its W-hat.
pub fn tt_controller(spec: &ValidSpec, what: TensorTrain) -> Result<TtController, ControlError> {
    let opts = TtControllerOptions {
        w_max_rank: spec.w_max_rank,
        ..TtControllerOptions::default()
    };
    TtController::new(motion(spec)?, &spec.basis, what, &opts)
}

/// The dense controller for a spec (d <= 7, within `limit_bytes`).
pub fn dense_controller(
    spec: &ValidSpec,
    limit_bytes: u128,
) -> Result<DenseController, ControlError> {
    let d = spec.basis.dim();
    if d > crate::control::DENSE_MAX_DIM {
        return Err(ControlError::TooManyDimensions {
            d,
            max: crate::control::DENSE_MAX_DIM,
        });
    }
    let what = preprocess_dense(spec, limit_bytes)?;
    DenseController::new(motion(spec)?, &spec.basis, what, limit_bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::SpeedUnits;
    use crate::density::Gmm;
    use crate::spectral::{CosineBasis, Domain};
    use crate::tt::cross;

    fn spec_for(gmm: Gmm, d: usize, nodes: usize, tol: f64) -> ValidSpec {
        ValidSpec {
            domain: Domain::unit(d),
            basis: CosineBasis::new(vec![6; d]).unwrap(),
            nodes,
            tolerance: tol,
            max_rank: 64,
            method: Method::Quadrature,
            reference: ValidReference::Gmm(gmm),
            u_max: 0.1,
            speed_units: SpeedUnits::Domain,
            dt: 0.01,
            x0: vec![0.5; d],
            w_max_rank: None,
        }
    }

    /// The exact N^d-point quadrature of an isotropic mixture: each component factorises.
    fn exact_quadrature_mass(g: &Gmm, var: f64, nodes: usize) -> f64 {
        let (x, w) = gauss_legendre_unit(nodes);
        let sd = var.sqrt();
        let norm = 1.0 / (sd * (2.0 * std::f64::consts::PI).sqrt());
        g.weights()
            .iter()
            .zip(g.means())
            .map(|(wc, m)| {
                wc * m
                    .iter()
                    .map(|&mi| {
                        x.iter()
                            .zip(&w)
                            .map(|(xj, wj)| wj * norm * (-(xj - mi).powi(2) / (2.0 * var)).exp())
                            .sum::<f64>()
                    })
                    .product::<f64>()
            })
            .sum()
    }

    fn check_cross(g: Gmm, var: f64, d: usize, nodes: usize, tol: f64) {
        let spec = spec_for(g.clone(), d, nodes, tol);
        let opts = cross_options(&spec);
        let f = unit_density(&spec);
        let (x, w) = gauss_legendre_unit(nodes);
        let mut y = vec![0.0; d];
        let (tt, rep) = cross(
            &vec![nodes; d],
            |pts, out| {
                for (o, j) in out.iter_mut().zip(pts.chunks_exact(d)) {
                    for i in 0..d {
                        y[i] = x[j[i]];
                    }
                    *o = f(&y);
                }
            },
            &opts,
        )
        .unwrap();
        assert!(rep.converged, "{rep:?}");
        assert!(rep.estimated_error <= tol, "{rep:?}");
        // Every component is captured: the TT's quadrature mass equals the exact one.
        let mass = tt.contract_all(&vec![w.clone(); d]).unwrap();
        let want = exact_quadrature_mass(&g, var, nodes);
        assert!((mass - want).abs() <= tol * want, "mass {mass} vs {want}");
        // An independent check on fresh random indices and around each mean: error relative
        // to the largest value, within the tolerance.
        let mut rng = crate::rng::Rng::new(99);
        let mut worst = 0.0f64;
        let mut fmax = 0.0f64;
        let mut pts: Vec<Vec<usize>> = (0..2000)
            .map(|_| (0..d).map(|_| rng.below(nodes)).collect())
            .collect();
        for s in &opts.seeds {
            for _ in 0..200 {
                pts.push(
                    s.iter()
                        .map(|&i| (i + rng.below(3)).saturating_sub(1).min(nodes - 1))
                        .collect(),
                );
            }
        }
        for p in &pts {
            for i in 0..d {
                y[i] = x[p[i]];
            }
            let v = f(&y);
            fmax = fmax.max(v.abs());
            worst = worst.max((tt.eval(p).unwrap() - v).abs());
        }
        assert!(worst <= tol * fmax, "max error {worst:.3e} of {fmax:.3e}");
    }

    #[test]
    fn cross_finds_two_narrow_far_apart_components_in_7d() {
        let d = 7;
        let var = 0.002;
        let g = Gmm::isotropic(vec![0.5, 0.5], vec![vec![0.2; d], vec![0.8; d]], var).unwrap();
        check_cross(g, var, d, 16, 1e-3);
    }

    #[test]
    fn cross_of_a_multimodal_mixture_in_5d() {
        let d = 5;
        let var = 0.01;
        let mut rng = crate::rng::Rng::new(5);
        let means: Vec<Vec<f64>> = (0..6)
            .map(|_| (0..d).map(|_| rng.uniform_in(0.25, 0.75)).collect())
            .collect();
        let g = Gmm::isotropic(vec![1.0 / 6.0; 6], means, var).unwrap();
        check_cross(g, var, d, 12, 1e-3);
    }
}
