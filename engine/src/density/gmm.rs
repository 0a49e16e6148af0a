//! Gaussian mixture with full covariances, precomputed for fast allocation-free evaluation.

use super::{Density, DensityError, MAX_DIM};
use crate::rng::Rng;

/// Relative symmetry tolerance: `|S_ij - S_ji| <= SYM_RTOL * max |S|`.
const SYM_RTOL: f64 = 1e-9;
/// A Cholesky pivot must exceed this fraction of its diagonal entry, so that numerically
/// singular covariances (correlation condition number above ~1e13) are rejected.
const PIVOT_RTOL: f64 = 1e-13;
/// Tolerance on the sum of the weights.
const WEIGHT_SUM_TOL: f64 = 1e-9;

/// A Gaussian mixture `sum_c w_c N(mu_c, Sigma_c)`: the usual ergodic-control reference density.
#[derive(Debug, Clone)]
pub struct Gmm {
    d: usize,
    weights: Vec<f64>,
    means: Vec<Vec<f64>>,
    covariances: Vec<Vec<Vec<f64>>>,
    /// Means flattened, `k * d`.
    flat_means: Vec<f64>,
    /// Cholesky factors, packed lower-triangular row-major, `k * d(d+1)/2`.
    chol: Vec<f64>,
    /// `1 / L_ii`, `k * d`.
    inv_diag: Vec<f64>,
    /// `-0.5 log det(2 pi Sigma_c)`.
    log_norm: Vec<f64>,
    /// `log w_c - 0.5 log det(2 pi Sigma_c)`.
    log_term0: Vec<f64>,
}

/// Appends the packed lower Cholesky factor of `cov` (row-major) to `out`; false if not
/// numerically positive-definite.
fn cholesky_packed(cov: &[Vec<f64>], d: usize, out: &mut Vec<f64>) -> bool {
    let base = out.len();
    let at = |i: usize, j: usize| base + i * (i + 1) / 2 + j;
    out.resize(base + d * (d + 1) / 2, 0.0);
    for i in 0..d {
        for j in 0..=i {
            let mut s = cov[i][j];
            for k in 0..j {
                s -= out[at(i, k)] * out[at(j, k)];
            }
            if i == j {
                if !(s.is_finite() && s > PIVOT_RTOL * cov[i][i].abs()) {
                    return false;
                }
                out[at(i, i)] = s.sqrt();
            } else {
                out[at(i, j)] = s / out[at(j, j)];
            }
        }
    }
    true
}

impl Gmm {
    /// A validated mixture: weights >= 0 summing to 1, finite means of one length `d` in
    /// `1..=32`, `d x d` symmetric positive-definite covariances.
    pub fn new(
        weights: Vec<f64>,
        means: Vec<Vec<f64>>,
        covariances: Vec<Vec<Vec<f64>>>,
    ) -> Result<Self, DensityError> {
        let k = weights.len();
        if k == 0 && means.is_empty() && covariances.is_empty() {
            return Err(DensityError::NoComponents);
        }
        if means.len() != k || covariances.len() != k {
            return Err(DensityError::ComponentCount {
                weights: k,
                means: means.len(),
                covariances: covariances.len(),
            });
        }
        for (index, &value) in weights.iter().enumerate() {
            if !(value.is_finite() && value >= 0.0) {
                return Err(DensityError::InvalidWeight { index, value });
            }
        }
        let sum: f64 = weights.iter().sum();
        if (sum - 1.0).abs() > WEIGHT_SUM_TOL {
            return Err(DensityError::WeightSum { sum });
        }
        let d = means[0].len();
        if d == 0 || d > MAX_DIM {
            return Err(DensityError::Dimension { d });
        }
        for (component, m) in means.iter().enumerate() {
            if m.len() != d {
                return Err(DensityError::MeanLength {
                    component,
                    got: m.len(),
                    expected: d,
                });
            }
            if m.iter().any(|v| !v.is_finite()) {
                return Err(DensityError::NotFinite {
                    what: "means",
                    index: component,
                });
            }
        }
        let tri = d * (d + 1) / 2;
        let mut chol = Vec::with_capacity(k * tri);
        let mut inv_diag = Vec::with_capacity(k * d);
        let (mut log_norm, mut log_term0) = (Vec::with_capacity(k), Vec::with_capacity(k));
        let ln_2pi = (2.0 * std::f64::consts::PI).ln();
        for (component, cov) in covariances.iter().enumerate() {
            let bad_row = cov.iter().find(|r| r.len() != d);
            if cov.len() != d || bad_row.is_some() {
                let cols = bad_row.or(cov.first()).map_or(0, Vec::len);
                return Err(DensityError::CovarianceShape {
                    component,
                    rows: cov.len(),
                    cols,
                    d,
                });
            }
            if cov.iter().flatten().any(|v| !v.is_finite()) {
                return Err(DensityError::NotFinite {
                    what: "covariances",
                    index: component,
                });
            }
            let scale = cov.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
            for row in 0..d {
                for col in row + 1..d {
                    if (cov[row][col] - cov[col][row]).abs() > SYM_RTOL * scale {
                        return Err(DensityError::NotSymmetric {
                            component,
                            row,
                            col,
                        });
                    }
                }
            }
            let start = chol.len();
            if !cholesky_packed(cov, d, &mut chol) {
                return Err(DensityError::NotPositiveDefinite { component });
            }
            let mut log_det = 0.0;
            for i in 0..d {
                let lii = chol[start + i * (i + 1) / 2 + i];
                log_det += 2.0 * lii.ln();
                inv_diag.push(1.0 / lii);
            }
            log_norm.push(-0.5 * (d as f64 * ln_2pi + log_det));
            log_term0.push(weights[component].ln() + log_norm[component]);
        }
        Ok(Self {
            d,
            flat_means: means.iter().flatten().copied().collect(),
            weights,
            means,
            covariances,
            chol,
            inv_diag,
            log_norm,
            log_term0,
        })
    }

