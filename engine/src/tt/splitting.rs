//! The control loop's fixed-rank update by projector splitting (the KSL integrator of Lubich,
//! Oseledets and Vandereycken, "Time integration of tensor trains", 2015): one left-to-right
//! sweep that adds a low-rank term's tangent-space part to a train whose ranks stay as they
//! are. Each bond costs a QR of an r0 n x r1 unfolding and products with r x r and r x r_L
//! matrices, O(n r^3 + n r^2 r_L), instead of a truncation of an r0 n x (r1 + r_L) one.

use super::{TensorTrain, TtError, dot, scratch_vecs};

/// Preallocated storage of [`TensorTrain::add_splitting`].
#[derive(Debug, Default)]
pub struct SplittingScratch {
    /// Right interfaces q[j] (l_j x r_j): the term's cores j..d-1 contracted with the old
    /// right-orthonormal cores j..d-1 (q[d] = [1]).
    q: Vec<Vec<f64>>,
    /// Left interfaces p[j] (r_j x l_j): the term's cores 0..j-1 contracted with the new
    /// left-orthonormal cores 0..j-1, times b (p[0] = [b]).
    p: Vec<Vec<f64>>,
    /// g[c][(al, i)] = sum_a p[al, a] L_j[a, i, c] v_j[i]: the term's part through core j,
    /// column-major.
    g: Vec<f64>,
    /// The pre-pass's partial product, (i, c, al) order.
    t: Vec<f64>,
    qr: QrScratch,
    s: Vec<f64>,
    next: Vec<f64>,
}

/// The QR's storage.
#[derive(Debug, Default)]
struct QrScratch {
    /// The K-step's unfolding, column-major (its columns contiguous), then the reflectors.
    at: Vec<f64>,
    /// The orthonormal factor Q, column-major.
    ut: Vec<f64>,
    beta: Vec<f64>,
    /// R, k x k row-major.
    r: Vec<f64>,
}

impl SplittingScratch {
    /// Room for `d` cores of ranks up to `rank`, modes up to `n` and a term of rank up to
    /// `term`.
    pub fn new(d: usize, rank: usize, n: usize, term: usize) -> Self {
        let core = rank * n * rank;
        Self {
            q: scratch_vecs(d + 1, term * rank),
            p: scratch_vecs(d, rank * term),
            g: Vec::with_capacity(rank * n * term),
            t: Vec::with_capacity(rank * n * term),
            qr: QrScratch {
                at: Vec::with_capacity(core),
                ut: Vec::with_capacity(core),
                beta: Vec::with_capacity(rank),
                r: Vec::with_capacity(rank * rank),
            },
            s: Vec::with_capacity(rank * rank),
            next: Vec::with_capacity(core),
        }
    }

    /// After [`TensorTrain::add_splitting`], `b` times the left interfaces of the result
    /// with the term's cores: entry j (r_j x l_j, row-major; entry 0 is `[b]`) contracts the
    /// new cores 0..j-1 with the weight's and the vectors, as a gradient's left sweep would.
    pub fn left_interfaces(&self) -> &[Vec<f64>] {
        &self.p
    }
}

impl TensorTrain {
    /// `self <- a * self + P(b * L (.) (v_0 o ... o v_{d-1}))` at fixed ranks, for a train
    /// whose cores 1..d-1 are right-orthonormal: P is the projector-splitting integrator's
    /// projection onto the tangent space of the fixed-rank manifold (exact when the sum has
    /// these ranks). Leaves cores 0..d-2 left-orthonormal (even where the sum is
    /// rank-deficient: the QR falls back to Householder, which completes the frames) and
    /// returns the norm.
    /// Allocation-free once `s` has the capacity of the ranks met.
    pub fn add_splitting(
        &mut self,
        a: f64,
        b: f64,
        weight: &TensorTrain,
        vectors: &[Vec<f64>],
        s: &mut SplittingScratch,
    ) -> Result<f64, TtError> {
        self.add_splitting_terms(a, &[b], weight, |_, j| &vectors[j], s)
    }

