//! One TT core: a dense r0 x n x r1 array, row-major (the same layout as NumPy's C order).

use super::TtError;

/// A 3-way core; entry (a, i, b) sits at `(a * n + i) * r1 + b`.
#[derive(Debug, Clone, PartialEq)]
pub struct Core {
    r0: usize,
    n: usize,
    r1: usize,
    data: Vec<f64>,
}

impl Core {
    /// A core from its entries in (a, i, b) row-major order. The shape may come from a file
    /// (`daemon/src/store/train.rs`), so its size is computed without overflow.
    pub fn from_data(r0: usize, n: usize, r1: usize, data: Vec<f64>) -> Result<Self, TtError> {
        let len = r0.checked_mul(n).and_then(|m| m.checked_mul(r1));
        if r0 == 0 || n == 0 || r1 == 0 || len != Some(data.len()) {
            return Err(TtError::BadShape(vec![r0, n, r1, data.len()]));
        }
        Ok(Self { r0, n, r1, data })
    }

    /// An all-zero core.
    pub fn zeros(r0: usize, n: usize, r1: usize) -> Self {
        Self {
            r0,
            n,
            r1,
            data: vec![0.0; r0 * n * r1],
        }
    }

    /// Left rank.
    pub fn r0(&self) -> usize {
        self.r0
    }

    /// Mode size.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Right rank.
    pub fn r1(&self) -> usize {
        self.r1
    }

    /// Entries in (a, i, b) row-major order.
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// Entry (a, i, b).
    pub fn get(&self, a: usize, i: usize, b: usize) -> f64 {
        self.data[(a * self.n + i) * self.r1 + b]
    }

    /// The r1 entries (a, i, :).
    pub fn fiber(&self, a: usize, i: usize) -> &[f64] {
        let s = (a * self.n + i) * self.r1;
        &self.data[s..s + self.r1]
    }

    /// Entries in (a, i, b) row-major order, to change in place (the shape stays).
    pub(crate) fn data_mut(&mut self) -> &mut [f64] {
        &mut self.data
    }

    /// Reshapes in place, keeping the allocation (capacity is reused by the hot path).
    pub(crate) fn reset(&mut self, r0: usize, n: usize, r1: usize) -> &mut [f64] {
        self.r0 = r0;
        self.n = n;
        self.r1 = r1;
        self.data.clear();
        self.data.resize(r0 * n * r1, 0.0);
        &mut self.data
    }

    /// Reserves room for a core of up to `len` entries without reallocating later.
    pub(crate) fn reserve_total(&mut self, len: usize) {
        if self.data.capacity() < len {
            self.data.reserve(len - self.data.len());
        }
    }

    /// Multiplies every entry by `c`.
    pub fn scale(&mut self, c: f64) {
        self.data.iter_mut().for_each(|x| *x *= c);
    }

    /// `out[b] = sum_a v[a] G[a, i, b]`: one step of evaluating a train at an index.
    pub fn left_mul_slice(&self, v: &[f64], i: usize, out: &mut Vec<f64>) {
        out.clear();
        out.resize(self.r1, 0.0);
        for (a, &va) in v.iter().enumerate() {
            for (o, g) in out.iter_mut().zip(self.fiber(a, i)) {
                *o += va * g;
            }
        }
    }

    /// `sum_i x[i] G[:, i, :]` as an r0 x r1 row-major matrix.
    pub fn contract_mode(&self, x: &[f64]) -> Vec<f64> {
        let mut m = vec![0.0; self.r0 * self.r1];
        for a in 0..self.r0 {
            let row = &mut m[a * self.r1..(a + 1) * self.r1];
            for (i, &xi) in x.iter().enumerate() {
                for (o, g) in row.iter_mut().zip(self.fiber(a, i)) {
                    *o += xi * g;
                }
            }
        }
        m
    }

