//! Reference coefficients W-hat_k = integral of P(y) prod_i f_{k_i}(y_i) over [0, 1]^d.
//!
//! Method 2 (the default, any density): TT-cross of P at the Gauss-Legendre nodes, then each
//! core contracted with the weighted basis (paper eq. 8). Method 1 (mixtures): TT-cross over k
//! of a Gaussian's closed-form cosine transform (exact when the tails outside the box are
//! negligible). Dense versions of both serve as references for small d.

use super::{CosineBasis, SpectralError, gauss_legendre_unit};
use crate::cancel::{Cancel, Stopped};
use crate::density::Gmm;
use crate::tt::{CrossOptions, CrossReport, TensorTrain, Truncation, cross};

/// How a TT of coefficients was obtained.
#[derive(Debug, Clone)]
pub struct CoefficientReport {
    /// The cross run (over nodes for method 2, over frequencies for method 1).
    pub cross: CrossReport,
    /// Integral of the density over the box before normalisation (1 for method 1).
    pub mass: f64,
}

/// Method 2: W-hat in TT form from a density on [0, 1]^d, normalised to mass 1 on the box.
/// `nodes` Gauss-Legendre points per axis; the result is rounded to `opts.tolerance`.
pub fn method2_quadrature(
    density: &(dyn Fn(&[f64]) -> f64 + Sync),
    basis: &CosineBasis,
    nodes: usize,
    opts: &CrossOptions,
) -> Result<(TensorTrain, CoefficientReport), SpectralError> {
    let d = basis.dim();
    check_nodes(nodes)?;
    let (x, w) = gauss_legendre_unit(nodes);
    let shape = vec![nodes; d];
    let mut y = vec![0.0; d];
    let (p, rep) = cross(
        &shape,
        |pts, out| {
            for (o, j) in out.iter_mut().zip(pts.chunks_exact(d)) {
                for (yi, &ji) in y.iter_mut().zip(j) {
                    *yi = x[ji];
                }
                *o = density(&y);
            }
        },
        opts,
    )?;
    let mass = p.contract_all(&vec![w.clone(); d])?;
    if !(mass.is_finite() && mass > 0.0) {
        return Err(SpectralError::NoMass(mass));
    }
    let mut what = p.scaled(1.0 / mass);
    for (i, &k) in basis.sizes().iter().enumerate() {
        what = what.apply_mode_matrix(i, &weighted_basis(&x, &w, k), k)?;
    }
    let what = what.round(Truncation::tolerance(opts.tolerance))?;
    Ok((what, CoefficientReport { cross: rep, mass }))
}

/// The matrix M[k, j] = w_j f_k(x_j) taking node values to coefficients along one axis.
fn weighted_basis(x: &[f64], w: &[f64], k: usize) -> Vec<f64> {
    let n = x.len();
    let mut m = vec![0.0; k * n];
    let mut phi = vec![0.0; k];
    for (j, (&xj, &wj)) in x.iter().zip(w).enumerate() {
        CosineBasis::eval(xj, &mut phi);
        for kk in 0..k {
            m[kk * n + j] = wj * phi[kk];
        }
    }
    m
}

fn check_nodes(nodes: usize) -> Result<(), SpectralError> {
    if nodes == 0 || nodes > 512 {
        return Err(SpectralError::OutOfRange {
            what: "basis.quadrature",
            value: nodes,
            range: "1..=512",
        });
    }
    Ok(())
}

/// The closed-form coefficient of a mixture on [0, 1]^d at frequency k (integral over R^d;
/// equal to the box integral when the tails outside the box are negligible). Uses
/// prod cos(a_i) = 2^-m sum_s cos(s . a) and E cos(w . y) = cos(w . mu) exp(-w'Sw/2); the
/// 2^(m-1) sign patterns over the m nonzero frequencies are summed.
pub fn closed_form_coefficient(gmm: &Gmm, k: &[usize]) -> f64 {
    // Without a token nothing stops it, so the error branch is never taken.
    closed_form_checked(gmm, k, None).unwrap_or(f64::NAN)
}

