#![allow(clippy::unwrap_used)]

use super::*;
use crate::density::Gmm;
use crate::spectral::dense_closed_form;
use crate::tt::TensorTrain;

const LIMIT: u128 = 1 << 30;

/// The cosine transform of the footprint over the real line, F(m) = integral of
/// cos(m pi y) exp(-(y - c)^2 / (2 s^2)) dy = s sqrt(2 pi) cos(m pi c) exp(-(m pi s)^2 / 2):
/// the box integral when the footprint is well inside [0, 1].
fn transform(m: f64, c: f64, s: f64) -> f64 {
    let pi = std::f64::consts::PI;
    s * (2.0 * pi).sqrt() * (m * pi * c).cos() * (-(m * pi * s).powi(2) / 2.0).exp()
}

#[test]
fn the_footprint_matrix_is_the_closed_form_of_its_entries_inside_the_box() {
    // f_j f_k = h_j h_k (cos((j - k) pi y) + cos((j + k) pi y)) / 2. Each footprint is over 8
    // widths from both walls, so its mass outside [0, 1] is below exp(-32): the closed form is
    // exact to roundoff, and the quadrature must match it to 1e-13.
    for (k, c, s) in [(10, 0.43, 0.05), (24, 0.6, 0.02), (3, 0.5, 0.06)] {
        let m = footprint_matrix(k, c, s);
        for j in 0..k {
            for l in 0..k {
                let h = CosineBasis::h(j) * CosineBasis::h(l) / 2.0;
                let want =
                    h * (transform(j as f64 - l as f64, c, s) + transform((j + l) as f64, c, s));
                let got = m[j * k + l];
                assert!(
                    (got - want).abs() < 1e-13,
                    "K {k} ({j}, {l}): {got} vs {want}"
                );
            }
        }
    }
    // Far outside the box it vanishes; at the wall half of it is left.
    assert!(footprint_matrix(6, 3.0, 0.1).iter().all(|&v| v == 0.0));
    let wall = footprint_matrix(1, 0.0, 0.05)[0];
    let half = 0.05 * (2.0 * std::f64::consts::PI).sqrt() / 2.0;
    assert!((wall - half).abs() < 1e-14, "{wall} vs {half}");
}

/// A diagonal Gaussian times the footprint, per axis: the weight it keeps (kappa) and the
/// product's mean and variance.
fn times_footprint(mean: f64, var: f64, c: f64, s: f64) -> (f64, f64, f64) {
    let v = 1.0 / (1.0 / var + 1.0 / (s * s));
    let m = v * (mean / var + c / (s * s));
    let t = var + s * s;
    let kappa = s * (2.0 * std::f64::consts::PI).sqrt() * (-(c - mean).powi(2) / (2.0 * t)).exp()
        / (2.0 * std::f64::consts::PI * t).sqrt();
    (kappa, m, v)
}

/// The exact posterior of a diagonal mixture after the looks `absences` (all footprints of
/// width s on the unit box): p prod (1 - p_a g_a) expanded into its 2^m signed components,
/// each by the closed form, scaled to the prior's mass.
fn exact_posterior(
    weights: &[f64],
    means: &[Vec<f64>],
    var: f64,
    absences: &[(Vec<f64>, f64, f64)],
    basis: &CosineBasis,
) -> Vec<f64> {
    let d = means[0].len();
    let total: usize = basis.sizes().iter().product();
    let mut out = vec![0.0; total];
    for (w, mu) in weights.iter().zip(means) {
        for subset in 0..1u32 << absences.len() {
            let (mut coef, mut m, mut v) = (*w, mu.clone(), vec![var; d]);
            for (a, (c, s, p)) in absences.iter().enumerate() {
                if subset & (1 << a) != 0 {
                    coef *= -p;
                    for i in 0..d {
                        let (kappa, mi, vi) = times_footprint(m[i], v[i], c[i], *s);
                        coef *= kappa;
                        (m[i], v[i]) = (mi, vi);
                    }
                }
            }
            let cov = (0..d)
                .map(|i| (0..d).map(|j| if i == j { v[i] } else { 0.0 }).collect())
                .collect();
            let g = Gmm::new(vec![1.0], vec![m], vec![cov]).unwrap();
            let t = dense_closed_form(&g, basis, LIMIT).unwrap();
            out.iter_mut().zip(&t).for_each(|(o, x)| *o += coef * x);
        }
    }
    let prior: f64 = weights.iter().sum();
    let scale = prior / out[0];
    out.iter_mut().for_each(|v| *v *= scale);
    out
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    norm(&d) / norm(b)
}