    /// As [`Self::add_splitting`] for a sum of terms, `self <- a * self + P(sum_t b[t] * L (.)
    /// (v(t, 0) o ... o v(t, d-1)))`, in one sweep: the QR and the S-step are done once
    /// whatever the number of terms, only the products with the terms' columns grow with it.
    /// The term of rank `b.len() * L`'s is block diagonal, and the sweep keeps to its blocks.
    /// With one term it is [`Self::add_splitting`], operation for operation.
    pub fn add_splitting_terms<'v>(
        &mut self,
        a: f64,
        b: &[f64],
        weight: &TensorTrain,
        vectors: impl Fn(usize, usize) -> &'v [f64],
        s: &mut SplittingScratch,
    ) -> Result<f64, TtError> {
        self.check_splitting_bonds()?;
        let (d, terms) = (self.ndim(), b.len());
        // Right interfaces from the old cores, right to left.
        s.q[d].clear();
        s.q[d].resize(terms, 1.0);
        for j in (1..d).rev() {
            let (head, tail) = s.q.split_at_mut(j + 1);
            right_interface(
                self,
                weight,
                |t| vectors(t, j),
                terms,
                j,
                &tail[0],
                &mut s.t,
                &mut head[j],
            );
        }
        self.sweep_terms(a, b, weight, vectors, s)
    }

    /// As [`Self::add_splitting_terms`], with each term's right interfaces given:
    /// `interfaces(t, j)` for j in 1..d is term t's l_j x r_j block of q[j] (weight rank
    /// first), the contraction of its cores j..d-1 with this train's, computed by the caller
    /// (the batched update keeps them from each sample's gradient, where Y was the same).
    pub fn add_splitting_terms_from<'v, 'q>(
        &mut self,
        a: f64,
        b: &[f64],
        weight: &TensorTrain,
        vectors: impl Fn(usize, usize) -> &'v [f64],
        interfaces: impl Fn(usize, usize) -> &'q [f64],
        s: &mut SplittingScratch,
    ) -> Result<f64, TtError> {
        self.check_splitting_bonds()?;
        let (d, terms) = (self.ndim(), b.len());
        for j in 1..d {
            let want = weight.cores()[j].r0() * self.cores()[j].r0();
            let q = &mut s.q[j];
            q.clear();
            for t in 0..terms {
                let block = interfaces(t, j);
                if block.len() != want {
                    return Err(TtError::Numerical(format!(
                        "splitting update: term {t}'s interface at bond {j} has {} entries, not {want}",
                        block.len()
                    )));
                }
                q.extend_from_slice(block);
            }
        }
        s.q[d].clear();
        s.q[d].resize(terms, 1.0);
        self.sweep_terms(a, b, weight, vectors, s)
    }

    /// The projector-splitting sweep needs every bond's rank at most its core's r0 n (the
    /// K-step's QR has no more columns than rows).
    fn check_splitting_bonds(&self) -> Result<(), TtError> {
        let d = self.ndim();
        for (j, c) in self.cores()[..d - 1].iter().enumerate() {
            if c.r1() > c.r0() * c.n() {
                return Err(TtError::Numerical(format!(
                    "splitting update: bond {j} has rank {} above r0 n = {}",
                    c.r1(),
                    c.r0() * c.n()
                )));
            }
        }
        Ok(())
    }

    /// The sweep of [`Self::add_splitting_terms`], once `s.q` holds the right interfaces.
    fn sweep_terms<'v>(
        &mut self,
        a: f64,
        b: &[f64],
        weight: &TensorTrain,
        vectors: impl Fn(usize, usize) -> &'v [f64],
        s: &mut SplittingScratch,
    ) -> Result<f64, TtError> {
        let (d, terms) = (self.ndim(), b.len());
        let lc = weight.cores();
        self.cores_mut()[0].scale(a);
        s.p[0].clear();
        s.p[0].extend_from_slice(b);
        for j in 0..d {
            let (r0, n, r1) = {
                let c = &self.cores()[j];
                (c.r0(), c.n(), c.r1())
            };
            let (l0, l1) = (lc[j].r0(), lc[j].r1());
            let (tl0, tl1) = (terms * l0, terms * l1);
            // g (column-major, m = r0 n rows): g[(t, c)][(al, i)] = v(t, j)[i] sum_a
            // p[al, (t, a)] L_j[a, i, c]
            let m = r0 * n;
            s.g.clear();
            s.g.resize(tl1 * m, 0.0);
            for al in 0..r0 {
                for t in 0..terms {
                    let v = vectors(t, j);
                    let prow = &s.p[j][al * tl0 + t * l0..al * tl0 + (t + 1) * l0];
                    for (aa, &pv) in prow.iter().enumerate() {
                        if pv == 0.0 {
                            continue;
                        }
                        for (i, &vi) in v.iter().enumerate() {
                            let w = pv * vi;
                            for (c, &x) in lc[j].fiber(aa, i).iter().enumerate() {
                                s.g[(t * l1 + c) * m + al * n + i] += w * x;
                            }
                        }
                    }
                }
            }
            // K-step: K = core j + g q[j+1], column by column (each column contiguous).
            let q = &s.q[j + 1];
            if j == d - 1 {
                let core = self.cores_mut()[j].data_mut();
                for (c, col) in s.g.chunks_exact(m).enumerate() {
                    let w = q[c];
                    for (o, &x) in core.iter_mut().zip(col) {
                        *o += w * x;
                    }
                }
                // Summed in order, as a restore computes the norm from this core, so that a
                // metric taken from it has the same bits either way.
                return Ok(core.iter().map(|x| x * x).sum::<f64>().sqrt());
            }
            {
                let at = &mut s.qr.at;
                at.clear();
                at.resize(r1 * m, 0.0);
                for (row, src) in self.cores()[j].data().chunks_exact(r1).enumerate() {
                    for (c, &x) in src.iter().enumerate() {
                        at[c * m + row] = x;
                    }
                }
                for (cc, gcol) in s.g.chunks_exact(m).enumerate() {
                    for (c, col) in at.chunks_exact_mut(m).enumerate() {
                        let w = q[cc * r1 + c];
                        for (o, &x) in col.iter_mut().zip(gcol) {
                            *o += w * x;
                        }
                    }
                }
            }
            qr(m, r1, &mut s.qr);
            // core j <- U (from column-major ut)
            {
                let core = self.cores_mut()[j].data_mut();
                for (row, dst) in core.chunks_exact_mut(r1).enumerate() {
                    for (c, o) in dst.iter_mut().enumerate() {
                        *o = s.qr.ut[c * m + row];
                    }
                }
            }
            // p'[be, c] = sum_row U[row, be] g[row, c]
            let p_next = &mut s.p[j + 1];
            p_next.clear();
            for u in s.qr.ut.chunks_exact(m) {
                p_next.extend(s.g.chunks_exact(m).map(|gcol| dot(u, gcol)));
            }
            // S-step: s = R - p' q[j+1]  (r1 x r1)
            s.s.clear();
            s.s.extend_from_slice(&s.qr.r);
            for be in 0..r1 {
                let dst = &mut s.s[be * r1..(be + 1) * r1];
                for (c, &pv) in p_next[be * tl1..(be + 1) * tl1].iter().enumerate() {
                    for (o, &x) in dst.iter_mut().zip(&q[c * r1..(c + 1) * r1]) {
                        *o -= pv * x;
                    }
                }
            }
            // core j+1 <- s * core j+1
            let next = &mut self.cores_mut()[j + 1];
            let (q0, qn, q1) = (next.r0(), next.n(), next.r1());
            debug_assert_eq!(q0, r1);
            let inner = qn * q1;
            s.next.clear();
            s.next.extend_from_slice(next.data());
            let g = next.reset(q0, qn, q1);
            for (p, dst) in g.chunks_exact_mut(inner).enumerate() {
                for (qq, &w) in s.s[p * r1..(p + 1) * r1].iter().enumerate() {
                    if w == 0.0 {
                        continue;
                    }
                    for (o, &x) in dst.iter_mut().zip(&s.next[qq * inner..(qq + 1) * inner]) {
                        *o += w * x;
                    }
                }
            }
        }
        unreachable!("the last core returns")
    }
}

