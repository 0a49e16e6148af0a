//! TT-rounding: right-to-left QR orthogonalisation, then left-to-right truncated SVD, on
//! faer's in-place kernels. A [`RoundWorkspace`] sized once makes repeated rounding (the
//! control loop's) free of heap allocation.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::householder;
use faer::linalg::qr::no_pivoting::factor as qr;
use faer::linalg::svd::{self, ComputeSvdVectors};
use faer::{Conj, Mat, MatMut, MatRef, Par};

use super::{TensorTrain, TtError};

/// How far a rounding may truncate: a relative Frobenius tolerance and a rank cap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truncation {
    /// Relative error allowed over the whole train, ||A - round(A)|| <= tolerance * ||A||
    /// (when the cap does not bind).
    pub tolerance: f64,
    /// Largest bond rank kept.
    pub max_rank: usize,
}

impl Truncation {
    /// Truncate by relative tolerance only.
    pub fn tolerance(tolerance: f64) -> Self {
        Self {
            tolerance,
            max_rank: usize::MAX,
        }
    }

    /// Truncate by rank cap only (keeps everything above machine precision otherwise).
    pub fn rank(max_rank: usize) -> Self {
        Self {
            tolerance: 0.0,
            max_rank,
        }
    }

    /// Both a tolerance and a cap.
    pub fn new(tolerance: f64, max_rank: usize) -> Self {
        Self {
            tolerance,
            max_rank,
        }
    }

    /// Per-bond absolute threshold: the errors of d-1 SVDs add in squares.
    pub(crate) fn bond_threshold(&self, norm: f64, d: usize) -> f64 {
        self.tolerance * norm / ((d.max(2) - 1) as f64).sqrt()
    }

    /// Smallest rank whose discarded tail sum_{j >= r} s_j^2 is <= delta^2, within the cap.
    /// Exact zeros are always dropped (but at least one singular value is kept).
    pub(crate) fn rank_for(&self, s: &[f64], delta: f64) -> usize {
        let mut tail = 0.0;
        let mut r = s.len();
        while r > 1 {
            let next = tail + s[r - 1] * s[r - 1];
            if next > delta * delta && s[r - 1] > 0.0 {
                break;
            }
            tail = next;
            r -= 1;
        }
        r.min(self.max_rank).max(1)
    }
}

/// Output of [`thin_svd`], row-major: `a = u diag(s) vt`, with k = min(m, n).
pub(crate) struct SvdOut {
    pub u: Vec<f64>,
    pub s: Vec<f64>,
    pub vt: Vec<f64>,
    pub k: usize,
}

/// Thin SVD of a row-major m x n matrix (allocating; for preprocessing, not the hot path).
pub(crate) fn thin_svd(a: &[f64], m: usize, n: usize) -> Result<SvdOut, TtError> {
    let mat = MatRef::from_row_major_slice(a, m, n);
    let svd = mat
        .thin_svd()
        .map_err(|e| TtError::Numerical(format!("SVD of a {m}x{n} matrix: {e:?}")))?;
    let k = m.min(n);
    let (u, v) = (svd.U(), svd.V());
    let s = svd.S().column_vector();
    let mut out = SvdOut {
        u: vec![0.0; m * k],
        s: (0..k).map(|j| s[j]).collect(),
        vt: vec![0.0; k * n],
        k,
    };
    for i in 0..m {
        for j in 0..k {
            out.u[i * k + j] = u[(i, j)];
        }
    }
    for j in 0..k {
        for c in 0..n {
            out.vt[j * n + c] = v[(c, j)];
        }
    }
    Ok(out)
}

/// Scratch space for rounding trains whose ranks stay <= `max_rank` and modes <= `max_n`.
pub struct RoundWorkspace {
    max_rank: usize,
    max_n: usize,
    a: Mat<f64>,
    q_coeff: Mat<f64>,
    q: Mat<f64>,
    u: Mat<f64>,
    v: Mat<f64>,
    s: Vec<f64>,
    tmp: Vec<f64>,
    mem: MemBuffer,
}

