//! The batched update's held terms: the last steps' samples, kept exactly until one
//! splitting sweep folds them into Y together, and their part of the gradient (each
//! sample's <L2 (.) Phi(x_s), dPhi(x) / dy_i>, L2 = Lambda^(1/2) (.) Lambda^(1/2) rounded,
//! the weight a folded term gets from the gradient of Y: O(d K R^2) a term).

use crate::tt::{TensorTrain, scratch_vecs};

/// One held sample of a snapshot: its weight in W(t) and its basis values on each axis, in
/// the modes' own order.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldTerm {
    /// The sample's weight in W(t) now (its step's alpha times each later (1 - alpha)).
    pub weight: f64,
    /// phi_j(x_s) for each axis j.
    pub phi: Vec<Vec<f64>>,
}

/// Up to `batch` samples and the gradient's scratch.
#[derive(Debug)]
pub(super) struct Held {
    weights: Vec<f64>,
    /// phi[t][j]: sample t's basis values on axis j (modes' own order); the first
    /// `weights.len()` are in use.
    phi: Vec<Vec<Vec<f64>>>,
    /// Per core: the weight's core contracted with phi_s (.) phi (e) and phi_s (.) dphi (g).
    e: Vec<Vec<f64>>,
    g: Vec<Vec<f64>>,
    right: Vec<Vec<f64>>,
    left: Vec<f64>,
    left_next: Vec<f64>,
    /// lefts[t][j] (j in 1..d): the left interface of Y with Lambda^(1/2) (.) Phi(x_t), as
    /// sample t's gradient left it ([`super::gradient::Dots::lefts`]); Y's cores 0..d-2 do
    /// not change until the fold, whose right interfaces these are in the reversed order.
    lefts: Vec<Vec<Vec<f64>>>,
    /// Whether lefts[t] is sample t's (not after a restore, nor for a fold step's sample).
    kept: Vec<bool>,
}

impl Held {
    /// Room for `batch` samples on axes of these sizes, a weight of rank up to `rank` and
    /// left interfaces of up to `interface` entries.
    pub(super) fn new(sizes: &[usize], batch: usize, rank: usize, interface: usize) -> Self {
        let d = sizes.len();
        Self {
            lefts: (0..batch).map(|_| scratch_vecs(d, interface)).collect(),
            kept: vec![false; batch],
            weights: Vec::with_capacity(batch),
            phi: (0..batch)
                .map(|_| sizes.iter().map(|&n| vec![0.0; n]).collect())
                .collect(),
            e: scratch_vecs(d, rank * rank),
            g: scratch_vecs(d, rank * rank),
            right: scratch_vecs(d + 1, rank),
            left: Vec::with_capacity(rank),
            left_next: Vec::with_capacity(rank),
        }
    }

    pub(super) fn len(&self) -> usize {
        self.weights.len()
    }

    pub(super) fn is_empty(&self) -> bool {
        self.weights.is_empty()
    }

    pub(super) fn capacity(&self) -> usize {
        self.phi.len()
    }

    pub(super) fn clear(&mut self) {
        self.weights.clear();
    }

