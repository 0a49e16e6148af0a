//! Grasp errors, synthetic kinesthetic demonstrations and the reference distribution.
//!
//! A grasp error is a rigid transform of the peg in the nominal peg-tip frame. A
//! demonstration is an end-effector pose (the nominal tip frame the controller sees) that puts
//! the *actual* peg somewhere near or inside the hole for some grasp: about half of them with
//! the peg inside the bore. The poses map to R^6 (position + `Log` of the orientation at the
//! demonstrations' Riemannian mean, paper eqs. 9-13), are scaled to the unit box and fitted
//! with a GMM of 8 full-covariance components and a 5e-3 isotropic prior (the paper's). The
//! reference is fitted to the recorded poses alone ([`Demo`]); the grasps the demonstrations
//! were made with are kept apart ([`Demonstrations::grasps`]).

use ergodic_engine::control::{DynamicsKind, SpeedUnits, WUpdate};
use ergodic_engine::density::{FitOptions, Gmm};
use ergodic_engine::manifold::{self, Pose};
use ergodic_engine::rng::Rng;
use ergodic_engine::spec::{
    BasisSpec, ControllerSpec, DomainSpec, Method, PerAxis, ReferenceSpec, Spec,
};
use ergodic_protocol::{CreateSession, Orientation};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::geometry::Geometry;

/// What went wrong building the reference.
#[derive(Debug, thiserror::Error)]
pub enum GraspError {
    /// The demonstrations' orientations could not be averaged.
    #[error(transparent)]
    Mean(#[from] manifold::ManifoldError),
    /// EM failed on the demonstrations.
    #[error(transparent)]
    Fit(#[from] ergodic_engine::density::DensityError),
}

/// How large the grasp errors are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspLimits {
    /// Per-axis position error bound, m.
    pub position: f64,
    /// Bound of the rotation angle, rad.
    pub rotation: f64,
}

impl Default for GraspLimits {
    /// About 15 mm per axis and 10 degrees, as the issue states for the paper's setting.
    fn default() -> Self {
        Self {
            position: 0.015,
            rotation: 10f64.to_radians(),
        }
    }
}

/// A grasp error: position uniform in the cube, rotation vector uniform in the ball.
pub fn sample_grasp(rng: &mut Rng, limits: &GraspLimits) -> Isometry3<f64> {
    let p = Vector3::from_fn(|_, _| rng.uniform_in(-limits.position, limits.position));
    let r = loop {
        let v = Vector3::from_fn(|_, _| rng.uniform_in(-1.0, 1.0));
        if v.norm() <= 1.0 {
            break v * limits.rotation;
        }
    };
    Isometry3::from_parts(Translation3::from(p), UnitQuaternion::from_scaled_axis(r))
}

/// The grasp error as `[dx, dy, dz, rx, ry, rz]` (m, rotation vector in rad).
pub fn grasp_row(e: &Isometry3<f64>) -> [f64; 6] {
    let (p, r) = (e.translation.vector, e.rotation.scaled_axis());
    [p.x, p.y, p.z, r.x, r.y, r.z]
}

/// A demonstration as the robot recorded it: the end-effector pose and whether the peg was
/// inside the bore. The grasp it was made with is not in it (the robot cannot measure
/// that): it is kept apart, in [`Demonstrations::grasps`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Demo {
    /// The nominal tip frame (what the robot's kinematics report).
    pub pose: Isometry3<f64>,
    /// The actual peg was inside the bore.
    pub inside: bool,
}

/// The demonstrations and the grasps they were made with, kept apart: the reference is
/// fitted to [`Demonstrations::demos`] alone, and the grasps serve only trials on the
/// demonstrated grasps (`--demonstrated-grasps`, the paper's protocol).
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstrations {
    /// What the robot recorded.
    pub demos: Vec<Demo>,
    /// The grasp error each demonstration was made with, one per demonstration.
    pub grasps: Vec<Isometry3<f64>>,
}

/// Where the approach half of the demonstrations puts the actual tip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Approach {
    /// Largest distance of the tip from the bore's axis, m.
    pub radius: f64,
    /// Largest height of the tip above the plate's surface, m.
    pub lift: f64,
}

