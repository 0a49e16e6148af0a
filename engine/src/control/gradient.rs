//! The fast and splitting updates' gradient: every b_i = <L (.) A, dPhi / dy_i> with one
//! right and one left sweep of partial contractions, as the first phase's does, but with the
//! partial results stored transposed (the weight's rank first) so that each inner loop runs
//! over a core's right rank, contiguous in memory, instead of over the weight's rank (3 for
//! Lambda^(1/2)); after a splitting step, whose sweep leaves the left interfaces, the right
//! sweep alone.

use crate::tt::{Core, TensorTrain, dot, scratch_vecs};

/// Preallocated sweep storage.
#[derive(Debug)]
pub(super) struct Sweeps {
    right: Vec<Vec<f64>>,
    left: Vec<f64>,
    left_next: Vec<f64>,
    tmp: Vec<f64>,
    mid: Vec<f64>,
}

impl Sweeps {
    /// Room for `d` cores of ranks up to `r`, weights of rank up to `rl`, modes up to `n`.
    pub(super) fn new(d: usize, r: usize, rl: usize, n: usize) -> Self {
        let mat = r * rl;
        Self {
            right: scratch_vecs(d + 1, mat),
            left: Vec::with_capacity(mat),
            left_next: Vec::with_capacity(mat),
            tmp: Vec::with_capacity(n * mat),
            mid: Vec::with_capacity(mat),
        }
    }
}

/// Adds `sign * <L (.) A, dPhi / dy_i>` to b_i for every i.
pub(super) fn gradient(
    a: &TensorTrain,
    l: &TensorTrain,
    phi: &[Vec<f64>],
    dphi: &[Vec<f64>],
    b: &mut [f64],
    sign: f64,
    s: &mut Sweeps,
) {
    let d = a.ndim();
    let (ac, lc) = (a.cores(), l.cores());
    // right[j] (rl x ra, weight rank first): the contraction of cores j..d-1 with phi.
    s.right[d].clear();
    s.right[d].push(1.0);
    for j in (1..d).rev() {
        let (head, tail) = s.right.split_at_mut(j + 1);
        let out = Some(&mut head[j]);
        right_step(&ac[j], &lc[j], &phi[j], &tail[0], &mut s.tmp, out, None);
    }
    s.left.clear();
    s.left.push(1.0);
    for j in 0..d {
        let (ra, n, nb) = (ac[j].r0(), ac[j].n(), ac[j].r1());
        let (rl, nl) = (lc[j].r0(), lc[j].r1());
        // tmp[(k, al, b)] = sum_a left[al, a] A[a, k, b]
        s.tmp.clear();
        s.tmp.resize(n * rl * nb, 0.0);
        for al in 0..rl {
            for p in 0..ra {
                let w = s.left[al * ra + p];
                if w == 0.0 {
                    continue;
                }
                for k in 0..n {
                    let dst = &mut s.tmp[(k * rl + al) * nb..(k * rl + al + 1) * nb];
                    for (o, &x) in dst.iter_mut().zip(ac[j].fiber(p, k)) {
                        *o += w * x;
                    }
                }
            }
        }
        close(&s.tmp, &lc[j], &dphi[j], rl, nl, nb, &mut s.mid);
        let val: f64 = s.mid.iter().zip(&s.right[j + 1]).map(|(x, y)| x * y).sum();
        b[j] += sign * val;
        if j + 1 < d {
            close(&s.tmp, &lc[j], &phi[j], rl, nl, nb, &mut s.left_next);
            std::mem::swap(&mut s.left, &mut s.left_next);
        }
    }
}

/// As [`gradient`], for a train whose left interfaces with `L (.) phi` are known: `lefts[j]`
/// (r_j x l_j, row-major) is `scale` times the contraction of cores 0..j-1 with L's and phi
/// (the splitting update leaves them, `scale` its step weight). One right-to-left sweep then
/// gives every b_i: at core i the right interface's products are weighted by dphi_i as well
/// as phi_i, so the left sweep's work (two thirds of the gradient's) is not done again.
#[allow(clippy::too_many_arguments)]
pub(super) fn gradient_from_left(
    a: &TensorTrain,
    l: &TensorTrain,
    lefts: &[Vec<f64>],
    scale: f64,
    phi: &[Vec<f64>],
    dphi: &[Vec<f64>],
    b: &mut [f64],
    sign: f64,
    s: &mut Sweeps,
) {
    let d = a.ndim();
    let (ac, lc) = (a.cores(), l.cores());
    s.right[d].clear();
    s.right[d].push(1.0);
    for j in (0..d).rev() {
        let (head, tail) = s.right.split_at_mut(j + 1);
        let out = (j > 0).then_some(&mut head[j]);
        let with_d = Some((dphi[j].as_slice(), &mut s.mid));
        right_step(&ac[j], &lc[j], &phi[j], &tail[0], &mut s.tmp, out, with_d);
        // mid (l x r, weight rank first) against lefts[j] (r x l).
        let (ra, rl) = (ac[j].r0(), lc[j].r0());
        let left = &lefts[j];
        let mut val = 0.0;
        for p in 0..ra {
            for al in 0..rl {
                val += left[p * rl + al] * s.mid[al * ra + p];
            }
        }
        b[j] += sign * val / scale;
    }
}

