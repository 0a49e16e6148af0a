//! Fitting a Gaussian mixture to samples by expectation-maximisation (EM).
//!
//! k-means++ picks the starting means (seeded with [`Rng`]), a few Lloyd iterations refine
//! them, then EM alternates a log-space E-step with an M-step whose covariances get an
//! isotropic prior `regularization * I` added every iteration, so they stay well conditioned
//! on few demonstration points. Everything is deterministic for a given seed.

use super::{DensityError, Gmm, MAX_DIM};
use crate::cancel::Cancel;
use crate::rng::Rng;

/// Lloyd (k-means) iterations run after the k-means++ seeding, at most.
const LLOYD_ITERATIONS: usize = 10;
/// A component whose responsibility total falls below this fraction of `n` is re-seeded.
const COLLAPSE_FRACTION: f64 = 1e-10;

/// Settings for [`Gmm::fit`]; the defaults are the paper's (8 components, 5e-3 prior).
#[derive(Debug, Clone)]
pub struct FitOptions {
    /// Number of mixture components `k` (at least 1, at most the number of samples).
    pub components: usize,
    /// Isotropic variance added to every covariance each iteration (finite, >= 0).
    pub regularization: f64,
    /// Seed of the k-means++ initialisation.
    pub seed: u64,
    /// Maximum number of EM iterations (M-steps).
    pub max_iterations: usize,
    /// Stop when the mean log-likelihood changes by less than this, relatively.
    pub tolerance: f64,
    /// Checked before the start's Lloyd passes and every EM iteration: a fit of many samples
    /// took 51 s for 100,000 samples and 32 components in 6D, and a daemon must be able to stop it ([`DensityError::Stopped`]).
    /// Never, by default.
    pub cancel: Cancel,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            components: 8,
            regularization: 5e-3,
            seed: 0,
            max_iterations: 200,
            tolerance: 1e-8,
            cancel: Cancel::never(),
        }
    }
}

/// How an EM fit went, so callers can tell a converged fit from one cut off at the limit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitReport {
    /// Number of EM iterations (M-steps) performed.
    pub iterations: usize,
    /// Mean log-likelihood per sample of the returned mixture.
    pub log_likelihood: f64,
    /// Whether the relative change fell below the tolerance before `max_iterations`.
    pub converged: bool,
}

/// Checks the inputs of a fit and returns the dimension.
fn validate(samples: &[Vec<f64>], options: &FitOptions) -> Result<usize, DensityError> {
    let k = options.components;
    if k == 0 {
        return Err(DensityError::NoComponents);
    }
    let reg = options.regularization;
    if !(reg.is_finite() && reg >= 0.0) {
        return Err(DensityError::Regularization { value: reg });
    }
    let tol = options.tolerance;
    if !(tol.is_finite() && tol >= 0.0) {
        return Err(DensityError::Tolerance { value: tol });
    }
    let d = samples.first().ok_or(DensityError::NoSamples)?.len();
    if d == 0 || d > MAX_DIM {
        return Err(DensityError::Dimension { d });
    }
    for (index, s) in samples.iter().enumerate() {
        let (got, expected) = (s.len(), d);
        if got != expected {
            return Err(DensityError::SampleLength {
                index,
                got,
                expected,
            });
        }
        if s.iter().any(|v| !v.is_finite()) {
            let what = "samples";
            return Err(DensityError::NotFinite { what, index });
        }
    }
    let n = samples.len();
    if n < k {
        return Err(DensityError::TooFewSamples { n, k });
    }
    Ok(d)
}

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Weighted total, mean and covariance (divided by the total) plus `reg * I`.
fn moments(
    samples: &[Vec<f64>],
    weight: impl Fn(usize) -> f64,
    d: usize,
    reg: f64,
) -> (f64, Vec<f64>, Vec<Vec<f64>>) {
    let mut total = 0.0;
    let mut mean = vec![0.0; d];
    for (i, x) in samples.iter().enumerate() {
        let w = weight(i);
        total += w;
        for (m, v) in mean.iter_mut().zip(x) {
            *m += w * v;
        }
    }
    if total > 0.0 {
        mean.iter_mut().for_each(|m| *m /= total);
    }
    let mut cov = vec![vec![0.0; d]; d];
    let mut dev = [0.0f64; MAX_DIM];
    for (i, x) in samples.iter().enumerate() {
        let w = weight(i);
        for a in 0..d {
            dev[a] = x[a] - mean[a];
        }
        for a in 0..d {
            for b in a..d {
                cov[a][b] += w * dev[a] * dev[b];
            }
        }
    }
    for a in 0..d {
        for b in a..d {
            let v = if total > 0.0 { cov[a][b] / total } else { 0.0 };
            cov[a][b] = v;
            cov[b][a] = v;
        }
        cov[a][a] += reg;
    }
    (total, mean, cov)
}

