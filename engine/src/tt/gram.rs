//! The control loop's truncating sweep on small kernels of our own: at each bond, the Gram
//! matrix of the core's left unfolding, its eigenvectors by cyclic Jacobi rotations, and the
//! kept columns rebuilt from them. The same truncation as [`TensorTrain::truncate_sweep`]
//! (faer's SVD) up to roundoff, at a fraction of the cost for the ranks of a control step
//! (r + r_L about 11, K about 10), where a general SVD spends most of its time on set-up.

use super::{TensorTrain, Truncation, TtError};

/// Preallocated storage of [`TensorTrain::truncate_sweep_gram`].
#[derive(Debug, Default)]
pub struct GramWorkspace {
    gram: Vec<f64>,
    vecs: Vec<f64>,
    vals: Vec<f64>,
    order: Vec<usize>,
    sigma: Vec<f64>,
    cols: Vec<f64>,
    tmp: Vec<f64>,
    basis: Vec<f64>,
}

impl GramWorkspace {
    /// Room for bonds of up to `rank` before truncation and modes of up to `n`.
    pub fn new(rank: usize, n: usize) -> Self {
        Self {
            gram: Vec::with_capacity(rank * rank),
            vecs: Vec::with_capacity(rank * rank),
            vals: Vec::with_capacity(rank),
            order: Vec::with_capacity(rank),
            sigma: Vec::with_capacity(rank),
            cols: Vec::with_capacity(rank * n * rank),
            tmp: Vec::with_capacity(rank * n * rank),
            basis: Vec::with_capacity(rank * rank),
        }
    }
}

/// Below this ratio of kept singular values, columns rebuilt as M v / sigma lose
/// orthonormality to roundoff (about eps times the ratio squared), so they are
/// re-orthonormalised; above it they are orthonormal to about 1e-12 already.
const REORTHO_RATIO: f64 = 1e-2;

impl TensorTrain {
    /// [`TensorTrain::truncate_sweep`] with the Gram kernels: for a train whose cores 1..d-1
    /// are right-orthonormal, truncates every bond left to right under `trunc`, leaves cores
    /// 0..d-2 left-orthonormal and returns the norm. Allocation-free once `ws` and the cores
    /// have the capacity of the ranks met.
    pub fn truncate_sweep_gram(
        &mut self,
        trunc: Truncation,
        ws: &mut GramWorkspace,
    ) -> Result<f64, TtError> {
        self.sweep_bonds(trunc, |tt, j, delta| {
            tt.truncate_bond_gram(j, trunc, delta, ws)
        })
    }

    fn truncate_bond_gram(
        &mut self,
        j: usize,
        trunc: Truncation,
        delta: f64,
        ws: &mut GramWorkspace,
    ) -> Result<(), TtError> {
        let cores = self.cores_mut();
        let (r0, n, k) = (cores[j].r0(), cores[j].n(), cores[j].r1());
        let m = r0 * n;
        let a = cores[j].data();
        gram_upper(a, k, &mut ws.gram);
        jacobi_eigen(&mut ws.gram, k, &mut ws.vecs).map_err(|sweeps| {
            TtError::Numerical(format!(
                "Jacobi eigensolver on a {k}x{k} Gram matrix at bond {j}: no convergence in {sweeps} sweeps"
            ))
        })?;
        // Eigenvalues on the diagonal; order them descending (ties by index: deterministic).
        ws.vals.clear();
        ws.vals.extend((0..k).map(|p| ws.gram[p * k + p].max(0.0)));
        ws.order.clear();
        ws.order.extend(0..k);
        let vals = &ws.vals;
        ws.order
            .sort_unstable_by(|&x, &y| vals[y].total_cmp(&vals[x]).then(x.cmp(&y)));
        ws.sigma.clear();
        ws.sigma.extend(ws.order.iter().map(|&p| vals[p].sqrt()));
        let rank = trunc.rank_for(&ws.sigma, delta).min(m);
        // A numerically zero singular value cannot be divided by: keep only what is there.
        let floor = ws.sigma[0] * 1e-150;
        let rank = (1..=rank)
            .rev()
            .find(|&r| ws.sigma[r - 1] > floor)
            .unwrap_or(1);
        // basis (k x rank): the kept eigenvectors, ordered, scaled by 1/sigma; carry
        // (rank x k) = diag(sigma) V_r^T, what core j+1 is multiplied by.
        ws.basis.clear();
        ws.basis.resize(k * rank, 0.0);
        ws.tmp.clear();
        ws.tmp.resize(rank * k, 0.0);
        for (c, &col) in ws.order[..rank].iter().enumerate() {
            let v = &ws.vecs[col * k..(col + 1) * k];
            for p in 0..k {
                ws.basis[p * rank + c] = v[p] / ws.sigma[c];
                ws.tmp[c * k + p] = ws.sigma[c] * v[p];
            }
        }
        // cols = M V_r diag(1/sigma) (m x rank): the left singular vectors.
        ws.cols.clear();
        ws.cols.resize(m * rank, 0.0);
        multiply(a, k, &ws.basis, rank, &mut ws.cols);
        if rank > 1 && ws.sigma[rank - 1] < REORTHO_RATIO * ws.sigma[0] {
            reorthonormalise(
                &mut ws.cols,
                rank,
                &mut ws.tmp,
                k,
                &mut ws.gram,
                &mut ws.basis,
            );
        }
        let g = cores[j].reset(r0, n, rank);
        g.copy_from_slice(&ws.cols);
        // core j+1 <- carry * core j+1
        let next = &mut cores[j + 1];
        let (q0, qn, q1) = (next.r0(), next.n(), next.r1());
        debug_assert_eq!(q0, k);
        let inner = qn * q1;
        ws.cols.clear();
        ws.cols.extend_from_slice(next.data());
        multiply(&ws.tmp, k, &ws.cols, inner, next.reset(rank, qn, q1));
        Ok(())
    }
}