/// Flops between two checks of the token inside one closed-form coefficient (about a
/// millisecond): a coefficient with many nonzero frequencies sums 2^(m-1) sign patterns per
/// component, seconds of work at m = 20.
const CLOSED_FORM_CHECK_FLOPS: u64 = 1 << 20;

/// [`closed_form_coefficient`], checking `cancel` every [`CLOSED_FORM_CHECK_FLOPS`].
fn closed_form_checked(gmm: &Gmm, k: &[usize], cancel: Option<&Cancel>) -> Result<f64, Stopped> {
    let nz: Vec<usize> = (0..k.len()).filter(|&i| k[i] > 0).collect();
    let h: f64 = k.iter().map(|&v| CosineBasis::h(v)).product();
    if nz.is_empty() {
        return Ok(h * gmm.weights().iter().sum::<f64>());
    }
    let mut until_check = CLOSED_FORM_CHECK_FLOPS;
    let m = nz.len();
    let pi = std::f64::consts::PI;
    let mut omega = [0.0f64; 64];
    let mut total = 0.0;
    for (c, &wc) in gmm.weights().iter().enumerate() {
        let mu = &gmm.means()[c];
        let cov = gmm.covariance(c);
        let mut acc = 0.0;
        for signs in 0..(1usize << (m - 1)) {
            for (t, &i) in nz.iter().enumerate() {
                let s = if t > 0 && (signs >> (t - 1)) & 1 == 1 {
                    -1.0
                } else {
                    1.0
                };
                omega[t] = s * pi * k[i] as f64;
            }
            let mut phase = 0.0;
            let mut quad = 0.0;
            for (t, &i) in nz.iter().enumerate() {
                phase += omega[t] * mu[i];
                for (u, &j) in nz.iter().enumerate() {
                    quad += omega[t] * cov[i][j] * omega[u];
                }
            }
            acc += phase.cos() * (-0.5 * quad).exp();
            if let Some(c) = cancel {
                let spent = (2 * m * (m + 1)) as u64;
                if until_check <= spent {
                    c.check()?;
                    until_check = CLOSED_FORM_CHECK_FLOPS;
                } else {
                    until_check -= spent;
                }
            }
        }
        total += wc * acc / (1u64 << (m - 1)) as f64;
    }
    Ok(h * total)
}

/// Method 1: W-hat in TT form by cross over the frequency index of the closed form. The seed
/// pivots of `opts` are frequency multi-indices (each < K_i); k = 0 is always one.
pub fn method1_closed_form(
    gmm: &Gmm,
    basis: &CosineBasis,
    opts: &CrossOptions,
) -> Result<(TensorTrain, CoefficientReport), SpectralError> {
    let d = basis.dim();
    if gmm.dim() != d || d > 60 {
        return Err(SpectralError::Dimension {
            what: "reference mixture",
            expected: d,
            got: gmm.dim(),
        });
    }
    let mut opts = opts.clone();
    if !opts.seeds.contains(&vec![0; d]) {
        opts.seeds.push(vec![0; d]);
    }
    let cancel = opts.cancel.clone();
    let (tt, rep) = cross(
        basis.sizes(),
        |pts, out| {
            for (o, k) in out.iter_mut().zip(pts.chunks_exact(d)) {
                match closed_form_checked(gmm, k, Some(&cancel)) {
                    Ok(v) => *o = v,
                    // The cross checks the same token after this batch and stops.
                    Err(_) => return,
                }
            }
        },
        &opts,
    )?;
    Ok((
        tt,
        CoefficientReport {
            cross: rep,
            mass: 1.0,
        },
    ))
}

