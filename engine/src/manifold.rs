//! Unit-quaternion log/exp maps, the Riemannian mean and 6D pose <-> R^6 (paper eqs. 9-14).
//!
//! Orientations live on S^3 with q and -q identified; the ergodic controller works in R^6, so
//! poses are flattened to position plus `Log_base(orientation)`, the tangent vector at a base
//! (usually the mean of the demonstrations). `|Log(q)|` is HALF the rotation angle, at most pi/2.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Below this `|q_v| / q_s` the log map uses its series form (the next term is below 1 ulp).
const LOG_SERIES_BELOW: f64 = 1e-8;
/// Below this `|v|` the exp map uses its series form for `sin|v| / |v|` (error < 1e-27).
const EXP_SERIES_BELOW: f64 = 1e-4;

/// Why a set of quaternions could not be averaged.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ManifoldError {
    /// No quaternions were given.
    #[error("cannot average an empty set of quaternions")]
    Empty,
    /// Input `index` has a NaN/infinite component or is the zero quaternion.
    #[error("quaternion {index} is not finite or has zero norm")]
    BadQuaternion {
        /// Position of the offending quaternion in the input slice.
        index: usize,
    },
    /// The fixed-point iteration of eq. 13 ran out of iterations.
    #[error("Riemannian mean did not converge in {iterations} iterations (last step {step:.3e})")]
    NoConvergence {
        /// Iterations performed (the `max_iter` given).
        iterations: usize,
        /// Norm of the last tangent step (infinite if no step was taken).
        step: f64,
    },
}

/// Log map at the identity, `acos*(q_s) q_v / |q_v|`, identifying q and -q so `|Log(q)| <= pi/2`.
///
/// The angle is taken as `atan2(|q_v|, |q_s|)` (accurate near `q_s = ±1`, unlike `acos`), after
/// flipping q to the hemisphere `q_s >= 0`; that flip is exactly what acos* does. At `q_s = 0`
/// the first non-zero vector component is made positive, so `log(q) == log(-q)` bit for bit.
pub fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (w, qv) = (q.w, q.imag());
    let tie_negative = w == 0.0 && qv.iter().find(|c| **c != 0.0).is_some_and(|c| *c < 0.0);
    let sign = if w < 0.0 || tie_negative { -1.0 } else { 1.0 };
    let (w, qv) = (sign * w, sign * qv); // exact, so log(-q) sees the same bits as log(q)
    let n = qv.norm();
    // scale = angle / |q_v|; series atan(t)/t ~ 1 - t^2/3 avoids 0/0 at the identity.
    let scale = if n < LOG_SERIES_BELOW * w {
        let t = n / w;
        (1.0 - t * t / 3.0) / w
    } else {
        n.atan2(w) / n
    };
    qv * scale
}

/// Exp map at the identity, `[cos|v|, sin|v| v/|v|]`; the identity for `v = 0`.
pub fn exp(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta = v.norm();
    // sinc = sin(theta)/theta; series 1 - x^2/6 + x^4/120 near 0 keeps it smooth and 0/0-free.
    let sinc = if theta < EXP_SERIES_BELOW {
        let t2 = theta * theta;
        1.0 - t2 / 6.0 * (1.0 - t2 / 20.0)
    } else {
        theta.sin() / theta
    };
    let s = v * sinc;
    UnitQuaternion::new_unchecked(Quaternion::new(theta.cos(), s.x, s.y, s.z))
}

/// Log map at `base`: `Log(conj(base) * q)`, the tangent vector at `base` pointing to q.
pub fn log_at(base: &UnitQuaternion<f64>, q: &UnitQuaternion<f64>) -> Vector3<f64> {
    log(&(base.conjugate() * q))
}

/// Exp map at `base`: `base * Exp(v)`, the inverse of [`log_at`] for `|v| < pi/2`.
pub fn exp_at(base: &UnitQuaternion<f64>, v: &Vector3<f64>) -> UnitQuaternion<f64> {
    base * exp(v)
}

/// Normalises raw quaternions, rejecting NaN/infinite components and the zero quaternion.
fn checked_units(qs: &[Quaternion<f64>]) -> Result<Vec<UnitQuaternion<f64>>, ManifoldError> {
    let check = |(index, q): (usize, &Quaternion<f64>)| {
        // Divide by the largest component first so huge or subnormal inputs neither overflow
        // nor underflow in the norm.
        let m = q.coords.amax();
        if q.coords.iter().all(|c| c.is_finite()) && m > 0.0 {
            Ok(UnitQuaternion::new_normalize(q / m))
        } else {
            Err(ManifoldError::BadQuaternion { index })
        }
    };
    qs.iter().enumerate().map(check).collect()
}