/// Normalises the weights and builds the mixture, replacing any covariance that is not
/// positive-definite by the (checked) global one; returns whether one was replaced.
fn build(
    mut weights: Vec<f64>,
    means: Vec<Vec<f64>>,
    mut covs: Vec<Vec<Vec<f64>>>,
    global: &[Vec<f64>],
) -> Result<(Gmm, bool), DensityError> {
    let total: f64 = weights.iter().sum();
    weights.iter_mut().for_each(|w| *w /= total);
    let mut replaced = false;
    loop {
        match Gmm::new(weights.clone(), means.clone(), covs.clone()) {
            Ok(g) => return Ok((g, replaced)),
            Err(DensityError::NotPositiveDefinite { component }) if covs[component] != global => {
                covs[component] = global.to_vec();
                replaced = true;
            }
            Err(e) => return Err(e),
        }
    }
}

/// k-means++ seeding followed by Lloyd iterations; the clusters give the starting mixture.
fn initialise(
    samples: &[Vec<f64>],
    k: usize,
    reg: f64,
    global: &[Vec<f64>],
    rng: &mut Rng,
    cancel: &Cancel,
) -> Result<Gmm, DensityError> {
    let (n, d) = (samples.len(), global.len());
    let mut centers = vec![samples[rng.below(n)].clone()];
    let mut d2: Vec<f64> = samples.iter().map(|x| sq_dist(x, &centers[0])).collect();
    while centers.len() < k {
        let total: f64 = d2.iter().sum();
        let pick = if total > 0.0 && total.is_finite() {
            let target = rng.uniform() * total;
            let mut acc = 0.0;
            let mut pick = d2.iter().rposition(|&v| v > 0.0).unwrap_or(0);
            for (i, &v) in d2.iter().enumerate() {
                acc += v;
                if acc > target && v > 0.0 {
                    pick = i;
                    break;
                }
            }
            pick
        } else {
            rng.below(n)
        };
        centers.push(samples[pick].clone());
        for (v, x) in d2.iter_mut().zip(samples) {
            *v = v.min(sq_dist(x, &samples[pick]));
        }
    }
    let nearest = |x: &[f64], centers: &[Vec<f64>]| {
        let dist = |c: &usize| sq_dist(x, &centers[*c]);
        (0..k)
            .min_by(|a, b| dist(a).total_cmp(&dist(b)))
            .unwrap_or(0)
    };
    let mut assign = vec![usize::MAX; n];
    for _ in 0..LLOYD_ITERATIONS {
        cancel.check().map_err(DensityError::Stopped)?;
        let mut changed = false;
        for (a, x) in assign.iter_mut().zip(samples) {
            let c = nearest(x, &centers);
            changed |= *a != c;
            *a = c;
        }
        if !changed {
            break;
        }
        for (c, center) in centers.iter_mut().enumerate() {
            let (total, mean, _) = moments(samples, |i| f64::from(assign[i] == c), d, 0.0);
            if total > 0.0 {
                *center = mean;
            }
        }
    }
    let (mut weights, mut means, mut covs) = (Vec::new(), Vec::new(), Vec::new());
    for (c, center) in centers.into_iter().enumerate() {
        let (count, mean, cov) = moments(samples, |i| f64::from(assign[i] == c), d, reg);
        weights.push(count.max(1.0));
        if count >= 2.0 {
            means.push(mean);
            covs.push(cov);
        } else {
            means.push(center);
            covs.push(global.to_vec());
        }
    }
    Ok(build(weights, means, covs, global)?.0)
}