impl Default for Approach {
    /// Up to 10 mm from the axis (over the mouth: the bore's radius is 13 mm) and 20 mm
    /// above the surface. With 25 mm the reference spread half its mass over the plate
    /// around the hole: the paper's protocol inserted 5/10 instead of 9/10 (seeds 0-4,
    /// docs/PEG_IN_HOLE.md).
    fn default() -> Self {
        Self {
            radius: 0.010,
            lift: 0.02,
        }
    }
}

/// `n` demonstration poses from `grasps` different grasps used in turn, each grasp
/// alternating from one round over the grasps to the next between inside the bore (tip
/// 5-40 mm deep, on the axis, up to 5 degrees about it) and on the approach (tip within
/// `approach`'s radius of the axis, 10 mm by default, up to 20 mm above the surface, tilted
/// up to 3 degrees).
pub fn demonstrations(
    g: &Geometry,
    rng: &mut Rng,
    n: usize,
    grasps: usize,
    limits: &GraspLimits,
) -> Demonstrations {
    demonstrations_with(g, rng, n, grasps, limits, &Approach::default())
}

/// [`demonstrations`] with the approach poses drawn within `approach` instead.
pub fn demonstrations_with(
    g: &Geometry,
    rng: &mut Rng,
    n: usize,
    grasps: usize,
    limits: &GraspLimits,
    approach: &Approach,
) -> Demonstrations {
    let errors: Vec<Isometry3<f64>> = (0..grasps.max(1))
        .map(|_| sample_grasp(rng, limits))
        .collect();
    let (demos, grasps) = (0..n)
        .map(|i| {
            let e = errors[i % errors.len()];
            // Alternate per round over the grasps, not per demonstration: with `i % 2` an
            // even number of grasps gave the even grasps only inside demonstrations and the
            // odd ones only approaches.
            let inside = (i / errors.len()).is_multiple_of(2);
            let tip = if inside {
                let yaw = rng.uniform_in(-5.0, 5.0).to_radians();
                g.tip_in_hole(rng.uniform_in(0.005, 0.040))
                    * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
            } else {
                let (r, a) = (
                    approach.radius * rng.uniform().sqrt(),
                    rng.uniform_in(0.0, std::f64::consts::TAU),
                );
                let lift =
                    Vector3::new(r * a.cos(), r * a.sin(), rng.uniform_in(0.0, approach.lift));
                let tilt = Vector3::from_fn(|_, _| rng.uniform_in(-3.0, 3.0).to_radians());
                Translation3::from(lift)
                    * g.tip_in_hole(0.0)
                    * UnitQuaternion::from_scaled_axis(tilt)
            };
            let demo = Demo {
                pose: tip * e.inverse(),
                inside,
            };
            (demo, e)
        })
        .unzip();
    Demonstrations { demos, grasps }
}

/// The reference distribution of a session, in the domain's units.
#[derive(Debug, Clone)]
pub struct Reference {
    /// The orientation base: the demonstrations' Riemannian mean.
    pub base: UnitQuaternion<f64>,
    /// The box, `[x, y, z, log_x, log_y, log_z]`.
    pub lower: [f64; 6],
    /// Its upper corner.
    pub upper: [f64; 6],
    /// The fitted mixture, domain units.
    pub gmm: Gmm,
    /// The demonstrations in R^6.
    pub points: Vec<[f64; 6]>,
}

impl Reference {
    /// Fits the reference to `demos`: the box is their bounding box widened by a quarter of
    /// its extent on each side (at least 1 cm / 0.02 in the tangent space).
    pub fn fit(demos: &[Demo], seed: u64) -> Result<Self, GraspError> {
        Self::fit_with_prior(demos, seed, FitOptions::default().regularization)
    }

    /// [`Reference::fit`] with isotropic prior `regularization` (unit-box units) instead of
    /// the paper's 5e-3.
    pub fn fit_with_prior(
        demos: &[Demo],
        seed: u64,
        regularization: f64,
    ) -> Result<Self, GraspError> {
        Self::fit_with(demos, seed, regularization, 0.25)
    }

