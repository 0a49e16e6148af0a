//! Rank-adaptive TT-cross (two-site DMRG cross with maxvol pivots) of a black-box function
//! of a multi-index.
//!
//! Each half sweep evaluates the two-site "supercores" f(I_{k-1}, i_k, i_{k+1}, J_{k+2}) on the
//! current pivot sets, truncates their SVD (so ranks grow or shrink as needed), and picks the
//! next pivots by maxvol. Convergence is judged on held-out indices, never on the pivots
//! themselves. Cross can miss a narrow peak that no pivot comes near while every check passes:
//! seed pivots (a mixture's means, say) put one on each peak, and probe points around the
//! seeds that are approximated badly become pivots for the next sweep.

use super::round::{Truncation, thin_svd};
use super::{Core, TensorTrain, TtError};
use crate::cancel::Cancel;
use crate::rng::Rng;

/// Most points passed to the function in one call: between calls the cancellation token is
/// checked, and the batch of multi-indices stays small.
pub const EVAL_CHUNK: usize = 1024;

/// Settings of [`cross`].
#[derive(Debug, Clone)]
pub struct CrossOptions {
    /// Target relative Frobenius error, estimated on held-out indices.
    pub tolerance: f64,
    /// Largest bond rank.
    pub max_rank: usize,
    /// Most function evaluations to spend (the held-out set included).
    pub max_evals: usize,
    /// Most full (left-right-left) sweeps.
    pub max_sweeps: usize,
    /// Seed of the random pivots and held-out indices.
    pub seed: u64,
    /// Multi-indices that must be pivots from the start (e.g. the nodes nearest to each
    /// mixture mean).
    pub seeds: Vec<Vec<usize>>,
    /// Number of random held-out indices for the error estimate.
    pub holdout: usize,
    /// Random pivots added to the seeds at the start.
    pub init_rank: usize,
    /// Checked between batches of at most [`EVAL_CHUNK`] evaluations and between supercores:
    /// a cancel or a passed deadline ends the cross with [`TtError::Stopped`].
    pub cancel: Cancel,
}

impl Default for CrossOptions {
    fn default() -> Self {
        Self {
            tolerance: 1e-3,
            max_rank: 64,
            max_evals: 20_000_000,
            max_sweeps: 12,
            seed: 0,
            seeds: Vec::new(),
            holdout: 1000,
            init_rank: 2,
            cancel: Cancel::never(),
        }
    }
}

/// What a cross run did and how good the result is believed to be.
#[derive(Debug, Clone, PartialEq)]
pub struct CrossReport {
    /// Bond ranks of the result.
    pub ranks: Vec<usize>,
    /// Function evaluations spent.
    pub evaluations: usize,
    /// Half sweeps done.
    pub half_sweeps: usize,
    /// Estimated relative Frobenius error: RMS error on the random held-out indices over the
    /// RMS of the whole approximation.
    pub estimated_error: f64,
    /// Largest absolute error on the held-out and probe indices, over the largest |f| seen.
    pub max_error: f64,
    /// Whether the tolerance was reached within the budgets.
    pub converged: bool,
}