/// out[(t, a), al] (terms l0 x r0) = sum_{i, c, be} L_j[a, i, c] v(t)[i] Y_j[al, i, be]
/// q[(t, c), be].
#[allow(clippy::too_many_arguments)]
fn right_interface<'v>(
    y: &TensorTrain,
    weight: &TensorTrain,
    v: impl Fn(usize) -> &'v [f64],
    terms: usize,
    j: usize,
    q: &[f64],
    t: &mut Vec<f64>,
    out: &mut Vec<f64>,
) {
    let (yc, lc) = (&y.cores()[j], &weight.cores()[j]);
    let (r0, n, r1) = (yc.r0(), yc.n(), yc.r1());
    let (l0, l1) = (lc.r0(), lc.r1());
    let tl1 = terms * l1;
    // t[(i, (t, c), al)] = sum_be Y[al, i, be] q[(t, c), be]
    t.clear();
    t.resize(n * tl1 * r0, 0.0);
    for al in 0..r0 {
        for i in 0..n {
            let yrow = yc.fiber(al, i);
            for c in 0..tl1 {
                t[(i * tl1 + c) * r0 + al] = dot(yrow, &q[c * r1..(c + 1) * r1]);
            }
        }
    }
    out.clear();
    out.resize(terms * l0 * r0, 0.0);
    for term in 0..terms {
        let v = v(term);
        for aa in 0..l0 {
            let dst = &mut out[(term * l0 + aa) * r0..(term * l0 + aa + 1) * r0];
            for (i, &vi) in v.iter().enumerate() {
                if vi == 0.0 {
                    continue;
                }
                for (c, &lv) in lc.fiber(aa, i).iter().enumerate() {
                    let w = vi * lv;
                    let row = (i * tl1 + term * l1 + c) * r0;
                    for (o, &x) in dst.iter_mut().zip(&t[row..row + r0]) {
                        *o += w * x;
                    }
                }
            }
        }
    }
}

/// Below this share of its norm left after the projections, a column makes [`qr`] fall back
/// from Gram-Schmidt to Householder: modified Gram-Schmidt loses orthogonality in proportion
/// to the condition of the (column-scaled) matrix, which a column mostly in the span of the
/// others shows.
const MGS_GUARD: f64 = 1e-3;

