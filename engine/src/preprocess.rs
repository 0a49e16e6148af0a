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

/// The reference density mapped to the unit box (times the Jacobian, so it integrates the same).
pub fn unit_density(spec: &ValidSpec) -> Box<dyn Fn(&[f64]) -> f64 + Sync + '_> {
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
    Motion::new(spec.domain.clone(), spec.u_max, spec.dt)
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
pub fn dense_controller(spec: &ValidSpec, limit_bytes: u128) -> Result<DenseController, ControlError> {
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