#[test]
fn a_mixtures_posterior_matches_its_signed_mixture_up_to_the_truncated_series() {
    // Two components of sd 0.07 (the study's are 0.1), two looks of width 0.05 that overlap
    // the first component, at K = 10. The operator sees only the K kept frequencies of the
    // prior; the exact product also draws on the higher ones. That truncation is what the
    // difference measures, plainly and weighted by Lambda^(1/2) as the metric weighs it:
    // 1.4e-2 and 2.5e-3 of the norm here (printed), so 3e-2 and 5e-3 are the bounds. With the
    // frequency cut raised to K = 20 both must shrink at least tenfold, since the prior's
    // coefficients decay as exp(-(pi k sd)^2 / 2).
    let weights = [0.6, 0.4];
    let means = vec![vec![0.4, 0.45], vec![0.62, 0.6]];
    let var = 0.07f64.powi(2);
    let looks = vec![(vec![0.42, 0.47], 0.05, 0.5), (vec![0.36, 0.43], 0.05, 0.9)];
    let domain = Domain::new(vec![0.0; 2], vec![1.0; 2]).unwrap();
    let mut errs = Vec::new();
    for k in [10, 20] {
        let basis = CosineBasis::new(vec![k, k]).unwrap();
        let cov = vec![vec![var, 0.0], vec![0.0, var]];
        let gmm = Gmm::new(weights.to_vec(), means.clone(), vec![cov.clone(), cov]).unwrap();
        let mut post = dense_closed_form(&gmm, &basis, LIMIT).unwrap();
        for (c, s, p) in &looks {
            let a = Absence::new(c.clone(), vec![*s; 2], *p, &domain).unwrap();
            post = absence_dense(&post, &a, &domain, &basis).unwrap();
        }
        let exact = exact_posterior(&weights, &means, var, &looks, &basis);
        let half: Vec<f64> = crate::spectral::lambda_dense(basis.sizes())
            .iter()
            .map(|l| l.sqrt())
            .collect();
        let weigh = |v: &[f64]| v.iter().zip(&half).map(|(a, h)| a * h).collect::<Vec<_>>();
        errs.push(rel_diff(&post, &exact));
        errs.push(rel_diff(&weigh(&post), &weigh(&exact)));
        // The looks removed mass where they were: the prior's is 1, the posterior's too.
        assert!((post[0] - 1.0).abs() < 1e-12);
    }
    println!("relative difference to the exact posterior (plain, in the metric): {errs:?}");
    assert!(errs[0] < 3e-2 && errs[1] < 5e-3, "{errs:?}");
    assert!(
        errs[2] < errs[0] / 10.0 && errs[3] < errs[1] / 10.0,
        "{errs:?}"
    );
}

#[test]
fn a_uniform_reference_after_a_look_is_one_minus_the_footprint_exactly() {
    // A uniform W-hat is e_0: its series is exact, so the posterior's coefficients are those
    // of (1 - p g) / Z, which the footprint's closed form gives per axis (inside the box).
    let domain = Domain::new(vec![-1.0, 0.0], vec![1.0, 4.0]).unwrap();
    let basis = CosineBasis::new(vec![8, 6]).unwrap();
    let a = Absence::new(vec![0.1, 2.0], vec![0.1, 0.2], 0.8, &domain).unwrap();
    let mut what = vec![0.0; 48];
    what[0] = 1.0;
    let post = absence_dense(&what, &a, &domain, &basis).unwrap();
    let (c, s) = ([0.55, 0.5], [0.05, 0.05]);
    let g = |i: usize, j: usize| CosineBasis::h(j) * transform(j as f64, c[i], s[i]);
    let z = 1.0 - 0.8 * g(0, 0) * g(1, 0);
    for j0 in 0..8 {
        for j1 in 0..6 {
            let want = (f64::from(u8::from(j0 + j1 == 0)) - 0.8 * g(0, j0) * g(1, j1)) / z;
            let got = post[j0 * 6 + j1];
            assert!((got - want).abs() < 1e-13, "({j0}, {j1}): {got} vs {want}");
        }
    }
}

