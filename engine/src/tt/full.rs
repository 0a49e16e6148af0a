//! Conversion between tensor trains and full (dense, C-order) tensors: TT-SVD and its
//! inverse. For small tensors and tests; the full tensor has prod(n_i) entries.

use super::round::{Truncation, thin_svd};
use super::{Core, TensorTrain, TtError};

/// C-order linear index of a multi-index.
pub fn ravel(idx: &[usize], shape: &[usize]) -> usize {
    idx.iter().zip(shape).fold(0, |acc, (&i, &n)| acc * n + i)
}

/// Multi-index of a C-order linear index.
pub fn unravel(mut lin: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for (k, &n) in shape.iter().enumerate().rev() {
        idx[k] = lin % n;
        lin /= n;
    }
    idx
}

impl TensorTrain {
    /// The full tensor in C order (last index fastest).
    pub fn to_full(&self) -> Vec<f64> {
        // acc: (prod of modes so far) x r, row-major.
        let mut acc = vec![1.0];
        let mut rows = 1;
        for c in self.cores() {
            let (r0, n, r1) = (c.r0(), c.n(), c.r1());
            let mut next = vec![0.0; rows * n * r1];
            for p in 0..rows {
                for a in 0..r0 {
                    let w = acc[p * r0 + a];
                    if w == 0.0 {
                        continue;
                    }
                    for i in 0..n {
                        let dst = &mut next[(p * n + i) * r1..(p * n + i + 1) * r1];
                        for (d, s) in dst.iter_mut().zip(c.fiber(a, i)) {
                            *d += w * s;
                        }
                    }
                }
            }
            acc = next;
            rows *= n;
        }
        acc
    }

    /// TT-SVD of a full C-order tensor: sequential truncated SVDs of its unfoldings, so the
    /// result is within `trunc.tolerance * ||A||` of `A` in the Frobenius norm.
    pub fn from_full(data: &[f64], shape: &[usize], trunc: Truncation) -> Result<Self, TtError> {
        if shape.is_empty() || shape.contains(&0) {
            return Err(TtError::BadShape(shape.to_vec()));
        }
        let total: usize = shape.iter().product();
        if data.len() != total {
            return Err(TtError::BadShape(vec![data.len(), total]));
        }
        let d = shape.len();
        let norm = data.iter().map(|x| x * x).sum::<f64>().sqrt();
        let delta = trunc.bond_threshold(norm, d);
        let mut cores = Vec::with_capacity(d);
        let mut c = data.to_vec();
        let mut r = 1;
        let mut rest = total;
        for &n in &shape[..d - 1] {
            rest /= n;
            let m = r * n;
            let svd = thin_svd(&c, m, rest)?;
            let rank = trunc.rank_for(&svd.s, delta);
            let mut core = vec![0.0; m * rank];
            for row in 0..m {
                for b in 0..rank {
                    core[row * rank + b] = svd.u[row * svd.k + b];
                }
            }
            cores.push(Core::from_data(r, n, rank, core)?);
            let mut next = vec![0.0; rank * rest];
            for b in 0..rank {
                for j in 0..rest {
                    next[b * rest + j] = svd.s[b] * svd.vt[b * rest + j];
                }
            }
            c = next;
            r = rank;
        }
        cores.push(Core::from_data(r, shape[d - 1], 1, c)?);
        Self::from_cores(cores)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::tt::tests::random_tt;

    #[test]
    fn tt_svd_recovers_exact_ranks_and_round_trips() {
        let mut rng = Rng::new(3);
        let shape = [4, 5, 3, 4, 3];
        let a = random_tt(&mut rng, &shape, &[2, 3, 3, 2]);
        let full = a.to_full();
        let b = TensorTrain::from_full(&full, &shape, Truncation::tolerance(1e-12)).unwrap();
        // A generic train with these ranks has exactly these TT ranks.
        assert_eq!(b.ranks(), vec![2, 3, 3, 2]);
        let err: f64 = b
            .to_full()
            .iter()
            .zip(&full)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            .sqrt();
        let nrm = full.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(err <= 1e-12 * nrm, "err {err}");
    }

    #[test]
    fn tt_svd_truncation_error_is_bounded_by_tolerance() {
        let mut rng = Rng::new(9);
        let shape = [5, 5, 5, 5];
        let full: Vec<f64> = (0..625).map(|_| rng.normal()).collect(); // full rank
        let nrm = full.iter().map(|x| x * x).sum::<f64>().sqrt();
        for tol in [0.5, 0.2, 0.05] {
            let b = TensorTrain::from_full(&full, &shape, Truncation::tolerance(tol)).unwrap();
            let err: f64 = b
                .to_full()
                .iter()
                .zip(&full)
                .map(|(x, y)| (x - y).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                err <= tol * nrm * (1.0 + 1e-12),
                "tol {tol}: err {}",
                err / nrm
            );
        }
        let capped = TensorTrain::from_full(&full, &shape, Truncation::rank(2)).unwrap();
        assert!(capped.max_rank() <= 2);
    }

    #[test]
    fn ravel_unravel_inverse() {
        let shape = [3, 1, 4, 2];
        for lin in 0..24 {
            assert_eq!(ravel(&unravel(lin, &shape), &shape), lin);
        }
    }
}