/// Bytes of a dense tensor with these mode sizes, refused over `limit`.
pub(crate) fn dense_bytes(
    shape: &[usize],
    what: &'static str,
    limit: u128,
) -> Result<usize, SpectralError> {
    let n: u128 = shape.iter().map(|&v| v as u128).product();
    let needed = n * 8;
    if needed > limit {
        return Err(SpectralError::TooLarge {
            what,
            needed,
            limit,
        });
    }
    Ok(n as usize)
}

/// Dense W-hat (C order, prod K_i entries) by full N^d Gauss-Legendre quadrature.
pub fn dense_quadrature(
    density: &(dyn Fn(&[f64]) -> f64 + Sync),
    basis: &CosineBasis,
    nodes: usize,
    limit_bytes: u128,
) -> Result<Vec<f64>, SpectralError> {
    check_nodes(nodes)?;
    let d = basis.dim();
    let grid = vec![nodes; d];
    let total = dense_bytes(&grid, "quadrature grid", limit_bytes)?;
    dense_bytes(basis.sizes(), "coefficient tensor", limit_bytes)?;
    let (x, w) = gauss_legendre_unit(nodes);
    let mut vals = vec![0.0; total];
    let mut j = vec![0usize; d];
    let mut y = vec![0.0; d];
    let mut mass = 0.0;
    for v in vals.iter_mut() {
        let mut wt = 1.0;
        for i in 0..d {
            y[i] = x[j[i]];
            wt *= w[j[i]];
        }
        *v = density(&y);
        mass += wt * *v;
        for a in (0..d).rev() {
            j[a] += 1;
            if j[a] < nodes {
                break;
            }
            j[a] = 0;
        }
    }
    if !(mass.is_finite() && mass > 0.0) {
        return Err(SpectralError::NoMass(mass));
    }
    let mut shape = grid;
    for (i, &k) in basis.sizes().iter().enumerate() {
        vals = mode_product(&vals, &shape, i, &weighted_basis(&x, &w, k), k);
        shape[i] = k;
    }
    vals.iter_mut().for_each(|v| *v /= mass);
    Ok(vals)
}

/// Dense W-hat by the closed form at every frequency.
pub fn dense_closed_form(
    gmm: &Gmm,
    basis: &CosineBasis,
    limit_bytes: u128,
) -> Result<Vec<f64>, SpectralError> {
    let total = dense_bytes(basis.sizes(), "coefficient tensor", limit_bytes)?;
    let sizes = basis.sizes();
    let mut k = vec![0usize; sizes.len()];
    let mut out = Vec::with_capacity(total);
    for _ in 0..total {
        out.push(closed_form_coefficient(gmm, &k));
        for a in (0..k.len()).rev() {
            k[a] += 1;
            if k[a] < sizes[a] {
                break;
            }
            k[a] = 0;
        }
    }
    Ok(out)
}

/// Dense mode product: T (C order, `shape`) times m (rows x shape[mode]) along `mode`.
pub(crate) fn mode_product(
    t: &[f64],
    shape: &[usize],
    mode: usize,
    m: &[f64],
    rows: usize,
) -> Vec<f64> {
    let pre: usize = shape[..mode].iter().product();
    let n = shape[mode];
    let post: usize = shape[mode + 1..].iter().product();
    let mut out = vec![0.0; pre * rows * post];
    for p in 0..pre {
        for r in 0..rows {
            let dst = &mut out[(p * rows + r) * post..(p * rows + r + 1) * post];
            for j in 0..n {
                let wv = m[r * n + j];
                if wv == 0.0 {
                    continue;
                }
                let src = &t[(p * n + j) * post..(p * n + j + 1) * post];
                for (o, s) in dst.iter_mut().zip(src) {
                    *o += wv * s;
                }
            }
        }
    }
    out
}

