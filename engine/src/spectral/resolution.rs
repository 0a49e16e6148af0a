//! Whether a Gauss-Legendre rule of N nodes per axis resolves a mixture: on each axis, the
//! mixture's marginal (one Gaussian per component) and its first K cosines, by the N-node
//! rule against a composite rule fine enough for the narrowest component. A component much
//! narrower than the nodes' spacing falls between them, and W-hat by quadrature is then
//! wrong although the cross converges (it approximates the sampled density faithfully).

use super::{Domain, gauss_legendre_unit};
use crate::density::Gmm;

/// The reference rule's panels per standard deviation (or more, so that a panel spans at
/// most one period of the highest cosine), and the nodes of each panel.
const PANELS_PER_SIGMA: f64 = 2.0;
const PANEL_NODES: usize = 16;
/// The reference rule integrates a component over its mean +- this many deviations (beyond
/// them its density is below 1e-31 of its peak).
const REACH: f64 = 12.0;

/// How well one rule resolves a mixture, on its worst axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resolution {
    /// The largest error of a cosine coefficient (k < K, unnormalised cosines), relative to
    /// the marginal's mass in the box, over the axes.
    pub coefficient: f64,
    /// The largest relative error of the marginal's mass in the box, over the axes.
    pub mass: f64,
    /// The axis of the largest mass error.
    pub axis: usize,
}

/// A mixture's marginals on each axis of a box, with their first K cosine coefficients by
/// the reference rule (computed once, so that rules of several sizes can be tried).
#[derive(Debug)]
pub struct Marginals<'g> {
    gmm: &'g Gmm,
    /// Per axis: lower bound, side, and the reference coefficients (entry 0 the mass).
    axes: Vec<(f64, f64, Vec<f64>)>,
}

impl<'g> Marginals<'g> {
    /// The marginals of `gmm` on `domain`, the first `k[j]` cosines on axis j.
    pub fn new(gmm: &'g Gmm, domain: &Domain, k: &[usize]) -> Self {
        let (px, pw) = gauss_legendre_unit(PANEL_NODES);
        let axes = k
            .iter()
            .enumerate()
            .take(domain.dim())
            .map(|(j, &kj)| {
                let (a, len) = (domain.lower()[j], domain.length(j));
                let mut exact = vec![0.0; kj];
                for c in 0..gmm.n_components() {
                    let (mu, sd) = (gmm.means()[c][j], gmm.covariance(c)[j][j].sqrt());
                    let (lo, hi) = ((mu - REACH * sd).max(a), (mu + REACH * sd).min(a + len));
                    if hi <= lo {
                        // Narrower than the floats around its mean can show: a point mass,
                        // if in the box.
                        if (a..=a + len).contains(&mu) {
                            add_cosines(&mut exact, (mu - a) / len, gmm.weights()[c]);
                        }
                        continue;
                    }
                    // Panels that follow the component and the highest cosine (at most
                    // one period a panel): at most 48 or K / 2 + 1.
                    let by_sd = (hi - lo) / sd * PANELS_PER_SIGMA;
                    let by_k = kj as f64 * (hi - lo) / (2.0 * len);
                    let panels = by_sd.max(by_k).ceil().max(1.0);
                    let h = (hi - lo) / panels;
                    for p in 0..panels as usize {
                        for (&xi, &wi) in px.iter().zip(&pw) {
                            let t = lo + h * (p as f64 + xi);
                            let weight = gmm.weights()[c] * h * wi * normal(t, mu, sd);
                            add_cosines(&mut exact, (t - a) / len, weight);
                        }
                    }
                }
                (a, len, exact)
            })
            .collect();
        Self { gmm, axes }
    }

    /// The smallest standard deviation on axis `j` of the components that reach into the
    /// box there (within [`REACH`] deviations of it); infinite if none does.
    pub fn narrowest(&self, j: usize) -> f64 {
        let (a, len, _) = &self.axes[j];
        let g = self.gmm;
        (0..g.n_components())
            .map(|c| (g.means()[c][j], g.covariance(c)[j][j].sqrt()))
            .filter(|&(mu, sd)| mu + REACH * sd > *a && mu - REACH * sd < a + len)
            .map(|(_, sd)| sd)
            .fold(f64::INFINITY, f64::min)
    }

    /// The `nodes`-node rule against the reference on each axis; axes on which the mixture
    /// has no mass are skipped.
    pub fn resolution(&self, nodes: usize) -> Resolution {
        let (x, w) = gauss_legendre_unit(nodes.max(1));
        let g = self.gmm;
        let mut out = Resolution {
            coefficient: 0.0,
            mass: 0.0,
            axis: 0,
        };
        for (j, (a, len, exact)) in self.axes.iter().enumerate() {
            let mass = exact.first().copied().unwrap_or(0.0);
            if mass.is_nan() || mass <= 0.0 {
                continue;
            }
            let mut rule = vec![0.0; exact.len()];
            for (&xi, &wi) in x.iter().zip(&w) {
                let t = a + len * xi;
                let density: f64 = (0..g.n_components())
                    .map(|c| {
                        let sd = g.covariance(c)[j][j].sqrt();
                        g.weights()[c] * normal(t, g.means()[c][j], sd)
                    })
                    .sum();
                add_cosines(&mut rule, xi, len * wi * density);
            }
            let worst = rule
                .iter()
                .zip(exact)
                .map(|(r, e)| (r - e).abs() / mass)
                .fold(0.0, f64::max);
            out.coefficient = out.coefficient.max(worst);
            let mass_error = (rule[0] - mass).abs() / mass;
            if mass_error > out.mass {
                (out.mass, out.axis) = (mass_error, j);
            }
        }
        out
    }
}

