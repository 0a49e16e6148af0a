//! 2D marginals of a density given by its cosine coefficients in TT form, for looking at
//! coverage: the reference's (from W-hat) beside the trajectory's time-averaged statistics
//! (from W(t)), side by side as images.
//!
//! With the orthonormal basis f_k on the unit box, integrating f_k over [0, 1] gives 1 for
//! k = 0 and 0 otherwise; so the marginal on axes (i, j) keeps the coefficients whose other
//! indices are all 0, and is evaluated on a grid as a K_i x K_j cosine series.

use ergodic_engine::spectral::CosineBasis;
use ergodic_engine::tt::{TensorTrain, TtError};

/// The marginal's coefficient matrix on axes `i < j`, row-major `K_i x K_j`.
pub fn marginal_coefficients(
    coeffs: &TensorTrain,
    i: usize,
    j: usize,
) -> Result<Vec<f64>, TtError> {
    let d = coeffs.ndim();
    if !(i < j && j < d) {
        return Err(TtError::BadMode {
            mode: j,
            what: format!("need axes i < j < {d}, got ({i}, {j})"),
        });
    }
    let shape = coeffs.shape();
    let mut t = coeffs.clone();
    // Highest modes first, so the indices of the ones left do not move.
    for m in (0..d).rev().filter(|&m| m != i && m != j) {
        let mut e0 = vec![0.0; shape[m]];
        e0[0] = 1.0;
        t = t.contract_mode(m, &e0)?;
    }
    let (ki, kj) = (shape[i], shape[j]);
    let mut out = vec![0.0; ki * kj];
    for p in 0..ki {
        for q in 0..kj {
            out[p * kj + q] = t.eval(&[p, q])?;
        }
    }
    Ok(out)
}

/// The marginal density on an `n x n` grid of cell centres over the unit square, row `a` at
/// y_i = (a + 1/2)/n, column `b` at y_j = (b + 1/2)/n.
pub fn marginal_grid(m: &[f64], ki: usize, kj: usize, n: usize) -> Vec<f64> {
    let eval_axis = |k: usize| -> Vec<Vec<f64>> {
        (0..n)
            .map(|a| {
                let mut phi = vec![0.0; k];
                CosineBasis::eval((a as f64 + 0.5) / n as f64, &mut phi);
                phi
            })
            .collect()
    };
    let (fi, fj) = (eval_axis(ki), eval_axis(kj));
    let mut out = vec![0.0; n * n];
    for a in 0..n {
        for b in 0..n {
            let mut s = 0.0;
            for p in 0..ki {
                for q in 0..kj {
                    s += m[p * kj + q] * fi[a][p] * fj[b][q];
                }
            }
            out[a * n + b] = s;
        }
    }
    out
}

/// Maps values to RGB bytes on a dark-to-bright scale, 0 to `max` (negative values of a
/// truncated series show as 0).
pub fn colorize(values: &[f64], max: f64) -> Vec<u8> {
    const STOPS: [[f64; 3]; 5] = [
        [0.0, 0.0, 4.0],
        [87.0, 16.0, 110.0],
        [188.0, 55.0, 84.0],
        [249.0, 142.0, 9.0],
        [252.0, 255.0, 164.0],
    ];
    let mut out = Vec::with_capacity(values.len() * 3);
    for &v in values {
        let t = if max > 0.0 {
            (v / max).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let x = t * (STOPS.len() - 1) as f64;
        let k = (x.floor() as usize).min(STOPS.len() - 2);
        let f = x - k as f64;
        for c in 0..3 {
            out.push((STOPS[k][c] * (1.0 - f) + STOPS[k + 1][c] * f).round() as u8);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use ergodic_engine::tt::{Truncation, ravel};

    /// A random full tensor as a TT (exact TT-SVD), and the same marginal by direct sums.
    #[test]
    fn marginal_matches_the_full_tensor() {
        let shape = [3usize, 4, 2, 5];
        let n: usize = shape.iter().product();
        let data: Vec<f64> = (0..n).map(|i| ((i * 37 % 11) as f64 - 5.0) / 7.0).collect();
        let tt = TensorTrain::from_full(&data, &shape, Truncation::tolerance(1e-14)).unwrap();
        let m = marginal_coefficients(&tt, 1, 3).unwrap();
        for p in 0..4 {
            for q in 0..5 {
                let want = data[ravel(&[0, p, 0, q], &shape)];
                // TT-SVD at 1e-14 reproduces the tensor to rounding.
                assert!((m[p * 5 + q] - want).abs() < 1e-12, "({p},{q})");
            }
        }
        assert!(marginal_coefficients(&tt, 2, 1).is_err());
        assert!(marginal_coefficients(&tt, 1, 4).is_err());
    }

    #[test]
    fn uniform_coefficients_give_a_flat_unit_marginal() {
        // The uniform density on the unit box has W_0 = 1 and every other coefficient 0.
        let mut e = vec![vec![0.0; 6]; 3];
        for v in &mut e {
            v[0] = 1.0;
        }
        let tt = TensorTrain::rank1(&e).unwrap();
        let m = marginal_coefficients(&tt, 0, 2).unwrap();
        let g = marginal_grid(&m, 6, 6, 8);
        assert!(g.iter().all(|v| (v - 1.0).abs() < 1e-12));
    }

    #[test]
    fn colors_run_from_dark_to_bright() {
        let c = colorize(&[-1.0, 0.0, 0.5, 1.0, 2.0], 1.0);
        assert_eq!(&c[..3], &[0, 0, 4]);
        assert_eq!(&c[3..6], &[0, 0, 4]);
        assert_eq!(&c[9..12], &[252, 255, 164]);
        assert_eq!(&c[12..15], &[252, 255, 164]);
    }
}