/// Approximates the tensor `f` of the given shape. `f(points, out)` receives `out.len()`
/// multi-indices flattened in `points` (d entries each, at most [`EVAL_CHUNK`] at a time)
/// and writes their values; each value must depend on its own point only.
pub fn cross<F>(
    shape: &[usize],
    mut f: F,
    opts: &CrossOptions,
) -> Result<(TensorTrain, CrossReport), TtError>
where
    F: FnMut(&[usize], &mut [f64]),
{
    let d = shape.len();
    if d == 0 || shape.contains(&0) {
        return Err(TtError::BadShape(shape.to_vec()));
    }
    for (s, seed) in opts.seeds.iter().enumerate() {
        if seed.len() != d || seed.iter().zip(shape).any(|(&i, &n)| i >= n) {
            return Err(TtError::BadMode {
                mode: 0,
                what: format!("seed pivot {s} = {seed:?} does not fit shape {shape:?}"),
            });
        }
    }
    let cancel = &opts.cancel;
    cancel.check()?;
    let mut evals = 0usize;
    // Every evaluation goes through here, in chunks, with the token checked before each and
    // after the last (so a function that gave up early on a cancel never yields a result).
    let mut call = |pts: &[usize], out: &mut [f64], evals: &mut usize| -> Result<(), TtError> {
        for (p, o) in pts.chunks(EVAL_CHUNK * d).zip(out.chunks_mut(EVAL_CHUNK)) {
            cancel.check()?;
            f(p, o);
            *evals += o.len();
        }
        cancel.check()?;
        Ok(())
    };
    if d == 1 {
        let pts: Vec<usize> = (0..shape[0]).collect();
        let mut v = vec![0.0; shape[0]];
        call(&pts, &mut v, &mut evals)?;
        let tt = TensorTrain::from_cores(vec![Core::from_data(1, shape[0], 1, v)?])?;
        let report = CrossReport {
            ranks: vec![],
            evaluations: evals,
            half_sweeps: 0,
            estimated_error: 0.0,
            max_error: 0.0,
            converged: true,
        };
        return Ok((tt, report));
    }

    let mut rng = Rng::new(opts.seed);
    let random_index =
        |rng: &mut Rng| -> Vec<usize> { shape.iter().map(|&n| rng.below(n)).collect() };
    let max_rank = opts.max_rank.max(1);

    // Held-out indices (random) and probes (seeds and their neighbours), evaluated once.
    let holdout: Vec<Vec<usize>> = (0..opts.holdout.max(1))
        .map(|_| random_index(&mut rng))
        .collect();
    let mut probes: Vec<Vec<usize>> = Vec::new();
    for s in &opts.seeds {
        probes.push(s.clone());
        for k in 0..d {
            for step in [-1i64, 1] {
                let v = s[k] as i64 + step;
                if v >= 0 && (v as usize) < shape[k] {
                    let mut p = s.clone();
                    p[k] = v as usize;
                    probes.push(p);
                }
            }
        }
    }
    let f_hold = eval_points(&holdout, &mut |p, o| call(p, o, &mut evals))?;
    let f_probe = eval_points(&probes, &mut |p, o| call(p, o, &mut evals))?;
    let fmax = f_hold
        .iter()
        .chain(&f_probe)
        .fold(0.0f64, |m, v| m.max(v.abs()));

    // Right pivot sets J[k] (positions k..d-1) for k = 1..d-1; J[d] = {()}.
    let mut right: Vec<Vec<Vec<usize>>> = vec![Vec::new(); d + 1];
    right[d] = vec![vec![]];
    let mut starts: Vec<Vec<usize>> = opts.seeds.clone();
    for _ in 0..opts.init_rank.max(1) {
        starts.push(random_index(&mut rng));
    }
    for k in 1..d {
        for s in &starts {
            add_unique(&mut right[k], s[k..].to_vec(), max_rank);
        }
    }
    let mut left: Vec<Vec<Vec<usize>>> = vec![Vec::new(); d];
    left[0] = vec![vec![]];

    // Per-bond SVD tolerance; tightened when a sweep stops improving the held-out error.
    let mut bond_tol = opts.tolerance / ((d - 1) as f64).sqrt();
    let min_bond_tol = bond_tol * 1e-3;
    let mut last_full_err = f64::INFINITY;
    let mut stalls = 0;
    let mut report = CrossReport {
        ranks: vec![],
        evaluations: 0,
        half_sweeps: 0,
        estimated_error: f64::INFINITY,
        max_error: f64::INFINITY,
        converged: false,
    };
    let mut best: Option<TensorTrain> = None;
    let total: f64 = shape.iter().map(|&n| n as f64).product();
    let mut cores: Vec<Core> = shape.iter().map(|&n| Core::zeros(1, n, 1)).collect();

    for half in 0..2 * opts.max_sweeps.max(1) {
        let forward = half % 2 == 0;
        // Cost of this half sweep, to stay within budget.
        let cost: usize = (0..d - 1)
            .map(|k| {
                let rl = if forward {
                    left[k].len().max(1)
                } else {
                    left[k].len()
                };
                rl * shape[k] * shape[k + 1] * right[k + 2].len()
            })
            .sum();
        if best.is_some() && evals + cost > opts.max_evals {
            break;
        }
        if forward {
            for k in 0..d - 1 {
                let (a, m, n) = supercore(shape, k, &left[k], &right[k + 2], &mut |p, o| {
                    call(p, o, &mut evals)
                })?;
                let svd = thin_svd(&a, m, n)?;
                let nrm = svd.s.iter().map(|x| x * x).sum::<f64>().sqrt();
                let rank = Truncation::new(0.0, max_rank).rank_for(&svd.s, bond_tol * nrm);
                let u = take_cols(&svd.u, m, svd.k, rank);
                let (piv, b) = maxvol(&u, m, rank);
                let rl = left[k].len();
                cores[k] = Core::from_data(rl, shape[k], rank, b)?;
                left[k + 1] = piv
                    .iter()
                    .map(|&p| {
                        let mut idx = left[k][p / shape[k]].clone();
                        idx.push(p % shape[k]);
                        idx
                    })
                    .collect();
                if k == d - 2 {
                    let mut last = vec![0.0; rank * n];
                    for (c, &p) in piv.iter().enumerate() {
                        last[c * n..(c + 1) * n].copy_from_slice(&a[p * n..(p + 1) * n]);
                    }
                    cores[d - 1] = Core::from_data(rank, shape[d - 1], 1, last)?;
                }
            }
        } else {
            for k in (0..d - 1).rev() {
                let (a, m, n) = supercore(shape, k, &left[k], &right[k + 2], &mut |p, o| {
                    call(p, o, &mut evals)
                })?;
                let svd = thin_svd(&a, m, n)?;
                let nrm = svd.s.iter().map(|x| x * x).sum::<f64>().sqrt();
                let rank = Truncation::new(0.0, max_rank).rank_for(&svd.s, bond_tol * nrm);
                // V: n x rank (columns of the supercore), from vt.
                let mut v = vec![0.0; n * rank];
                for c in 0..rank {
                    for j in 0..n {
                        v[j * rank + c] = svd.vt[c * n + j];
                    }
                }
                let (piv, b) = maxvol(&v, n, rank);
                let rr = right[k + 2].len();
                let mut core = vec![0.0; rank * n];
                for j in 0..n {
                    for c in 0..rank {
                        core[c * n + j] = b[j * rank + c];
                    }
                }
                cores[k + 1] = Core::from_data(rank, shape[k + 1], rr, core)?;
                right[k + 1] = piv
                    .iter()
                    .map(|&p| {
                        let mut idx = vec![p / rr];
                        idx.extend_from_slice(&right[k + 2][p % rr]);
                        idx
                    })
                    .collect();
                if k == 0 {
                    let mut first = vec![0.0; m * rank];
                    for row in 0..m {
                        for (c, &p) in piv.iter().enumerate() {
                            first[row * rank + c] = a[row * n + p];
                        }
                    }
                    cores[0] = Core::from_data(1, shape[0], rank, first)?;
                }
            }
        }
        report.half_sweeps = half + 1;
        let tt = TensorTrain::from_cores(cores.clone())?;
        let t_hold = eval_tt(&tt, &holdout)?;
        let t_probe = eval_tt(&tt, &probes)?;
        let rms_err = (f_hold
            .iter()
            .zip(&t_hold)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            / holdout.len() as f64)
            .sqrt();
        let rms_tt = tt.norm() / total.sqrt();
        report.estimated_error = if rms_tt > 0.0 {
            rms_err / rms_tt
        } else {
            rms_err
        };
        let mut worst: Vec<(f64, Vec<usize>)> = holdout
            .iter()
            .zip(f_hold.iter().zip(&t_hold))
            .chain(probes.iter().zip(f_probe.iter().zip(&t_probe)))
            .map(|(p, (a, b))| ((a - b).abs(), p.clone()))
            .collect();
        let max_abs = worst.iter().fold(0.0f64, |m, w| m.max(w.0));
        report.max_error = if fmax > 0.0 { max_abs / fmax } else { max_abs };
        best = Some(tt);
        // A full sweep at least, then stop once both checks pass.
        if half >= 1
            && report.estimated_error <= opts.tolerance
            && report.max_error <= opts.tolerance.sqrt().min(10.0 * opts.tolerance)
        {
            report.converged = true;
            break;
        }
        if half % 2 == 1 {
            if report.estimated_error > 0.8 * last_full_err {
                stalls += 1;
                if stalls >= 3 || bond_tol <= min_bond_tol {
                    break;
                }
                bond_tol = (bond_tol * 0.25).max(min_bond_tol);
            }
            last_full_err = report.estimated_error;
        }
        // Badly approximated held-out or probe points become pivots for the next sweep.
        worst.sort_by(|a, b| b.0.total_cmp(&a.0));
        for (err, p) in worst.into_iter().take(4) {
            if fmax > 0.0 && err > opts.tolerance * fmax {
                for k in 1..d {
                    add_unique(&mut right[k], p[k..].to_vec(), max_rank + 4);
                }
                for k in 1..d {
                    add_unique(&mut left[k], p[..k].to_vec(), max_rank + 4);
                }
            }
        }
    }
    let tt = best.ok_or_else(|| {
        TtError::Numerical("cross: evaluation budget too small for one sweep".into())
    })?;
    report.ranks = tt.ranks();
    report.evaluations = evals;
    Ok((tt, report))
}

