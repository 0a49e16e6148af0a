//! The control loop's update of a left-orthogonal train: add a low-rank term and restore
//! left-orthogonality by Gram-Schmidt on the new columns only, O(d n r r_L (r + r_L))
//! instead of a QR of every core; then reverse the mode order, which makes the train
//! right-orthogonal, ready for [`TensorTrain::truncate_sweep`].

use super::TensorTrain;

/// Preallocated storage of [`TensorTrain::add_left_orthogonal`].
#[derive(Debug, Default)]
pub struct OrthoScratch {
    core: Vec<f64>,
    cols: Vec<f64>,
    r: Vec<f64>,
    next: Vec<f64>,
    norms: Vec<f64>,
    old: Vec<usize>,
}

impl OrthoScratch {
    /// Room for `d` cores of up to `rank` x `n` x `rank`.
    pub fn new(d: usize, rank: usize, n: usize) -> Self {
        Self {
            core: Vec::with_capacity(rank * n * rank),
            cols: Vec::with_capacity(rank * n * rank),
            r: Vec::with_capacity(rank * rank),
            next: Vec::with_capacity(rank * n * rank),
            norms: Vec::with_capacity(rank),
            old: Vec::with_capacity(d),
        }
    }
}

impl TensorTrain {
    /// Reverses the order of the modes in place: core j becomes core d-1-j, transposed.
    pub fn reverse_in_place(&mut self, scratch: &mut Vec<f64>) {
        let cores = self.cores_mut();
        cores.reverse();
        for c in cores.iter_mut() {
            let (r0, n, r1) = (c.r0(), c.n(), c.r1());
            scratch.clear();
            scratch.extend_from_slice(c.data());
            let g = c.reset(r1, n, r0);
            for a in 0..r0 {
                for i in 0..n {
                    for b in 0..r1 {
                        g[(b * n + i) * r0 + a] = scratch[(a * n + i) * r1 + b];
                    }
                }
            }
        }
    }

