//! From a validated spec to the objects a control loop needs: W-hat (TT or dense), and the
//! TT or dense controller, with timings and sizes for reporting; and W-hat after a sensor saw
//! nothing (a new reference is a new spec: [`crate::spec::Spec::with_reference`]).

use std::time::{Duration, Instant};

use thiserror::Error;

pub use crate::cancel::Cancel;
use crate::cancel::Stopped;
use crate::control::{ControlError, DenseController, Motion, TtController, TtControllerOptions};
use crate::density::Density;
use crate::spec::{Method, ValidReference, ValidSpec};
use crate::spectral::{
    Absence, CoefficientReport, SpectralError, absence_dense, absence_tt, dense_quadrature,
    gauss_legendre_unit, method1_closed_form, method2_quadrature,
};
use crate::tt::{CrossOptions, EVAL_CHUNK, TensorTrain, Truncation, TtError};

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

/// Cross options for W-hat: the spec's tolerance and cap, and seed pivots in the index space
/// the method crosses over. Method 2 (over quadrature nodes): the mixture means' nearest
/// nodes, so no narrow component is missed. Method 1 (over frequencies, each < K_i): k = 0,
/// where every component's transform peaks (a narrow component is broad in frequency).
pub fn cross_options(spec: &ValidSpec) -> CrossOptions {
    let mut seeds = Vec::new();
    if spec.method == Method::ClosedForm {
        seeds.push(vec![0; spec.basis.dim()]);
    } else if let ValidReference::Gmm(g) = &spec.reference {
        let (x, _) = gauss_legendre_unit(spec.nodes);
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

/// Why a cancellable preprocessing failed.
#[derive(Debug, Error)]
pub enum PreprocessError {
    /// The token was cancelled (the daemon is shutting down, say).
    #[error("preprocessing was cancelled")]
    Cancelled,
    /// The token's deadline passed (a time budget).
    #[error("preprocessing ran past its deadline")]
    DeadlineExceeded,
    /// The computation itself failed.
    #[error(transparent)]
    Spectral(SpectralError),
}

impl From<SpectralError> for PreprocessError {
    fn from(e: SpectralError) -> Self {
        match e {
            SpectralError::Tt(TtError::Stopped(Stopped::Cancelled)) => Self::Cancelled,
            SpectralError::Tt(TtError::Stopped(Stopped::DeadlineExceeded)) => {
                Self::DeadlineExceeded
            }
            e => Self::Spectral(e),
        }
    }
}

/// W-hat by the spec's method (never cancelled; see [`preprocess_with`]).
pub fn preprocess(spec: &ValidSpec) -> Result<Preprocessed, SpectralError> {
    run(spec, &Cancel::never())
}

/// W-hat by the spec's method, stopped by `cancel`: the token is checked at least every
/// [`crate::tt::EVAL_CHUNK`] evaluations (and inside a long closed-form coefficient),
/// so a cancel or a passed deadline returns within a fraction of a second, except during
/// one SVD of the cross (bounded by [`estimate`]'s memory).
pub fn preprocess_with(spec: &ValidSpec, cancel: &Cancel) -> Result<Preprocessed, PreprocessError> {
    Ok(run(spec, cancel)?)
}

/// An upper bound of what preprocessing a spec costs, computed from the spec alone before
/// anything runs (so a daemon can refuse a create at once). The cross's sets of pivots never
/// exceed `max_rank + 4`, which bounds every supercore; the evaluation budget and the sweep
/// count bound how many are evaluated. Real runs, whose ranks stay below the cap, cost far
/// less (the 6D insertion spec: 84-99 ms against a bound of minutes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WorkEstimate {
    /// Most evaluations the cross can make: of the density at quadrature nodes (method 2),
    /// or of a closed-form coefficient (method 1).
    pub evaluations: u64,
    /// Flops of one evaluation: per component a triangular solve and an exp (method 2), or
    /// 2^(m-1) sign patterns over the m axes with K_i > 1 (method 1).
    pub flops_per_evaluation: u64,
    /// Flops of the cross's linear algebra: about 22 m n min(m, n) per m x n supercore SVD
    /// (Golub & Van Loan's R-SVD with U and V) and its maxvol.
    pub linear_algebra_flops: u64,
    /// The total: `evaluations * flops_per_evaluation + linear_algebra_flops` (saturating).
    pub flops: u64,
    /// Most bytes held at once: the largest supercore with its SVD (8 matrices of its size),
    /// the held-out set, the pivot sets and the cores.
    pub peak_bytes: u64,
}

fn sat(v: u128) -> u64 {
    u64::try_from(v).unwrap_or(u64::MAX)
}

/// The [`WorkEstimate`] of [`preprocess`] for a spec: pure, and fast (nothing is evaluated).
pub fn estimate(spec: &ValidSpec) -> WorkEstimate {
    let opts = cross_options(spec);
    let d = spec.basis.dim();
    let closed = spec.method == Method::ClosedForm;
    let shape: Vec<u128> = if closed {
        spec.basis.sizes().iter().map(|&k| k as u128).collect()
    } else {
        vec![spec.nodes as u128; d]
    };
    let (du, comps) = (
        d as u128,
        match &spec.reference {
            ValidReference::Gmm(g) => g.weights().len() as u128,
            ValidReference::Uniform => 0,
        },
    );
    let flops_per_evaluation = if closed {
        let m = spec.basis.sizes().iter().filter(|&&k| k > 1).count() as u32;
        let signs = 1u128 << m.saturating_sub(1);
        let m = m as u128;
        du + comps * signs * (2 * m * (m + 1) + 40)
    } else if comps == 0 {
        du + 1
    } else {
        3 * du + comps * (du * du + 3 * du + 40)
    };
    if d == 1 {
        let n = shape[0];
        return WorkEstimate {
            evaluations: sat(n),
            flops_per_evaluation: sat(flops_per_evaluation),
            linear_algebra_flops: 0,
            flops: sat(n * flops_per_evaluation),
            peak_bytes: sat(n * 8 * 2),
        };
    }
    // Pivot sets: at most max_rank + 4 multi-indices, and no more than exist.
    let cap = opts.max_rank.max(1) as u128 + 4;
    let prefix = |k: usize| -> u128 {
        shape[..k]
            .iter()
            .try_fold(1u128, |a, &n| a.checked_mul(n).filter(|&v| v < cap))
            .unwrap_or(cap)
    };
    let suffix = |k: usize| -> u128 {
        shape[k..]
            .iter()
            .try_fold(1u128, |a, &n| a.checked_mul(n).filter(|&v| v < cap))
            .unwrap_or(cap)
    };
    let (mut per_half, mut widest, mut largest) = (0u128, 0u128, 0u128);
    for k in 0..d - 1 {
        let m = prefix(k) * shape[k];
        let n = shape[k + 1] * suffix(k + 2);
        per_half += m * n;
        widest = widest.max(m.min(n));
        largest = largest.max(m * n);
    }
    let holdout = opts.holdout.max(1) as u128;
    let probes = opts.seeds.len() as u128 * (1 + 2 * du);
    let fixed = holdout + probes;
    let half_sweeps = 2 * opts.max_sweeps.max(1) as u128;
    // The first half sweep always runs; a later one only while the spent evaluations plus
    // its cost (from the previous sets) fit the budget, so it overshoots by one at most.
    let budget = (opts.max_evals as u128).saturating_sub(fixed);
    let sweeps = (half_sweeps * per_half).min(budget + per_half);
    let evaluations = fixed + sweeps;
    let linear_algebra_flops = sweeps * (22 * widest + 5 * cap + 10);
    let flops = evaluations
        .saturating_mul(flops_per_evaluation)
        .saturating_add(linear_algebra_flops);
    // Points are stored as Vec<usize> (d words plus a 24-byte header and allocator slack).
    let point = 8 * du + 40;
    let cores: u128 = shape.iter().map(|&n| cap * cap * n * 8).sum();
    let peak_bytes = largest * 8 * 8
        + 2 * fixed * (point + 16)
        + 2 * du * cap * point
        + 3 * cores
        + EVAL_CHUNK as u128 * 8 * (du + 1);
    WorkEstimate {
        evaluations: sat(evaluations),
        flops_per_evaluation: sat(flops_per_evaluation),
        linear_algebra_flops: sat(linear_algebra_flops),
        flops: sat(flops),
        peak_bytes: sat(peak_bytes),
    }
}

fn run(spec: &ValidSpec, cancel: &Cancel) -> Result<Preprocessed, SpectralError> {
    let start = Instant::now();
    cancel.check().map_err(TtError::from)?;
    let opts = CrossOptions {
        cancel: cancel.clone(),
        ..cross_options(spec)
    };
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
    Ok(Motion::new(spec.domain.clone(), spec.u_max, spec.dt)?
        .with_units(spec.speed_units)
        .with_dynamics(spec.dynamics))
}

/// The TT controller for a spec, from its W-hat.
pub fn tt_controller(spec: &ValidSpec, what: TensorTrain) -> Result<TtController, ControlError> {
    let opts = TtControllerOptions {
        w_max_rank: spec.w_max_rank,
        metric_every: spec.metric_every,
        update: spec.update,
        product_tolerance: spec.product_tolerance,
        ..TtControllerOptions::default()
    };
    TtController::new(motion(spec)?, &spec.basis, what, &opts)
}

/// A look that saw nothing, checked against the spec's domain.
pub fn absence(
    spec: &ValidSpec,
    center: Vec<f64>,
    sigma: Vec<f64>,
    p_detect: f64,
) -> Result<Absence, SpectralError> {
    Absence::new(center, sigma, p_detect, &spec.domain)
}

/// W-hat after a look that saw nothing (negative information, [`crate::spectral::absence_tt`]),
/// rounded as the spec rounds W-hat: its tolerance and rank cap. Allocates: run it off the
/// control thread, then hand the controller built on it the old one's history
/// ([`TtController::take_history`]).
pub fn observe_absence(
    spec: &ValidSpec,
    what: &TensorTrain,
    absence: &Absence,
) -> Result<TensorTrain, SpectralError> {
    absence_tt(
        what,
        absence,
        &spec.domain,
        &spec.basis,
        Truncation::new(spec.tolerance, spec.max_rank),
    )
}

/// The dense W-hat after the same look: the reference [`observe_absence`] is tested against.
pub fn observe_absence_dense(
    spec: &ValidSpec,
    what: &[f64],
    absence: &Absence,
) -> Result<Vec<f64>, SpectralError> {
    absence_dense(what, absence, &spec.domain, &spec.basis)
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
    use crate::spec::{BasisSpec, ControllerSpec, DomainSpec, PerAxis, ReferenceSpec, Spec};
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
            metric_every: 1,
            update: Default::default(),
            dynamics: Default::default(),
            product_tolerance: crate::spec::DEFAULT_PRODUCT_TOLERANCE,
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

    /// A mixture whose components sit >= 6 sd inside the box, so the closed form over R^d
    /// equals the box integral to well below the tolerances used here.
    fn inner_mixture_2d() -> Gmm {
        Gmm::new(
            vec![0.55, 0.45],
            vec![vec![0.8, 0.4], vec![1.3, 0.6]],
            vec![
                vec![vec![0.01, 0.002], vec![0.002, 0.004]],
                vec![vec![0.012, 0.0], vec![0.0, 0.003]],
            ],
        )
        .unwrap()
    }

    fn rel(a: &[f64], b: &[f64]) -> f64 {
        let e: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
        (e / b.iter().map(|y| y * y).sum::<f64>()).sqrt()
    }

    #[test]
    fn closed_form_with_more_nodes_than_frequencies_matches_the_dense_references() {
        use crate::spectral::{dense_closed_form, dense_quadrature};
        // Issue 18, defect 2: N = max(2K, 16) > K made the node-index seeds of method 2 fall
        // outside method 1's frequency grid. 2D on a non-unit box, and 3D with uneven K.
        let mut cases = Vec::new();
        let mut s2 = spec_for(inner_mixture_2d(), 2, 20, 1e-6);
        s2.domain = Domain::new(vec![0.0, 0.0], vec![2.0, 1.0]).unwrap();
        s2.basis = CosineBasis::new(vec![10, 10]).unwrap();
        cases.push(s2);
        let g3 = Gmm::isotropic(
            vec![0.3, 0.7],
            vec![vec![0.4, 0.5, 0.6], vec![0.6, 0.45, 0.4]],
            0.004,
        )
        .unwrap();
        let mut s3 = spec_for(g3, 3, 16, 1e-6);
        s3.basis = CosineBasis::new(vec![6, 5, 7]).unwrap();
        cases.push(s3);
        for mut spec in cases {
            spec.method = Method::ClosedForm;
            let kmax = spec.basis.sizes().iter().copied().max().unwrap();
            assert!(spec.nodes > kmax, "the case must have N > K");
            let closed = preprocess(&spec).unwrap();
            let ValidReference::Gmm(g) = &spec.reference else {
                unreachable!()
            };
            let unit = g
                .affine(spec.domain.lower(), &spec.domain.lengths())
                .unwrap();
            // Independent references: every coefficient by the closed form, and every
            // coefficient by a 48-point tensor quadrature of the density.
            let full_closed = dense_closed_form(&unit, &spec.basis, 1 << 30).unwrap();
            let full_quad =
                dense_quadrature(&*unit_density(&spec), &spec.basis, 48, 1 << 30).unwrap();
            let tt = closed.what.to_full();
            assert!(rel(&tt, &full_closed) < 1e-5, "vs dense closed form");
            assert!(rel(&tt, &full_quad) < 1e-5, "vs dense quadrature");
            // And the default method on the same spec agrees to the spec's tolerance scale.
            spec.method = Method::Quadrature;
            spec.nodes = 40;
            let quad = preprocess(&spec).unwrap().what.to_full();
            assert!(rel(&tt, &quad) < 1e-4, "vs method 2");
        }
    }

    /// Small specs of every kind: (spec, what it exercises).
    fn small_specs() -> Vec<(ValidSpec, &'static str)> {
        let mut out = Vec::new();
        let mut s = spec_for(inner_mixture_2d(), 2, 16, 1e-3);
        s.domain = Domain::new(vec![0.0, 0.0], vec![2.0, 1.0]).unwrap();
        out.push((s.clone(), "2D mixture"));
        s.method = Method::ClosedForm;
        out.push((s, "2D mixture, closed form"));
        let mut u = spec_for(
            Gmm::isotropic(vec![1.0], vec![vec![0.5; 3]], 0.01).unwrap(),
            3,
            12,
            1e-3,
        );
        u.reference = ValidReference::Uniform;
        out.push((u, "3D uniform"));
        let g4 = Gmm::isotropic(vec![0.5, 0.5], vec![vec![0.3; 4], vec![0.7; 4]], 0.005).unwrap();
        let mut c4 = spec_for(g4.clone(), 4, 16, 1e-4);
        c4.method = Method::ClosedForm;
        out.push((c4, "4D closed form, tight tolerance"));
        let mut capped = spec_for(g4, 4, 12, 1e-6);
        capped.max_rank = 3;
        out.push((capped, "4D, rank cap binding, many sweeps"));
        let mut rng = crate::rng::Rng::new(7);
        let means: Vec<Vec<f64>> = (0..5)
            .map(|_| (0..5).map(|_| rng.uniform_in(0.2, 0.8)).collect())
            .collect();
        let g5 = Gmm::isotropic(vec![0.2; 5], means, 0.003).unwrap();
        out.push((spec_for(g5, 5, 12, 1e-4), "5D narrow mixture"));
        let g1 = Gmm::isotropic(vec![1.0], vec![vec![0.4]], 0.01).unwrap();
        let mut one = spec_for(g1, 1, 20, 1e-3);
        one.basis = CosineBasis::new(vec![8]).unwrap();
        out.push((one, "1D"));
        out
    }

    #[test]
    fn the_estimate_bounds_the_evaluations_actually_made() {
        use std::sync::atomic::{AtomicU64, Ordering};
        for (spec, what) in small_specs() {
            let est = estimate(&spec);
            let made = if spec.method == Method::Quadrature {
                // Count with a closure around the density, through method 2's own path.
                let count = AtomicU64::new(0);
                let f = unit_density(&spec);
                let counting = |y: &[f64]| {
                    count.fetch_add(1, Ordering::Relaxed);
                    f(y)
                };
                let (_, rep) =
                    method2_quadrature(&counting, &spec.basis, spec.nodes, &cross_options(&spec))
                        .unwrap();
                let n = count.load(Ordering::Relaxed);
                assert_eq!(
                    n, rep.cross.evaluations as u64,
                    "{what}: the report's count"
                );
                n
            } else {
                preprocess(&spec).unwrap().report.cross.evaluations as u64
            };
            assert!(
                made <= est.evaluations,
                "{what}: {made} evaluations made, estimate {}",
                est.evaluations
            );
            assert!(
                est.flops >= est.evaluations * est.flops_per_evaluation,
                "{what}"
            );
            assert!(est.peak_bytes > 0, "{what}");
        }
    }

    #[test]
    fn the_estimate_grows_with_what_drives_the_work() {
        let g = |d: usize, c: usize| {
            Gmm::isotropic(vec![1.0 / c as f64; c], vec![vec![0.5; d]; c], 0.01).unwrap()
        };
        let base = estimate(&spec_for(g(6, 4), 6, 16, 1e-3));
        assert!(estimate(&spec_for(g(6, 8), 6, 16, 1e-3)).flops > base.flops);
        assert!(estimate(&spec_for(g(6, 4), 6, 32, 1e-3)).peak_bytes > base.peak_bytes);
        let mut low = spec_for(g(6, 4), 6, 16, 1e-3);
        low.max_rank = 8;
        let low = estimate(&low);
        assert!(low.flops < base.flops && low.peak_bytes < base.peak_bytes);
        // The case: d = 20, K = 32, N = 64, ranks 64, 32 components.
        let mut big = spec_for(g(20, 32), 20, 64, 1e-3);
        big.basis = CosineBasis::new(vec![32; 20]).unwrap();
        let big = estimate(&big);
        assert!(big.flops > 50 * base.flops, "{big:?} vs {base:?}");
        assert!(big.peak_bytes > 1 << 30, "{big:?}");
    }

    /// A preprocessing that takes many seconds: 12D, 40 nodes, 32 components.
    fn slow_spec() -> ValidSpec {
        let d = 12;
        let mut rng = crate::rng::Rng::new(3);
        let means: Vec<Vec<f64>> = (0..32)
            .map(|_| (0..d).map(|_| rng.uniform_in(0.2, 0.8)).collect())
            .collect();
        let g = Gmm::isotropic(vec![1.0 / 32.0; 32], means, 0.004).unwrap();
        spec_for(g, d, 40, 1e-6)
    }

    #[test]
    fn a_cancel_from_another_thread_stops_a_long_preprocessing() {
        let spec = slow_spec();
        let cancel = Cancel::new();
        let other = cancel.clone();
        let t0 = Instant::now();
        let canceller = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(100));
            other.cancel();
            Instant::now()
        });
        let out = preprocess_with(&spec, &cancel);
        let returned = Instant::now();
        let cancelled_at = canceller.join().unwrap();
        assert!(matches!(out, Err(PreprocessError::Cancelled)), "{out:?}");
        // Loose: the point is that it stops, not how fast this machine is.
        let late = returned.saturating_duration_since(cancelled_at);
        assert!(
            late < Duration::from_secs(1),
            "returned {late:?} after the cancel"
        );
        assert!(t0.elapsed() < Duration::from_secs(5));
    }

    #[test]
    fn a_passed_deadline_stops_a_long_preprocessing() {
        let spec = slow_spec();
        let cancel = Cancel::never().with_timeout(Duration::from_millis(150));
        let t0 = Instant::now();
        let out = preprocess_with(&spec, &cancel);
        assert!(
            matches!(out, Err(PreprocessError::DeadlineExceeded)),
            "{out:?}"
        );
        assert!(t0.elapsed() < Duration::from_secs(5));
        // Closed form: stopped inside the coefficients too.
        let mut c = slow_spec();
        c.method = Method::ClosedForm;
        c.basis = CosineBasis::new(vec![16; 12]).unwrap();
        let out = preprocess_with(
            &c,
            &Cancel::never().with_timeout(Duration::from_millis(150)),
        );
        assert!(
            matches!(out, Err(PreprocessError::DeadlineExceeded)),
            "{out:?}"
        );
        // An already cancelled token does nothing at all.
        let done = Cancel::new();
        done.cancel();
        assert!(matches!(
            preprocess_with(&spec, &done),
            Err(PreprocessError::Cancelled)
        ));
    }

    #[test]
    fn an_uncancelled_token_changes_no_bit() {
        for (spec, what) in small_specs() {
            let a = preprocess(&spec).unwrap().what;
            let b = preprocess_with(&spec, &Cancel::new().with_timeout(Duration::from_secs(600)))
                .unwrap()
                .what;
            assert_eq!(a, b, "{what}");
        }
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

    // The quadrature nodes a mixture gets by default (spec.rs), and what they do to W-hat.

    /// One Gaussian of variance `var` at (0.5, 0.3) on [0, 2] x [-3, 5], K = 8.
    fn narrow(var: f64, quadrature: Option<usize>, method: Method) -> Spec {
        Spec {
            domain: DomainSpec {
                lower: vec![0.0, -3.0],
                upper: vec![2.0, 5.0],
            },
            basis: BasisSpec {
                k: PerAxis::One(8),
                quadrature,
                tolerance: None,
                max_rank: None,
                method,
            },
            reference: ReferenceSpec::Gmm {
                weights: vec![1.0],
                means: vec![vec![0.5, 0.3]],
                covariances: vec![vec![vec![var, 0.0], vec![0.0, var]]],
            },
            controller: ControllerSpec::new(0.5, 0.01, vec![1.0, 0.5]),
        }
    }

    fn what_full(spec: &Spec) -> Vec<f64> {
        preprocess(&spec.validate().unwrap())
            .unwrap()
            .what
            .to_full()
    }

    /// A mixture the default rule resolves keeps max(2K, 16) nodes; one of deviation 0.2 on
    /// a side of 8 needs more for the default tolerance.
    #[test]
    fn a_wide_mixture_keeps_the_default_nodes() {
        let v = narrow(1.0, None, Method::Quadrature).validate().unwrap();
        assert_eq!(v.nodes, 16);
        let v = narrow(0.04, None, Method::Quadrature).validate().unwrap();
        assert!(v.nodes > 16, "{}", v.nodes);
    }

    /// A component of deviation 0.032 on a side of 8 falls between max(2K, 16) = 16 nodes:
    /// the default then takes more, and W-hat by quadrature is W-hat in closed form (the
    /// independent reference; the component is 12 deviations inside the box, so the closed
    /// form's whole-space integrals are the box's) to 1e-2, the sum of both crosses' 1e-3
    /// tolerances with room. 16 nodes given are kept, with a warning that names them.
    #[test]
    fn a_narrow_component_gets_the_nodes_it_needs_or_a_warning() {
        let auto = narrow(1e-3, None, Method::Quadrature);
        let v = auto.validate().unwrap();
        assert!(v.nodes > 16, "{}", v.nodes);
        assert_eq!(v.quadrature_warning(), None);
        let closed = what_full(&narrow(1e-3, None, Method::ClosedForm));
        let e = rel(&what_full(&auto), &closed);
        assert!(
            e < 1e-2,
            "quadrature at {} nodes against closed form: {e:.2e}",
            v.nodes
        );
        let given = narrow(1e-3, Some(16), Method::Quadrature)
            .validate()
            .unwrap();
        assert_eq!(given.nodes, 16);
        let w = given.quadrature_warning().unwrap();
        let auto_nodes = format!("basis.quadrature = {} resolves", v.nodes);
        for part in [
            "basis.quadrature = 16:",
            "axis 1",
            &auto_nodes,
            "closed_form",
        ] {
            assert!(w.contains(part), "{part:?} in {w}");
        }
        // And W-hat at 16 nodes is far from the closed form's: what the warning is about.
        let e = rel(
            &what_full(&narrow(1e-3, Some(16), Method::Quadrature)),
            &closed,
        );
        assert!(e > 0.3, "{e}");
    }
}
