//! The box domain and the cosine basis on it.
//!
//! The engine works on the unit box [0, 1]^d. On [0, 1] the basis is
//! f_k(y) = h_k cos(pi k y), k = 0..K-1, with h_0 = 1 and h_k = sqrt(2): orthonormal and
//! complete (Neumann) on the interval, so a density and its mirror image have different
//! coefficients (the paper's `2 pi (k-1) x / L` needs L to be twice the domain for that).

use super::SpectralError;

/// An axis-aligned box [lower, upper] and the affine map to and from [0, 1]^d.
#[derive(Debug, Clone, PartialEq)]
pub struct Domain {
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl Domain {
    /// A box; every axis must be finite with lower < upper.
    pub fn new(lower: Vec<f64>, upper: Vec<f64>) -> Result<Self, SpectralError> {
        if lower.len() != upper.len() || lower.is_empty() {
            return Err(SpectralError::Dimension {
                what: "domain upper",
                expected: lower.len(),
                got: upper.len(),
            });
        }
        for (axis, (&lo, &hi)) in lower.iter().zip(&upper).enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(SpectralError::BadDomain { axis, lo, hi });
            }
        }
        Ok(Self { lower, upper })
    }

    /// The unit box of dimension d.
    pub fn unit(d: usize) -> Self {
        Self {
            lower: vec![0.0; d],
            upper: vec![1.0; d],
        }
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.lower.len()
    }

    /// Lower corner.
    pub fn lower(&self) -> &[f64] {
        &self.lower
    }

    /// Upper corner.
    pub fn upper(&self) -> &[f64] {
        &self.upper
    }

    /// Side length of axis i.
    pub fn length(&self, i: usize) -> f64 {
        self.upper[i] - self.lower[i]
    }

    /// Side lengths.
    pub fn lengths(&self) -> Vec<f64> {
        (0..self.dim()).map(|i| self.length(i)).collect()
    }

    /// Volume of the box.
    pub fn volume(&self) -> f64 {
        (0..self.dim()).map(|i| self.length(i)).product()
    }

    /// Maps a point of the box to [0, 1]^d.
    pub fn to_unit(&self, x: &[f64], y: &mut [f64]) {
        for i in 0..self.dim() {
            y[i] = (x[i] - self.lower[i]) / self.length(i);
        }
    }

    /// Maps a point of [0, 1]^d to the box.
    pub fn from_unit(&self, y: &[f64], x: &mut [f64]) {
        for i in 0..self.dim() {
            x[i] = self.lower[i] + y[i] * self.length(i);
        }
    }

    /// Whether x lies in the box (boundary included).
    pub fn contains(&self, x: &[f64]) -> bool {
        x.len() == self.dim()
            && x.iter()
                .zip(self.lower.iter().zip(&self.upper))
                .all(|(v, (lo, hi))| v >= lo && v <= hi)
    }
}

/// The cosine basis on [0, 1]^d with K_i functions along axis i.
#[derive(Debug, Clone, PartialEq)]
pub struct CosineBasis {
    k: Vec<usize>,
}

impl CosineBasis {
    /// K_i basis functions per axis, each in 1..=256.
    pub fn new(k: Vec<usize>) -> Result<Self, SpectralError> {
        if k.is_empty() {
            return Err(SpectralError::OutOfRange {
                what: "number of dimensions",
                value: 0,
                range: ">= 1",
            });
        }
        for &ki in &k {
            if ki == 0 || ki > 256 {
                return Err(SpectralError::OutOfRange {
                    what: "basis.k",
                    value: ki,
                    range: "1..=256",
                });
            }
        }
        Ok(Self { k })
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.k.len()
    }

    /// Functions per axis.
    pub fn sizes(&self) -> &[usize] {
        &self.k
    }

    /// Normalisation h_k making the basis orthonormal on [0, 1].
    pub fn h(k: usize) -> f64 {
        if k == 0 {
            1.0
        } else {
            std::f64::consts::SQRT_2
        }
    }

    /// f_k(y) for k = 0..phi.len() (allocation-free, Chebyshev recurrence).
    pub fn eval(y: f64, phi: &mut [f64]) {
        let theta = std::f64::consts::PI * y;
        let c1 = theta.cos();
        let (mut cm, mut c) = (c1, 1.0); // cos(-theta), cos(0)
        for (k, p) in phi.iter_mut().enumerate() {
            *p = Self::h(k) * c;
            let next = 2.0 * c1 * c - cm;
            cm = c;
            c = next;
        }
    }

    /// f_k(y) and f_k'(y) = -h_k pi k sin(pi k y) (allocation-free).
    pub fn eval_with_derivative(y: f64, phi: &mut [f64], dphi: &mut [f64]) {
        let theta = std::f64::consts::PI * y;
        let (s1, c1) = theta.sin_cos();
        let (mut cm, mut c) = (c1, 1.0);
        let (mut sm, mut s) = (-s1, 0.0);
        for k in 0..phi.len() {
            let h = Self::h(k);
            phi[k] = h * c;
            dphi[k] = -h * std::f64::consts::PI * k as f64 * s;
            let cn = 2.0 * c1 * c - cm;
            let sn = 2.0 * c1 * s - sm;
            cm = c;
            c = cn;
            sm = s;
            s = sn;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::gauss_legendre_unit;

    #[test]
    fn basis_is_orthonormal_and_derivative_is_right() {
        let k = 12;
        let (x, w) = gauss_legendre_unit(40); // exact for trig polynomials of this degree to 1e-15
        let mut gram = vec![0.0; k * k];
        let mut phi = vec![0.0; k];
        for (xi, wi) in x.iter().zip(&w) {
            CosineBasis::eval(*xi, &mut phi);
            for a in 0..k {
                for b in 0..k {
                    gram[a * k + b] += wi * phi[a] * phi[b];
                }
            }
        }
        for a in 0..k {
            for b in 0..k {
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((gram[a * k + b] - want).abs() < 1e-13, "({a},{b})");
            }
        }
        let (mut p, mut dp) = (vec![0.0; k], vec![0.0; k]);
        for y in [0.0, 0.13, 0.5, 0.77, 1.0] {
            CosineBasis::eval_with_derivative(y, &mut p, &mut dp);
            for kk in 0..k {
                let want = CosineBasis::h(kk) * (std::f64::consts::PI * kk as f64 * y).cos();
                assert!((p[kk] - want).abs() < 1e-13);
                let dwant = -CosineBasis::h(kk)
                    * std::f64::consts::PI
                    * kk as f64
                    * (std::f64::consts::PI * kk as f64 * y).sin();
                assert!((dp[kk] - dwant).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn domain_maps_round_trip_and_validate() {
        let d = Domain::new(vec![-1.0, 2.0], vec![1.0, 6.0]).unwrap();
        let mut y = [0.0; 2];
        let mut x = [0.0; 2];
        d.to_unit(&[0.0, 3.0], &mut y);
        assert_eq!(y, [0.5, 0.25]);
        d.from_unit(&y, &mut x);
        assert_eq!(x, [0.0, 3.0]);
        assert!(Domain::new(vec![0.0], vec![0.0]).is_err());
        assert!(Domain::new(vec![0.0], vec![f64::NAN]).is_err());
        assert!(CosineBasis::new(vec![0]).is_err());
    }
}