    /// A mixture of spherical components `N(mu_c, variance * I)`, handy for benchmarks.
    pub fn isotropic(
        weights: Vec<f64>,
        means: Vec<Vec<f64>>,
        variance: f64,
    ) -> Result<Self, DensityError> {
        if !(variance.is_finite() && variance > 0.0) {
            return Err(DensityError::Variance { value: variance });
        }
        let d = means.first().map_or(0, Vec::len);
        let mut cov = vec![vec![0.0; d]; d];
        (0..d).for_each(|i| cov[i][i] = variance);
        let covariances = vec![cov; means.len()];
        Self::new(weights, means, covariances)
    }

    /// Dimension of the space the mixture lives in.
    pub fn dim(&self) -> usize {
        self.d
    }

    /// Number of mixture components.
    pub fn n_components(&self) -> usize {
        self.weights.len()
    }

    /// Mixture weights, one per component.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Component means.
    pub fn means(&self) -> &[Vec<f64>] {
        &self.means
    }

    /// Covariance of component `c` as given (rows of length `dim`).
    pub fn covariance(&self, c: usize) -> &[Vec<f64>] {
        &self.covariances[c]
    }

    /// `-0.5 (x - mu_c)^T Sigma_c^{-1} (x - mu_c)` by forward substitution in a stack buffer.
    #[inline]
    fn half_quad(&self, c: usize, x: &[f64]) -> f64 {
        let d = self.d;
        debug_assert_eq!(x.len(), d, "Gmm: point has the wrong dimension");
        let tri = d * (d + 1) / 2;
        let mu = &self.flat_means[c * d..(c + 1) * d];
        let l = &self.chol[c * tri..(c + 1) * tri];
        let inv = &self.inv_diag[c * d..(c + 1) * d];
        let mut z = [0.0f64; MAX_DIM];
        let mut q = 0.0;
        let mut row = 0;
        for i in 0..d {
            let mut s = x[i] - mu[i];
            for (a, b) in l[row..row + i].iter().zip(&z[..i]) {
                s -= a * b;
            }
            let zi = s * inv[i];
            z[i] = zi;
            q += zi * zi;
            row += i + 1;
        }
        -0.5 * q
    }

    /// `log(w_c N(x; mu_c, Sigma_c))`, shared by `log_pdf` and the EM E-step.
    #[inline]
    pub(super) fn log_term(&self, c: usize, x: &[f64]) -> f64 {
        self.log_term0[c] + self.half_quad(c, x)
    }

    /// Density of component `c` alone at `x` (without its weight).
    pub fn component_pdf(&self, c: usize, x: &[f64]) -> f64 {
        assert_eq!(x.len(), self.d, "Gmm::component_pdf: wrong dimension");
        (self.log_norm[c] + self.half_quad(c, x)).exp()
    }

    /// Log of the mixture density, by a streaming log-sum-exp (`-inf` in far tails, never NaN
    /// for finite `x`); allocation-free.
    pub fn log_pdf(&self, x: &[f64]) -> f64 {
        assert_eq!(x.len(), self.d, "Gmm::log_pdf: wrong dimension");
        let mut m = f64::NEG_INFINITY;
        let mut s = 0.0;
        for c in 0..self.weights.len() {
            let t = self.log_term(c, x);
            if t == f64::NEG_INFINITY {
                continue;
            }
            if t <= m {
                s += (t - m).exp();
            } else {
                s = s * (m - t).exp() + 1.0;
                m = t;
            }
        }
        if s > 0.0 {
            m + s.ln()
        } else {
            f64::NEG_INFINITY
        }
    }

