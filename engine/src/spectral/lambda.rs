//! The weights Lambda_k = (1 + |k|^2)^(-(d+1)/2), which favour low frequencies (large-scale
//! exploration first). Dense for small d; a TT by cross (rank 2-4 at 1e-3) otherwise.

use super::SpectralError;
use crate::tt::{CrossOptions, CrossReport, TensorTrain, cross};

/// Lambda at one frequency vector k.
pub fn lambda_entry(k: &[usize]) -> f64 {
    let s: f64 = k.iter().map(|&v| (v * v) as f64).sum();
    (1.0 + s).powf(-(k.len() as f64 + 1.0) / 2.0)
}

/// Lambda as a TT by cross, with the cross report (its estimated error is the error stated).
pub fn lambda_tt(
    sizes: &[usize],
    tolerance: f64,
    max_rank: usize,
) -> Result<(TensorTrain, CrossReport), SpectralError> {
    lambda_power_tt(sizes, 1.0, tolerance, max_rank)
}

/// Lambda^p as a TT by cross (the controller keeps W(t) scaled by Lambda^(1/2)).
pub fn lambda_power_tt(
    sizes: &[usize],
    power: f64,
    tolerance: f64,
    max_rank: usize,
) -> Result<(TensorTrain, CrossReport), SpectralError> {
    let d = sizes.len();
    let opts = CrossOptions {
        tolerance,
        max_rank,
        seeds: vec![vec![0; d]],
        holdout: 2000,
        ..Default::default()
    };
    let (tt, rep) = cross(
        sizes,
        |pts, out| {
            for (o, k) in out.iter_mut().zip(pts.chunks_exact(d)) {
                *o = lambda_entry(k).powf(power);
            }
        },
        &opts,
    )?;
    // Cross overshoots ranks a little; rounding at the same tolerance trims them.
    let tt = tt.round(crate::tt::Truncation::tolerance(tolerance))?;
    Ok((tt, rep))
}

/// Lambda as a full C-order tensor (prod K_i entries).
pub fn lambda_dense(sizes: &[usize]) -> Vec<f64> {
    let total: usize = sizes.iter().product();
    let mut k = vec![0usize; sizes.len()];
    let mut out = Vec::with_capacity(total);
    for _ in 0..total {
        out.push(lambda_entry(&k));
        for a in (0..k.len()).rev() {
            k[a] += 1;
            if k[a] < sizes[a] {
                break;
            }
            k[a] = 0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lambda_tt_is_low_rank_and_within_tolerance_of_dense() {
        for (d, k) in [(2, 10), (4, 8), (5, 6)] {
            let sizes = vec![k; d];
            let dense = lambda_dense(&sizes);
            let (tt, rep) = lambda_tt(&sizes, 1e-3, 32).unwrap();
            let full = tt.to_full();
            let err: f64 = full
                .iter()
                .zip(&dense)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                .sqrt();
            let nrm: f64 = dense.iter().map(|v| v * v).sum::<f64>().sqrt();
            // Cross targets 1e-3 on held-out points; the true error may exceed the estimate by a
            // small factor, so allow 3x.
            assert!(err / nrm < 3e-3, "d {d}: {} (report {rep:?})", err / nrm);
            assert!(tt.max_rank() <= 8, "ranks {:?}", tt.ranks());
        }
    }
}
