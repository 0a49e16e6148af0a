//! Tensor trains: a d-way array stored as d cores of shape r_{i-1} x n_i x r_i.
//!
//! Entry `k` of the tensor is the product of the matrices `G_i[:, k_i, :]`. Storage, algebra
//! and contractions cost O(d n r^2) instead of O(n^d). Construction from a full tensor
//! (TT-SVD), rounding and cross approximation live in the submodules.

mod block_add;
mod core;
mod cross;
mod full;
mod gram;
mod round;
mod splitting;
mod update;

pub use self::core::Core;
pub use block_add::BlockAddScratch;
pub use cross::{CrossOptions, CrossReport, EVAL_CHUNK, cross};
pub use full::{ravel, unravel};
pub use gram::GramWorkspace;
pub use round::{RoundWorkspace, Truncation};
pub use splitting::SplittingScratch;
pub use update::OrthoScratch;

use thiserror::Error;

/// What can go wrong building or combining tensor trains.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TtError {
    /// Two operands do not have the same mode sizes.
    #[error("mode sizes differ: {left:?} vs {right:?}")]
    ShapeMismatch {
        /// Mode sizes of the left operand.
        left: Vec<usize>,
        /// Mode sizes of the right operand.
        right: Vec<usize>,
    },
    /// A tensor train needs at least one mode, each of positive size.
    #[error("invalid shape {0:?}: need at least one mode, each of size >= 1")]
    BadShape(Vec<usize>),
    /// Neighbouring cores disagree on the rank between them.
    #[error(
        "core {index}: left rank {got} does not match the previous core's right rank {expected}"
    )]
    RankMismatch {
        /// Index of the offending core.
        index: usize,
        /// Rank the previous core ends with.
        expected: usize,
        /// Rank this core starts with.
        got: usize,
    },
    /// A mode index, vector or matrix does not fit the mode it is applied to.
    #[error("mode {mode}: {what}")]
    BadMode {
        /// The mode concerned.
        mode: usize,
        /// What does not fit.
        what: String,
    },
    /// A linear-algebra kernel failed (an SVD that did not converge).
    #[error("linear algebra failure: {0}")]
    Numerical(String),
    /// A cross was stopped by its cancellation token (cancelled, or past its deadline).
    #[error("stopped: {0}")]
    Stopped(#[from] crate::cancel::Stopped),
}

/// `count` empty vectors, each with room for `capacity` numbers: the scratch of a sweep.
/// (`vec![Vec::with_capacity(c); n]` would not do: a clone of an empty vector has none.)
pub(crate) fn scratch_vecs(count: usize, capacity: usize) -> Vec<Vec<f64>> {
    (0..count).map(|_| Vec::with_capacity(capacity)).collect()
}

