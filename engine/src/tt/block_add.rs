//! The control loop's addition of a low-rank term to a left-orthogonal train, block by block.
//!
//! The sum's cores are block diagonal, [[U_j, 0], [0, Z_j]], and the old columns stay
//! orthonormal; so only the new columns are formed (the carried coefficients times Z_j) and
//! orthogonalised, against the old rows alone (the new rows of the old columns are zero).
//! The same result as [`TensorTrain::add_left_orthogonal`] up to roundoff, with no pass over
//! the zero blocks, and its inner loops laid out to run over contiguous memory.

use super::{TensorTrain, dot};

/// Preallocated storage of [`TensorTrain::add_left_orthogonal_blocks`].
#[derive(Debug, Default)]
pub struct BlockAddScratch {
    /// The carried coefficients, (r_j + e_j) x l_j: how the new term's left part is written in
    /// the new left frame (the old frame's rows first, then the e_j kept new columns).
    carry: Vec<f64>,
    carry_next: Vec<f64>,
    /// Z_j = L_j (.) v_j, l_j x n x l_{j+1}.
    z: Vec<f64>,
    /// The new columns, column-major: column e holds (r_j + e_j) n rows.
    cols: Vec<f64>,
    /// Coefficients on the old columns, l_{j+1} x r_{j+1} (one row per new column).
    coef: Vec<f64>,
    pass: Vec<f64>,
    /// Coefficients among the new columns, l_{j+1} x l_{j+1}.
    among: Vec<f64>,
    norms: Vec<f64>,
    core: Vec<f64>,
}

impl BlockAddScratch {
    /// Room for `d` cores of ranks up to `rank` (after the addition), modes up to `n`, and a
    /// term of rank up to `term`.
    pub fn new(rank: usize, n: usize, term: usize) -> Self {
        Self {
            carry: Vec::with_capacity(rank * term),
            carry_next: Vec::with_capacity(rank * term),
            z: Vec::with_capacity(term * n * term),
            cols: Vec::with_capacity(term * rank * n),
            coef: Vec::with_capacity(term * rank),
            pass: Vec::with_capacity(term * rank),
            among: Vec::with_capacity(term * term),
            norms: Vec::with_capacity(term),
            core: Vec::with_capacity(rank * n * rank),
        }
    }
}

