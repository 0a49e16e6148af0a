//! Negative information: a sensor looked at `center` and saw nothing. The reference p becomes
//! the posterior p (1 - p_detect g) / Z, with the smooth footprint
//! g(x) = exp(-|(x - center) / sigma|^2 / 2) (sigma per axis, domain units), and W-hat follows
//! in coefficient space, for any reference and without a new cross.
//!
//! g is separable, so multiplying by it is, on the coefficients of the truncated cosine series,
//! a Kronecker product of one K x K matrix per axis, M_i[j][k] = integral of f_j f_k g_i over
//! [0, 1] (a Galerkin projection). Applying it to W-hat's cores keeps their ranks; W-hat' is
//! W-hat - p_detect M W-hat (ranks add), rounded, and scaled to W-hat's own mass (its
//! k = 0 coefficient, the integral of the density over the box). The one approximation is the
//! series' truncation: M couples frequency j only to the K kept ones, where the exact product
//! also draws on the reference's higher frequencies. Measured in the tests, two looks on a
//! mixture of sd 0.07 at K = 10: 1.4e-2 of W-hat's norm, 2.5e-3 weighted as the metric weighs
//! it (Lambda^(1/2)); at K = 20, 1.3e-3 and 4.7e-5.
//!
//! A mixture times a Gaussian footprint is again a (signed) mixture, so the exact posterior of
//! a mixture has a closed form too; but its components double with every absence, where this
//! operator's cost stays fixed (docs/ARCHITECTURE.md).

use super::{CosineBasis, Domain, SpectralError, gauss_legendre_unit};
use crate::tt::{TensorTrain, Truncation};

/// The footprint is integrated out to this many standard deviations (exp(-32) = 1e-14 of its
/// peak beyond).
const REACH_SD: f64 = 8.0;

/// Nodes per panel of the composite Gauss-Legendre rule (exact for degree 31).
const PANEL_NODES: usize = 16;

/// The smallest footprint, as a fraction of its axis: narrower than this, a K <= 256 series
/// cannot resolve it, and the panel count would grow without bound.
pub const MIN_SIGMA_FRACTION: f64 = 1e-4;

/// Below this fraction of W-hat's mass left, the posterior is refused: the sensor has ruled
/// out (nearly) everything the reference held.
pub const MIN_MASS_LEFT: f64 = 1e-9;

/// One look that saw nothing, checked against its session's domain.
#[derive(Debug, Clone, PartialEq)]
pub struct Absence {
    center: Vec<f64>,
    sigma: Vec<f64>,
    p_detect: f64,
}

impl Absence {
    /// A look at `center` with footprint widths `sigma` (both in domain units, one per axis)
    /// that would have detected a target there with probability `p_detect`. A refusal
    /// ([`SpectralError::Absence`]) names the field, so each caller can prefix its own path;
    /// where the centre may lie is the caller's policy (only finiteness is checked here).
    pub fn new(
        center: Vec<f64>,
        sigma: Vec<f64>,
        p_detect: f64,
        domain: &Domain,
    ) -> Result<Self, SpectralError> {
        let d = domain.dim();
        let bad = |field: String, value: String, why: String| {
            Err(SpectralError::Absence { field, value, why })
        };
        for (field, v) in [("center", &center), ("sigma", &sigma)] {
            if v.len() != d {
                return bad(
                    field.into(),
                    format!("{v:?}"),
                    format!("has {} entries, the domain has {d} axes", v.len()),
                );
            }
        }
        for i in 0..d {
            if !center[i].is_finite() {
                return bad(
                    format!("center[{i}]"),
                    center[i].to_string(),
                    "is not finite".into(),
                );
            }
            let min = MIN_SIGMA_FRACTION * domain.length(i);
            if !(sigma[i].is_finite() && sigma[i] >= min) {
                return bad(
                    format!("sigma[{i}]"),
                    sigma[i].to_string(),
                    format!("must be finite and >= {min:e} ({MIN_SIGMA_FRACTION:e} of the axis)"),
                );
            }
        }
        if !(0.0..=1.0).contains(&p_detect) {
            return bad(
                "p_detect".into(),
                p_detect.to_string(),
                "must be in [0, 1]".into(),
            );
        }
        Ok(Self {
            center,
            sigma,
            p_detect,
        })
    }

    /// The centre, domain units.
    pub fn center(&self) -> &[f64] {
        &self.center
    }

    /// The footprint's widths, domain units.
    pub fn sigma(&self) -> &[f64] {
        &self.sigma
    }

    /// The detection probability at the centre.
    pub fn p_detect(&self) -> f64 {
        self.p_detect
    }

    /// The footprint's factor on axis `i` in unit-box coordinates: centre and width.
    fn unit_axis(&self, domain: &Domain, i: usize) -> (f64, f64) {
        let len = domain.length(i);
        (
            (self.center[i] - domain.lower()[i]) / len,
            self.sigma[i] / len,
        )
    }