fn add_unique(set: &mut Vec<Vec<usize>>, idx: Vec<usize>, cap: usize) {
    if set.len() < cap && !set.contains(&idx) {
        set.push(idx);
    }
}

type Eval<'a> = dyn FnMut(&[usize], &mut [f64]) -> Result<(), TtError> + 'a;

fn eval_points(points: &[Vec<usize>], f: &mut Eval<'_>) -> Result<Vec<f64>, TtError> {
    let flat: Vec<usize> = points.iter().flatten().copied().collect();
    let mut out = vec![0.0; points.len()];
    if !points.is_empty() {
        f(&flat, &mut out)?;
    }
    Ok(out)
}

fn eval_tt(tt: &TensorTrain, points: &[Vec<usize>]) -> Result<Vec<f64>, TtError> {
    let flat: Vec<usize> = points.iter().flatten().copied().collect();
    tt.eval_batch(&flat)
}

/// Evaluates f(I[alpha], i, j, J[beta]) as a (|I| n_k) x (n_{k+1} |J|) row-major matrix.
/// The multi-indices are made and evaluated [`EVAL_CHUNK`] at a time, so they never take
/// more memory than one chunk (a whole supercore's would be d times the matrix).
fn supercore(
    shape: &[usize],
    k: usize,
    left: &[Vec<usize>],
    right: &[Vec<usize>],
    f: &mut Eval<'_>,
) -> Result<(Vec<f64>, usize, usize), TtError> {
    let d = shape.len();
    let (nk, nk1) = (shape[k], shape[k + 1]);
    let (m, n) = (left.len() * nk, nk1 * right.len());
    let mut a = vec![0.0; m * n];
    let mut pts = Vec::with_capacity(EVAL_CHUNK.min(m * n) * d);
    let mut done = 0;
    for l in left {
        for i in 0..nk {
            for j in 0..nk1 {
                for r in right {
                    pts.extend_from_slice(l);
                    pts.push(i);
                    pts.push(j);
                    pts.extend_from_slice(r);
                    if pts.len() == EVAL_CHUNK * d {
                        f(&pts, &mut a[done..done + EVAL_CHUNK])?;
                        done += EVAL_CHUNK;
                        pts.clear();
                    }
                }
            }
        }
    }
    if !pts.is_empty() {
        f(&pts, &mut a[done..])?;
    }
    Ok((a, m, n))
}