/// A dot product in four interleaved lanes, which the compiler vectorises; a fixed order of
/// additions, so the same bits on every run (the hot path's kernels use it).
#[inline(always)]
pub(crate) fn dot(x: &[f64], y: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (xc, yc) = (x.chunks_exact(4), y.chunks_exact(4));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (a, b) in xc.zip(yc) {
        for l in 0..4 {
            acc[l] += a[l] * b[l];
        }
    }
    let mut tail = 0.0;
    for (a, b) in xr.iter().zip(yr) {
        tail += a * b;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// A tensor train: cores `G_0 .. G_{d-1}`, core i of shape r_i x n_i x r_{i+1}, r_0 = r_d = 1.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorTrain {
    cores: Vec<Core>,
}

impl TensorTrain {
    /// Builds a train from cores, checking that neighbouring ranks match and the ends are 1.
    pub fn from_cores(cores: Vec<Core>) -> Result<Self, TtError> {
        if cores.is_empty() {
            return Err(TtError::BadShape(vec![]));
        }
        let mut expected = 1;
        for (index, c) in cores.iter().enumerate() {
            if c.r0() != expected {
                return Err(TtError::RankMismatch {
                    index,
                    expected,
                    got: c.r0(),
                });
            }
            expected = c.r1();
        }
        if expected != 1 {
            return Err(TtError::RankMismatch {
                index: cores.len(),
                expected: 1,
                got: expected,
            });
        }
        Ok(Self { cores })
    }

    /// The rank-1 train `v_0 o v_1 o ... o v_{d-1}` (outer product of vectors).
    pub fn rank1(vectors: &[Vec<f64>]) -> Result<Self, TtError> {
        let cores = vectors
            .iter()
            .map(|v| Core::from_data(1, v.len(), 1, v.clone()))
            .collect::<Result<Vec<_>, _>>()?;
        Self::from_cores(cores)
    }

    /// The all-zero train of the given shape (rank 1, zero cores).
    pub fn zeros(shape: &[usize]) -> Result<Self, TtError> {
        if shape.is_empty() || shape.contains(&0) {
            return Err(TtError::BadShape(shape.to_vec()));
        }
        Self::from_cores(shape.iter().map(|&n| Core::zeros(1, n, 1)).collect())
    }

    /// Number of modes d.
    pub fn ndim(&self) -> usize {
        self.cores.len()
    }

    /// Mode sizes n_0 .. n_{d-1}.
    pub fn shape(&self) -> Vec<usize> {
        self.cores.iter().map(Core::n).collect()
    }

    /// Bond ranks r_1 .. r_{d-1} (the interior ones; the ends are always 1).
    pub fn ranks(&self) -> Vec<usize> {
        self.cores[..self.cores.len() - 1]
            .iter()
            .map(Core::r1)
            .collect()
    }

    /// The largest bond rank (1 for a single mode).
    pub fn max_rank(&self) -> usize {
        self.ranks().into_iter().max().unwrap_or(1)
    }

    /// Number of stored parameters, sum of r_{i-1} n_i r_i.
    pub fn num_params(&self) -> usize {
        self.cores.iter().map(|c| c.data().len()).sum()
    }

    /// The cores, in order.
    pub fn cores(&self) -> &[Core] {
        &self.cores
    }

    /// Mutable access to the cores, for in-place algorithms that keep ranks consistent.
    pub(crate) fn cores_mut(&mut self) -> &mut Vec<Core> {
        &mut self.cores
    }

    /// The entry at multi-index `idx`.
    pub fn eval(&self, idx: &[usize]) -> Result<f64, TtError> {
        self.check_index(idx)?;
        let mut v = vec![1.0];
        let mut w = Vec::new();
        for (c, &i) in self.cores.iter().zip(idx) {
            c.left_mul_slice(&v, i, &mut w);
            std::mem::swap(&mut v, &mut w);
        }
        Ok(v[0])
    }

    /// Entries at many multi-indices, given flat (`idx.len() = npoints * d`).
    pub fn eval_batch(&self, idx: &[usize]) -> Result<Vec<f64>, TtError> {
        let d = self.ndim();
        if !idx.len().is_multiple_of(d) {
            return Err(TtError::BadMode {
                mode: 0,
                what: format!("{} indices is not a multiple of d = {d}", idx.len()),
            });
        }
        let mut out = Vec::with_capacity(idx.len() / d);
        let mut v = Vec::with_capacity(self.max_rank());
        let mut w = Vec::with_capacity(self.max_rank());
        for p in idx.chunks_exact(d) {
            self.check_index(p)?;
            v.clear();
            v.push(1.0);
            for (c, &i) in self.cores.iter().zip(p) {
                c.left_mul_slice(&v, i, &mut w);
                std::mem::swap(&mut v, &mut w);
            }
            out.push(v[0]);
        }
        Ok(out)
    }

    fn check_index(&self, idx: &[usize]) -> Result<(), TtError> {
        if idx.len() != self.ndim() {
            return Err(TtError::BadMode {
                mode: 0,
                what: format!(
                    "index has {} entries, tensor has {} modes",
                    idx.len(),
                    self.ndim()
                ),
            });
        }
        for (mode, (&i, c)) in idx.iter().zip(&self.cores).enumerate() {
            if i >= c.n() {
                return Err(TtError::BadMode {
                    mode,
                    what: format!("index {i} out of range 0..{}", c.n()),
                });
            }
        }
        Ok(())
    }

    fn check_same_shape(&self, other: &Self) -> Result<(), TtError> {
        if self.shape() != other.shape() {
            return Err(TtError::ShapeMismatch {
                left: self.shape(),
                right: other.shape(),
            });
        }
        Ok(())
    }

    /// `c * self` (scales the first core).
    pub fn scaled(&self, c: f64) -> Self {
        let mut out = self.clone();
        out.cores[0].scale(c);
        out
    }

    /// `self + other`, exact: ranks add (block-diagonal cores). Round afterwards to compress.
    pub fn add(&self, other: &Self) -> Result<Self, TtError> {
        self.check_same_shape(other)?;
        let d = self.ndim();
        let cores = self
            .cores
            .iter()
            .zip(&other.cores)
            .enumerate()
            .map(|(i, (a, b))| Core::block_sum(a, b, i == 0, i == d - 1))
            .collect();
        Self::from_cores(cores)
    }

    /// `self - other`, exact.
    pub fn sub(&self, other: &Self) -> Result<Self, TtError> {
        self.add(&other.scaled(-1.0))
    }

    /// Element-wise (Hadamard) product; ranks multiply.
    pub fn hadamard(&self, other: &Self) -> Result<Self, TtError> {
        self.check_same_shape(other)?;
        let cores = self
            .cores
            .iter()
            .zip(&other.cores)
            .map(|(a, b)| Core::kron_slices(a, b))
            .collect();
        Self::from_cores(cores)
    }

    /// Inner product sum_k A_k B_k, in O(d n r^3) without forming either tensor.
    pub fn dot(&self, other: &Self) -> Result<f64, TtError> {
        self.check_same_shape(other)?;
        // m[a, b]: contraction of the first cores, a over self's rank, b over other's.
        let mut m = vec![1.0];
        let (mut ra, mut rb) = (1, 1);
        for (a, b) in self.cores.iter().zip(&other.cores) {
            let (na, nb) = (a.r1(), b.r1());
            // t[b0, i, a1] = sum_a0 m[a0, b0] A[a0, i, a1]
            let n = a.n();
            let mut t = vec![0.0; rb * n * na];
            for a0 in 0..ra {
                for b0 in 0..rb {
                    let mv = m[a0 * rb + b0];
                    if mv == 0.0 {
                        continue;
                    }
                    for i in 0..n {
                        let src = a.fiber(a0, i);
                        let dst = &mut t[(b0 * n + i) * na..(b0 * n + i + 1) * na];
                        for (d, s) in dst.iter_mut().zip(src) {
                            *d += mv * s;
                        }
                    }
                }
            }
            // m'[a1, b1] = sum_{b0, i} t[b0, i, a1] B[b0, i, b1]
            let mut next = vec![0.0; na * nb];
            for b0 in 0..rb {
                for i in 0..n {
                    let trow = &t[(b0 * n + i) * na..(b0 * n + i + 1) * na];
                    let brow = b.fiber(b0, i);
                    for (a1, &tv) in trow.iter().enumerate() {
                        if tv == 0.0 {
                            continue;
                        }
                        let dst = &mut next[a1 * nb..(a1 + 1) * nb];
                        for (d, s) in dst.iter_mut().zip(brow) {
                            *d += tv * s;
                        }
                    }
                }
            }
            m = next;
            ra = na;
            rb = nb;
        }
        Ok(m[0])
    }

    /// Frobenius norm, sqrt(<A, A>).
    pub fn norm(&self) -> f64 {
        self.dot(self).map(|v| v.max(0.0).sqrt()).unwrap_or(0.0)
    }

    /// Sum of all entries (the inner product with the all-ones tensor).
    pub fn sum(&self) -> f64 {
        let ones: Vec<Vec<f64>> = self.shape().iter().map(|&n| vec![1.0; n]).collect();
        self.contract_all(&ones).unwrap_or(0.0)
    }

    /// Full contraction with one vector per mode: sum_k A_k prod_i v_i[k_i].
    pub fn contract_all(&self, vectors: &[Vec<f64>]) -> Result<f64, TtError> {
        if vectors.len() != self.ndim() {
            return Err(TtError::BadMode {
                mode: 0,
                what: format!("{} vectors for {} modes", vectors.len(), self.ndim()),
            });
        }
        let mut v = vec![1.0];
        for (mode, (c, x)) in self.cores.iter().zip(vectors).enumerate() {
            if x.len() != c.n() {
                return Err(TtError::BadMode {
                    mode,
                    what: format!("vector of length {} for mode size {}", x.len(), c.n()),
                });
            }
            let m = c.contract_mode(x);
            let mut w = vec![0.0; c.r1()];
            for (a, &va) in v.iter().enumerate() {
                for (b, wb) in w.iter_mut().enumerate() {
                    *wb += va * m[a * c.r1() + b];
                }
            }
            v = w;
        }
        Ok(v[0])
    }

    /// Applies a matrix `m` (rows x n_mode, row-major) to one mode: the mode's size becomes
    /// `rows`. This is how quadrature values become basis coefficients (paper eq. 8).
    pub fn apply_mode_matrix(&self, mode: usize, m: &[f64], rows: usize) -> Result<Self, TtError> {
        let c = self.cores.get(mode).ok_or(TtError::BadMode {
            mode,
            what: "no such mode".into(),
        })?;
        if m.len() != rows * c.n() || rows == 0 {
            return Err(TtError::BadMode {
                mode,
                what: format!(
                    "matrix has {} entries, expected {rows} x {}",
                    m.len(),
                    c.n()
                ),
            });
        }
        let mut out = self.clone();
        out.cores[mode] = c.apply_matrix(m, rows);
        Ok(out)
    }

    /// Contracts one mode with a vector, removing it; the resulting matrix is merged into a
    /// neighbouring core. A single-mode train cannot lose its only mode.
    pub fn contract_mode(&self, mode: usize, v: &[f64]) -> Result<Self, TtError> {
        let d = self.ndim();
        let c = self.cores.get(mode).ok_or(TtError::BadMode {
            mode,
            what: "no such mode".into(),
        })?;
        if d == 1 {
            return Err(TtError::BadMode {
                mode,
                what: "cannot contract the only mode".into(),
            });
        }
        if v.len() != c.n() {
            return Err(TtError::BadMode {
                mode,
                what: format!("vector of length {} for mode size {}", v.len(), c.n()),
            });
        }
        let mat = c.contract_mode(v); // r0 x r1
        let mut cores = self.cores.clone();
        cores.remove(mode);
        if mode < d - 1 {
            // next core (now at `mode`) absorbs the matrix on its left.
            cores[mode] = cores[mode].left_matmul(&mat, c.r0());
        } else {
            cores[mode - 1] = cores[mode - 1].right_matmul(&mat, c.r1());
        }
        Self::from_cores(cores)
    }
}

impl TensorTrain {
    /// In place, `self <- a * self + b * (v_0 o ... o v_{d-1})`: the rank grows by one.
    /// With cores reserved for the new ranks ([`TensorTrain::reserve_ranks`]) and a scratch
    /// of that size, nothing is allocated (the control loop's update).
    pub fn axpby_rank1(&mut self, a: f64, b: f64, vectors: &[Vec<f64>], scratch: &mut Vec<f64>) {
        self.axpby_weighted(a, b, None, vectors, scratch);
    }

    /// In place, `self <- a * self + b * (L (.) (v_0 o ... o v_{d-1}))` with L a train (or all
    /// ones when `None`): the rank grows by rank(L). Allocation-free like [`Self::axpby_rank1`].
    pub fn axpby_weighted(
        &mut self,
        a: f64,
        b: f64,
        weight: Option<&TensorTrain>,
        vectors: &[Vec<f64>],
        scratch: &mut Vec<f64>,
    ) {
        self.axpby_impl(0, a, b, weight, vectors, scratch);
    }

    /// [`Self::axpby_weighted`] with `a` applied to core `scaled` (the last core keeps a
    /// left-orthogonal train's orthonormal cores intact).
    pub(crate) fn axpby_impl(
        &mut self,
        scaled: usize,
        a: f64,
        b: f64,
        weight: Option<&TensorTrain>,
        vectors: &[Vec<f64>],
        scratch: &mut Vec<f64>,
    ) {
        let d = self.ndim();
        for (j, (core, v)) in self.cores.iter_mut().zip(vectors).enumerate() {
            let (r0, n, r1) = (core.r0(), core.n(), core.r1());
            let (l0, l1) = weight.map_or((1, 1), |w| (w.cores[j].r0(), w.cores[j].r1()));
            let (first, last) = (j == 0, j == d - 1);
            let s0 = if first { 1 } else { r0 + l0 };
            let s1 = if last { 1 } else { r1 + l1 };
            scratch.clear();
            scratch.extend_from_slice(core.data());
            let scale = if j == scaled { a } else { 1.0 };
            let g = core.reset(s0, n, s1);
            for p in 0..r0 {
                for i in 0..n {
                    let src = &scratch[(p * n + i) * r1..(p * n + i + 1) * r1];
                    let dst = &mut g[(p * n + i) * s1..(p * n + i) * s1 + r1];
                    for (o, x) in dst.iter_mut().zip(src) {
                        *o = scale * x;
                    }
                }
            }
            // the new term sits in the last row/column block
            let p0 = if first { 0 } else { r0 };
            let q0 = if last { 0 } else { r1 };
            let coef = if first { b } else { 1.0 };
            for p in 0..l0 {
                for i in 0..n {
                    let o = ((p0 + p) * n + i) * s1 + q0;
                    match weight {
                        Some(w) => {
                            for (q, lv) in w.cores[j].fiber(p, i).iter().enumerate() {
                                g[o + q] += coef * v[i] * lv;
                            }
                        }
                        None => g[o] += coef * v[i],
                    }
                }
            }
        }
    }

    /// Sets the train to zero with all ranks 1, keeping the cores' storage.
    pub fn set_zero(&mut self) {
        for c in &mut self.cores {
            let n = c.n();
            c.reset(1, n, 1);
        }
    }

    /// Reserves every core's storage for bond ranks up to `rank` (so that updates and
    /// rounding up to that rank never reallocate).
    pub fn reserve_ranks(&mut self, rank: usize) {
        let d = self.ndim();
        for (j, c) in self.cores.iter_mut().enumerate() {
            let r0 = if j == 0 { 1 } else { rank };
            let r1 = if j == d - 1 { 1 } else { rank };
            c.reserve_total(r0 * c.n() * r1);
        }
    }

    /// The weighted inner product sum_k L_k X_k Y_k of three trains (L = self), in
    /// O(d n r^3 r_L) without forming the Hadamard product.
    pub fn weighted_dot(&self, x: &Self, y: &Self) -> Result<f64, TtError> {
        self.check_same_shape(x)?;
        self.check_same_shape(y)?;
        // state m[(a, l, b)] over x's, self's and y's ranks
        let mut m = vec![1.0];
        let (mut ra, mut rl, mut rb) = (1, 1, 1);
        for ((lc, xc), yc) in self.cores.iter().zip(&x.cores).zip(&y.cores) {
            let n = lc.n();
            let (na, nl, nb) = (xc.r1(), lc.r1(), yc.r1());
            let mut next = vec![0.0; na * nl * nb];
            // t1[(i, a1, l0, b0)] = sum_a0 m[a0, l0, b0] X[a0, i, a1]
            let mut t1 = vec![0.0; n * na * rl * rb];
            for a0 in 0..ra {
                for l0 in 0..rl {
                    for b0 in 0..rb {
                        let mv = m[(a0 * rl + l0) * rb + b0];
                        if mv == 0.0 {
                            continue;
                        }
                        for i in 0..n {
                            for (a1, xv) in xc.fiber(a0, i).iter().enumerate() {
                                t1[((i * na + a1) * rl + l0) * rb + b0] += mv * xv;
                            }
                        }
                    }
                }
            }
            // next[(a1, l1, b1)] = sum_{i, l0, b0} t1[i, a1, l0, b0] L[l0, i, l1] Y[b0, i, b1]
            for i in 0..n {
                for a1 in 0..na {
                    for l0 in 0..rl {
                        let lf = lc.fiber(l0, i);
                        for b0 in 0..rb {
                            let tv = t1[((i * na + a1) * rl + l0) * rb + b0];
                            if tv == 0.0 {
                                continue;
                            }
                            let yf = yc.fiber(b0, i);
                            for (l1, lv) in lf.iter().enumerate() {
                                let w = tv * lv;
                                let dst = &mut next[(a1 * nl + l1) * nb..(a1 * nl + l1 + 1) * nb];
                                for (o, yv) in dst.iter_mut().zip(yf) {
                                    *o += w * yv;
                                }
                            }
                        }
                    }
                }
            }
            m = next;
            ra = na;
            rl = nl;
            rb = nb;
        }
        Ok(m[0])
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A random train with the given shape and interior ranks, entries N(0, 1) / sqrt(r).
    pub(crate) fn random_tt(rng: &mut Rng, shape: &[usize], ranks: &[usize]) -> TensorTrain {
        let d = shape.len();
        let mut cores = Vec::new();
        for i in 0..d {
            let r0 = if i == 0 { 1 } else { ranks[i - 1] };
            let r1 = if i == d - 1 { 1 } else { ranks[i] };
            let data = (0..r0 * shape[i] * r1)
                .map(|_| rng.normal() / (r0 as f64).sqrt())
                .collect();
            cores.push(Core::from_data(r0, shape[i], r1, data).unwrap());
        }
        TensorTrain::from_cores(cores).unwrap()
    }

    /// The largest entry of C^T C - I over the left unfoldings of cores 0..d-2.
    pub(crate) fn left_orthonormality(tt: &TensorTrain) -> f64 {
        let mut worst = 0.0f64;
        for c in &tt.cores()[..tt.ndim() - 1] {
            let (m, q) = (c.r0() * c.n(), c.r1());
            for a in 0..q {
                for b in 0..q {
                    let dot: f64 = (0..m)
                        .map(|r| c.data()[r * q + a] * c.data()[r * q + b])
                        .sum();
                    worst = worst.max((dot - if a == b { 1.0 } else { 0.0 }).abs());
                }
            }
        }
        worst
    }

    fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn algebra_matches_full_tensors() {
        let mut rng = Rng::new(11);
        for d in 1..=5 {
            let shape: Vec<usize> = (0..d).map(|i| 2 + (i % 3)).collect();
            let ra: Vec<usize> = (0..d.saturating_sub(1)).map(|i| 1 + i % 3).collect();
            let rb: Vec<usize> = (0..d.saturating_sub(1)).map(|i| 2 + i % 2).collect();
            let a = random_tt(&mut rng, &shape, &ra);
            let b = random_tt(&mut rng, &shape, &rb);
            let (fa, fb) = (a.to_full(), b.to_full());
            // Exact algebra in floating point: 1e-12 leaves room for a few hundred roundings.
            let sum = a.add(&b).unwrap().to_full();
            let want: Vec<f64> = fa.iter().zip(&fb).map(|(x, y)| x + y).collect();
            assert!(max_abs_diff(&sum, &want) < 1e-12);
            let diff = a.sub(&b).unwrap().to_full();
            let want: Vec<f64> = fa.iter().zip(&fb).map(|(x, y)| x - y).collect();
            assert!(max_abs_diff(&diff, &want) < 1e-12);
            let had = a.hadamard(&b).unwrap().to_full();
            let want: Vec<f64> = fa.iter().zip(&fb).map(|(x, y)| x * y).collect();
            assert!(max_abs_diff(&had, &want) < 1e-12);
            let sc = a.scaled(-2.5).to_full();
            let want: Vec<f64> = fa.iter().map(|x| -2.5 * x).collect();
            assert!(max_abs_diff(&sc, &want) < 1e-12);
            let dot: f64 = fa.iter().zip(&fb).map(|(x, y)| x * y).sum();
            assert!((a.dot(&b).unwrap() - dot).abs() < 1e-10 * (1.0 + dot.abs()));
            let nrm = fa.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!((a.norm() - nrm).abs() < 1e-10 * (1.0 + nrm));
            assert!((a.sum() - fa.iter().sum::<f64>()).abs() < 1e-10 * (1.0 + nrm));
            // eval and eval_batch against the full tensor, C order.
            let mut flat = Vec::new();
            for (lin, &want) in fa.iter().enumerate() {
                let idx = full::unravel(lin, &shape);
                assert!((a.eval(&idx).unwrap() - want).abs() < 1e-12);
                flat.extend(idx);
            }
            assert!(max_abs_diff(&a.eval_batch(&flat).unwrap(), &fa) < 1e-12);
        }
    }

    #[test]
    fn rank1_and_contractions_match_full() {
        let mut rng = Rng::new(5);
        let shape = [3, 4, 2, 3];
        let vs: Vec<Vec<f64>> = shape
            .iter()
            .map(|&n| (0..n).map(|_| rng.normal()).collect())
            .collect();
        let r1 = TensorTrain::rank1(&vs).unwrap();
        for (lin, v) in r1.to_full().iter().enumerate() {
            let idx = full::unravel(lin, &shape);
            let want: f64 = idx.iter().zip(&vs).map(|(&i, v)| v[i]).product();
            assert!((v - want).abs() < 1e-14);
        }
        let a = random_tt(&mut rng, &shape, &[2, 3, 2]);
        let fa = a.to_full();
        // full contraction = inner product with the rank-1 tensor
        let want = a.dot(&r1).unwrap();
        assert!((a.contract_all(&vs).unwrap() - want).abs() < 1e-12);
        // contracting mode m with v: compare every remaining entry
        for mode in 0..4 {
            let c = a.contract_mode(mode, &vs[mode]).unwrap();
            let mut rest: Vec<usize> = shape.to_vec();
            rest.remove(mode);
            assert_eq!(c.shape(), rest);
            for (lin, got) in c.to_full().iter().enumerate() {
                let idx = full::unravel(lin, &rest);
                let mut want = 0.0;
                for k in 0..shape[mode] {
                    let mut full_idx = idx.clone();
                    full_idx.insert(mode, k);
                    want += vs[mode][k] * fa[full::ravel(&full_idx, &shape)];
                }
                assert!((got - want).abs() < 1e-12);
            }
            // a matrix on the mode: 2 x n
            let n = shape[mode];
            let m: Vec<f64> = (0..2 * n).map(|_| rng.normal()).collect();
            let am = a.apply_mode_matrix(mode, &m, 2).unwrap();
            let mut sh2 = shape.to_vec();
            sh2[mode] = 2;
            for (lin, got) in am.to_full().iter().enumerate() {
                let idx = full::unravel(lin, &sh2);
                let mut want = 0.0;
                for k in 0..n {
                    let mut full_idx = idx.clone();
                    full_idx[mode] = k;
                    want += m[idx[mode] * n + k] * fa[full::ravel(&full_idx, &shape)];
                }
                assert!((got - want).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn rank1_update_and_weighted_dot_match_full() {
        let mut rng = Rng::new(31);
        let shape = [3, 4, 3, 2];
        let mut a = random_tt(&mut rng, &shape, &[2, 3, 2]);
        let before = a.to_full();
        let vs: Vec<Vec<f64>> = shape
            .iter()
            .map(|&n| (0..n).map(|_| rng.normal()).collect())
            .collect();
        a.reserve_ranks(4);
        let mut scratch = Vec::new();
        a.axpby_rank1(0.7, -1.3, &vs, &mut scratch);
        let r1 = TensorTrain::rank1(&vs).unwrap().to_full();
        let want: Vec<f64> = before
            .iter()
            .zip(&r1)
            .map(|(x, y)| 0.7 * x - 1.3 * y)
            .collect();
        assert!(max_abs_diff(&a.to_full(), &want) < 1e-12);
        let l = random_tt(&mut rng, &shape, &[2, 2, 2]);
        // weighted update: b * (L (.) rank1)
        let mut c = a.clone();
        let before_c = c.to_full();
        c.axpby_weighted(0.5, 2.0, Some(&l), &vs, &mut scratch);
        let lr: Vec<f64> = l.to_full().iter().zip(&r1).map(|(x, y)| x * y).collect();
        let want: Vec<f64> = before_c
            .iter()
            .zip(&lr)
            .map(|(x, y)| 0.5 * x + 2.0 * y)
            .collect();
        assert!(max_abs_diff(&c.to_full(), &want) < 1e-12);
        let y = random_tt(&mut rng, &shape, &[1, 3, 2]);
        let (fl, fy, fa) = (l.to_full(), y.to_full(), a.to_full());
        let want: f64 = fl
            .iter()
            .zip(&fa)
            .zip(&fy)
            .map(|((p, q), r)| p * q * r)
            .sum();
        assert!((l.weighted_dot(&a, &y).unwrap() - want).abs() < 1e-11 * (1.0 + want.abs()));
    }

    #[test]
    fn bad_shapes_are_errors() {
        let a = TensorTrain::zeros(&[2, 3]).unwrap();
        let b = TensorTrain::zeros(&[2, 4]).unwrap();
        assert!(matches!(a.add(&b), Err(TtError::ShapeMismatch { .. })));
        assert!(a.eval(&[0, 3]).is_err());
        assert!(a.eval(&[0]).is_err());
        assert!(TensorTrain::zeros(&[]).is_err());
        assert!(TensorTrain::zeros(&[2, 0]).is_err());
        assert!(a.contract_mode(1, &[1.0]).is_err());
        let bad = vec![Core::zeros(1, 2, 2), Core::zeros(3, 2, 1)];
        assert!(matches!(
            TensorTrain::from_cores(bad),
            Err(TtError::RankMismatch { index: 1, .. })
        ));
    }
}