    /// `n` independent draws: a component by weight, then `mu + L z` with `z ~ N(0, I)`.
    pub fn sample(&self, rng: &mut Rng, n: usize) -> Vec<Vec<f64>> {
        let (d, tri) = (self.d, self.d * (self.d + 1) / 2);
        let last = self.weights.iter().rposition(|&w| w > 0.0).unwrap_or(0);
        let mut z = [0.0f64; MAX_DIM];
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            let (u, mut acc) = (rng.uniform(), 0.0);
            let picked = self.weights.iter().position(|&w| {
                acc += w;
                u < acc && w > 0.0
            });
            let c = picked.unwrap_or(last);
            z[..d].iter_mut().for_each(|zi| *zi = rng.normal());
            let l = &self.chol[c * tri..(c + 1) * tri];
            let mut x = self.means[c].clone();
            for (i, xi) in x.iter_mut().enumerate() {
                let row = &l[i * (i + 1) / 2..=i * (i + 1) / 2 + i];
                *xi += row.iter().zip(&z).map(|(a, b)| a * b).sum::<f64>();
            }
            out.push(x);
        }
        out
    }

    /// The same mixture after the affine change of variables y_i = (x_i - offset_i) / scale_i
    /// (scale_i > 0), i.e. the density of y: means `(mu - offset) / scale`, covariances
    /// `Sigma_ij / (scale_i scale_j)`, so `p_y(y) = p_x(x) * prod(scale)`.
    pub fn affine(&self, offset: &[f64], scale: &[f64]) -> Result<Gmm, DensityError> {
        let d = self.d;
        for (what, v) in [("offset", offset), ("scale", scale)] {
            if v.len() != d {
                let got = v.len();
                return Err(DensityError::Length {
                    what,
                    got,
                    expected: d,
                });
            }
        }
        if let Some(index) = offset.iter().position(|v| !v.is_finite()) {
            return Err(DensityError::NotFinite {
                what: "offset",
                index,
            });
        }
        if let Some(axis) = scale.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(DensityError::Scale {
                axis,
                value: scale[axis],
            });
        }
        let (mut means, mut covariances) = (self.means.clone(), self.covariances.clone());
        for m in &mut means {
            (0..d).for_each(|i| m[i] = (m[i] - offset[i]) / scale[i]);
        }
        for cov in &mut covariances {
            for i in 0..d {
                (0..d).for_each(|j| cov[i][j] /= scale[i] * scale[j]);
            }
        }
        Gmm::new(self.weights.clone(), means, covariances)
    }
}

impl Density for Gmm {
    fn dim(&self) -> usize {
        self.d
    }

