//! Reference probability densities for ergodic control.
//!
//! The ergodic controller steers a system so that its time-averaged trajectory matches a
//! reference density. This module gives the densities it can target: a Gaussian mixture with
//! full covariances ([`Gmm`], validated at construction and optionally fitted by EM from
//! demonstration samples with [`Gmm::fit`]), a uniform box ([`Uniform`]) and any user closure
//! ([`FnDensity`]). Densities are evaluated millions of times inside tensor cross
//! approximation, so every `pdf` here is allocation-free.

mod em;
mod gmm;

pub use em::{FitOptions, FitReport};
pub use gmm::Gmm;

/// Largest supported dimension of a Gaussian mixture; `pdf` works in a stack buffer this big.
pub const MAX_DIM: usize = 32;

/// A probability density on `R^dim`, shareable across threads for parallel evaluation.
pub trait Density: Send + Sync {
    /// Number of coordinates `x` must have.
    fn dim(&self) -> usize;
    /// The density at `x`, never NaN for finite `x`; `x.len()` must equal `dim()` (may panic).
    fn pdf(&self, x: &[f64]) -> f64;
}

/// Why a density could not be built or fitted; each variant says what was wrong and where.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum DensityError {
    /// A mixture weight is negative, NaN or infinite.
    #[error("weights[{index}] = {value} is negative or not finite")]
    InvalidWeight {
        /// Component index.
        index: usize,
        /// The offending weight.
        value: f64,
    },
    /// The mixture weights do not sum to one.
    #[error("weights sum to {sum}, not 1 (tolerance 1e-9)")]
    WeightSum {
        /// The actual sum.
        sum: f64,
    },
    /// Weights, means and covariances disagree on the number of components.
    #[error("weights has {weights} entries, means {means}, covariances {covariances}")]
    ComponentCount {
        /// Number of weights.
        weights: usize,
        /// Number of means.
        means: usize,
        /// Number of covariances.
        covariances: usize,
    },
    /// A covariance differs from its transpose by more than 1e-9 of its largest entry.
    #[error("covariances[{component}] is not symmetric (entry [{row}][{col}])")]
    NotSymmetric {
        /// Component index.
        component: usize,
        /// Row of the first asymmetric entry.
        row: usize,
        /// Column of the first asymmetric entry.
        col: usize,
    },
    /// A covariance has no (numerically stable) Cholesky factor.
    #[error("covariances[{component}] is not positive-definite")]
    NotPositiveDefinite {
        /// Component index.
        component: usize,
    },
    /// A mean has the wrong number of coordinates.
    #[error("means[{component}] has {got} entries, expected {expected}")]
    MeanLength {
        /// Component index.
        component: usize,
        /// Its length.
        got: usize,
        /// The mixture dimension (length of `means[0]`).
        expected: usize,
    },
    /// A covariance is not `d x d` (`cols` is the length of the first bad row).
    #[error("covariances[{component}] is {rows}x{cols}, expected {d}x{d}")]
    CovarianceShape {
        /// Component index.
        component: usize,
        /// Number of rows.
        rows: usize,
        /// Length of the first row that is not `d` long (or of row 0).
        cols: usize,
        /// The mixture dimension.
        d: usize,
    },
    /// An input array holds a NaN or infinity (`what` names the array, `index` its entry).
    #[error("{what}[{index}] is not finite")]
    NotFinite {
        /// Which input: "means", "covariances", "samples", "lower", "upper", "offset", "scale".
        what: &'static str,
        /// Index of the component, sample or axis holding the bad value.
        index: usize,
    },
    /// An input array has the wrong length.
    #[error("{what} has {got} entries, expected {expected}")]
    Length {
        /// Which input.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The required length.
        expected: usize,
    },
    /// A mixture or fit was asked for with zero components.
    #[error("no components")]
    NoComponents,
    /// The dimension is zero or above [`MAX_DIM`].
    #[error("dimension {d} is outside 1..=32")]
    Dimension {
        /// The dimension asked for.
        d: usize,
    },
    /// EM was given no samples.
    #[error("no samples")]
    NoSamples,
    /// EM was given fewer samples than components.
    #[error("{n} samples cannot fit {k} components")]
    TooFewSamples {
        /// Number of samples.
        n: usize,
        /// Number of components.
        k: usize,
    },
    /// A sample has a different length from `samples[0]`.
    #[error("samples[{index}] has {got} entries, expected {expected}")]
    SampleLength {
        /// Sample index.
        index: usize,
        /// Its length.
        got: usize,
        /// Length of `samples[0]`.
        expected: usize,
    },
    /// The samples' covariance plus the regularization is singular: EM has no fallback covariance.
    #[error(
        "the samples are degenerate: their covariance plus regularization is not positive-definite"
    )]
    DegenerateSamples,
    /// A fit was stopped by its cancellation token ([`FitOptions::cancel`]).
    #[error("the fit was stopped: {0}")]
    Stopped(crate::cancel::Stopped),
    /// A box bound pair is not strictly increasing.
    #[error("lower[{axis}] = {lo} is not below upper = {hi}")]
    InvalidBound {
        /// Axis index.
        axis: usize,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// A box's volume underflows or overflows, so `1/volume` is not a usable density.
    #[error("box volume {volume} is not a finite positive number")]
    BoxVolume {
        /// The computed volume.
        volume: f64,
    },
    /// The EM covariance regularization is negative or not finite.
    #[error("regularization {value} must be finite and >= 0")]
    Regularization {
        /// The value given.
        value: f64,
    },
    /// The EM convergence tolerance is negative or not finite.
    #[error("tolerance {value} must be finite and >= 0")]
    Tolerance {
        /// The value given.
        value: f64,
    },
    /// An isotropic variance is not positive and finite.
    #[error("variance {value} must be finite and > 0")]
    Variance {
        /// The value given.
        value: f64,
    },
    /// An affine scale factor is not positive and finite.
    #[error("scale[{axis}] = {value} must be finite and > 0")]
    Scale {
        /// Axis index.
        axis: usize,
        /// The value given.
        value: f64,
    },
}