    /// Core (a, j, b) = sum_i m[j, i] G[a, i, b], with `m` of shape rows x n.
    pub fn apply_matrix(&self, m: &[f64], rows: usize) -> Self {
        let mut out = Self::zeros(self.r0, rows, self.r1);
        for a in 0..self.r0 {
            for j in 0..rows {
                let o = (a * rows + j) * self.r1;
                for i in 0..self.n {
                    let w = m[j * self.n + i];
                    if w == 0.0 {
                        continue;
                    }
                    let src = self.fiber(a, i);
                    for (d, s) in out.data[o..o + self.r1].iter_mut().zip(src) {
                        *d += w * s;
                    }
                }
            }
        }
        out
    }

    /// `mat (rows x r0) * G`, a core of shape rows x n x r1.
    pub fn left_matmul(&self, mat: &[f64], rows: usize) -> Self {
        let inner = self.n * self.r1;
        let mut out = Self::zeros(rows, self.n, self.r1);
        for p in 0..rows {
            let dst = &mut out.data[p * inner..(p + 1) * inner];
            for a in 0..self.r0 {
                let w = mat[p * self.r0 + a];
                if w == 0.0 {
                    continue;
                }
                for (d, s) in dst.iter_mut().zip(&self.data[a * inner..(a + 1) * inner]) {
                    *d += w * s;
                }
            }
        }
        out
    }

    /// `G * mat (r1 x cols)`, a core of shape r0 x n x cols.
    pub fn right_matmul(&self, mat: &[f64], cols: usize) -> Self {
        let mut out = Self::zeros(self.r0, self.n, cols);
        for row in 0..self.r0 * self.n {
            let src = &self.data[row * self.r1..(row + 1) * self.r1];
            let dst = &mut out.data[row * cols..(row + 1) * cols];
            for (b, &s) in src.iter().enumerate() {
                if s == 0.0 {
                    continue;
                }
                for (d, m) in dst.iter_mut().zip(&mat[b * cols..(b + 1) * cols]) {
                    *d += s * m;
                }
            }
        }
        out
    }

    /// The core of a sum of two trains: block-diagonal slices, a row block for the first core
    /// and a column block for the last.
    pub fn block_sum(a: &Self, b: &Self, first: bool, last: bool) -> Self {
        let n = a.n;
        let r0 = if first { 1 } else { a.r0 + b.r0 };
        let r1 = if last { 1 } else { a.r1 + b.r1 };
        let mut out = Self::zeros(r0, n, r1);
        for (src, off0, off1) in [(a, 0, 0), (b, a.r0, a.r1)] {
            let off0 = if first { 0 } else { off0 };
            let off1 = if last { 0 } else { off1 };
            for p in 0..src.r0 {
                for i in 0..n {
                    let o = ((p + off0) * n + i) * r1 + off1;
                    for (q, v) in src.fiber(p, i).iter().enumerate() {
                        out.data[o + q] += v;
                    }
                }
            }
        }
        out
    }

    /// The core of a Hadamard product: slice-wise Kronecker products.
    pub fn kron_slices(a: &Self, b: &Self) -> Self {
        let (r0, r1) = (a.r0 * b.r0, a.r1 * b.r1);
        let mut out = Self::zeros(r0, a.n, r1);
        for pa in 0..a.r0 {
            for pb in 0..b.r0 {
                for i in 0..a.n {
                    let o = ((pa * b.r0 + pb) * a.n + i) * r1;
                    for (qa, va) in a.fiber(pa, i).iter().enumerate() {
                        for (qb, vb) in b.fiber(pb, i).iter().enumerate() {
                            out.data[o + qa * b.r1 + qb] = va * vb;
                        }
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shape_whose_size_overflows_is_refused() {
        // Found by fuzz/fuzz_targets/store_files.rs (a what.bin core of shape 2^31 x 2^31 x 4):
        // the size overflowed, a panic with overflow checks and, without them, 0 = data.len()
        // and a core that indexes out of bounds.
        let r = Core::from_data(1 << 31, 1 << 31, 4, Vec::new());
        assert!(matches!(r, Err(TtError::BadShape(_))), "{r:?}");
        let r = Core::from_data(usize::MAX, 2, 1, Vec::new());
        assert!(matches!(r, Err(TtError::BadShape(_))), "{r:?}");
        assert!(Core::from_data(2, 3, 1, vec![0.0; 6]).is_ok());
    }
}