impl RoundWorkspace {
    /// Scratch for ranks up to `max_rank` (before truncation) and mode sizes up to `max_n`.
    pub fn new(max_rank: usize, max_n: usize) -> Self {
        let rows = max_rank * max_n;
        let cols = max_rank;
        let mut reqs = Vec::new();
        // Every unfolding met has m = r * n rows (r, n within the caps) and <= max_rank columns.
        let mut ms: Vec<usize> = (1..=max_rank)
            .flat_map(|r| (1..=max_n).map(move |n| r * n))
            .collect();
        ms.sort_unstable();
        ms.dedup();
        for &m in &ms {
            for n in 1..=cols.min(m) {
                let bs = qr::recommended_block_size::<f64>(m, n);
                reqs.push(qr::qr_in_place_scratch::<f64>(
                    m,
                    n,
                    bs,
                    Par::Seq,
                    default(),
                ));
                reqs.push(
                    householder::apply_block_householder_sequence_on_the_left_in_place_scratch::<
                        f64,
                    >(m, bs, n),
                );
            }
            // SVD scratch for every shape we can meet (rows x cols and its transpose).
            for n in 1..=cols {
                reqs.push(svd::svd_scratch::<f64>(
                    m,
                    n,
                    ComputeSvdVectors::Thin,
                    ComputeSvdVectors::Thin,
                    Par::Seq,
                    default(),
                ));
            }
        }
        let req = StackReq::any_of(&reqs);
        Self {
            max_rank,
            max_n,
            a: Mat::zeros(rows, cols),
            q_coeff: Mat::zeros(cols.max(1), cols),
            q: Mat::zeros(rows, cols),
            u: Mat::zeros(rows, cols),
            v: Mat::zeros(cols, cols),
            s: vec![0.0; cols],
            tmp: Vec::with_capacity(rows * cols),
            mem: MemBuffer::new(req),
        }
    }

    /// Makes room for `tt` if it has outgrown the workspace (allocates only then).
    fn grow_for(&mut self, tt: &TensorTrain) {
        if !self.fits(tt) {
            *self = RoundWorkspace::new(
                tt.max_rank().max(self.max_rank),
                tt.shape().into_iter().max().unwrap_or(1).max(self.max_n),
            );
        }
    }

    fn fits(&self, tt: &TensorTrain) -> bool {
        tt.cores()
            .iter()
            .all(|c| c.r0() <= self.max_rank && c.r1() <= self.max_rank && c.n() <= self.max_n)
    }
}

impl std::fmt::Debug for RoundWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RoundWorkspace")
            .field("max_rank", &self.max_rank)
            .field("max_n", &self.max_n)
            .finish_non_exhaustive()
    }
}

fn default<T: Default>() -> T {
    T::default()
}

impl TensorTrain {
    /// Rounds to within `trunc` (allocating a workspace for this call).
    pub fn round(&self, trunc: Truncation) -> Result<Self, TtError> {
        let mut out = self.clone();
        let mut ws = RoundWorkspace::new(
            self.max_rank().max(1),
            self.shape().into_iter().max().unwrap_or(1),
        );
        out.round_in_place(trunc, &mut ws)?;
        Ok(out)
    }

    /// Rounds in place. With cores that have capacity for the workspace's ranks, this does not
    /// touch the heap. Returns the norm of the rounded train (read off its last core, for free).
    pub fn round_in_place(
        &mut self,
        trunc: Truncation,
        ws: &mut RoundWorkspace,
    ) -> Result<f64, TtError> {
        ws.grow_for(self);
        self.orthogonalize_right_to_left(ws)?;
        self.truncate_sweep(trunc, ws)
    }

    /// The second half of rounding: left-to-right truncated SVDs, for a train whose cores
    /// 1..d-1 are already right-orthonormal (core 0 carries the norm). Leaves cores 0..d-2
    /// left-orthonormal and returns the rounded train's norm.
    pub fn truncate_sweep(
        &mut self,
        trunc: Truncation,
        ws: &mut RoundWorkspace,
    ) -> Result<f64, TtError> {
        ws.grow_for(self);
        self.sweep_bonds(trunc, |tt, j, delta| tt.truncate_bond(j, trunc, delta, ws))
    }