/// The QR of the K-step's unfolding: modified Gram-Schmidt (about half of Householder's
/// multiply-adds, with Q formed on the way) when every column keeps at least
/// [`MGS_GUARD`] of its norm, as in a control step, whose unfolding is nearly orthogonal
/// already (the previous step's frames); Householder otherwise, which also completes the
/// frame of a rank-deficient unfolding.
fn qr(m: usize, k: usize, s: &mut QrScratch) {
    if !gram_schmidt(m, k, s) {
        householder_qr(m, k, s);
    }
}

/// Modified Gram-Schmidt of the m x k matrix in `s.at` (column-major, left as it is) into
/// `s.ut` (Q, column-major) and `s.r` (R, row-major, a positive diagonal); false, with the
/// outputs unspecified, if a column keeps less than [`MGS_GUARD`] of its norm.
fn gram_schmidt(m: usize, k: usize, s: &mut QrScratch) -> bool {
    let tiny = f64::MIN_POSITIVE.sqrt();
    s.r.clear();
    s.r.resize(k * k, 0.0);
    s.ut.clear();
    s.ut.extend_from_slice(&s.at[..k * m]);
    for c in 0..k {
        let (done, rest) = s.ut.split_at_mut(c * m);
        let col = &mut rest[..m];
        let before = dot(col, col).sqrt();
        for (p, q) in done.chunks_exact(m).enumerate() {
            let w = dot(q, col);
            s.r[p * k + c] = w;
            for (o, &qv) in col.iter_mut().zip(q) {
                *o -= w * qv;
            }
        }
        let norm = dot(col, col).sqrt();
        if norm <= tiny || norm < MGS_GUARD * before {
            return false;
        }
        s.r[c * k + c] = norm;
        let inv = 1.0 / norm;
        col.iter_mut().for_each(|x| *x *= inv);
    }
    true
}