/// out[be, b] = sum_k v[k] sum_al L[al, k, be] tmp[k, al, b].
fn close(tmp: &[f64], l: &Core, v: &[f64], rl: usize, nl: usize, nb: usize, out: &mut Vec<f64>) {
    out.clear();
    out.resize(nl * nb, 0.0);
    for (k, &vk) in v.iter().enumerate() {
        if vk == 0.0 {
            continue;
        }
        for al in 0..rl {
            let src = &tmp[(k * rl + al) * nb..(k * rl + al + 1) * nb];
            for (be, &lv) in l.fiber(al, k).iter().enumerate() {
                let w = vk * lv;
                if w == 0.0 {
                    continue;
                }
                for (o, &x) in out[be * nb..(be + 1) * nb].iter_mut().zip(src) {
                    *o += w * x;
                }
            }
        }
    }
}

/// out[al, a] = sum_k phi[k] sum_{b, be} A[a, k, b] L[al, k, be] right[be, b] when `out` is
/// given, and the same with dphi into the output paired with it when `with_d` is: both from
/// one pass over the products of A's fibres with `right` and L's.
fn right_step(
    a: &Core,
    l: &Core,
    phi: &[f64],
    right: &[f64],
    tmp: &mut Vec<f64>,
    mut out: Option<&mut Vec<f64>>,
    mut with_d: Option<(&[f64], &mut Vec<f64>)>,
) {
    let (ra, n, nb) = (a.r0(), a.n(), a.r1());
    let (rl, nl) = (l.r0(), l.r1());
    // tmp[be] = sum_b A[a, k, b] right[be, b], then folded into the outputs for each (a, k).
    tmp.clear();
    tmp.resize(nl, 0.0);
    for o in out
        .iter_mut()
        .map(|o| &mut **o)
        .chain(with_d.iter_mut().map(|(_, o)| &mut **o))
    {
        o.clear();
        o.resize(rl * ra, 0.0);
    }
    for p in 0..ra {
        for (k, &vk) in phi.iter().enumerate().take(n) {
            let dk = with_d.as_ref().map_or(0.0, |(dphi, _)| dphi[k]);
            if vk == 0.0 && dk == 0.0 {
                continue;
            }
            let fib = a.fiber(p, k);
            for (be, t) in tmp.iter_mut().enumerate() {
                *t = dot(fib, &right[be * nb..(be + 1) * nb]);
            }
            for al in 0..rl {
                let s: f64 = tmp.iter().zip(l.fiber(al, k)).map(|(x, y)| x * y).sum();
                if let Some(o) = out.as_deref_mut() {
                    o[al * ra + p] += vk * s;
                }
                if let Some((_, o)) = with_d.as_mut() {
                    o[al * ra + p] += dk * s;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::tt::tests::random_tt;
    use crate::tt::{RoundWorkspace, SplittingScratch, Truncation, unravel};

    /// b_i = <L (.) A, dPhi / dy_i> on full tensors: the independent reference.
    pub(super) fn full_gradient(
        a: &TensorTrain,
        l: &TensorTrain,
        phi: &[Vec<f64>],
        dphi: &[Vec<f64>],
    ) -> Vec<f64> {
        let shape = a.shape();
        let (af, lf) = (a.to_full(), l.to_full());
        let mut b = vec![0.0; shape.len()];
        for (lin, (x, w)) in af.iter().zip(&lf).enumerate() {
            let idx = unravel(lin, &shape);
            for (i, bi) in b.iter_mut().enumerate() {
                let f: f64 = (0..shape.len())
                    .map(|j| {
                        if j == i {
                            dphi[j][idx[j]]
                        } else {
                            phi[j][idx[j]]
                        }
                    })
                    .product();
                *bi += x * w * f;
            }
        }
        b
    }

    /// After a splitting step, the gradient from its left interfaces is the full tensors'
    /// and the two-sweep one's, to 1e-12 of the largest entry (each entry sums a few hundred
    /// products of O(1) numbers; the division by the step weight is one more rounding).
    #[test]
    fn the_gradient_from_a_splitting_steps_left_interfaces_is_the_full_tensors() {
        let mut rng = Rng::new(5);
        let shape = [4, 5, 3, 4];
        let mut y = random_tt(&mut rng, &shape, &[3, 4, 3]);
        y.round_in_place(
            Truncation::tolerance(1e-14),
            &mut RoundWorkspace::new(32, 8),
        )
        .unwrap();
        // Cores 1..d-1 right-orthonormal, as the splitting update takes them.
        y.reverse_in_place(&mut Vec::new());
        let l = random_tt(&mut rng, &y.shape(), &[2, 3, 2]);
        let vectors = |rng: &mut Rng| -> Vec<Vec<f64>> {
            y.shape()
                .iter()
                .map(|&n| (0..n).map(|_| rng.normal()).collect())
                .collect()
        };
        let (phi, dphi) = (vectors(&mut rng), vectors(&mut rng));
        let weight = 0.3;
        let mut split = SplittingScratch::new(4, 4, 5, 3);
        y.add_splitting(0.7, weight, &l, &phi, &mut split).unwrap();
        let mut s = Sweeps::new(4, 4, 3, 5);
        let mut got = vec![0.0; 4];
        let lefts = split.left_interfaces();
        gradient_from_left(&y, &l, lefts, weight, &phi, &dphi, &mut got, 1.0, &mut s);
        let mut two_sweeps = vec![0.0; 4];
        gradient(&y, &l, &phi, &dphi, &mut two_sweeps, 1.0, &mut s);
        let want = full_gradient(&y, &l, &phi, &dphi);
        let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        for i in 0..4 {
            assert!(
                (got[i] - want[i]).abs() <= 1e-12 * scale,
                "b_{i}: {} vs {}",
                got[i],
                want[i]
            );
            assert!((two_sweeps[i] - want[i]).abs() <= 1e-12 * scale, "{i}");
        }
    }
}

/// Storage of [`gradient_dots`].
#[derive(Debug)]
pub(super) struct Dots {
    /// right[j] (l_j x r_j, weight rank first): cores j..d-1 contracted with L's and phi.
    right: Vec<Vec<f64>>,
    /// m[j][(al, k, b)] = sum_be L_j[al, k, be] right[j+1][be, b].
    m: Vec<Vec<f64>>,
    /// m[j] with each (al, k) row times phi_j[k]: the right sweep's products with A's rows.
    w: Vec<f64>,
    /// The left sweep's sum of A's rows, (al, k, b).
    tmp: Vec<f64>,
    /// left[j] (l_j x r_j, weight rank first): cores 0..j-1 contracted with L's and phi.
    left: Vec<Vec<f64>>,
}

impl Dots {
    /// Room for `d` cores of ranks up to `r`, weights of rank up to `rl`, modes up to `n`.
    pub(super) fn new(d: usize, r: usize, rl: usize, n: usize) -> Self {
        Self {
            right: scratch_vecs(d + 1, r * rl),
            m: scratch_vecs(d, n * r * rl),
            w: Vec::with_capacity(n * r * rl),
            tmp: Vec::with_capacity(n * r * rl),
            left: scratch_vecs(d, r * rl),
        }
    }

    /// After [`gradient_dots`] or [`left_interfaces`]: the left interfaces 0..d-1 of the
    /// train with L (.) Phi(x), each l_j x r_j, weight rank first (entry 0 is `[1]`).
    pub(super) fn lefts(&self) -> &[Vec<f64>] {
        &self.left
    }
}

/// As [`gradient`] (`sign * <L (.) A, dPhi / dy_i>` added to b_i), the batched update's: the
/// right sweep first contracts L's core with the right interface (m_j, kept), so that the
/// products with A's rows and the left sweep's sums of them run over n r1 contiguous
/// entries instead of r1: the same multiply-adds in longer loops (docs/BENCHMARKS.md, "The
/// batched update"); different bits, so the other updates keep [`gradient`].
#[allow(clippy::too_many_arguments)]
pub(super) fn gradient_dots(
    a: &TensorTrain,
    l: &TensorTrain,
    phi: &[Vec<f64>],
    dphi: &[Vec<f64>],
    b: &mut [f64],
    sign: f64,
    s: &mut Dots,
) {
    let d = a.ndim();
    let (ac, lc) = (a.cores(), l.cores());
    s.right[d].clear();
    s.right[d].push(1.0);
    for j in (0..d).rev() {
        let (ra, n, nb) = (ac[j].r0(), ac[j].n(), ac[j].r1());
        let rl = lc[j].r0();
        let (head, tail) = s.right.split_at_mut(j + 1);
        let r = &tail[0];
        let m = &mut s.m[j];
        m.clear();
        m.resize(rl * n * nb, 0.0);
        for al in 0..rl {
            for k in 0..n {
                let dst = &mut m[(al * n + k) * nb..(al * n + k + 1) * nb];
                for (be, &lv) in lc[j].fiber(al, k).iter().enumerate() {
                    for (o, &x) in dst.iter_mut().zip(&r[be * nb..(be + 1) * nb]) {
                        *o += lv * x;
                    }
                }
            }
        }
        if j == 0 {
            break;
        }
        s.w.clear();
        s.w.extend_from_slice(m);
        for row in s.w.chunks_exact_mut(n * nb) {
            for (k, chunk) in row.chunks_exact_mut(nb).enumerate() {
                let v = phi[j][k];
                chunk.iter_mut().for_each(|x| *x *= v);
            }
        }
        let out = &mut head[j];
        out.clear();
        for wrow in s.w.chunks_exact(n * nb) {
            for p in 0..ra {
                out.push(dot(&ac[j].data()[p * n * nb..(p + 1) * n * nb], wrow));
            }
        }
    }
    s.left[0].clear();
    s.left[0].push(1.0);
    for j in 0..d {
        let (n, nb) = (ac[j].n(), ac[j].r1());
        let rl = lc[j].r0();
        row_sums(&s.left[j], &ac[j], rl, &mut s.tmp);
        let m = &s.m[j];
        let mut val = 0.0;
        for al in 0..rl {
            for k in 0..n {
                let o = (al * n + k) * nb;
                val += dphi[j][k] * dot(&s.tmp[o..o + nb], &m[o..o + nb]);
            }
        }
        b[j] += sign * val;
        if j + 1 < d {
            let (_, tail) = s.left.split_at_mut(j + 1);
            next_left(&s.tmp, &ac[j], &lc[j], &phi[j], &mut tail[0]);
        }
    }
}

/// The left interfaces of A with L (.) Phi(x) alone, into `s` ([`Dots::lefts`]), with
/// [`gradient_dots`]' arithmetic: the same bits as that sweep leaves for the same train.
pub(super) fn left_interfaces<'v>(
    a: &TensorTrain,
    l: &TensorTrain,
    phi: impl Fn(usize) -> &'v [f64],
    s: &mut Dots,
) {
    let d = a.ndim();
    let (ac, lc) = (a.cores(), l.cores());
    s.left[0].clear();
    s.left[0].push(1.0);
    for j in 0..d - 1 {
        row_sums(&s.left[j], &ac[j], lc[j].r0(), &mut s.tmp);
        let (_, tail) = s.left.split_at_mut(j + 1);
        next_left(&s.tmp, &ac[j], &lc[j], phi(j), &mut tail[0]);
    }
}

/// tmp[(al, k, b)] = sum_a left[al, a] A[a, k, b] (left: l x r_A, weight rank first).
#[inline(always)]
fn row_sums(left: &[f64], a: &Core, rl: usize, tmp: &mut Vec<f64>) {
    let (ra, row) = (a.r0(), a.n() * a.r1());
    tmp.clear();
    tmp.resize(rl * row, 0.0);
    for al in 0..rl {
        let dst = &mut tmp[al * row..(al + 1) * row];
        for p in 0..ra {
            let w = left[al * ra + p];
            for (o, &x) in dst.iter_mut().zip(&a.data()[p * row..(p + 1) * row]) {
                *o += w * x;
            }
        }
    }
}

/// out[be, b] = sum_{al, k} phi[k] L[al, k, be] tmp[(al, k, b)]: the next left interface.
#[inline(always)]
fn next_left(tmp: &[f64], a: &Core, l: &Core, phi: &[f64], out: &mut Vec<f64>) {
    let (n, nb) = (a.n(), a.r1());
    let (rl, nl) = (l.r0(), l.r1());
    out.clear();
    out.resize(nl * nb, 0.0);
    for al in 0..rl {
        for k in 0..n {
            let src = &tmp[(al * n + k) * nb..(al * n + k + 1) * nb];
            let v = phi[k];
            for (be, &lv) in l.fiber(al, k).iter().enumerate() {
                let w = v * lv;
                for (o, &x) in out[be * nb..(be + 1) * nb].iter_mut().zip(src) {
                    *o += w * x;
                }
            }
        }
    }
}

#[cfg(test)]
mod dots_tests {
    use super::tests::full_gradient;
    use super::*;
    use crate::rng::Rng;
    use crate::tt::tests::random_tt;

    /// A train A of ranks 3-5-4 and a weight L of ranks 2-3-2 on unequal modes (first and last
    /// cores included), with random phi and dphi: what [`gradient_dots`] is checked on.
    fn case(seed: u64) -> (TensorTrain, TensorTrain, Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let mut rng = Rng::new(seed);
        let shape = [4, 6, 3, 5];
        let a = random_tt(&mut rng, &shape, &[3, 5, 4]);
        let l = random_tt(&mut rng, &shape, &[2, 3, 2]);
        let v = |rng: &mut Rng| -> Vec<Vec<f64>> {
            shape
                .iter()
                .map(|&n| (0..n).map(|_| rng.normal()).collect())
                .collect()
        };
        let (phi, dphi) = (v(&mut rng), v(&mut rng));
        (a, l, phi, dphi)
    }

    /// The long-loop gradient is the full tensors' (1e-12 of the largest entry, as the
    /// two-sweep one's test).
    #[test]
    fn the_long_loop_gradient_is_the_full_tensors() {
        let (a, l, phi, dphi) = case(9);
        let want = full_gradient(&a, &l, &phi, &dphi);
        let mut s = Dots::new(4, 5, 3, 6);
        let mut got = vec![0.5; 4];
        gradient_dots(&a, &l, &phi, &dphi, &mut got, -2.0, &mut s);
        let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        for i in 0..4 {
            let expect = 0.5 - 2.0 * want[i];
            assert!(
                (got[i] - expect).abs() <= 2e-12 * scale,
                "b_{i}: {} vs {expect}",
                got[i]
            );
        }
    }

    /// left[j][al, a] summed over every multi-index of cores 0..j-1, one matrix product per
    /// index: the reference the sweeps are checked against.
    fn full_left(a: &TensorTrain, l: &TensorTrain, phi: &[Vec<f64>], j: usize) -> Vec<f64> {
        let (ac, lc) = (a.cores(), l.cores());
        let (ra, rl) = (ac[j].r0(), lc[j].r0());
        let mut out = vec![0.0; rl * ra];
        let count: usize = ac[..j].iter().map(|c| c.n()).product();
        for flat in 0..count {
            let (mut rest, mut w) = (flat, 1.0);
            let (mut va, mut vl) = (vec![1.0], vec![1.0]);
            for i in 0..j {
                let k = rest % ac[i].n();
                rest /= ac[i].n();
                w *= phi[i][k];
                let row = |v: &[f64], c: &crate::tt::Core| -> Vec<f64> {
                    (0..c.r1())
                        .map(|b| (0..c.r0()).map(|p| v[p] * c.fiber(p, k)[b]).sum())
                        .collect()
                };
                va = row(&va, &ac[i]);
                vl = row(&vl, &lc[i]);
            }
            for (al, &x) in vl.iter().enumerate() {
                for (p, &y) in va.iter().enumerate() {
                    out[al * ra + p] += w * x * y;
                }
            }
        }
        out
    }

    /// The gradient's sweep leaves the left interfaces of A with L (.) Phi(x) (to 1e-12 of
    /// the largest entry: the sums differ only in order), and `left_interfaces` computes them
    /// with the same bits, which a restored batched controller's fold relies on.
    #[test]
    fn the_sweeps_left_interfaces_are_the_full_contractions_with_the_same_bits_either_way() {
        let (a, l, phi, dphi) = case(23);
        let mut s = Dots::new(4, 5, 3, 6);
        gradient_dots(&a, &l, &phi, &dphi, &mut [0.0; 4], 1.0, &mut s);
        let from_gradient = s.lefts().to_vec();
        let mut alone = Dots::new(4, 5, 3, 6);
        left_interfaces(&a, &l, |j| &phi[j], &mut alone);
        assert_eq!(alone.lefts(), &from_gradient[..]);
        for (j, got) in from_gradient.iter().enumerate() {
            let want = full_left(&a, &l, &phi, j);
            let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            assert_eq!(got.len(), want.len(), "left {j}");
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() <= 1e-12 * scale, "left {j}: {g} vs {w}");
            }
        }
    }
}