    fn pdf(&self, x: &[f64]) -> f64 {
        self.log_pdf(x).exp()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn two_component() -> Gmm {
        let c0 = vec![vec![0.5, 0.2], vec![0.2, 0.8]];
        let c1 = vec![vec![1.5, -0.6], vec![-0.6, 0.7]];
        let means = vec![vec![-1.0, 0.5], vec![2.0, -1.0]];
        Gmm::new(vec![0.3, 0.7], means, vec![c0, c1]).unwrap()
    }

    #[test]
    fn one_component_2d_pdf_equals_closed_form_bivariate_normal() {
        let (m1, m2, s1, s2, rho) = (0.3, -0.7, 1.3, 0.6, 0.45);
        let cov = vec![vec![s1 * s1, rho * s1 * s2], vec![rho * s1 * s2, s2 * s2]];
        let g = Gmm::new(vec![1.0], vec![vec![m1, m2]], vec![cov]).unwrap();
        for (x, y) in [
            (0.3, -0.7),
            (1.0, 0.0),
            (-2.0, -1.5),
            (2.5, 0.4),
            (-1.0, 0.2),
        ] {
            let (u, v, r) = ((x - m1) / s1, (y - m2) / s2, 1.0 - rho * rho);
            let q = (u * u - 2.0 * rho * u * v + v * v) / r;
            let exact = (-0.5 * q).exp() / (2.0 * std::f64::consts::PI * s1 * s2 * r.sqrt());
            // Both sides round a handful of operations on O(1) values; with q <= ~12 the
            // exponent's rounding error (~q * 1e-16) stays far below 1e-14 relative.
            for got in [g.pdf(&[x, y]), g.component_pdf(0, &[x, y])] {
                assert!(
                    (got - exact).abs() <= 1e-14 * exact,
                    "({x},{y}): {got} vs {exact}"
                );
            }
        }
    }

    #[test]
    fn pdf_integrates_to_one_over_a_wide_box_by_midpoint_rule() {
        let g = two_component();
        // Box [-8, 10] x [-7, 7] covers every component by > 7 standard deviations (tail
        // mass < 1e-11); h = 0.03 with standard deviations >= 0.5 bounds the midpoint error
        // by h^2/24 * int|f''| ~ 1e-4 (in practice far smaller: the rule is spectrally accurate).
        let (n1, n2) = (600, 467);
        let (h1, h2) = (18.0 / n1 as f64, 14.0 / n2 as f64);
        let mut total = 0.0;
        for i in 0..n1 {
            for j in 0..n2 {
                let x = [-8.0 + (i as f64 + 0.5) * h1, -7.0 + (j as f64 + 0.5) * h2];
                total += g.pdf(&x) * h1 * h2;
            }
        }
        assert!((total - 1.0).abs() < 1e-4, "integral {total}");
    }

    #[test]
    fn far_tails_give_zero_or_tiny_finite_never_nan() {
        let g = two_component();
        for v in [40.0, 1e3, 1e10, 1e160, 1e300, f64::MAX, -f64::MAX] {
            for x in [[v, 0.0], [0.0, v], [v, -v]] {
                let p = g.pdf(&x);
                assert!(!p.is_nan() && !g.log_pdf(&x).is_nan(), "NaN at {x:?}");
                assert!(!g.component_pdf(1, &x).is_nan(), "NaN at {x:?}");
                // 40 units out every quadratic form exceeds 1500, so p < e^-750 < 1e-300.
                assert!(p == 0.0 || (p > 0.0 && p < 1e-300), "{p} at {x:?}");
            }
        }
    }

    #[test]
    fn affine_density_equals_original_times_prod_scale_at_mapped_points() {
        let g = two_component();
        let (offset, scale) = ([0.5, -2.0], [2.0, 0.25]);
        let t = g.affine(&offset, &scale).unwrap();
        let jac: f64 = scale.iter().product();
        for x in [[0.0, 0.0], [-1.0, 0.5], [2.5, -1.5], [1.0, 1.0]] {
            let y = [(x[0] - offset[0]) / scale[0], (x[1] - offset[1]) / scale[1]];
            let (py, px) = (t.pdf(&y), g.pdf(&x));
            // Same algebra on rescaled inputs: agreement to rounding, 1e-12 relative.
            assert!((py - px * jac).abs() <= 1e-12 * py, "{py} vs {}", px * jac);
        }
        let e = g.affine(&offset, &[1.0, 0.0]).unwrap_err();
        assert_eq!(e.to_string(), "scale[1] = 0 must be finite and > 0");
    }

    #[test]
    fn sample_mean_and_covariance_of_200k_match_the_mixture() {
        let g = two_component();
        let (n, nf) = (200_000, 200_000.0);
        let xs = g.sample(&mut Rng::new(42), n);
        assert!(xs.iter().all(|x| x.len() == 2));
        // Exact mixture moments: mean and E[x x^T].
        let (mut mean, mut second) = ([0.0; 2], [[0.0; 2]; 2]);
        for c in 0..2 {
            let (w, m, s) = (g.weights()[c], &g.means()[c], g.covariance(c));
            for i in 0..2 {
                mean[i] += w * m[i];
                (0..2).for_each(|j| second[i][j] += w * (s[i][j] + m[i] * m[j]));
            }
        }
        for i in 0..2 {
            let smean = xs.iter().map(|x| x[i]).sum::<f64>() / nf;
            let var = second[i][i] - mean[i] * mean[i];
            // 6 standard errors of the mean: a false failure has probability ~1e-9.
            assert!(
                (smean - mean[i]).abs() < 6.0 * (var / nf).sqrt(),
                "mean[{i}]"
            );
            for j in 0..2 {
                let cov = second[i][j] - mean[i] * mean[j];
                let p: Vec<f64> = xs
                    .iter()
                    .map(|x| (x[i] - mean[i]) * (x[j] - mean[j]))
                    .collect();
                let pm = p.iter().sum::<f64>() / nf;
                let pv = p.iter().map(|v| (v - pm) * (v - pm)).sum::<f64>() / nf;
                // Standard error of the covariance estimate, estimated from the samples; 6 se.
                let se = (pv / nf).sqrt();
                assert!(
                    (pm - cov).abs() < 6.0 * se,
                    "cov[{i}][{j}] {pm} vs {cov} (se {se})"
                );
            }
        }
    }
}