    /// [`Reference::fit_with_prior`] with the box's padding `pad` times the extent on each
    /// side instead of a quarter (its minimum, 1 cm / 0.02 at a quarter, scales with it).
    pub fn fit_with(
        demos: &[Demo],
        seed: u64,
        regularization: f64,
        pad: f64,
    ) -> Result<Self, GraspError> {
        let qs: Vec<Quaternion<f64>> = demos.iter().map(|d| d.pose.rotation.into_inner()).collect();
        let base = manifold::riemannian_mean(&qs, 1e-12, 100)?;
        let points: Vec<[f64; 6]> = demos
            .iter()
            .map(|d| manifold::pose_to_r6(&to_pose(&d.pose), &base))
            .collect();
        let (mut lower, mut upper) = ([f64::INFINITY; 6], [f64::NEG_INFINITY; 6]);
        for p in &points {
            for i in 0..6 {
                lower[i] = lower[i].min(p[i]);
                upper[i] = upper[i].max(p[i]);
            }
        }
        for i in 0..6 {
            let min_extent = if i < 3 { 0.01 } else { 0.02 } * pad / 0.25;
            let pad = ((upper[i] - lower[i]) * pad).max(min_extent);
            lower[i] -= pad;
            upper[i] += pad;
        }
        let unit: Vec<Vec<f64>> = points
            .iter()
            .map(|p| {
                (0..6)
                    .map(|i| (p[i] - lower[i]) / (upper[i] - lower[i]))
                    .collect()
            })
            .collect();
        let options = FitOptions {
            seed,
            regularization,
            ..FitOptions::default()
        };
        let (fit, _) = Gmm::fit(&unit, &options)?;
        let offset: Vec<f64> = (0..6).map(|i| -lower[i] / (upper[i] - lower[i])).collect();
        let scale: Vec<f64> = (0..6).map(|i| 1.0 / (upper[i] - lower[i])).collect();
        let gmm = fit.affine(&offset, &scale)?;
        Ok(Self {
            base,
            lower,
            upper,
            gmm,
            points,
        })
    }

    /// `pose` in R^6 at this reference's base.
    pub fn to_r6(&self, pose: &Isometry3<f64>) -> [f64; 6] {
        manifold::pose_to_r6(&to_pose(pose), &self.base)
    }

    /// The pose of a point of R^6 (paper eq. 14).
    pub fn to_pose(&self, x: &[f64; 6]) -> Isometry3<f64> {
        let p = manifold::r6_to_pose(x, &self.base);
        Isometry3::from_parts(Translation3::from(p.position), p.orientation)
    }

    /// The share of `n` samples of the mixture whose pose satisfies `pred`.
    pub fn mass_where(
        &self,
        rng: &mut Rng,
        n: usize,
        pred: impl Fn(&Isometry3<f64>) -> bool,
    ) -> f64 {
        let s = self.gmm.sample(rng, n);
        let hits = s
            .iter()
            .filter(|v| pred(&self.to_pose(&std::array::from_fn(|i| v[i]))))
            .count();
        hits as f64 / n.max(1) as f64
    }

    /// The orientation (tangent space, dimensions 3..6) the demonstrations held at
    /// `position`: Gaussian mixture regression, the mixture conditioned on the position
    /// (each component's conditional mean, weighted by its responsibility for the position).
    /// `None` where no component's responsibility is finite (a position far from all).
    pub fn orientation_at(&self, position: &[f64; 3]) -> Option<[f64; 3]> {
        let g = &self.gmm;
        let p = Vector3::from_column_slice(position);
        // A streaming log-sum-exp: the weights are kept relative to the largest so far.
        let (mut top, mut sum, mut o) = (f64::NEG_INFINITY, 0.0, Vector3::zeros());
        for c in 0..g.n_components() {
            let (mu, cov) = (&g.means()[c], g.covariance(c));
            let block = |r: usize, k: usize| nalgebra::Matrix3::from_fn(|i, j| cov[r + i][k + j]);
            let chol = block(0, 0).cholesky()?;
            let d = p - Vector3::new(mu[0], mu[1], mu[2]);
            let solved = chol.solve(&d);
            let log_det = 2.0 * (0..3).map(|i| chol.l()[(i, i)].ln()).sum::<f64>();
            let log_w = g.weights()[c].ln() - 0.5 * d.dot(&solved) - 0.5 * log_det;
            if !log_w.is_finite() {
                continue;
            }
            if log_w > top {
                let shrink = (top - log_w).exp();
                (sum, o, top) = (sum * shrink, o * shrink, log_w);
            }
            let w = (log_w - top).exp();
            sum += w;
            o += (Vector3::new(mu[3], mu[4], mu[5]) + block(3, 0) * solved) * w;
        }
        if sum <= 0.0 {
            return None;
        }
        o /= sum;
        Some([o.x, o.y, o.z])
    }