/// Eq. 13 on already-normalised quaternions (see [`riemannian_mean`]).
fn mean_of_units(
    units: &[UnitQuaternion<f64>],
    tol: f64,
    max_iter: usize,
) -> Result<UnitQuaternion<f64>, ManifoldError> {
    let Some(&first) = units.first() else {
        return Err(ManifoldError::Empty);
    };
    let mut mu = first;
    let mut step = f64::INFINITY;
    let inv_n = 1.0 / units.len() as f64;
    for _ in 0..max_iter {
        let v = units.iter().map(|q| log_at(&mu, q)).sum::<Vector3<f64>>() * inv_n;
        // Renormalise so rounding in repeated products cannot drift off S^3.
        mu = UnitQuaternion::new_normalize(exp_at(&mu, &v).into_inner());
        step = v.norm();
        if step < tol {
            return Ok(mu);
        }
    }
    Err(ManifoldError::NoConvergence {
        iterations: max_iter,
        step,
    })
}

/// Riemannian mean (eq. 13); quaternions given as raw Quaternion so bad input (zero norm, NaN) is reported, not panicked on; each is normalised.
///
/// Iterates `v = mean_i Log_mu(q_i)`, `mu <- Exp_mu(v)` from the first quaternion until
/// `|v| < tol` (the final step is applied). Signs of the inputs do not matter; the result lies
/// on the side of the first input.
pub fn riemannian_mean(
    qs: &[Quaternion<f64>],
    tol: f64,
    max_iter: usize,
) -> Result<UnitQuaternion<f64>, ManifoldError> {
    mean_of_units(&checked_units(qs)?, tol, max_iter)
}

/// Riemannian mean of `qs` and each quaternion's tangent vector `Log_mean(q_i)` at that mean.
///
/// This is what the demonstration pipeline needs: orientations expressed in R^3 around their mean.
pub fn quaternions_to_tangent(
    qs: &[Quaternion<f64>],
    tol: f64,
    max_iter: usize,
) -> Result<(UnitQuaternion<f64>, Vec<Vector3<f64>>), ManifoldError> {
    let units = checked_units(qs)?;
    let mean = mean_of_units(&units, tol, max_iter)?;
    Ok((mean, units.iter().map(|q| log_at(&mean, q)).collect()))
}

/// A 6D pose: position in R^3 and orientation as a unit quaternion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position (x, y, z).
    pub position: Vector3<f64>,
    /// Orientation; q and -q describe the same pose.
    pub orientation: UnitQuaternion<f64>,
}

/// position (3) then Log_base(orientation) (3)
pub fn pose_to_r6(pose: &Pose, base: &UnitQuaternion<f64>) -> [f64; 6] {
    let p = pose.position;
    let r = log_at(base, &pose.orientation);
    [p.x, p.y, p.z, r.x, r.y, r.z]
}

/// Inverse of [`pose_to_r6`]: position from `v[0..3]`, orientation `Exp_base(v[3..6])`.
pub fn r6_to_pose(v: &[f64; 6], base: &UnitQuaternion<f64>) -> Pose {
    Pose {
        position: Vector3::new(v[0], v[1], v[2]),
        orientation: exp_at(base, &Vector3::new(v[3], v[4], v[5])),
    }
}