/// The upper triangle of X^T X for row-major `x` with rows of `k` (the lower is left zero).
fn gram_upper(x: &[f64], k: usize, g: &mut Vec<f64>) {
    g.clear();
    g.resize(k * k, 0.0);
    for row in x.chunks_exact(k) {
        for (p, &v) in row.iter().enumerate() {
            if v == 0.0 {
                continue;
            }
            for (o, &w) in g[p * k + p..(p + 1) * k].iter_mut().zip(&row[p..]) {
                *o += v * w;
            }
        }
    }
}

/// out (rows x c) += x (rows x k) * b (k x c), all row-major.
fn multiply(x: &[f64], k: usize, b: &[f64], c: usize, out: &mut [f64]) {
    for (row, o) in x.chunks_exact(k).zip(out.chunks_exact_mut(c)) {
        for (p, &v) in row.iter().enumerate() {
            if v == 0.0 {
                continue;
            }
            for (dst, &w) in o.iter_mut().zip(&b[p * c..(p + 1) * c]) {
                *dst += v * w;
            }
        }
    }
}

/// Re-orthonormalises the `rank` columns of row-major `cols` (rows of `rank`) by a Cholesky
/// QR, cols = Q R, and folds R into `carry` (rank x k): carry <- R carry, so the product
/// cols * carry is unchanged. `gram` and `inv` are scratch.
fn reorthonormalise(
    cols: &mut [f64],
    rank: usize,
    carry: &mut [f64],
    k: usize,
    gram: &mut Vec<f64>,
    inv: &mut Vec<f64>,
) {
    gram_upper(cols, rank, gram);
    // Upper Cholesky factor R (R^T R = C) in place, row-major upper triangle.
    for p in 0..rank {
        let mut d = gram[p * rank + p];
        for t in 0..p {
            d -= gram[t * rank + p] * gram[t * rank + p];
        }
        if d <= 0.0 {
            // Columns numerically dependent: leave them; the sweep stays exact as a product.
            return;
        }
        let d = d.sqrt();
        gram[p * rank + p] = d;
        for q in p + 1..rank {
            let mut s = gram[p * rank + q];
            for t in 0..p {
                s -= gram[t * rank + p] * gram[t * rank + q];
            }
            gram[p * rank + q] = s / d;
        }
    }
    // inv = R^{-1}, upper triangular, by back substitution column by column.
    inv.clear();
    inv.resize(rank * rank, 0.0);
    for q in 0..rank {
        inv[q * rank + q] = 1.0 / gram[q * rank + q];
        for p in (0..q).rev() {
            let mut s = 0.0;
            for t in p + 1..=q {
                s += gram[p * rank + t] * inv[t * rank + q];
            }
            inv[p * rank + q] = -s / gram[p * rank + p];
        }
    }
    // cols <- cols R^{-1}, row by row (each row through a copy of itself in `tail`).
    let mut row_copy = [0.0f64; 64];
    for row in cols.chunks_exact_mut(rank) {
        let src: &mut [f64] = if rank <= 64 {
            &mut row_copy[..rank]
        } else {
            // Beyond 64 columns (never in a control step): column by column, from the right.
            for q in (0..rank).rev() {
                let mut s = 0.0;
                for t in 0..=q {
                    s += row[t] * inv[t * rank + q];
                }
                row[q] = s;
            }
            continue;
        };
        src.copy_from_slice(row);
        row.iter_mut().for_each(|x| *x = 0.0);
        for (t, &v) in src.iter().enumerate() {
            for (o, &w) in row[t..].iter_mut().zip(&inv[t * rank + t..(t + 1) * rank]) {
                *o += v * w;
            }
        }
    }
    // carry <- R carry (R upper triangular), row by row from the top.
    for p in 0..rank {
        for c in 0..k {
            let mut s = 0.0;
            for q in p..rank {
                s += gram[p * rank + q] * carry[q * k + c];
            }
            carry[p * k + c] = s;
        }
    }
}