#[test]
fn the_train_update_is_the_dense_one() {
    // 3D, a rank-3 prior: the TT update rounded at 1e-12 against the full tensor's.
    let domain = Domain::new(vec![0.0; 3], vec![2.0, 1.0, 1.0]).unwrap();
    let basis = CosineBasis::new(vec![7, 6, 5]).unwrap();
    let gmm = Gmm::isotropic(
        vec![0.5, 0.3, 0.2],
        vec![
            vec![0.8, 0.4, 0.5],
            vec![1.2, 0.6, 0.4],
            vec![1.0, 0.5, 0.6],
        ],
        0.02,
    )
    .unwrap();
    let unit = gmm.affine(&[0.0; 3], &[0.5, 1.0, 1.0]).unwrap();
    let dense = dense_closed_form(&unit, &basis, LIMIT).unwrap();
    let what = TensorTrain::from_full(&dense, basis.sizes(), Truncation::tolerance(1e-14)).unwrap();
    let a = Absence::new(vec![0.9, 0.45, 0.5], vec![0.1, 0.05, 0.08], 0.7, &domain).unwrap();
    let b = Absence::new(vec![1.1, 0.6, 0.4], vec![0.2, 0.1, 0.1], 0.3, &domain).unwrap();
    let (mut t, mut f) = (what, dense);
    for look in [&a, &b] {
        t = absence_tt(&t, look, &domain, &basis, Truncation::tolerance(1e-12)).unwrap();
        f = absence_dense(&f, look, &domain, &basis).unwrap();
    }
    let full = t.to_full();
    assert!(rel_diff(&full, &f) < 1e-10, "{}", rel_diff(&full, &f));
    // Under a rank cap the update stays within it.
    let capped = absence_tt(&t, &a, &domain, &basis, Truncation::new(1e-12, 2)).unwrap();
    assert!(capped.max_rank() <= 2);
}

#[test]
fn bad_looks_are_refused_by_name() {
    let domain = Domain::new(vec![0.0; 2], vec![1.0, 10.0]).unwrap();
    let msg = |r: Result<Absence, SpectralError>| r.unwrap_err().to_string();
    assert!(msg(Absence::new(vec![0.5], vec![0.1; 2], 0.5, &domain)).contains("center"));
    assert!(msg(Absence::new(vec![0.5; 2], vec![0.1; 3], 0.5, &domain)).contains("sigma"));
    assert!(
        msg(Absence::new(
            vec![0.5, f64::NAN],
            vec![0.1; 2],
            0.5,
            &domain
        ))
        .contains("center[1]")
    );
    // sigma[1] = 5e-4 is under 1e-4 of an axis 10 long.
    assert!(msg(Absence::new(vec![0.5; 2], vec![0.1, 5e-4], 0.5, &domain)).contains("sigma[1]"));
    assert!(msg(Absence::new(vec![0.5; 2], vec![0.1; 2], 1.5, &domain)).contains("p_detect"));
    assert!(msg(Absence::new(vec![0.5; 2], vec![0.1; 2], f64::NAN, &domain)).contains("p_detect"));
    // A certain sensor whose footprint covers the whole box leaves nothing.
    let basis = CosineBasis::new(vec![4, 4]).unwrap();
    let all = Absence::new(vec![0.5, 5.0], vec![1e6; 2], 1.0, &domain).unwrap();
    let mut what = vec![0.0; 16];
    what[0] = 1.0;
    let e = absence_dense(&what, &all, &domain, &basis).unwrap_err();
    assert!(e.to_string().contains("no mass"), "{e}");
    // p = 0 changes nothing.
    let none = Absence::new(vec![0.5, 5.0], vec![0.1; 2], 0.0, &domain).unwrap();
    assert_eq!(absence_dense(&what, &none, &domain, &basis).unwrap(), what);
}