    /// `x` clamped into the box.
    pub fn clamp(&self, x: &[f64; 6]) -> [f64; 6] {
        std::array::from_fn(|i| x[i].clamp(self.lower[i], self.upper[i]))
    }

    /// The session: the paper's basis (K = 10, N = 10, 1e-2), 100 Hz, speed `u_max` (`units`
    /// per second), W(t) rounded by `update`, starting at `x0`, the orientation in
    /// dimensions 3..6; second order when `a_max` (`units` per second squared) is given.
    pub fn session(
        &self,
        id: &str,
        (u_max, a_max): (f64, Option<f64>),
        (units, update): (SpeedUnits, WUpdate),
        x0: &[f64; 6],
    ) -> CreateSession {
        let g = &self.gmm;
        let spec = Spec {
            domain: DomainSpec {
                lower: self.lower.to_vec(),
                upper: self.upper.to_vec(),
            },
            basis: BasisSpec {
                k: PerAxis::One(10),
                quadrature: Some(10),
                tolerance: Some(1e-2),
                max_rank: None,
                method: Method::Quadrature,
            },
            reference: ReferenceSpec::Gmm {
                weights: g.weights().to_vec(),
                means: g.means().to_vec(),
                covariances: (0..g.n_components())
                    .map(|c| g.covariance(c).to_vec())
                    .collect(),
            },
            controller: ControllerSpec {
                u_max,
                dt: 0.01,
                x0: self.clamp(x0).to_vec(),
                max_rank: None,
                speed_units: Some(units),
                metric_every: None,
                update: Some(update),
                dynamics: a_max.map(|_| DynamicsKind::SecondOrder),
                a_max,
                damping: None,
                product_tolerance: None,
            },
        };
        let q = self.base;
        CreateSession {
            session: id.to_string(),
            spec,
            orientation: Some(Orientation {
                first_dim: 3,
                base: [q.w, q.i, q.j, q.k],
            }),
        }
    }
}

fn to_pose(iso: &Isometry3<f64>) -> Pose {
    Pose {
        position: iso.translation.vector,
        orientation: iso.rotation,
    }
}