/// same-rotation check that treats q and -q as equal
///
/// True when the rotation taking `a` to `b` has angle at most `tol` radians (atan2-based, so
/// accurate near zero).
pub fn same_rotation(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, tol: f64) -> bool {
    (a.conjugate() * b).angle() <= tol
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    /// xorshift64*: tiny seeded generator so the tests are reproducible without `rand`.
    struct XorShift(u64);
    impl XorShift {
        /// Uniform in [-1, 1).
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let bits = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11;
            bits as f64 / (1u64 << 52) as f64 - 1.0
        }
        /// Uniform in the ball of radius `r` (rejection from the cube).
        fn vec(&mut self, r: f64) -> Vector3<f64> {
            let v = Vector3::new(self.next(), self.next(), self.next());
            if v.norm() <= 1.0 { v * r } else { self.vec(r) }
        }
        /// Unit quaternion in either hemisphere (not uniform on S^3; the tests need no more).
        fn unit(&mut self) -> UnitQuaternion<f64> {
            let [w, i, j, k] = [(); 4].map(|_| self.next());
            UnitQuaternion::new_normalize(Quaternion::new(w, i, j, k))
        }
    }

    fn neg(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        UnitQuaternion::new_unchecked(-q.into_inner())
    }

    #[test]
    fn exp_of_log_is_same_rotation_and_log_is_sign_invariant() {
        let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
        let mut negative_w = 0;
        for _ in 0..2000 {
            let q = rng.unit();
            negative_w += usize::from(q.w < 0.0);
            // 1e-14 rad: a few ulps of rounding in atan2, sin/cos and the product.
            assert!(same_rotation(&exp(&log(&q)), &q, 1e-14), "{q:?}");
            // Exact: log flips to q_s >= 0, and negation is exact, so both see identical bits.
            assert_eq!(log(&q), log(&neg(&q)));
            assert!(log(&q).norm() <= FRAC_PI_2 + 1e-15);
        }
        assert!(negative_w > 500, "w < 0 must be exercised");
        // q_s = 0 exactly (a half turn): the tie-break still gives log(q) == log(-q).
        let half_turn = UnitQuaternion::new_unchecked(Quaternion::new(0.0, 0.0, -0.6, 0.8));
        assert_eq!(log(&half_turn), log(&neg(&half_turn)));
    }

    #[test]
    fn log_of_exp_recovers_tangent_vectors_below_half_pi() {
        let mut rng = XorShift(7);
        for _ in 0..2000 {
            // Stay below 1.5 < pi/2 so rounding cannot push q_s through 0 (which flips the sign).
            let v = rng.vec(1.5);
            // 1e-15 absolute (|v| <= 1.5): atan2 and sin/cos are accurate to about 1 ulp.
            assert!((log(&exp(&v)) - v).norm() <= 1e-15, "{v:?}");
        }
    }

    #[test]
    fn near_identity_maps_are_finite_and_accurate() {
        let dir = Vector3::new(0.48, -0.6, 0.64); // unit norm
        // Relative 1e-15: series branches are exact to below 1 ulp; the sweep crosses both
        // series thresholds (1e-8 for log, 1e-4 for exp) to check there is no jump.
        let radii = [
            1e-300, 1e-14, 1e-9, 3e-9, 1e-8, 1.01e-8, 1e-6, 1e-4, 1.0001e-4, 1e-2,
        ];
        for r in radii {
            let v = dir * r;
            let q = exp(&v);
            assert!(q.coords.iter().all(|c| c.is_finite()));
            assert!((q.imag() - v).norm() <= 1e-15 * r + r.powi(3), "exp {r}");
            assert!((log(&q) - v).norm() <= 1e-15 * r, "log(exp) at {r}");
        }
        // Exactly zero in, exactly identity / zero out.
        assert_eq!(exp(&Vector3::zeros()), UnitQuaternion::identity());
        assert_eq!(log(&UnitQuaternion::identity()), Vector3::zeros());
        // |q_v| = 1e-12: Log(q) = q_v (1 + O(1e-24)), so relative error 1e-15 is ulp level.
        let qv = dir * 1e-12;
        let q = UnitQuaternion::new_unchecked(Quaternion::new(1.0, qv.x, qv.y, qv.z));
        assert!((log(&q) - qv).norm() <= 1e-15 * 1e-12);
        assert!((log(&neg(&q)) - qv).norm() <= 1e-15 * 1e-12);
    }

    #[test]
    fn log_at_exp_at_round_trip_at_random_bases() {
        let mut rng = XorShift(42);
        for _ in 0..1000 {
            let (g, q, v) = (rng.unit(), rng.unit(), rng.vec(1.5));
            // 1e-14: one extra quaternion product over the identity-based round trips.
            assert!((log_at(&g, &exp_at(&g, &v)) - v).norm() <= 1e-14);
            assert!(same_rotation(&exp_at(&g, &log_at(&g, &q)), &q, 1e-14));
            // conj(g) * g cancels term by term, so this is 0 up to at most 1 ulp.
            assert!(log_at(&g, &g).norm() <= 1e-15);
            assert!(log_at(&g, &neg(&g)).norm() <= 1e-15);
        }
    }

    #[test]
    fn log_norm_is_half_the_rotation_angle() {
        let mut rng = XorShift(3);
        for _ in 0..2000 {
            let q = rng.unit();
            // 1e-15 absolute on values <= pi/2: both sides are atan2 of the same numbers.
            assert!((log(&q).norm() - q.angle() / 2.0).abs() <= 1e-15, "{q:?}");
        }
    }

    /// `n` random tangent vectors of norm about `spread` or less, shifted to sum to zero.
    fn cloud(rng: &mut XorShift, n: usize, spread: f64) -> Vec<Vector3<f64>> {
        let vs: Vec<_> = (0..n).map(|_| rng.vec(spread)).collect();
        let mean = vs.iter().sum::<Vector3<f64>>() / n as f64;
        vs.iter().map(|v| v - mean).collect()
    }

    #[test]
    fn riemannian_mean_recovers_mu_and_ignores_signs() -> Result<(), ManifoldError> {
        let mut rng = XorShift(11);
        let mean_of = |qs: &[Quaternion<f64>]| riemannian_mean(qs, 1e-13, 100);
        for trial in 0..50 {
            let mu = rng.unit();
            let vs = cloud(&mut rng, 7, 0.4);
            let mut qs: Vec<_> = vs.iter().map(|v| exp_at(&mu, v).into_inner()).collect();
            // 1e-10: the iteration stops at |step| < 1e-13; the rest is rounding in the sums.
            assert!(same_rotation(&mean_of(&qs)?, &mu, 1e-10));
            // Flip the sign of every other input (the first on odd trials) and scale one.
            qs.iter_mut()
                .skip(1 - trial % 2)
                .step_by(2)
                .for_each(|q| *q = -*q);
            qs[3] *= 3.5;
            assert!(same_rotation(&mean_of(&qs)?, &mu, 1e-10));
            let (mean, tangents) = quaternions_to_tangent(&qs, 1e-13, 100)?;
            assert!(same_rotation(&mean, &mu, 1e-10));
            for (t, v) in tangents.iter().zip(&vs) {
                // Tangents at the (sign-ambiguous) mean equal v_i up to the 1e-10 mean error.
                assert!((t - v).norm() <= 1e-10);
            }
        }
        Ok(())
    }

    #[test]
    fn riemannian_mean_reports_bad_input() {
        assert_eq!(riemannian_mean(&[], 1e-12, 10), Err(ManifoldError::Empty));
        let good = Quaternion::new(1.0, 0.0, 0.0, 0.0);
        let cases = [
            (Quaternion::new(0.0, 0.0, 0.0, 0.0), 2),
            (Quaternion::new(f64::NAN, 0.0, 0.0, 0.0), 1),
            (Quaternion::new(1.0, f64::INFINITY, 0.0, 0.0), 0),
        ];
        for (bad, index) in cases {
            let mut qs = vec![good; 3];
            qs[index] = bad;
            let err = Err(ManifoldError::BadQuaternion { index });
            assert_eq!(riemannian_mean(&qs, 1e-12, 10), err);
            assert_eq!(quaternions_to_tangent(&qs, 1e-12, 10).map(|r| r.0), err);
        }
        // Two distinct rotations with tol = 0 cannot converge in a single step.
        let qs = [good, Quaternion::new(0.8, 0.6, 0.0, 0.0)];
        assert!(matches!(
            riemannian_mean(&qs, 0.0, 1),
            Err(ManifoldError::NoConvergence { iterations: 1, step }) if step > 0.0
        ));
    }

    #[test]
    fn pose_r6_round_trip_including_negated_orientation() {
        let mut rng = XorShift(5);
        for _ in 0..500 {
            let base = rng.unit();
            let pose = Pose {
                position: rng.vec(10.0),
                orientation: rng.unit(),
            };
            let r6 = pose_to_r6(&pose, &base);
            let back = r6_to_pose(&r6, &base);
            assert_eq!(back.position, pose.position); // copied, so exact
            // 1e-12 rad: far above the ~1e-15 rounding of one log/exp round trip.
            assert!(same_rotation(&back.orientation, &pose.orientation, 1e-12));
            let flipped = Pose {
                orientation: neg(&pose.orientation),
                ..pose
            };
            // Negation commutes exactly with the product, and log is sign-invariant: exact.
            assert_eq!(pose_to_r6(&flipped, &base), r6);
        }
    }

    #[test]
    fn same_rotation_identifies_q_and_minus_q_but_sees_small_angles() {
        let id = UnitQuaternion::identity();
        let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1e-9);
        // The angle is atan2-based, so even 1e-9 rad is resolved against a 1e-10 tolerance.
        assert!(!same_rotation(&r, &id, 1e-10));
        assert!(same_rotation(&r, &id, 2e-9));
        assert!(same_rotation(&neg(&r), &r, 1e-15));
    }
}