    /// `self <- a * self + b * (L (.) (v_0 o ... o v_{d-1}))` for a train whose cores
    /// 0..d-2 are left-orthonormal, keeping them so: each core's new columns are
    /// orthogonalised (twice, for stability) against the old ones and each other; columns
    /// that add nothing are dropped, so ranks grow by at most rank(L).
    pub fn add_left_orthogonal(
        &mut self,
        a: f64,
        b: f64,
        weight: Option<&TensorTrain>,
        vectors: &[Vec<f64>],
        scratch: &mut OrthoScratch,
    ) {
        let d = self.ndim();
        // Leading orthonormal columns of each core before the update.
        scratch.old.clear();
        scratch.old.extend(self.cores().iter().map(|c| c.r1()));
        self.axpby_impl(d - 1, a, b, weight, vectors, &mut scratch.core);
        // r: the (kept x r0) matrix carried into the next core; starts as "none".
        let mut r_rows = 0;
        let mut r_cols = 0;
        let mut prev_keep = 0;
        for j in 0..d {
            if j > 0 {
                // core j <- R * core j, R (r_rows x r0) = [[I, C], [0, R']] with the identity
                // on the previous core's `prev_keep` old columns: only the new rows mix.
                let c = &mut self.cores_mut()[j];
                let (r0, n, r1) = (c.r0(), c.n(), c.r1());
                debug_assert_eq!(r0, r_cols);
                scratch.next.clear();
                scratch.next.extend_from_slice(c.data());
                let inner = n * r1;
                let g = c.reset(r_rows, n, r1);
                for p in 0..r_rows {
                    let dst = &mut g[p * inner..(p + 1) * inner];
                    if p < prev_keep {
                        dst.copy_from_slice(&scratch.next[p * inner..(p + 1) * inner]);
                    }
                    for q in prev_keep..r0 {
                        let w = scratch.r[p * r0 + q];
                        if w == 0.0 {
                            continue;
                        }
                        for (o, s) in dst
                            .iter_mut()
                            .zip(&scratch.next[q * inner..(q + 1) * inner])
                        {
                            *o += w * s;
                        }
                    }
                }
            }
            if j == d - 1 {
                break;
            }
            let c = &mut self.cores_mut()[j];
            let (r0, n, q) = (c.r0(), c.n(), c.r1());
            let m = r0 * n;
            let keep0 = scratch.old[j].min(q);
            // The new columns, row-major m x extra; block Gram-Schmidt against the old
            // orthonormal columns, twice (CGS2), row by row so that memory is read in order.
            let extra = q - keep0;
            let data = c.data();
            scratch.cols.clear();
            for row in 0..m {
                scratch
                    .cols
                    .extend_from_slice(&data[row * q + keep0..(row + 1) * q]);
            }
            // R (q x q, rows beyond the kept ones unused): identity on the old columns
            scratch.r.clear();
            scratch.r.resize(q * q, 0.0);
            for i in 0..keep0 {
                scratch.r[i * q + i] = 1.0;
            }
            scratch.norms.clear();
            for e in 0..extra {
                let n2: f64 = (0..m)
                    .map(|row| scratch.cols[row * extra + e].powi(2))
                    .sum();
                scratch.norms.push(n2.sqrt());
            }
            for _pass in 0..2 {
                // coef[i, e] = sum_row U[row, i] E[row, e], accumulated into R[i, keep0 + e]
                scratch.next.clear();
                scratch.next.resize(keep0 * extra, 0.0);
                for row in 0..m {
                    let u = &data[row * q..row * q + keep0];
                    let e_row = &scratch.cols[row * extra..(row + 1) * extra];
                    for (i, &ui) in u.iter().enumerate() {
                        for (o, &ev) in scratch.next[i * extra..(i + 1) * extra]
                            .iter_mut()
                            .zip(e_row)
                        {
                            *o += ui * ev;
                        }
                    }
                }
                for row in 0..m {
                    let u = &data[row * q..row * q + keep0];
                    let e_row = &mut scratch.cols[row * extra..(row + 1) * extra];
                    for (i, &ui) in u.iter().enumerate() {
                        for (o, &cv) in e_row
                            .iter_mut()
                            .zip(&scratch.next[i * extra..(i + 1) * extra])
                        {
                            *o -= ui * cv;
                        }
                    }
                }
                for i in 0..keep0 {
                    for e in 0..extra {
                        scratch.r[i * q + keep0 + e] += scratch.next[i * extra + e];
                    }
                }
            }
            // Modified Gram-Schmidt among the new columns; a column that adds nothing is
            // dropped. Kept columns are packed to the front (slot k holds the k-th kept one).
            let mut kept = keep0;
            for e in 0..extra {
                let col = keep0 + e;
                for _pass in 0..2 {
                    for k in 0..kept - keep0 {
                        let mut dot = 0.0;
                        for row in 0..m {
                            dot += scratch.cols[row * extra + k] * scratch.cols[row * extra + e];
                        }
                        scratch.r[(keep0 + k) * q + col] += dot;
                        for row in 0..m {
                            let u = scratch.cols[row * extra + k];
                            scratch.cols[row * extra + e] -= dot * u;
                        }
                    }
                }
                let nv = (0..m)
                    .map(|row| scratch.cols[row * extra + e].powi(2))
                    .sum::<f64>()
                    .sqrt();
                if nv > 0.0 && nv > 1e-13 * scratch.norms[e] {
                    let slot = kept - keep0;
                    for row in 0..m {
                        scratch.cols[row * extra + slot] = scratch.cols[row * extra + e] / nv;
                    }
                    scratch.r[kept * q + col] = nv;
                    kept += 1;
                }
            }
            // core j <- [old columns | kept new columns]
            scratch.next.clear();
            scratch.next.extend_from_slice(c.data());
            let g = c.reset(r0, n, kept);
            for row in 0..m {
                for i in 0..keep0 {
                    g[row * kept + i] = scratch.next[row * q + i];
                }
                for k in 0..kept - keep0 {
                    g[row * kept + keep0 + k] = scratch.cols[row * extra + k];
                }
            }
            // compact R to kept x q (rows beyond `kept` are zero)
            r_rows = kept;
            r_cols = q;
            prev_keep = keep0;
            scratch.r.truncate(kept * q);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::tt::tests::random_tt;
    use crate::tt::{RoundWorkspace, Truncation};

    #[test]
    fn update_keeps_left_orthogonality_and_the_tensor() {
        let mut rng = Rng::new(12);
        let shape = [4, 5, 3, 4];
        let mut ws = RoundWorkspace::new(12, 5);
        let mut y = random_tt(&mut rng, &shape, &[3, 4, 3]);
        y.round_in_place(Truncation::tolerance(1e-14), &mut ws)
            .unwrap();
        let l = random_tt(&mut rng, &shape, &[2, 2, 2]);
        let vs: Vec<Vec<f64>> = shape
            .iter()
            .map(|&n| (0..n).map(|_| rng.normal()).collect())
            .collect();
        let mut want = y.clone();
        let mut sc = Vec::new();
        want.axpby_weighted(0.9, 0.3, Some(&l), &vs, &mut sc);
        let mut scratch = OrthoScratch::new(4, 8, 5);
        y.add_left_orthogonal(0.9, 0.3, Some(&l), &vs, &mut scratch);
        // Same tensor (1e-12: a few hundred roundings), orthonormal cores (1e-13).
        let err = y.sub(&want).unwrap().norm() / want.norm();
        assert!(err < 1e-12, "err {err}");
        assert!(crate::tt::tests::left_orthonormality(&y) < 1e-13);
        // Reversal: the same tensor with its modes in the other order.
        let full = y.to_full();
        y.reverse_in_place(&mut sc);
        let rev = y.to_full();
        let rshape: Vec<usize> = shape.iter().rev().copied().collect();
        for (lin, v) in full.iter().enumerate() {
            let idx = crate::tt::unravel(lin, &shape);
            let ridx: Vec<usize> = idx.iter().rev().copied().collect();
            assert!((rev[crate::tt::ravel(&ridx, &rshape)] - v).abs() < 1e-14);
        }
    }

    #[test]
    fn update_drops_columns_that_add_nothing() {
        let mut rng = Rng::new(3);
        let shape = [3, 3, 3];
        let vs: Vec<Vec<f64>> = shape
            .iter()
            .map(|&n| (0..n).map(|_| rng.normal()).collect())
            .collect();
        let mut y = TensorTrain::rank1(&vs).unwrap();
        let mut ws = RoundWorkspace::new(4, 3);
        y.round_in_place(Truncation::tolerance(1e-14), &mut ws)
            .unwrap();
        let mut scratch = OrthoScratch::new(3, 4, 3);
        // adding the same rank-1 tensor again: the new columns are in the old span
        y.add_left_orthogonal(0.5, 0.5, None, &vs, &mut scratch);
        assert_eq!(y.ranks(), vec![1, 1]);
        let want = TensorTrain::rank1(&vs).unwrap();
        assert!(y.sub(&want).unwrap().norm() < 1e-12 * want.norm());
    }
}