/// The reference the unit tests of the trial, its policies and the closed loop fit: 204
/// demonstrations of the default geometry, seed 1.
#[cfg(test)]
#[allow(clippy::unwrap_used)]
pub(crate) fn test_reference() -> Reference {
    let limits = GraspLimits::default();
    let d = demonstrations(&Geometry::default(), &mut Rng::new(1), 204, 12, &limits);
    Reference::fit(&d.demos, 0).unwrap()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn grasp_errors_stay_within_their_bounds_and_fill_them() {
        let lim = GraspLimits::default();
        let mut rng = Rng::new(3);
        let rows: Vec<[f64; 6]> = (0..500)
            .map(|_| grasp_row(&sample_grasp(&mut rng, &lim)))
            .collect();
        for r in &rows {
            assert!(r[..3].iter().all(|p| p.abs() <= lim.position));
            assert!(Vector3::new(r[3], r[4], r[5]).norm() <= lim.rotation + 1e-12);
        }
        // Uniform in the cube: the largest of 500 draws is within 1 % of the bound.
        let max = rows.iter().map(|r| r[0].abs()).fold(0.0, f64::max);
        assert!(max > 0.99 * lim.position);
    }

    #[test]
    fn every_grasp_is_demonstrated_both_inside_and_on_the_approach() {
        let g = Geometry::default();
        for grasps in [1, 2, 3, 12] {
            let d = demonstrations(&g, &mut Rng::new(6), 204, grasps, &GraspLimits::default());
            for k in 0..grasps {
                let mine: Vec<&Demo> = d.demos.iter().skip(k).step_by(grasps).collect();
                let theirs: Vec<_> = d.grasps.iter().skip(k).step_by(grasps).collect();
                assert!(theirs.iter().all(|e| *e == theirs[0]));
                let inside = mine.iter().filter(|d| d.inside).count();
                // Half of each grasp's demonstrations inside, within one.
                assert!(
                    inside.abs_diff(mine.len() - inside) <= 1,
                    "{grasps} grasps, grasp {k}: {inside} of {} inside",
                    mine.len()
                );
            }
        }
    }

    #[test]
    fn inside_demonstrations_put_the_actual_peg_in_the_bore() {
        let g = Geometry::default();
        let mut rng = Rng::new(4);
        let lim = GraspLimits::default();
        let e = sample_grasp(&mut rng, &lim);
        let demos = demonstrations(&g, &mut Rng::new(4), 204, 12, &lim);
        // Rounds over the 12 grasps alternate inside / approach: 17 rounds, 9 of them inside.
        assert_eq!(demos.demos.iter().filter(|d| d.inside).count(), 9 * 12);
        // Replaying the generator's first grasp: the actual tip = pose * error is in the bore.
        assert_eq!(demos.grasps[0], e);
        let tip = demos.demos[0].pose * e;
        let depth = g.insertion_depth(&tip.translation.vector).unwrap();
        assert!((0.005..=0.040).contains(&depth), "{depth}");
    }

    #[test]
    fn the_reference_covers_the_demonstrations_and_maps_back() {
        let g = Geometry::default();
        let demos = demonstrations(&g, &mut Rng::new(5), 204, 12, &GraspLimits::default()).demos;
        let r = Reference::fit(&demos, 0).unwrap();
        assert_eq!(r.gmm.n_components(), 8);
        for (d, x) in demos.iter().zip(&r.points) {
            assert!((0..6).all(|i| x[i] > r.lower[i] && x[i] < r.upper[i]));
            let back = r.to_pose(x);
            assert!((back.translation.vector - d.pose.translation.vector).norm() < 1e-12);
            assert!((back.rotation * d.pose.rotation.conjugate()).angle() < 1e-9);
        }
        // The mixture puts more density on demonstrations than on the box's corner.
        let mean_demo: f64 =
            r.points.iter().map(|p| r.gmm.log_pdf(p)).sum::<f64>() / r.points.len() as f64;
        assert!(mean_demo > r.gmm.log_pdf(&r.lower) + 10.0);
        assert!(
            r.session(
                "s",
                (0.05, None),
                (SpeedUnits::Domain, WUpdate::Fast),
                &r.points[0],
            )
            .orientation
            .is_some()
        );
    }

    #[test]
    fn orientation_at_is_the_mixtures_conditional_mean() {
        // Two components 10 cm apart in x, orientations 0.1 and -0.1 about the first
        // tangent axis; in the first the orientation also follows y with slope
        // cov(o, y) / var(y) = 2e-5 / 1e-4 = 0.2 rad/m. Closed form: near a component its
        // conditional mean, halfway the average by the (equal) responsibilities.
        let cov = |oy: f64| -> Vec<Vec<f64>> {
            let mut c = vec![vec![0.0; 6]; 6];
            for (i, row) in c.iter_mut().enumerate() {
                row[i] = if i < 3 { 1e-4 } else { 1e-3 };
            }
            c[3][1] = oy;
            c[1][3] = oy;
            c
        };
        let gmm = Gmm::new(
            vec![0.5, 0.5],
            vec![
                vec![0.0, 0.0, 0.0, 0.1, 0.0, 0.0],
                vec![0.1, 0.0, 0.0, -0.1, 0.0, 0.0],
            ],
            vec![cov(2e-5), cov(0.0)],
        )
        .unwrap();
        let r = Reference {
            base: UnitQuaternion::identity(),
            lower: [-1.0; 6],
            upper: [1.0; 6],
            gmm,
            points: vec![],
        };
        let near = r.orientation_at(&[0.0, 0.01, 0.0]).unwrap();
        // The other component's responsibility there is exp(-0.5 * 0.1^2 / 1e-4) ~ 2e-22.
        assert!((near[0] - (0.1 + 0.2 * 0.01)).abs() < 1e-12, "{near:?}");
        assert!(near[1].abs() < 1e-15 && near[2].abs() < 1e-15);
        let far = r.orientation_at(&[0.1, 0.0, 0.0]).unwrap();
        assert!((far[0] + 0.1).abs() < 1e-12, "{far:?}");
        let mid = r.orientation_at(&[0.05, 0.0, 0.0]).unwrap();
        assert!(mid[0].abs() < 1e-12, "{mid:?}");
        // So far out that every responsibility underflows: the largest one still decides
        // (the weights are relative), the answer stays finite.
        let out = r.orientation_at(&[50.0, 0.0, 0.0]).unwrap();
        assert!((out[0] + 0.1).abs() < 1e-9, "{out:?}");
    }
}