/// The uniform density on a closed axis-aligned box, e.g. for plain coverage of a workspace.
#[derive(Debug, Clone, PartialEq)]
pub struct Uniform {
    lo: Vec<f64>,
    hi: Vec<f64>,
    density: f64,
}

impl Uniform {
    /// The uniform density on `[lo_0, hi_0] x ... x [lo_{d-1}, hi_{d-1}]`; needs `lo_i < hi_i`.
    pub fn new(lo: Vec<f64>, hi: Vec<f64>) -> Result<Self, DensityError> {
        if hi.len() != lo.len() {
            return Err(DensityError::Length {
                what: "upper",
                got: hi.len(),
                expected: lo.len(),
            });
        }
        if lo.is_empty() {
            return Err(DensityError::Dimension { d: 0 });
        }
        for (axis, (&l, &h)) in lo.iter().zip(&hi).enumerate() {
            if !l.is_finite() {
                return Err(DensityError::NotFinite {
                    what: "lower",
                    index: axis,
                });
            }
            if !h.is_finite() {
                return Err(DensityError::NotFinite {
                    what: "upper",
                    index: axis,
                });
            }
            if l >= h {
                return Err(DensityError::InvalidBound { axis, lo: l, hi: h });
            }
        }
        let volume: f64 = lo.iter().zip(&hi).map(|(l, h)| h - l).product();
        let density = 1.0 / volume;
        if !(volume.is_finite() && density.is_finite() && volume > 0.0) {
            return Err(DensityError::BoxVolume { volume });
        }
        Ok(Self { lo, hi, density })
    }

    /// Lower corner of the box.
    pub fn lower(&self) -> &[f64] {
        &self.lo
    }

    /// Upper corner of the box.
    pub fn upper(&self) -> &[f64] {
        &self.hi
    }
}

impl Density for Uniform {
    fn dim(&self) -> usize {
        self.lo.len()
    }

    fn pdf(&self, x: &[f64]) -> f64 {
        assert_eq!(x.len(), self.lo.len(), "Uniform::pdf: wrong dimension");
        let inside = x
            .iter()
            .zip(self.lo.iter().zip(&self.hi))
            .all(|(&v, (&l, &h))| l <= v && v <= h);
        if inside { self.density } else { 0.0 }
    }
}

/// A density given by a user closure, for targets with no closed form in this module.
#[derive(Debug, Clone)]
pub struct FnDensity<F> {
    dim: usize,
    f: F,
}

impl<F: Fn(&[f64]) -> f64 + Send + Sync> FnDensity<F> {
    /// Wraps `f` as a density on `R^dim`; `f` should be non-negative and integrate to one.
    pub fn new(dim: usize, f: F) -> Self {
        Self { dim, f }
    }
}

impl<F: Fn(&[f64]) -> f64 + Send + Sync> Density for FnDensity<F> {
    fn dim(&self) -> usize {
        self.dim
    }