    pub(super) fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Every held weight times `a` (a step's 1 - alpha).
    pub(super) fn scale(&mut self, a: f64) {
        self.weights.iter_mut().for_each(|w| *w *= a);
    }

    /// Holds one more sample (there must be room).
    pub(super) fn push(&mut self, weight: f64, phi: &[Vec<f64>]) {
        let t = self.weights.len();
        for (dst, src) in self.phi[t].iter_mut().zip(phi) {
            dst.copy_from_slice(src);
        }
        self.weights.push(weight);
        self.kept[t] = false;
    }

    /// Keeps `lefts` (a [`super::gradient::Dots::lefts`]) as sample t's left interfaces.
    pub(super) fn keep_lefts(&mut self, t: usize, lefts: &[Vec<f64>]) {
        for (dst, src) in self.lefts[t].iter_mut().zip(lefts).skip(1) {
            dst.clear();
            dst.extend_from_slice(src);
        }
        self.kept[t] = true;
    }

    /// Whether sample t's left interfaces are kept.
    pub(super) fn kept(&self, t: usize) -> bool {
        self.kept[t]
    }

    /// Sample t's left interface j (1..d), as kept.
    pub(super) fn left(&self, t: usize, j: usize) -> &[f64] {
        &self.lefts[t][j]
    }

    /// Sample t's values on axis j of a train stored in reversed mode order when `reversed`.
    pub(super) fn phi(&self, t: usize, j: usize, reversed: bool) -> &[f64] {
        axis(&self.phi[t], j, reversed)
    }

    /// The samples as a snapshot keeps them.
    pub(super) fn terms(&self) -> Vec<HeldTerm> {
        self.weights
            .iter()
            .zip(&self.phi)
            .map(|(&weight, phi)| HeldTerm {
                weight,
                phi: phi.clone(),
            })
            .collect()
    }

    /// Takes a snapshot's samples; the caller has checked their count and shapes.
    pub(super) fn set(&mut self, terms: &[HeldTerm]) {
        self.clear();
        for t in terms {
            self.push(t.weight, &t.phi);
        }
    }

    /// Adds sum_s w_s <L2 (.) Phi(x_s), dPhi(x) / dy_i> to b_i for every i; `l2`, `phi`,
    /// `dphi` and `b` in the stored mode order (`reversed` as Y's).
    pub(super) fn gradient(
        &mut self,
        l2: &HeldWeight,
        reversed: bool,
        phi: &[Vec<f64>],
        dphi: &[Vec<f64>],
        b: &mut [f64],
    ) {
        let d = l2.cores.len();
        for t in 0..self.weights.len() {
            for (j, core) in l2.cores.iter().enumerate() {
                let u = axis(&self.phi[t], j, reversed);
                let (e, g) = (&mut self.e[j], &mut self.g[j]);
                let m = core.r0 * core.r1;
                e.clear();
                e.resize(m, 0.0);
                g.clear();
                g.resize(m, 0.0);
                // Each entry sums over the modes in order, as a fibre-by-fibre loop would.
                for (i, slab) in core.data.chunks_exact(m).enumerate() {
                    let (we, wg) = (u[i] * phi[j][i], u[i] * dphi[j][i]);
                    for ((oe, og), &x) in e.iter_mut().zip(g.iter_mut()).zip(slab) {
                        *oe += we * x;
                        *og += wg * x;
                    }
                }
            }
            // right[j] = e_j ... e_{d-1} 1 (a column of r_j).
            self.right[d].clear();
            self.right[d].push(1.0);
            for j in (1..d).rev() {
                let (head, tail) = self.right.split_at_mut(j + 1);
                let r1 = tail[0].len();
                head[j].clear();
                head[j].extend(
                    self.e[j]
                        .chunks_exact(r1)
                        .map(|row| row.iter().zip(&tail[0]).map(|(x, y)| x * y).sum::<f64>()),
                );
            }
            let w = self.weights[t];
            self.left.clear();
            self.left.push(1.0);
            for j in 0..d {
                let r1 = self.right[j + 1].len();
                let (mut val, e, g) = (0.0, &self.e[j], &self.g[j]);
                self.left_next.clear();
                self.left_next.resize(r1, 0.0);
                for (a, &lv) in self.left.iter().enumerate() {
                    let grow = &g[a * r1..(a + 1) * r1];
                    val += lv
                        * grow
                            .iter()
                            .zip(&self.right[j + 1])
                            .map(|(x, y)| x * y)
                            .sum::<f64>();
                    for (o, &x) in self.left_next.iter_mut().zip(&e[a * r1..(a + 1) * r1]) {
                        *o += lv * x;
                    }
                }
                b[j] += w * val;
                std::mem::swap(&mut self.left, &mut self.left_next);
            }
        }
    }
}

/// The held samples' weight L2 with each core stored mode-major, (k, a, b): a mode's
/// r0 r1 entries contiguous, so that a sample's contraction runs over all of them at once.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct HeldWeight {
    cores: Vec<ModeMajor>,
}

#[derive(Debug, Clone, PartialEq)]
struct ModeMajor {
    r0: usize,
    r1: usize,
    data: Vec<f64>,
}

impl HeldWeight {
    pub(super) fn new(l2: &TensorTrain) -> Self {
        let cores = l2
            .cores()
            .iter()
            .map(|c| {
                let (r0, n, r1) = (c.r0(), c.n(), c.r1());
                let mut data = Vec::with_capacity(r0 * n * r1);
                for i in 0..n {
                    for a in 0..r0 {
                        data.extend_from_slice(c.fiber(a, i));
                    }
                }
                ModeMajor { r0, r1, data }
            })
            .collect();
        Self { cores }
    }

    /// The same weight in reversed mode order (each core's bonds swapped, as
    /// `TensorTrain::reverse_in_place` does).
    pub(super) fn reversed(&self) -> Self {
        let cores = self
            .cores
            .iter()
            .rev()
            .map(|c| {
                let mut data = Vec::with_capacity(c.data.len());
                for slab in c.data.chunks_exact(c.r0 * c.r1) {
                    for b in 0..c.r1 {
                        data.extend((0..c.r0).map(|a| slab[a * c.r1 + b]));
                    }
                }
                ModeMajor {
                    r0: c.r1,
                    r1: c.r0,
                    data,
                }
            })
            .collect();
        Self { cores }
    }
}

/// A sample's values on axis j of a train stored in reversed mode order when `reversed`.
fn axis(sample: &[Vec<f64>], j: usize, reversed: bool) -> &[f64] {
    if reversed {
        &sample[sample.len() - 1 - j]
    } else {
        &sample[j]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::tt::tests::random_tt;

    /// Reversing the mode-major weight is laying out the reversed train: the same numbers
    /// in the same places (so the reversed controller's gradient keeps its bits).
    #[test]
    fn the_reversed_weight_is_the_reversed_trains() {
        let mut rng = Rng::new(3);
        let t = random_tt(&mut rng, &[4, 5, 3, 2], &[2, 3, 2]);
        let mut r = t.clone();
        r.reverse_in_place(&mut Vec::new());
        assert_eq!(HeldWeight::new(&t).reversed(), HeldWeight::new(&r));
    }
}