fn take_cols(u: &[f64], m: usize, k: usize, r: usize) -> Vec<f64> {
    let mut out = vec![0.0; m * r];
    for i in 0..m {
        out[i * r..(i + 1) * r].copy_from_slice(&u[i * k..i * k + r]);
    }
    out
}

/// Rows of a tall m x r matrix `a` spanning a (locally) maximal-volume r x r submatrix, and
/// `a * a[piv]^{-1}` (m x r, identity at the pivot rows).
pub(crate) fn maxvol(a: &[f64], m: usize, r: usize) -> (Vec<usize>, Vec<f64>) {
    // Start from Gaussian elimination with partial pivoting.
    let mut work = a.to_vec();
    let mut piv = Vec::with_capacity(r);
    let mut used = vec![false; m];
    for c in 0..r {
        let (mut best, mut bv) = (usize::MAX, -1.0);
        for i in 0..m {
            if !used[i] && work[i * r + c].abs() > bv {
                bv = work[i * r + c].abs();
                best = i;
            }
        }
        used[best] = true;
        piv.push(best);
        let p = work[best * r + c];
        if p == 0.0 {
            continue;
        }
        for i in 0..m {
            if i == best {
                continue;
            }
            let factor = work[i * r + c] / p;
            if factor != 0.0 {
                for cc in c..r {
                    work[i * r + cc] -= factor * work[best * r + cc];
                }
            }
        }
    }
    let mut b = solve_right(a, m, r, &piv);
    // Swap in rows with |B_ij| > 1 until the volume stops growing noticeably.
    for _ in 0..4 * r + 10 {
        let (mut bi, mut bj, mut bv) = (0, 0, 0.0);
        for i in 0..m {
            for j in 0..r {
                let v = b[i * r + j].abs();
                if v > bv {
                    bv = v;
                    bi = i;
                    bj = j;
                }
            }
        }
        if bv <= 1.01 {
            break;
        }
        piv[bj] = bi;
        let col: Vec<f64> = (0..m).map(|i| b[i * r + bj]).collect();
        let mut row: Vec<f64> = b[bi * r..(bi + 1) * r].to_vec();
        row[bj] -= 1.0;
        let pivot = b[bi * r + bj];
        for i in 0..m {
            let w = col[i] / pivot;
            if w != 0.0 {
                for j in 0..r {
                    b[i * r + j] -= w * row[j];
                }
            }
        }
    }
    (piv, b)
}