    /// The K x K Galerkin matrices of the footprint, one per axis (row-major).
    pub fn matrices(&self, domain: &Domain, basis: &CosineBasis) -> Vec<Vec<f64>> {
        (0..basis.dim())
            .map(|i| {
                let (c, s) = self.unit_axis(domain, i);
                footprint_matrix(basis.sizes()[i], c, s)
            })
            .collect()
    }
}

/// M[j][k] = integral over [0, 1] of f_j(y) f_k(y) exp(-(y - c)^2 / (2 s^2)), by composite
/// Gauss-Legendre over the footprint's reach, in panels no wider than s nor than two periods
/// of the fastest product cos(2 pi K y) (so each panel holds a smooth, well-resolved integrand).
pub fn footprint_matrix(k: usize, c: f64, s: f64) -> Vec<f64> {
    let mut m = vec![0.0; k * k];
    let (a, b) = ((c - REACH_SD * s).max(0.0), (c + REACH_SD * s).min(1.0));
    if a >= b {
        return m;
    }
    let width = s.min(2.0 / k.max(1) as f64);
    let panels = ((b - a) / width).ceil().max(1.0) as usize;
    let h = (b - a) / panels as f64;
    let (x, w) = gauss_legendre_unit(PANEL_NODES);
    let mut phi = vec![0.0; k];
    for p in 0..panels {
        let lo = a + p as f64 * h;
        for (xn, wn) in x.iter().zip(&w) {
            let y = lo + xn * h;
            let g = wn * h * (-0.5 * ((y - c) / s).powi(2)).exp();
            CosineBasis::eval(y, &mut phi);
            for j in 0..k {
                let gj = g * phi[j];
                for (mjk, pk) in m[j * k..(j + 1) * k].iter_mut().zip(&phi) {
                    *mjk += gj * pk;
                }
            }
        }
    }
    m
}

/// W-hat (TT) after one absence: W-hat - p_detect M W-hat, rounded by `trunc`, scaled back to
/// W-hat's mass. Allocates; run it off the control thread.
pub fn absence_tt(
    what: &TensorTrain,
    absence: &Absence,
    domain: &Domain,
    basis: &CosineBasis,
    trunc: Truncation,
) -> Result<TensorTrain, SpectralError> {
    check_shape(&what.shape(), basis)?;
    let mut seen = what.clone();
    for (i, m) in absence.matrices(domain, basis).iter().enumerate() {
        seen = seen.apply_mode_matrix(i, m, basis.sizes()[i])?;
    }
    let post = what.sub(&seen.scaled(absence.p_detect))?.round(trunc)?;
    let origin = vec![0; basis.dim()];
    let scale = mass_ratio(what.eval(&origin)?, post.eval(&origin)?)?;
    Ok(post.scaled(scale))
}

/// W-hat (dense, C order) after one absence: the same update on the full tensor, the
/// reference [`absence_tt`] is tested against.
pub fn absence_dense(
    what: &[f64],
    absence: &Absence,
    domain: &Domain,
    basis: &CosineBasis,
) -> Result<Vec<f64>, SpectralError> {
    let sizes = basis.sizes();
    let total: usize = sizes.iter().product();
    if what.len() != total {
        return Err(SpectralError::Dimension {
            what: "dense W-hat entries",
            expected: total,
            got: what.len(),
        });
    }
    let mut seen = what.to_vec();
    for (i, m) in absence.matrices(domain, basis).iter().enumerate() {
        seen = super::coeffs::mode_product(&seen, sizes, i, m, sizes[i]);
    }
    let mut post: Vec<f64> = what
        .iter()
        .zip(&seen)
        .map(|(w, s)| w - absence.p_detect * s)
        .collect();
    let scale = mass_ratio(what[0], post[0])?;
    post.iter_mut().for_each(|v| *v *= scale);
    Ok(post)
}

fn check_shape(shape: &[usize], basis: &CosineBasis) -> Result<(), SpectralError> {
    if shape != basis.sizes() {
        return Err(SpectralError::Dimension {
            what: "W-hat modes",
            expected: basis.dim(),
            got: shape.len(),
        });
    }
    Ok(())
}

/// The factor that gives the posterior the prior's mass.
fn mass_ratio(prior: f64, post: f64) -> Result<f64, SpectralError> {
    if !(prior.is_finite() && post.is_finite() && post > MIN_MASS_LEFT * prior.abs()) {
        return Err(SpectralError::Reference(format!(
            "the absence leaves no mass: {post:e} of {prior:e} (the sensor ruled out the whole \
             reference)"
        )));
    }
    Ok(prior / post)
}

#[cfg(test)]
#[path = "absence_tests.rs"]
mod tests;