    /// A truncating sweep's frame, whatever truncates a bond: the per-bond threshold from
    /// core 0's norm (the whole train's, cores 1..d-1 being right-orthonormal), `bond` on
    /// bonds 0..d-2 in turn, and the rounded norm read off the last core (cores 0..d-2 are
    /// then left-orthonormal, so it carries the whole norm).
    pub(super) fn sweep_bonds(
        &mut self,
        trunc: Truncation,
        mut bond: impl FnMut(&mut Self, usize, f64) -> Result<(), TtError>,
    ) -> Result<f64, TtError> {
        let d = self.ndim();
        let norm = frobenius(self.cores()[0].data());
        if d == 1 || norm == 0.0 {
            return Ok(norm);
        }
        let delta = trunc.bond_threshold(norm, d);
        for j in 0..d - 1 {
            bond(self, j, delta)?;
        }
        Ok(frobenius(self.cores()[d - 1].data()))
    }

    /// Makes cores 1..d-1 right-orthonormal (their right unfoldings have orthonormal rows).
    fn orthogonalize_right_to_left(&mut self, ws: &mut RoundWorkspace) -> Result<(), TtError> {
        let d = self.ndim();
        for j in (1..d).rev() {
            let cores = self.cores_mut();
            let (r0, n, r1) = (cores[j].r0(), cores[j].n(), cores[j].r1());
            let (m, k) = (n * r1, r0); // M = right unfolding transposed: (n r1) x r0
            let size = m.min(k);
            {
                let mut a = ws.a.as_mut().submatrix_mut(0, 0, m, k);
                let g = cores[j].data();
                for aa in 0..r0 {
                    for i in 0..n {
                        for b in 0..r1 {
                            a[(i * r1 + b, aa)] = g[(aa * n + i) * r1 + b];
                        }
                    }
                }
            }
            let bs = qr::recommended_block_size::<f64>(m, k);
            let stack = MemStack::new(&mut ws.mem);
            qr::qr_in_place(
                ws.a.as_mut().submatrix_mut(0, 0, m, k),
                ws.q_coeff.as_mut().submatrix_mut(0, 0, bs, size),
                Par::Seq,
                stack,
                default(),
            );
            let mut q = ws.q.as_mut().submatrix_mut(0, 0, m, size);
            identity(q.as_mut());
            householder::apply_block_householder_sequence_on_the_left_in_place_with_conj(
                ws.a.as_ref().submatrix(0, 0, m, size),
                ws.q_coeff.as_ref().submatrix(0, 0, bs, size),
                Conj::No,
                q.as_mut(),
                Par::Seq,
                stack,
            );
            // core j <- Q^T as size x n x r1
            let g = cores[j].reset(size, n, r1);
            for c in 0..size {
                for i in 0..n {
                    for b in 0..r1 {
                        g[(c * n + i) * r1 + b] = q[(i * r1 + b, c)];
                    }
                }
            }
            // core j-1 <- core j-1 * R^T  (R is size x r0, upper triangular)
            let r = ws.a.as_ref().submatrix(0, 0, size, k);
            let prev = &mut cores[j - 1];
            let (p0, pn, p1) = (prev.r0(), prev.n(), prev.r1());
            debug_assert_eq!(p1, r0);
            ws.tmp.clear();
            ws.tmp.extend_from_slice(prev.data());
            let g = prev.reset(p0, pn, size);
            for row in 0..p0 * pn {
                let src = &ws.tmp[row * p1..(row + 1) * p1];
                for c in 0..size {
                    let mut acc = 0.0;
                    for (aa, &s) in src.iter().enumerate().skip(c) {
                        acc += s * r[(c, aa)];
                    }
                    g[row * size + c] = acc;
                }
            }
        }
        Ok(())
    }