impl TensorTrain {
    /// `self <- a * self + b * (L (.) (v_0 o ... o v_{d-1}))` for a train whose cores 0..d-2
    /// are left-orthonormal, keeping them so (classical Gram-Schmidt twice against the old
    /// columns, then modified Gram-Schmidt twice among the new ones; a new column that adds
    /// nothing is dropped, so ranks grow by at most rank(L)). Allocation-free once `scratch`
    /// and the cores have the capacity of the ranks met.
    pub fn add_left_orthogonal_blocks(
        &mut self,
        a: f64,
        b: f64,
        weight: Option<&TensorTrain>,
        vectors: &[Vec<f64>],
        s: &mut BlockAddScratch,
    ) {
        let d = self.ndim();
        // Before core 0 the new frame is the scalar 1 and the term's left part is 1.
        s.carry.clear();
        s.carry.push(1.0);
        let mut extra = 0; // e_j: kept new columns of the previous core
        for j in 0..d {
            let last = j == d - 1;
            let core = &self.cores()[j];
            let (r0, n, r1) = (core.r0(), core.n(), core.r1());
            let (l0, l1) = weight.map_or((1, 1), |w| (w.cores()[j].r0(), w.cores()[j].r1()));
            let v = &vectors[j];
            let scale = if j == 0 { b } else { 1.0 };
            // Z_j = L_j (.) v_j (times b on the first core).
            s.z.clear();
            match weight {
                Some(w) => {
                    let lc = &w.cores()[j];
                    for al in 0..l0 {
                        for (i, &vi) in v.iter().enumerate() {
                            s.z.extend(lc.fiber(al, i).iter().map(|x| x * vi * scale));
                        }
                    }
                }
                None => s.z.extend(v.iter().map(|x| x * scale)),
            }
            // cols[beta][(p, i)] = sum_al carry[p, al] Z[al, i, beta], p over r0 + extra rows.
            let rows = r0 + extra;
            let m = rows * n;
            s.cols.clear();
            s.cols.resize(l1 * m, 0.0);
            for p in 0..rows {
                let crow = &s.carry[p * l0..(p + 1) * l0];
                for (al, &c) in crow.iter().enumerate() {
                    if c == 0.0 {
                        continue;
                    }
                    for i in 0..n {
                        let zf = &s.z[(al * n + i) * l1..(al * n + i + 1) * l1];
                        for (beta, &zv) in zf.iter().enumerate() {
                            s.cols[beta * m + p * n + i] += c * zv;
                        }
                    }
                }
            }
            s.core.clear();
            s.core.extend_from_slice(core.data());
            if last {
                // (r0 + extra) x n x 1: a times the old rows, plus the new term.
                let g = self.cores_mut()[j].reset(rows, n, 1);
                for (o, &x) in g.iter_mut().zip(&s.cols[..m]) {
                    *o = x;
                }
                for (o, &u) in g[..r0 * n].iter_mut().zip(&s.core) {
                    *o += a * u;
                }
                break;
            }
            // A new column is dropped when what is left of it is below roundoff of its norm.
            s.norms.clear();
            for e in 0..l1 {
                let col = &s.cols[e * m..(e + 1) * m];
                s.norms.push(dot(col, col).sqrt());
            }
            // Classical Gram-Schmidt, twice, against the old columns: only the first r0 n rows
            // of a new column meet them (the old columns are zero on the new rows).
            let top = r0 * n;
            s.coef.clear();
            s.coef.resize(l1 * r1, 0.0);
            for _pass in 0..2 {
                s.pass.clear();
                s.pass.resize(l1 * r1, 0.0);
                for e in 0..l1 {
                    let col = &s.cols[e * m..e * m + top];
                    let c = &mut s.pass[e * r1..(e + 1) * r1];
                    for (row, &x) in col.iter().enumerate() {
                        if x == 0.0 {
                            continue;
                        }
                        let u = &s.core[row * r1..(row + 1) * r1];
                        for (o, &uv) in c.iter_mut().zip(u) {
                            *o += x * uv;
                        }
                    }
                }
                for e in 0..l1 {
                    let c = &s.pass[e * r1..(e + 1) * r1];
                    let col = &mut s.cols[e * m..e * m + top];
                    for (row, x) in col.iter_mut().enumerate() {
                        *x -= dot(&s.core[row * r1..(row + 1) * r1], c);
                    }
                }
                for (o, &p) in s.coef.iter_mut().zip(&s.pass) {
                    *o += p;
                }
            }
            // Modified Gram-Schmidt, twice, among the new columns; kept ones are packed to the
            // front. among[kept, e]: column e's coefficient on kept column `kept`.
            s.among.clear();
            s.among.resize(l1 * l1, 0.0);
            let mut kept = 0;
            for e in 0..l1 {
                for _pass in 0..2 {
                    for k in 0..kept {
                        let (head, tail) = s.cols.split_at_mut(e * m);
                        let q = &head[k * m..(k + 1) * m];
                        let col = &mut tail[..m];
                        let h = dot(q, col);
                        s.among[k * l1 + e] += h;
                        for (x, &qv) in col.iter_mut().zip(q) {
                            *x -= h * qv;
                        }
                    }
                }
                let col = &s.cols[e * m..(e + 1) * m];
                let nv = dot(col, col).sqrt();
                if nv > 0.0 && nv > 1e-13 * s.norms[e] {
                    let (head, tail) = s.cols.split_at_mut(e * m);
                    if kept == e {
                        for x in &mut tail[..m] {
                            *x /= nv;
                        }
                    } else {
                        let dst = &mut head[kept * m..(kept + 1) * m];
                        for (o, &x) in dst.iter_mut().zip(&tail[..m]) {
                            *o = x / nv;
                        }
                    }
                    s.among[kept * l1 + e] = nv;
                    kept += 1;
                }
            }
            // The next carry: the old frame's rows are coef^T, the kept new columns' rows are
            // among (r1 + kept) x l1.
            s.carry_next.clear();
            for i in 0..r1 {
                s.carry_next.extend((0..l1).map(|e| s.coef[e * r1 + i]));
            }
            s.carry_next.extend_from_slice(&s.among[..kept * l1]);
            std::mem::swap(&mut s.carry, &mut s.carry_next);
            // Core j <- [[U_j, Q_top], [0, Q_bottom]]: (r0 + extra) x n x (r1 + kept).
            let width = r1 + kept;
            let g = self.cores_mut()[j].reset(rows, n, width);
            for row in 0..m {
                let dst = &mut g[row * width..(row + 1) * width];
                if row < top {
                    dst[..r1].copy_from_slice(&s.core[row * r1..(row + 1) * r1]);
                }
                for k in 0..kept {
                    dst[r1 + k] = s.cols[k * m + row];
                }
            }
            extra = kept;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::tt::tests::random_tt;
    use crate::tt::{OrthoScratch, RoundWorkspace, Truncation};

    /// The same update as the reference [`TensorTrain::add_left_orthogonal`]: the same ranks,
    /// the exact sum (to 1e-12 of its norm: a few hundred roundings) and orthonormal cores
    /// (1e-13). Mode sizes exceed the ranks, so no column is dependent by construction.
    #[test]
    fn block_update_matches_the_reference_update() {
        let mut rng = Rng::new(5);
        for (shape, ranks, lranks) in [
            (vec![5, 6, 5, 6], vec![3, 4, 3], vec![2, 2, 2]),
            (vec![7, 7], vec![3], vec![3]),
            (vec![5], vec![], vec![]),
        ] {
            let mut ws = RoundWorkspace::new(16, 6);
            let mut y = random_tt(&mut rng, &shape, &ranks);
            y.round_in_place(Truncation::tolerance(1e-14), &mut ws)
                .unwrap();
            let l = random_tt(&mut rng, &shape, &lranks);
            let vs: Vec<Vec<f64>> = shape
                .iter()
                .map(|&n| (0..n).map(|_| rng.normal()).collect())
                .collect();
            for weight in [Some(&l), None] {
                let mut want = y.clone();
                want.add_left_orthogonal(0.9, 0.3, weight, &vs, &mut OrthoScratch::new(4, 8, 6));
                let mut got = y.clone();
                got.add_left_orthogonal_blocks(
                    0.9,
                    0.3,
                    weight,
                    &vs,
                    &mut BlockAddScratch::new(8, 6, 3),
                );
                let mut exact = y.clone();
                exact.axpby_weighted(0.9, 0.3, weight, &vs, &mut Vec::new());
                assert_eq!(got.ranks(), want.ranks());
                // On full tensors: a train's norm of a difference cancels to sqrt(eps).
                let rel = |a: &TensorTrain, b: &TensorTrain| {
                    let (fa, fb) = (a.to_full(), b.to_full());
                    let e: f64 = fa.iter().zip(&fb).map(|(x, y)| (x - y).powi(2)).sum();
                    (e / fb.iter().map(|y| y * y).sum::<f64>()).sqrt()
                };
                let err = rel(&got, &exact);
                assert!(err < 1e-12, "{shape:?}: err {err}");
                let gap = rel(&got, &want);
                assert!(gap < 1e-12, "{shape:?}: {gap} from the reference update");
                assert!(crate::tt::tests::left_orthonormality(&got) < 1e-13);
            }
        }
    }

    #[test]
    fn a_term_already_in_the_frames_adds_no_rank() {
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
        y.add_left_orthogonal_blocks(0.5, 0.5, None, &vs, &mut BlockAddScratch::new(4, 3, 1));
        assert_eq!(y.ranks(), vec![1, 1]);
        let want = TensorTrain::rank1(&vs).unwrap();
        let (fy, fw) = (y.to_full(), want.to_full());
        let gap = fy
            .iter()
            .zip(&fw)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(gap < 1e-12 * fw.iter().map(|x| x.abs()).fold(0.0, f64::max));
    }
}