/// Householder QR of the m x k matrix in `s.at` (column-major, m >= k): `s.ut` gets the first k
/// columns of Q (column-major, orthonormal whatever the rank: a column with nothing left
/// takes the identity reflector, so its column of Q is a unit vector orthogonal to the
/// others), `s.r` the k x k upper-triangular R (row-major).
fn householder_qr(m: usize, k: usize, s: &mut QrScratch) {
    s.r.clear();
    s.r.resize(k * k, 0.0);
    s.beta.clear();
    // Below this norm a column is taken as zero: 1 / (norm (norm + |x0|)) would overflow.
    let tiny = f64::MIN_POSITIVE.sqrt();
    for c in 0..k {
        let (head, tail) = s.at.split_at_mut((c + 1) * m);
        let x = &mut head[c * m + c..];
        let norm = dot(x, x).sqrt();
        if norm <= tiny {
            s.r[c * k + c] = 0.0;
            s.beta.push(0.0);
            for c2 in c + 1..k {
                s.r[c * k + c2] = tail[(c2 - c - 1) * m + c];
            }
            continue;
        }
        let alpha = if x[0] >= 0.0 { -norm } else { norm };
        x[0] -= alpha;
        // v^T v = 2 norm (norm + |x0|) = 2 norm |x[0]| now: beta = 2 / v^T v.
        let beta = 1.0 / (norm * x[0].abs());
        s.r[c * k + c] = alpha;
        s.beta.push(beta);
        let v = &*x;
        for c2 in c + 1..k {
            let col = &mut tail[(c2 - c - 1) * m + c..(c2 - c) * m];
            let w = beta * dot(v, col);
            for (o, &vv) in col.iter_mut().zip(v) {
                *o -= w * vv;
            }
            s.r[c * k + c2] = col[0];
        }
    }
    // Q's first k columns: H_0 ... H_{k-1} applied to e_0 ... e_{k-1}, the last reflector
    // first; H_t leaves e_c alone for c < t (its rows t.. are zero), so it starts at c = t.
    s.ut.clear();
    s.ut.resize(k * m, 0.0);
    for c in 0..k {
        s.ut[c * m + c] = 1.0;
    }
    for t in (0..k).rev() {
        let beta = s.beta[t];
        if beta == 0.0 {
            continue;
        }
        let v = &s.at[t * m + t..(t + 1) * m];
        for c in t..k {
            let col = &mut s.ut[c * m + t..(c + 1) * m];
            let w = beta * dot(v, col);
            for (o, &vv) in col.iter_mut().zip(v) {
                *o -= w * vv;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::tt::tests::{left_orthonormality, random_tt};
    use crate::tt::{RoundWorkspace, Truncation};

    fn random_vectors(rng: &mut Rng, shape: &[usize]) -> Vec<Vec<f64>> {
        shape
            .iter()
            .map(|&n| (0..n).map(|_| rng.normal()).collect())
            .collect()
    }

    /// A random train of these ranks, left-orthogonal (rounded at 1e-14, ranks kept).
    fn left_orthogonal(rng: &mut Rng, shape: &[usize], ranks: &[usize]) -> TensorTrain {
        let mut y = random_tt(rng, shape, ranks);
        let mut ws = RoundWorkspace::new(32, 8);
        y.round_in_place(Truncation::tolerance(1e-14), &mut ws)
            .unwrap();
        assert_eq!(y.ranks(), ranks, "random cores have full rank");
        y
    }

    /// b * (L (.) (v_0 o ... o v_{d-1})) as a full tensor.
    fn term_full(l: &TensorTrain, vs: &[Vec<f64>], b: f64) -> Vec<f64> {
        let shape = l.shape();
        l.to_full()
            .iter()
            .enumerate()
            .map(|(lin, x)| {
                let idx = crate::tt::unravel(lin, &shape);
                b * x * idx.iter().zip(vs).map(|(&i, v)| v[i]).product::<f64>()
            })
            .collect()
    }

    fn rel(got: &[f64], want: &[f64]) -> f64 {
        let e: f64 = got.iter().zip(want).map(|(x, y)| (x - y).powi(2)).sum();
        (e / want.iter().map(|y| y * y).sum::<f64>()).sqrt()
    }

    /// a * Y + U U^T D + D V^T V - U U^T D V^T V for an m x n matrix Y (`before`), the
    /// step's D, its new left frame U (m x r) and its old right frame V (r x n), densely.
    fn tangent_step(a: f64, before: &[f64], d: &[f64], u: &[f64], v: &[f64], r: usize) -> Vec<f64> {
        let (m, n) = (u.len() / r, v.len() / r);
        let proj_u = |x: &[f64]| {
            let mut out = vec![0.0; m * n];
            for i in 0..m {
                for k in 0..m {
                    let w: f64 = (0..r).map(|c| u[i * r + c] * u[k * r + c]).sum();
                    for jj in 0..n {
                        out[i * n + jj] += w * x[k * n + jj];
                    }
                }
            }
            out
        };
        let proj_v = |x: &[f64]| {
            let mut out = vec![0.0; m * n];
            for jj in 0..n {
                for k in 0..n {
                    let w: f64 = (0..r).map(|c| v[c * n + jj] * v[c * n + k]).sum();
                    for i in 0..m {
                        out[i * n + jj] += x[i * n + k] * w;
                    }
                }
            }
            out
        };
        let (pu, pv) = (proj_u(d), proj_v(d));
        let puv = proj_v(&pu);
        (0..m * n)
            .map(|e| a * before[e] + pu[e] + pv[e] - puv[e])
            .collect()
    }

    /// Matrices (d = 2): the step is a Y + P_T(D), the tangent projection at the new left
    /// frame U and the old right frame V, UU^T D + D VV^T - UU^T D VV^T, computed densely
    /// (1e-12 of the norm: a few dozen roundings per entry).
    #[test]
    fn a_matrix_step_is_the_tangent_projection() {
        let mut rng = Rng::new(21);
        let mut y = left_orthogonal(&mut rng, &[6, 7], &[3]);
        y.reverse_in_place(&mut Vec::new());
        // y: 7 x 6, core 1 (3 x 6) has orthonormal rows.
        let (m, n, r) = (7, 6, 3);
        let v = y.cores()[1].data().to_vec();
        let before = y.to_full();
        let l = random_tt(&mut rng, &[m, n], &[2]);
        let vs = random_vectors(&mut rng, &[m, n]);
        let (a, b) = (0.9, 0.3);
        let dmat = term_full(&l, &vs, b);
        let mut s = SplittingScratch::new(2, r, m, 2);
        let norm = y.add_splitting(a, b, &l, &vs, &mut s).unwrap();
        let u = y.cores()[0].data().to_vec(); // 7 x 3, orthonormal columns
        let want = tangent_step(a, &before, &dmat, &u, &v, r);
        let got = y.to_full();
        let err = rel(&got, &want);
        assert!(err < 1e-12, "err {err}");
        let wn = want.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((norm - wn).abs() < 1e-12 * wn);
        assert!(left_orthonormality(&y) < 1e-12);
    }

    /// At full ranks ([4, 4, 4] with bonds 4 and 4 the manifold is the whole space) the
    /// integrator is exact: 200 steps, the mode order flipping each step as in the control
    /// loop, track a Y <- a Y + b L (.) Phi summed on full tensors to 1e-10 (roundoff
    /// accumulating over the steps; a < 1 damps it).
    #[test]
    fn at_full_ranks_the_steps_are_exact() {
        let mut rng = Rng::new(8);
        let shape = [4, 4, 4];
        let mut y = left_orthogonal(&mut rng, &shape, &[4, 4]);
        let mut want = y.to_full();
        let l = random_tt(&mut rng, &shape, &[3, 3]);
        let mut l_rev = l.clone();
        l_rev.reverse_in_place(&mut Vec::new());
        let mut s = SplittingScratch::new(3, 4, 4, 3);
        let mut reversed = false;
        let (a, b) = (0.98, 0.2);
        for step in 0..200 {
            let vs = random_vectors(&mut rng, &shape);
            let term = term_full(&l, &vs, b);
            for (w, t) in want.iter_mut().zip(&term) {
                *w = a * *w + t;
            }
            y.reverse_in_place(&mut Vec::new());
            reversed = !reversed;
            let (lw, vw) = if reversed {
                (&l_rev, vs.iter().rev().cloned().collect())
            } else {
                (&l, vs.clone())
            };
            y.add_splitting(a, b, lw, &vw, &mut s).unwrap();
            assert!(left_orthonormality(&y) < 1e-12, "step {step}");
            let mut fwd = y.clone();
            if reversed {
                fwd.reverse_in_place(&mut Vec::new());
            }
            let err = rel(&fwd.to_full(), &want);
            assert!(err < 1e-10, "step {step}: err {err}");
        }
    }

    /// Several terms in one sweep at full ranks: exact too. 50 sweeps of four terms each (their
    /// weights unequal), the mode order flipping each sweep, track the sum on full tensors to
    /// 1e-10; and one term through `add_splitting_terms` gives `add_splitting`'s bits.
    #[test]
    fn at_full_ranks_a_sweep_of_several_terms_is_exact() {
        let mut rng = Rng::new(18);
        let shape = [4, 4, 4];
        let mut y = left_orthogonal(&mut rng, &shape, &[4, 4]);
        let mut want = y.to_full();
        let l = random_tt(&mut rng, &shape, &[3, 3]);
        let mut l_rev = l.clone();
        l_rev.reverse_in_place(&mut Vec::new());
        let mut s = SplittingScratch::new(3, 4, 4, 12);
        let mut reversed = false;
        let a = 0.97;
        for sweep in 0..50 {
            let b: Vec<f64> = (0..4).map(|t| 0.05 * (t + 1) as f64).collect();
            let vs: Vec<Vec<Vec<f64>>> = (0..4).map(|_| random_vectors(&mut rng, &shape)).collect();
            want.iter_mut().for_each(|w| *w *= a);
            for (bt, v) in b.iter().zip(&vs) {
                for (w, t) in want.iter_mut().zip(term_full(&l, v, *bt)) {
                    *w += t;
                }
            }
            y.reverse_in_place(&mut Vec::new());
            reversed = !reversed;
            let lw = if reversed { &l_rev } else { &l };
            let at =
                |t: usize, j: usize| -> &[f64] { if reversed { &vs[t][2 - j] } else { &vs[t][j] } };
            y.add_splitting_terms(a, &b, lw, at, &mut s).unwrap();
            assert!(left_orthonormality(&y) < 1e-12, "sweep {sweep}");
            let mut fwd = y.clone();
            if reversed {
                fwd.reverse_in_place(&mut Vec::new());
            }
            let err = rel(&fwd.to_full(), &want);
            assert!(err < 1e-10, "sweep {sweep}: err {err}");
        }
        let vs = random_vectors(&mut rng, &y.shape());
        let mut one = y.clone();
        y.add_splitting(0.9, 0.3, &l, &vs, &mut s).unwrap();
        one.add_splitting_terms(0.9, &[0.3], &l, |_, j| &vs[j], &mut s)
            .unwrap();
        assert_eq!(one, y);
    }

    /// Given the right interfaces `add_splitting_terms` computes for itself, the sweep of
    /// `add_splitting_terms_from` has its bits; given a block of the wrong size it refuses,
    /// with the train unchanged.
    #[test]
    fn a_sweep_from_given_interfaces_is_the_sweep_that_computes_them() {
        let mut rng = Rng::new(31);
        let shape = [4, 5, 3, 4];
        // Right-orthogonal, as the sweep needs: a left-orthogonal train of the reversed shape.
        let mut y = left_orthogonal(&mut rng, &[4, 3, 5, 4], &[3, 4, 3]);
        y.reverse_in_place(&mut Vec::new());
        let l = random_tt(&mut rng, &shape, &[2, 3, 2]);
        let b = [0.2, 0.1, 0.05];
        let vs: Vec<Vec<Vec<f64>>> = (0..3).map(|_| random_vectors(&mut rng, &shape)).collect();
        let at = |t: usize, j: usize| -> &[f64] { &vs[t][j] };
        let mut s = SplittingScratch::new(4, 4, 5, 6);
        // Each term's blocks, as add_splitting_terms' pre-pass computes them one term at a time.
        let blocks: Vec<Vec<Vec<f64>>> = (0..3)
            .map(|t| {
                let mut q = vec![vec![1.0]; 5];
                for j in (1..4).rev() {
                    let (head, tail) = q.split_at_mut(j + 1);
                    right_interface(&y, &l, |_| at(t, j), 1, j, &tail[0], &mut s.t, &mut head[j]);
                }
                q
            })
            .collect();
        let mut want = y.clone();
        want.add_splitting_terms(0.95, &b, &l, at, &mut s).unwrap();
        let mut got = y.clone();
        got.add_splitting_terms_from(0.95, &b, &l, at, |t, j| &blocks[t][j], &mut s)
            .unwrap();
        assert_eq!(got, want);
        let short = vec![0.0; 2];
        let mut refused = y.clone();
        let err = refused
            .add_splitting_terms_from(
                0.95,
                &b,
                &l,
                at,
                |t, j| {
                    if t == 1 && j == 2 {
                        &short
                    } else {
                        &blocks[t][j]
                    }
                },
                &mut s,
            )
            .unwrap_err();
        assert!(
            err.to_string().contains("term 1's interface at bond 2"),
            "{err}"
        );
        assert_eq!(refused, y);
    }

    /// Matrices (d = 2), a sum of three terms below full rank: the sweep is Y + P_T(D) for D
    /// the sum, at the new left frame U and the old right frame V, computed densely (1e-12).
    #[test]
    fn a_matrix_sweep_of_several_terms_is_the_tangent_projection_of_their_sum() {
        let mut rng = Rng::new(22);
        let mut y = left_orthogonal(&mut rng, &[6, 7], &[3]);
        y.reverse_in_place(&mut Vec::new());
        let (m, n, r) = (7, 6, 3);
        let v = y.cores()[1].data().to_vec();
        let before = y.to_full();
        let l = random_tt(&mut rng, &[m, n], &[2]);
        let b = [0.3, -0.2, 0.1];
        let vs: Vec<Vec<Vec<f64>>> = (0..3).map(|_| random_vectors(&mut rng, &[m, n])).collect();
        let mut dmat = vec![0.0; m * n];
        for (bt, vt) in b.iter().zip(&vs) {
            for (o, t) in dmat.iter_mut().zip(term_full(&l, vt, *bt)) {
                *o += t;
            }
        }
        let a = 0.9;
        let mut s = SplittingScratch::new(2, r, m, 6);
        y.add_splitting_terms(a, &b, &l, |t, j| &vs[t][j], &mut s)
            .unwrap();
        let u = y.cores()[0].data().to_vec();
        let want = tangent_step(a, &before, &dmat, &u, &v, r);
        let err = rel(&y.to_full(), &want);
        assert!(err < 1e-12, "err {err}");
    }

    /// Orthonormal cores after a step (1e-12) and the norm returned is the tensor's, over 20
    /// steps with ranks below full (shape [5, 6, 5, 6], ranks [3, 4, 3]).
    #[test]
    fn steps_keep_left_orthonormality_and_the_norm() {
        let mut rng = Rng::new(4);
        let shape = [5, 6, 5, 6];
        let mut y = left_orthogonal(&mut rng, &shape, &[3, 4, 3]);
        let l = random_tt(&mut rng, &shape, &[2, 3, 2]);
        let mut l_rev = l.clone();
        l_rev.reverse_in_place(&mut Vec::new());
        let mut s = SplittingScratch::new(4, 4, 6, 3);
        let mut reversed = false;
        for step in 0..20 {
            let vs = random_vectors(&mut rng, &shape);
            y.reverse_in_place(&mut Vec::new());
            reversed = !reversed;
            let (lw, vw) = if reversed {
                (&l_rev, vs.iter().rev().cloned().collect())
            } else {
                (&l, vs.clone())
            };
            let norm = y.add_splitting(0.9, 0.3, lw, &vw, &mut s).unwrap();
            assert_eq!(y.ranks(), vec![3, 4, 3]);
            assert!(left_orthonormality(&y) < 1e-12, "step {step}");
            let full = y.to_full();
            let fnorm = full.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!((norm - fnorm).abs() < 1e-12 * fnorm, "step {step}");
        }
    }

    /// A rank-deficient sum: the tensor is zero (a = 0) and the term rank 1, below the bonds
    /// of 4, so every K-step's unfolding has rank 1. The frames are completed (orthonormal
    /// to 1e-12, no NaN) and the step is exact (1e-12): the term's own frames are in the new
    /// ones. Later steps grow the content into the completed columns, orthonormal still.
    #[test]
    fn a_rank_deficient_sum_gets_orthonormal_frames() {
        let mut rng = Rng::new(17);
        let shape = [5, 5, 5, 5];
        let mut y = left_orthogonal(&mut rng, &shape, &[4, 4, 4]);
        let ones = TensorTrain::rank1(&vec![vec![1.0; 5]; 4]).unwrap();
        let mut s = SplittingScratch::new(4, 4, 5, 1);
        let vs = random_vectors(&mut rng, &shape);
        y.reverse_in_place(&mut Vec::new());
        let vr: Vec<Vec<f64>> = vs.iter().rev().cloned().collect();
        y.add_splitting(0.0, 0.5, &ones, &vr, &mut s).unwrap();
        let full = y.to_full();
        assert!(full.iter().all(|x| x.is_finite()));
        assert!(left_orthonormality(&y) < 1e-12);
        assert_eq!(y.ranks(), vec![4, 4, 4]);
        let want = term_full(&ones, &vr, 0.5);
        let err = rel(&full, &want);
        assert!(err < 1e-12, "err {err}");
        let mut reversed = true;
        for step in 0..10 {
            let vs = random_vectors(&mut rng, &shape);
            y.reverse_in_place(&mut Vec::new());
            reversed = !reversed;
            let vw = if reversed {
                vs.iter().rev().cloned().collect()
            } else {
                vs
            };
            let norm = y.add_splitting(0.9, 0.5, &ones, &vw, &mut s).unwrap();
            assert!(norm.is_finite() && norm > 0.0, "step {step}");
            assert!(left_orthonormality(&y) < 1e-12, "step {step}");
        }
    }

    /// A bond above r0 n (no orthonormal frame of that size exists) is an error, and the
    /// train is left as it was.
    #[test]
    fn a_bond_above_its_row_count_is_refused() {
        let mut rng = Rng::new(2);
        let mut y = random_tt(&mut rng, &[2, 5], &[3]);
        let before = y.clone();
        let ones = TensorTrain::rank1(&[vec![1.0; 2], vec![1.0; 5]]).unwrap();
        let vs = random_vectors(&mut rng, &[2, 5]);
        let mut s = SplittingScratch::new(2, 3, 5, 1);
        assert!(y.add_splitting(0.9, 0.1, &ones, &vs, &mut s).is_err());
        assert_eq!(y, before);
    }

    /// max |Q^T Q - I| and max |Q R - A| / max |A| of a QR's outputs (A column-major m x k).
    fn qr_errors(m: usize, k: usize, a: &[f64], s: &QrScratch) -> (f64, f64) {
        let mut ortho = 0.0f64;
        for c in 0..k {
            for c2 in 0..k {
                let g = dot(&s.ut[c * m..(c + 1) * m], &s.ut[c2 * m..(c2 + 1) * m]);
                ortho = ortho.max((g - if c == c2 { 1.0 } else { 0.0 }).abs());
            }
        }
        let scale = a.iter().fold(0.0f64, |x, v| x.max(v.abs()));
        let mut fit = 0.0f64;
        for c in 0..k {
            for row in 0..m {
                let qr: f64 = (0..k).map(|p| s.ut[p * m + row] * s.r[p * k + c]).sum();
                fit = fit.max((qr - a[c * m + row]).abs() / scale);
            }
        }
        (ortho, fit)
    }

    fn scratch_with(a: &[f64]) -> QrScratch {
        QrScratch {
            at: a.to_vec(),
            ..QrScratch::default()
        }
    }

    /// A full-rank unfolding takes Gram-Schmidt and leaves it unchanged; one whose last
    /// column is nearly in the span of the others (a millionth off it) is refused there and
    /// gets Householder's frame; an exactly rank-deficient one too. Every Q is orthonormal
    /// and Q R the matrix, to 1e-13 (each entry a sum of 8-80 products of O(1) numbers).
    #[test]
    fn the_qr_takes_gram_schmidt_unless_a_column_is_nearly_dependent() {
        let (m, k) = (80, 8);
        let mut rng = Rng::new(17);
        let full: Vec<f64> = (0..m * k).map(|_| rng.normal()).collect();
        let mut s = scratch_with(&full);
        assert!(
            gram_schmidt(m, k, &mut s),
            "a random matrix keeps its columns"
        );
        assert_eq!(s.at, full, "Gram-Schmidt leaves the input for a fallback");
        let (ortho, fit) = qr_errors(m, k, &full, &s);
        assert!(ortho < 1e-13 && fit < 1e-13, "{ortho:e} {fit:e}");
        for off in [1e-6, 0.0] {
            let mut a = full.clone();
            for row in 0..m {
                a[(k - 1) * m + row] = a[row] - 2.0 * a[m + row] + off * rng.normal();
            }
            let mut s = scratch_with(&a);
            assert!(!gram_schmidt(m, k, &mut s), "off the span by {off}");
            let mut s = scratch_with(&a);
            qr(m, k, &mut s);
            let (ortho, fit) = qr_errors(m, k, &a, &s);
            assert!(ortho < 1e-13 && fit < 1e-13, "{off}: {ortho:e} {fit:e}");
        }
    }
}
