//! The fast update's gradient: every b_i = <L (.) A, dPhi / dy_i> with one right and one left
//! sweep of partial contractions, as the first phase's does, but with the partial results
//! stored transposed (the weight's rank first) so that each inner loop runs over a core's
//! right rank, contiguous in memory, instead of over the weight's rank (3 for Lambda^(1/2)).

use crate::tt::{Core, TensorTrain, dot};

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
            right: vec![Vec::with_capacity(mat); d + 1],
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
        right_step(&ac[j], &lc[j], &phi[j], &tail[0], &mut s.tmp, &mut head[j]);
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

/// out[al, a] = sum_k v[k] sum_{b, be} A[a, k, b] L[al, k, be] right[be, b].
fn right_step(
    a: &Core,
    l: &Core,
    v: &[f64],
    right: &[f64],
    tmp: &mut Vec<f64>,
    out: &mut Vec<f64>,
) {
    let (ra, n, nb) = (a.r0(), a.n(), a.r1());
    let (rl, nl) = (l.r0(), l.r1());
    // tmp[be] = sum_b A[a, k, b] right[be, b], then folded into out for each (a, k).
    tmp.clear();
    tmp.resize(nl, 0.0);
    out.clear();
    out.resize(rl * ra, 0.0);
    for p in 0..ra {
        for (k, &vk) in v.iter().enumerate().take(n) {
            if vk == 0.0 {
                continue;
            }
            let fib = a.fiber(p, k);
            for (be, t) in tmp.iter_mut().enumerate() {
                *t = dot(fib, &right[be * nb..(be + 1) * nb]);
            }
            for al in 0..rl {
                let s: f64 = tmp.iter().zip(l.fiber(al, k)).map(|(x, y)| x * y).sum();
                out[al * ra + p] += vk * s;
            }
        }
    }
}