    fn pdf(&self, x: &[f64]) -> f64 {
        (self.f)(x)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn uniform_is_inverse_volume_inside_and_zero_outside() {
        let u = Uniform::new(vec![0.0, -1.0], vec![2.0, 3.0]).unwrap();
        assert_eq!(
            (u.dim(), u.lower(), u.upper()),
            (2, &[0.0, -1.0][..], &[2.0, 3.0][..])
        );
        // Volume 2 * 4 = 8 is exact in binary, so 1/8 is exact: compare exactly.
        assert_eq!(u.pdf(&[1.0, 0.0]), 0.125);
        assert_eq!(u.pdf(&[0.0, 3.0]), 0.125); // closed box: boundary counts as inside
        assert_eq!(u.pdf(&[-0.1, 0.0]), 0.0);
        assert_eq!(u.pdf(&[1.0, 3.5]), 0.0);
    }

    #[test]
    fn invalid_uniform_box_is_an_error() {
        let e = |lo: Vec<f64>, hi: Vec<f64>| Uniform::new(lo, hi).unwrap_err().to_string();
        assert_eq!(
            e(vec![0.0, 1.0], vec![1.0, 1.0]),
            "lower[1] = 1 is not below upper = 1"
        );
        assert_eq!(
            e(vec![0.0], vec![1.0, 2.0]),
            "upper has 2 entries, expected 1"
        );
        assert_eq!(
            e(vec![0.0, f64::NAN], vec![1.0, 2.0]),
            "lower[1] is not finite"
        );
        assert_eq!(e(vec![], vec![]), "dimension 0 is outside 1..=32");
        assert!(matches!(
            Uniform::new(vec![0.0, 0.0], vec![1e-200, 1e-200]),
            Err(DensityError::BoxVolume { .. })
        ));
    }

    #[test]
    fn fn_density_forwards_dim_and_pdf() {
        let f = FnDensity::new(3, |x: &[f64]| x.iter().sum::<f64>());
        assert_eq!(f.dim(), 3);
        assert_eq!(f.pdf(&[1.0, 2.0, 3.5]), 6.5);
        let boxed: Box<dyn Density> = Box::new(f);
        assert_eq!(boxed.pdf(&[0.0, 0.0, 0.25]), 0.25);
    }

    // Gmm::new validation. Component 0 is always valid and component 1 carries the defect;
    // each test checks the variant and that its message names component 1.
    fn eye() -> Vec<Vec<f64>> {
        vec![vec![1.0, 0.0], vec![0.0, 1.0]]
    }

    fn two(w: [f64; 2], m1: Vec<f64>, c1: Vec<Vec<f64>>) -> DensityError {
        Gmm::new(w.to_vec(), vec![vec![0.0, 0.0], m1], vec![eye(), c1]).unwrap_err()
    }

    #[test]
    fn negative_weight_is_rejected_with_its_index() {
        let e = two([1.5, -0.5], vec![1.0, 1.0], eye());
        assert!(
            matches!(e, DensityError::InvalidWeight { index: 1, .. }),
            "{e:?}"
        );
        assert_eq!(e.to_string(), "weights[1] = -0.5 is negative or not finite");
    }

    #[test]
    fn weights_not_summing_to_one_are_rejected() {
        let e = two([0.5, 0.625], vec![1.0, 1.0], eye());
        assert_eq!(e, DensityError::WeightSum { sum: 1.125 }); // exact in binary
        assert_eq!(
            e.to_string(),
            "weights sum to 1.125, not 1 (tolerance 1e-9)"
        );
    }

    #[test]
    fn non_symmetric_covariance_is_rejected_with_its_index() {
        let e = two(
            [0.5, 0.5],
            vec![1.0, 1.0],
            vec![vec![1.0, 0.3], vec![0.2, 1.0]],
        );
        assert!(
            matches!(e, DensityError::NotSymmetric { component: 1, .. }),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "covariances[1] is not symmetric (entry [0][1])"
        );
    }

    #[test]
    fn non_positive_definite_covariance_is_rejected_with_its_index() {
        let e = two(
            [0.5, 0.5],
            vec![1.0, 1.0],
            vec![vec![1.0, 2.0], vec![2.0, 1.0]],
        );
        assert_eq!(e, DensityError::NotPositiveDefinite { component: 1 });
        assert_eq!(e.to_string(), "covariances[1] is not positive-definite");
    }

    #[test]
    fn nan_in_a_mean_is_rejected_with_its_index() {
        let e = two([0.5, 0.5], vec![1.0, f64::NAN], eye());
        assert!(
            matches!(e, DensityError::NotFinite { index: 1, .. }),
            "{e:?}"
        );
        assert_eq!(e.to_string(), "means[1] is not finite");
    }

    #[test]
    fn wrong_mean_length_is_rejected_with_its_index() {
        let e = two([0.5, 0.5], vec![1.0, 1.0, 1.0], eye());
        assert!(
            matches!(e, DensityError::MeanLength { component: 1, .. }),
            "{e:?}"
        );
        assert_eq!(e.to_string(), "means[1] has 3 entries, expected 2");
    }

    #[test]
    fn wrong_covariance_shape_is_rejected_with_its_index() {
        let e = two(
            [0.5, 0.5],
            vec![1.0, 1.0],
            vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0]],
        );
        assert!(
            matches!(e, DensityError::CovarianceShape { component: 1, .. }),
            "{e:?}"
        );
        assert_eq!(e.to_string(), "covariances[1] is 2x3, expected 2x2");
        let e = two([0.5, 0.5], vec![1.0, 1.0], vec![vec![1.0]]);
        assert_eq!(e.to_string(), "covariances[1] is 1x1, expected 2x2");
    }

    #[test]
    fn no_components_is_rejected() {
        let e = Gmm::new(vec![], vec![], vec![]).unwrap_err();
        assert_eq!(e, DensityError::NoComponents);
    }

    #[test]
    fn dimension_above_32_is_rejected() {
        let e = Gmm::isotropic(vec![1.0], vec![vec![0.0; 33]], 1.0).unwrap_err();
        assert_eq!(e, DensityError::Dimension { d: 33 });
    }
}