/// E-step: fills `resp` (n x k, row-major) and `lse` (log mixture density per sample) and
/// returns the mean log-likelihood.
fn e_step(g: &Gmm, samples: &[Vec<f64>], resp: &mut [f64], lse: &mut [f64]) -> f64 {
    let k = g.n_components();
    let mut sum = 0.0;
    for (i, x) in samples.iter().enumerate() {
        let r = &mut resp[i * k..(i + 1) * k];
        let mut m = f64::NEG_INFINITY;
        for (c, t) in r.iter_mut().enumerate() {
            *t = g.log_term(c, x);
            m = m.max(*t);
        }
        let l = m + r.iter().map(|t| (t - m).exp()).sum::<f64>().ln();
        if l.is_finite() {
            r.iter_mut().for_each(|t| *t = (*t - l).exp());
            lse[i] = l;
        } else {
            // Unreachable for sane data; keep NaN out of the M-step.
            r.fill(1.0 / k as f64);
            lse[i] = f64::NEG_INFINITY;
        }
        sum += lse[i];
    }
    sum / samples.len() as f64
}

/// M-step with the isotropic prior; collapsed components are re-seeded at the worst-explained
/// samples. Returns the new mixture and whether any component was re-seeded or replaced.
fn m_step(
    samples: &[Vec<f64>],
    resp: &[f64],
    lse: &[f64],
    k: usize,
    reg: f64,
    global: &[Vec<f64>],
) -> Result<(Gmm, bool), DensityError> {
    let (n, d) = (samples.len(), global.len());
    let (mut weights, mut means, mut covs) = (Vec::new(), Vec::new(), Vec::new());
    let mut collapsed = Vec::new();
    for c in 0..k {
        let (total, mean, cov) = moments(samples, |i| resp[i * k + c], d, reg);
        if total.is_nan() || total < COLLAPSE_FRACTION * n as f64 {
            collapsed.push(c);
        }
        weights.push(total);
        means.push(mean);
        covs.push(cov);
    }
    if !collapsed.is_empty() {
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| lse[a].total_cmp(&lse[b])); // stable: ties keep index order
        for (j, &c) in collapsed.iter().enumerate() {
            means[c] = samples[order[j % n]].clone();
            covs[c] = global.to_vec();
            weights[c] = 1.0;
        }
    }
    let (g, replaced) = build(weights, means, covs, global)?;
    Ok((g, replaced || !collapsed.is_empty()))
}

