//! Gauss-Legendre quadrature: N nodes integrate polynomials of degree <= 2N - 1 exactly.

/// Nodes (ascending) and weights on [-1, 1], by Newton's method on the Legendre recurrence
/// from Tricomi's initial guesses; accurate to a few ulps for N up to several hundred.
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    let nf = n as f64;
    for i in 0..n.div_ceil(2) {
        // i-th largest root
        let theta = std::f64::consts::PI * (i as f64 + 0.75) / (nf + 0.5);
        let mut z = (1.0 - (nf - 1.0) / (8.0 * nf * nf * nf)) * theta.cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let (p, d) = legendre(n, z);
            dp = d;
            let dz = p / d;
            z -= dz;
            if dz.abs() < 1e-16 {
                break;
            }
        }
        let (_, d) = legendre(n, z);
        dp = if d.is_finite() { d } else { dp };
        let wi = 2.0 / ((1.0 - z * z) * dp * dp);
        x[n - 1 - i] = z;
        x[i] = -z;
        w[i] = wi;
        w[n - 1 - i] = wi;
    }
    if n % 2 == 1 {
        x[n / 2] = 0.0;
    }
    (x, w)
}

/// Nodes and weights on [0, 1].
pub fn gauss_legendre_unit(n: usize) -> (Vec<f64>, Vec<f64>) {
    let (x, w) = gauss_legendre(n);
    (
        x.iter().map(|v| 0.5 * (v + 1.0)).collect(),
        w.iter().map(|v| 0.5 * v).collect(),
    )
}

/// P_n(z) and P_n'(z) by the three-term recurrence.
fn legendre(n: usize, z: f64) -> (f64, f64) {
    let (mut p0, mut p1) = (1.0, z);
    if n == 0 {
        return (1.0, 0.0);
    }
    for k in 2..=n {
        let kf = k as f64;
        let p2 = ((2.0 * kf - 1.0) * z * p1 - (kf - 1.0) * p0) / kf;
        p0 = p1;
        p1 = p2;
    }
    let d = n as f64 * (z * p1 - p0) / (z * z - 1.0);
    (p1, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_on_polynomials_up_to_degree_2n_minus_1() {
        for n in [1, 2, 3, 5, 10, 17, 32, 64, 100, 128, 200] {
            let (x, w) = gauss_legendre(n);
            // Monomials of degree up to 2n-1; the exact integral over [-1,1] is 2/(p+1) for
            // even p, 0 for odd p. Gauss-Legendre is exact in exact arithmetic; 1e-13 is
            // roundoff for N <= 200. Beyond degree ~60 monomials lose precision by
            // cancellation, so high degrees use Legendre polynomials instead, orthogonal to 1.
            for p in 0..(2 * n).min(40) {
                let q: f64 = x
                    .iter()
                    .zip(&w)
                    .map(|(xi, wi)| wi * xi.powi(p as i32))
                    .sum();
                let want = if p % 2 == 0 {
                    2.0 / (p as f64 + 1.0)
                } else {
                    0.0
                };
                assert!((q - want).abs() < 1e-13, "n {n} p {p}: {q} vs {want}");
            }
            for p in (1..2 * n).step_by(7) {
                let q: f64 = x
                    .iter()
                    .zip(&w)
                    .map(|(xi, wi)| wi * legendre(p, *xi).0)
                    .sum();
                assert!(q.abs() < 1e-13, "n {n} P_{p}: {q}");
            }
            assert!(x.windows(2).all(|v| v[0] < v[1]));
            assert!((w.iter().sum::<f64>() - 2.0).abs() < 1e-13);
        }
    }

    #[test]
    fn unit_interval_rule() {
        let (x, w) = gauss_legendre_unit(8);
        let q: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(15)).sum();
        assert!((q - 1.0 / 16.0).abs() < 1e-14);
        assert!(x.iter().all(|&v| v > 0.0 && v < 1.0));
    }
}