/// The cores of the unnormalised cosine transform: slice k of each core divided by h_k, so
/// entries are integral P(y) prod cos(pi k_i y_i) dy (the `preprocess` output).
pub fn unnormalised_cores(what: &TensorTrain) -> Result<TensorTrain, SpectralError> {
    let mut out = what.clone();
    for (i, n) in what.shape().into_iter().enumerate() {
        let diag: Vec<f64> = (0..n * n)
            .map(|e| {
                if e / n == e % n {
                    1.0 / CosineBasis::h(e % n)
                } else {
                    0.0
                }
            })
            .collect();
        out = out.apply_mode_matrix(i, &diag, n)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: &[f64], b: &[f64]) -> f64 {
        let e: f64 = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            .sqrt();
        e / b.iter().map(|y| y * y).sum::<f64>().sqrt()
    }

    fn test_gmm(d: usize) -> Gmm {
        // Two components well inside the unit box (>= 5 sd from every face, so the tails
        // outside are < 1e-7 and the closed form over R^d equals the box integral), one
        // correlated.
        let mut c0 = vec![vec![0.0; d]; d];
        let mut c1 = vec![vec![0.0; d]; d];
        for i in 0..d {
            c0[i][i] = 0.004;
            c1[i][i] = 0.003;
            if i + 1 < d {
                c1[i][i + 1] = 0.001;
                c1[i + 1][i] = 0.001;
            }
        }
        let m0: Vec<f64> = (0..d).map(|i| 0.38 + 0.04 * i as f64).collect();
        let m1: Vec<f64> = (0..d).map(|i| 0.62 - 0.03 * i as f64).collect();
        Gmm::new(vec![0.4, 0.6], vec![m0, m1], vec![c0, c1]).unwrap()
    }

    #[test]
    fn methods_one_and_two_and_dense_agree() {
        for d in 1..=4 {
            let gmm = test_gmm(d);
            let basis = CosineBasis::new(vec![8; d]).unwrap();
            let opts = CrossOptions {
                tolerance: 1e-6,
                ..Default::default()
            };
            let pdf = |y: &[f64]| crate::density::Density::pdf(&gmm, y);
            // 40 nodes: the integrand (a Gaussian of sd >= 0.077 times cos(7 pi y)) is resolved
            // to well below 1e-6 by a 40-point rule.
            let dense_q = dense_quadrature(&pdf, &basis, 40, 1 << 32).unwrap();
            let dense_c = dense_closed_form(&gmm, &basis, 1 << 32).unwrap();
            let (m2, _) = method2_quadrature(&pdf, &basis, 40, &opts).unwrap();
            let (m1, _) = method1_closed_form(&gmm, &basis, &opts).unwrap();
            // The bar is 1e-3 relative; these settings reach 1e-5.
            assert!(
                rel(&dense_q, &dense_c) < 1e-5,
                "d {d}: dense quad vs closed form"
            );
            assert!(rel(&m2.to_full(), &dense_c) < 1e-5, "d {d}: method 2");
            assert!(rel(&m1.to_full(), &dense_c) < 1e-5, "d {d}: method 1");
            assert!((dense_c[0] - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn unnormalised_cores_give_plain_cosine_transform() {
        let gmm = test_gmm(2);
        let basis = CosineBasis::new(vec![5, 4]).unwrap();
        let opts = CrossOptions {
            tolerance: 1e-9,
            ..Default::default()
        };
        let (m1, _) = method1_closed_form(&gmm, &basis, &opts).unwrap();
        let un = unnormalised_cores(&m1).unwrap();
        for (k0, k1) in [(0, 0), (1, 0), (2, 3), (4, 1)] {
            let want = closed_form_coefficient(&gmm, &[k0, k1])
                / (CosineBasis::h(k0) * CosineBasis::h(k1));
            assert!((un.eval(&[k0, k1]).unwrap() - want).abs() < 1e-8);
        }
    }

    #[test]
    fn dense_refuses_over_the_memory_limit() {
        let gmm = test_gmm(3);
        let basis = CosineBasis::new(vec![10; 3]).unwrap();
        assert!(matches!(
            dense_closed_form(&gmm, &basis, 1000),
            Err(SpectralError::TooLarge { .. })
        ));
    }
}