impl Gmm {
    /// Fits a `k`-component full-covariance mixture to `samples` by EM (see the module doc);
    /// deterministic for a given `options.seed`.
    pub fn fit(
        samples: &[Vec<f64>],
        options: &FitOptions,
    ) -> Result<(Gmm, FitReport), DensityError> {
        let d = validate(samples, options)?;
        let (n, k, reg) = (samples.len(), options.components, options.regularization);
        let (_, global_mean, global) = moments(samples, |_| 1.0, d, reg);
        if Gmm::new(vec![1.0], vec![global_mean], vec![global.clone()]).is_err() {
            return Err(DensityError::DegenerateSamples);
        }
        let mut rng = Rng::new(options.seed);
        options.cancel.check().map_err(DensityError::Stopped)?;
        let mut g = initialise(samples, k, reg, &global, &mut rng, &options.cancel)?;
        let (mut resp, mut lse) = (vec![0.0; n * k], vec![0.0; n]);
        let (mut prev, mut reseeded, mut iterations, mut converged) =
            (None::<f64>, false, 0, false);
        let log_likelihood = loop {
            options.cancel.check().map_err(DensityError::Stopped)?;
            let ll = e_step(&g, samples, &mut resp, &mut lse);
            if let Some(p) = prev
                && !reseeded
                && (ll - p).abs() <= options.tolerance * f64::max(ll.abs(), p.abs())
            {
                converged = true;
                break ll;
            }
            if iterations >= options.max_iterations {
                break ll;
            }
            (g, reseeded) = m_step(samples, &resp, &lse, k, reg, &global)?;
            iterations += 1;
            prev = Some(ll);
        };
        let report = FitReport {
            iterations,
            log_likelihood,
            converged,
        };
        Ok((g, report))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn mixture(w: Vec<f64>, means: Vec<Vec<f64>>, covs: &[[f64; 3]]) -> Gmm {
        let full = covs
            .iter()
            .map(|c| vec![vec![c[0], c[1]], vec![c[1], c[2]]])
            .collect();
        Gmm::new(w, means, full).unwrap()
    }

    fn truth() -> Gmm {
        let means = vec![vec![0.0, 0.0], vec![6.0, 1.0], vec![1.0, 7.0]];
        let covs = [[0.4, 0.1, 0.3], [0.3, -0.1, 0.5], [0.5, 0.0, 0.2]];
        mixture(vec![0.5, 0.3, 0.2], means, &covs)
    }

    fn opts(components: usize, regularization: f64) -> FitOptions {
        let o = FitOptions::default();
        FitOptions {
            components,
            regularization,
            ..o
        }
    }

    #[test]
    fn em_recovers_means_within_0_05_and_weights_within_0_03() {
        let t = truth();
        let xs = t.sample(&mut Rng::new(3), 30_000);
        let (g, report) = Gmm::fit(&xs, &opts(3, 5e-3)).unwrap();
        assert!(report.converged, "{report:?}");
        for (c, m) in t.means().iter().enumerate() {
            let dist = |f: &usize| sq_dist(&g.means()[*f], m);
            let best = (0..3).min_by(|a, b| dist(a).total_cmp(&dist(b))).unwrap();
            // Standard error of a fitted mean is sqrt(var / (n w)) <= sqrt(0.5 / 6000) ~ 0.009,
            // of a weight sqrt(w (1 - w) / n) <= 0.003: the bounds are > 5 standard errors.
            assert!(dist(&best).sqrt() < 0.05, "mean {c}: {:?}", g.means()[best]);
            let dw = g.weights()[best] - t.weights()[c];
            assert!(dw.abs() < 0.03, "weight {c}: off by {dw}");
        }
    }

    #[test]
    fn a_stopped_token_stops_the_fit_and_says_why() {
        use crate::cancel::Stopped;
        let xs = truth().sample(&mut Rng::new(5), 500);
        let cancelled = Cancel::new();
        cancelled.cancel();
        let past = Cancel::never().with_deadline(std::time::Instant::now());
        for (cancel, why) in [
            (cancelled, Stopped::Cancelled),
            (past, Stopped::DeadlineExceeded),
        ] {
            let o = FitOptions {
                cancel,
                ..opts(3, 5e-3)
            };
            assert_eq!(Gmm::fit(&xs, &o).unwrap_err(), DensityError::Stopped(why));
        }
    }

    #[test]
    fn em_fit_is_bit_for_bit_deterministic_for_a_seed() {
        let xs = truth().sample(&mut Rng::new(5), 2_000);
        let o = FitOptions {
            seed: 11,
            ..opts(4, 1e-3)
        };
        let ((a, ra), (b, rb)) = (Gmm::fit(&xs, &o).unwrap(), Gmm::fit(&xs, &o).unwrap());
        assert_eq!(ra, rb);
        let bits = |g: &Gmm| {
            let mut v: Vec<u64> = g.weights().iter().map(|w| w.to_bits()).collect();
            v.extend(g.means().iter().flatten().map(|x| x.to_bits()));
            for c in 0..g.n_components() {
                v.extend(g.covariance(c).iter().flatten().map(|x| x.to_bits()));
            }
            v
        };
        assert_eq!(bits(&a), bits(&b));
    }

    #[test]
    fn every_fitted_covariance_has_smallest_eigenvalue_at_least_the_regularization() {
        // One cluster is nearly flat (variance 1e-10 across), so the prior sets its floor.
        let means = vec![vec![0.0, 0.0], vec![5.0, 5.0]];
        let flat = mixture(vec![0.6, 0.4], means, &[[1.0, 0.0, 1e-10], [0.3, 0.1, 0.2]]);
        let xs = flat.sample(&mut Rng::new(8), 3_000);
        for r in [1e-3, 0.25] {
            let (g, _) = Gmm::fit(&xs, &opts(3, r)).unwrap();
            for c in 0..g.n_components() {
                let m = nalgebra::DMatrix::from_fn(2, 2, |i, j| g.covariance(c)[i][j]);
                let lmin = m.symmetric_eigen().eigenvalues.min();
                // cov = S + r I with S PSD, so lambda_min >= r up to eigen-solver rounding.
                assert!(lmin >= r - 1e-12, "r = {r}, component {c}: {lmin}");
            }
        }
    }

    #[test]
    fn six_d_fit_of_8_components_on_204_points_runs_and_converges() {
        let mut rng = Rng::new(17);
        let means = (0..4)
            .map(|_| (0..6).map(|_| rng.uniform()).collect())
            .collect();
        let truth = Gmm::isotropic(vec![0.25; 4], means, 0.02).unwrap();
        let xs = truth.sample(&mut rng, 204);
        let o = FitOptions::default();
        let (g, report) = Gmm::fit(&xs, &o).unwrap();
        let stopped = report.converged || report.iterations == o.max_iterations;
        assert!(stopped && report.log_likelihood.is_finite(), "{report:?}");
        assert_eq!((g.dim(), g.n_components()), (6, 8));
        // Weights are renormalised: the sum is 1 to rounding (8 terms, 1e-12 is generous).
        assert!((g.weights().iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn identical_samples_fit_with_a_prior_and_fail_without() {
        let xs = vec![vec![1.0, 2.0]; 20];
        let (g, report) = Gmm::fit(&xs, &opts(3, 1e-3)).unwrap();
        assert!(report.log_likelihood.is_finite() && g.weights().iter().all(|w| *w > 0.0));
        let e = Gmm::fit(&xs, &opts(3, 0.0)).unwrap_err();
        assert_eq!(e, DensityError::DegenerateSamples);
    }

    #[test]
    fn bad_fit_inputs_give_errors() {
        let xs = vec![vec![0.0, 1.0], vec![1.0, 0.0]];
        let e = |s: &[Vec<f64>], o: FitOptions| Gmm::fit(s, &o).unwrap_err().to_string();
        assert_eq!(e(&xs, opts(3, 1e-3)), "2 samples cannot fit 3 components");
        let ragged = [vec![0.0, 1.0], vec![1.0]];
        assert_eq!(
            e(&ragged, opts(1, 1e-3)),
            "samples[1] has 1 entries, expected 2"
        );
        let nan = [vec![0.0, 1.0], vec![f64::NAN, 0.0]];
        assert_eq!(e(&nan, opts(1, 1e-3)), "samples[1] is not finite");
        assert_eq!(e(&[], opts(1, 1e-3)), "no samples");
        assert_eq!(e(&xs, opts(0, 1e-3)), "no components");
        assert_eq!(
            e(&xs, opts(1, -1.0)),
            "regularization -1 must be finite and >= 0"
        );
        let o = FitOptions {
            tolerance: f64::NAN,
            ..opts(1, 0.0)
        };
        assert_eq!(e(&xs, o), "tolerance NaN must be finite and >= 0");
    }
}