/// acc[k] += weight cos(k pi u) for u in [0, 1], by the three-term recurrence.
fn add_cosines(acc: &mut [f64], u: f64, weight: f64) {
    let c1 = (std::f64::consts::PI * u).cos();
    let (mut prev, mut cur) = (c1, 1.0);
    for v in acc.iter_mut() {
        *v += weight * cur;
        (prev, cur) = (cur, 2.0 * c1 * cur - prev);
    }
}

fn normal(t: f64, mu: f64, sd: f64) -> f64 {
    let z = (t - mu) / sd;
    (-0.5 * z * z).exp() / (sd * (2.0 * std::f64::consts::PI).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The `nodes`-node rule against the marginals (one [`Marginals::resolution`]).
    fn resolution(gmm: &Gmm, domain: &Domain, k: &[usize], nodes: usize) -> Resolution {
        Marginals::new(gmm, domain, k).resolution(nodes)
    }

    fn one(mean: f64, var: f64) -> Gmm {
        Gmm::new(vec![1.0], vec![vec![mean]], vec![vec![vec![var]]]).unwrap()
    }

    /// The mass by the reference rule is the closed form's: a centred N(0.5, 0.01) on [0, 1]
    /// holds erf(0.5 / (0.1 sqrt 2)) = erf(3.5355...) = 0.9999994266968563 of its mass (to
    /// 1e-13: sums of a few hundred terms). A wide component is resolved by the default rule
    /// to roundoff, so its errors are the reference's own.
    #[test]
    fn a_wide_component_is_resolved_and_the_reference_mass_is_the_closed_forms() {
        let g = one(0.5, 0.01);
        let r = resolution(&g, &Domain::unit(1), &[10], 40);
        assert!(r.coefficient < 1e-12 && r.mass < 1e-12, "{r:?}");
        // The 40-node rule's mass equals the reference's to 1e-12, so either is the erf.
        let (x, w) = gauss_legendre_unit(40);
        let m: f64 = x
            .iter()
            .zip(&w)
            .map(|(&t, &wi)| wi * normal(t, 0.5, 0.1))
            .sum();
        assert!((m - 0.999_999_426_696_856_3).abs() < 1e-13, "{m}");
    }

    /// A component of deviation 0.03 on a side of 8 falls between 16 nodes (spacing about
    /// 0.5): most of its mass is missed, while 400 nodes resolve it.
    #[test]
    fn a_narrow_component_between_the_nodes_is_seen_as_unresolved() {
        let g = one(0.3, 1e-3);
        let domain = Domain::new(vec![-3.0], vec![5.0]).unwrap();
        let coarse = resolution(&g, &domain, &[8], 16);
        assert!(coarse.mass > 0.5 && coarse.coefficient > 0.5, "{coarse:?}");
        let fine = resolution(&g, &domain, &[8], 400);
        assert!(fine.mass < 1e-6 && fine.coefficient < 1e-6, "{fine:?}");
    }

    /// The paper's Table II setting (deviation 0.0707, K = N = 10 on the unit side) keeps its
    /// mass to a few per cent but not its high cosines (about 30 % of the mass at k = 9);
    /// 20 nodes bring both under 1e-3 (the default tolerance), the default max(2K, 16).
    #[test]
    fn ten_nodes_keep_table_twos_mass_but_not_its_high_cosines() {
        let g = one(0.3, 0.005);
        let r10 = resolution(&g, &Domain::unit(1), &[10], 10);
        assert!(r10.mass < 0.05 && r10.coefficient > 0.1, "{r10:?}");
        let r20 = resolution(&g, &Domain::unit(1), &[10], 20);
        assert!(r20.coefficient < 1e-3, "{r20:?}");
    }

    /// A component wider than the box with K = 24: the reference rule resolves its high
    /// cosines too (one 16-node panel over the box would be off by half the mass), so the
    /// default 48 nodes are seen to resolve it to roundoff.
    #[test]
    fn a_wide_component_with_many_cosines_is_resolved() {
        let g = one(0.4, 4.0);
        let r = resolution(&g, &Domain::unit(1), &[24], 48);
        assert!(r.coefficient < 1e-12, "{r:?}");
    }

    /// A component narrower than the floats around its mean is a point mass: 16 nodes miss
    /// it (no node can sit on it).
    #[test]
    fn a_point_like_component_counts_as_a_point_mass() {
        let g = one(0.3, 1e-40);
        let r = resolution(&g, &Domain::unit(1), &[4], 16);
        assert!(r.mass > 0.99, "{r:?}");
    }

    /// The worst axis is the one reported, and an axis without mass is skipped.
    #[test]
    fn the_worst_axis_is_named() {
        let g = Gmm::new(
            vec![1.0],
            vec![vec![0.5, 0.3]],
            vec![vec![vec![0.04, 0.0], vec![0.0, 1e-3]]],
        )
        .unwrap();
        let domain = Domain::new(vec![0.0, -3.0], vec![1.0, 5.0]).unwrap();
        let r = resolution(&g, &domain, &[8, 8], 16);
        assert_eq!(r.axis, 1, "{r:?}");
        let away = one(50.0, 1e-4);
        let r = resolution(&away, &Domain::unit(1), &[4], 16);
        assert_eq!((r.mass, r.coefficient), (0.0, 0.0));
    }
}