/// `a * a[piv]^{-1}` by Gauss-Jordan on the r x r pivot block (a singular block gives zeros).
fn solve_right(a: &[f64], m: usize, r: usize, piv: &[usize]) -> Vec<f64> {
    // inv = a[piv]^{-1}
    let mut blk: Vec<f64> = piv
        .iter()
        .flat_map(|&p| a[p * r..(p + 1) * r].to_vec())
        .collect();
    let mut inv = vec![0.0; r * r];
    for i in 0..r {
        inv[i * r + i] = 1.0;
    }
    for c in 0..r {
        let mut best = c;
        for i in c + 1..r {
            if blk[i * r + c].abs() > blk[best * r + c].abs() {
                best = i;
            }
        }
        for j in 0..r {
            blk.swap(c * r + j, best * r + j);
            inv.swap(c * r + j, best * r + j);
        }
        let p = blk[c * r + c];
        if p == 0.0 {
            continue;
        }
        for j in 0..r {
            blk[c * r + j] /= p;
            inv[c * r + j] /= p;
        }
        for i in 0..r {
            if i != c {
                let fct = blk[i * r + c];
                if fct != 0.0 {
                    for j in 0..r {
                        blk[i * r + j] -= fct * blk[c * r + j];
                        inv[i * r + j] -= fct * inv[c * r + j];
                    }
                }
            }
        }
    }
    let mut out = vec![0.0; m * r];
    for i in 0..m {
        for k in 0..r {
            let v = a[i * r + k];
            if v != 0.0 {
                for j in 0..r {
                    out[i * r + j] += v * inv[k * r + j];
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tt::tests::random_tt;

    #[test]
    fn maxvol_gives_identity_at_pivots_and_bounded_coefficients() {
        let mut rng = Rng::new(2);
        let (m, r) = (40, 5);
        let a: Vec<f64> = (0..m * r).map(|_| rng.normal()).collect();
        let (piv, b) = maxvol(&a, m, r);
        for (j, &p) in piv.iter().enumerate() {
            for c in 0..r {
                let want = if c == j { 1.0 } else { 0.0 };
                assert!((b[p * r + c] - want).abs() < 1e-10);
            }
        }
        assert!(b.iter().all(|v| v.abs() <= 1.01 + 1e-9));
    }

    #[test]
    fn cross_recovers_known_ranks() {
        let mut rng = Rng::new(17);
        let shape = [6, 7, 5, 6, 7];
        let want = random_tt(&mut rng, &shape, &[2, 3, 3, 2]);
        let opts = CrossOptions {
            tolerance: 1e-8,
            ..Default::default()
        };
        let (tt, rep) = cross(
            &shape,
            |p, o| {
                for (v, idx) in o.iter_mut().zip(p.chunks_exact(5)) {
                    *v = want.eval(idx).unwrap();
                }
            },
            &opts,
        )
        .unwrap();
        assert!(rep.converged, "{rep:?}");
        assert_eq!(tt.ranks(), vec![2, 3, 3, 2]);
        let err = tt.sub(&want).unwrap().norm() / want.norm();
        assert!(err < 1e-8, "err {err}");
    }
}
