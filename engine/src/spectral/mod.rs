//! The spectral side of ergodic control: Gauss-Legendre quadrature, the cosine basis on a
//! box, the weights Lambda, the reference coefficients W-hat (dense and in TT form), and W-hat
//! after a sensor saw nothing (negative information).

mod absence;
mod basis;
mod coeffs;
mod lambda;
mod quadrature;
mod resolution;

pub use absence::{
    Absence, MIN_MASS_LEFT, MIN_SIGMA_FRACTION, absence_dense, absence_tt, footprint_matrix,
};
pub use basis::{CosineBasis, Domain};
pub use coeffs::{
    CoefficientReport, closed_form_coefficient, dense_closed_form, dense_quadrature,
    method1_closed_form, method2_quadrature, unnormalised_cores,
};
pub use lambda::{lambda_dense, lambda_entry, lambda_power_tt, lambda_tt};
pub use quadrature::{gauss_legendre, gauss_legendre_unit};
pub use resolution::{Marginals, Resolution};

use thiserror::Error;

/// What can go wrong setting up the spectral objects.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SpectralError {
    /// A size is zero or too large.
    #[error("{what} = {value} is out of range ({range})")]
    OutOfRange {
        /// The quantity.
        what: &'static str,
        /// Its value.
        value: usize,
        /// The allowed range.
        range: &'static str,
    },
    /// The box is degenerate or not finite.
    #[error("domain axis {axis}: lower {lo} must be finite and below upper {hi}")]
    BadDomain {
        /// Axis index.
        axis: usize,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// Dimensions of two inputs disagree.
    #[error("{what}: expected {expected} dimensions, got {got}")]
    Dimension {
        /// What disagrees.
        what: &'static str,
        /// Expected dimension.
        expected: usize,
        /// Given dimension.
        got: usize,
    },
    /// The density has no mass on the box (at the quadrature nodes).
    #[error("the reference density has no mass on the domain (integral {0:e})")]
    NoMass(f64),
    /// A dense computation would need more memory than allowed.
    #[error("a dense {what} needs {needed} bytes, over the limit of {limit} bytes")]
    TooLarge {
        /// What would be allocated.
        what: &'static str,
        /// Bytes needed.
        needed: u128,
        /// Bytes allowed.
        limit: u128,
    },
    /// A look that saw nothing has a bad field (`center`, `sigma[1]`, `p_detect`...).
    #[error("absence {field} = {value}: {why}")]
    Absence {
        /// The field, as a request names it.
        field: String,
        /// Its value, printed.
        value: String,
        /// What is wrong.
        why: String,
    },
    /// The reference density could not be mapped to the unit box.
    #[error("reference: {0}")]
    Reference(String),
    /// A tensor-train operation failed.
    #[error(transparent)]
    Tt(#[from] crate::tt::TtError),
}