    /// Truncated SVD of core j's left unfolding; the factor S V^T moves into core j+1.
    fn truncate_bond(
        &mut self,
        j: usize,
        trunc: Truncation,
        delta: f64,
        ws: &mut RoundWorkspace,
    ) -> Result<(), TtError> {
        let cores = self.cores_mut();
        let (r0, n, r1) = (cores[j].r0(), cores[j].n(), cores[j].r1());
        let (m, k) = (r0 * n, r1);
        let size = m.min(k);
        let a = MatRef::from_row_major_slice(cores[j].data(), m, k);
        let stack = MemStack::new(&mut ws.mem);
        svd::svd(
            a,
            faer::diag::DiagMut::from_slice_mut(&mut ws.s[..size]),
            Some(ws.u.as_mut().submatrix_mut(0, 0, m, size)),
            Some(ws.v.as_mut().submatrix_mut(0, 0, k, size)),
            Par::Seq,
            stack,
            default(),
        )
        .map_err(|e| {
            TtError::Numerical(format!("SVD of a {m}x{k} unfolding at bond {j}: {e:?}"))
        })?;
        let rank = trunc.rank_for(&ws.s[..size], delta);
        let u = ws.u.as_ref();
        let g = cores[j].reset(r0, n, rank);
        for row in 0..m {
            for c in 0..rank {
                g[row * rank + c] = u[(row, c)];
            }
        }
        // core j+1 <- diag(s) V^T * core j+1
        let next = &mut cores[j + 1];
        let (q0, qn, q1) = (next.r0(), next.n(), next.r1());
        debug_assert_eq!(q0, r1);
        ws.tmp.clear();
        ws.tmp.extend_from_slice(next.data());
        let inner = qn * q1;
        let v = ws.v.as_ref();
        let g = next.reset(rank, qn, q1);
        for c in 0..rank {
            let dst = &mut g[c * inner..(c + 1) * inner];
            for b in 0..q0 {
                let w = ws.s[c] * v[(b, c)];
                if w == 0.0 {
                    continue;
                }
                for (o, s) in dst.iter_mut().zip(&ws.tmp[b * inner..(b + 1) * inner]) {
                    *o += w * s;
                }
            }
        }
        Ok(())
    }
}

fn frobenius(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn identity(mut q: MatMut<'_, f64>) {
    for c in 0..q.ncols() {
        for r in 0..q.nrows() {
            q[(r, c)] = if r == c { 1.0 } else { 0.0 };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::tt::tests::random_tt;

    fn rel_err(a: &TensorTrain, b: &TensorTrain) -> f64 {
        let (fa, fb) = (a.to_full(), b.to_full());
        let e: f64 = fa.iter().zip(&fb).map(|(x, y)| (x - y).powi(2)).sum();
        let n: f64 = fb.iter().map(|y| y * y).sum();
        (e / n).sqrt()
    }

    #[test]
    fn rounding_a_redundant_sum_recovers_the_rank() {
        let mut rng = Rng::new(21);
        for d in 2..=5 {
            let shape: Vec<usize> = (0..d).map(|i| 3 + i % 2).collect();
            let ranks: Vec<usize> = (0..d - 1).map(|i| 2 + i % 2).collect();
            let a = random_tt(&mut rng, &shape, &ranks);
            // a + a + a has doubled-up ranks but the same content as 3a.
            let s = a.add(&a).unwrap().add(&a).unwrap();
            let r = s.round(Truncation::tolerance(1e-12)).unwrap();
            assert!(
                r.ranks().iter().zip(&a.ranks()).all(|(x, y)| x <= y),
                "{:?}",
                r.ranks()
            );
            // Exact up to floating point; 1e-12 relative allows for the QR/SVD roundoff.
            assert!(rel_err(&r, &a.scaled(3.0)) < 1e-12);
        }
    }

    #[test]
    fn rounding_error_within_tolerance_and_cap_respected() {
        let mut rng = Rng::new(4);
        let shape = [4, 4, 4, 4, 4];
        let a = random_tt(&mut rng, &shape, &[4, 6, 6, 4]);
        for tol in [0.3, 0.1, 0.01] {
            let r = a.round(Truncation::tolerance(tol)).unwrap();
            let e = rel_err(&r, &a);
            assert!(e <= tol * (1.0 + 1e-10), "tol {tol}: {e}");
        }
        let r = a.round(Truncation::rank(3)).unwrap();
        assert!(r.max_rank() <= 3);
        // Rank-capped rounding is quasi-optimal: compare with the TT-SVD of the full tensor.
        let full = a.to_full();
        let best = TensorTrain::from_full(&full, &shape, Truncation::rank(3)).unwrap();
        assert!(rel_err(&r, &a) <= rel_err(&best, &a) * 1.0001 + 1e-12);
    }

    #[test]
    fn in_place_rounding_reuses_the_workspace() {
        let mut rng = Rng::new(8);
        let a = random_tt(&mut rng, &[5, 5, 5], &[3, 3]);
        let mut ws = RoundWorkspace::new(7, 5);
        let mut b = a.add(&a).unwrap();
        let norm = b
            .round_in_place(Truncation::tolerance(1e-12), &mut ws)
            .unwrap();
        assert!((norm - 2.0 * a.norm()).abs() < 1e-10 * norm);
        assert!(rel_err(&b, &a.scaled(2.0)) < 1e-12);
    }
}