/// The off-diagonal part of a Jacobi rotation in the (p, q) plane, p < q, on the upper
/// triangle of `a`: entry (x, y) with x < y lives at a[x * k + y].
fn rotate(a: &mut [f64], k: usize, p: usize, q: usize, c: f64, s: f64) {
    for r in 0..p {
        let (x, y) = (a[r * k + p], a[r * k + q]);
        a[r * k + p] = c * x - s * y;
        a[r * k + q] = s * x + c * y;
    }
    for r in p + 1..q {
        let (x, y) = (a[p * k + r], a[r * k + q]);
        a[p * k + r] = c * x - s * y;
        a[r * k + q] = s * x + c * y;
    }
    let (rp, rq) = a.split_at_mut(q * k);
    for (x, y) in rp[p * k + q + 1..(p + 1) * k]
        .iter_mut()
        .zip(&mut rq[q + 1..k])
    {
        let (xv, yv) = (*x, *y);
        *x = c * xv - s * yv;
        *y = s * xv + c * yv;
    }
}

/// Cyclic Jacobi on a symmetric k x k row-major `a` (its upper triangle is read): on return its diagonal holds the
/// eigenvalues and row p of `vecs` (k x k) the eigenvector of the p-th. A pair is rotated
/// while its coupling is above roundoff of sqrt(a_pp a_qq), which keeps the small
/// eigenvalues of a graded Gram matrix to relative accuracy; `Err` gives the sweeps tried.
fn jacobi_eigen(a: &mut [f64], k: usize, vecs: &mut Vec<f64>) -> Result<(), usize> {
    const MAX_SWEEPS: usize = 60;
    vecs.clear();
    vecs.resize(k * k, 0.0);
    for p in 0..k {
        vecs[p * k + p] = 1.0;
    }
    for _ in 0..MAX_SWEEPS {
        let mut rotated = false;
        for p in 0..k {
            for q in p + 1..k {
                let apq = a[p * k + q];
                let (app, aqq) = (a[p * k + p], a[q * k + q]);
                if apq * apq <= (f64::EPSILON * f64::EPSILON) * (app * aqq).abs() {
                    a[p * k + q] = 0.0;
                    continue;
                }
                rotated = true;
                let theta = (aqq - app) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // A <- J^T A J: rows and columns p and q change; only the upper triangle is
                // kept (the caller reads the diagonal alone).
                rotate(a, k, p, q, c, s);
                a[p * k + p] = app - t * apq;
                a[q * k + q] = aqq + t * apq;
                a[p * k + q] = 0.0;
                let (vp, vq) = vecs.split_at_mut(q * k);
                for (x, y) in vp[p * k..(p + 1) * k].iter_mut().zip(&mut vq[..k]) {
                    let (xp, yq) = (*x, *y);
                    *x = c * xp - s * yq;
                    *y = s * xp + c * yq;
                }
            }
        }
        if !rotated {
            return Ok(());
        }
    }
    Err(MAX_SWEEPS)
}
