//! The Panda's rigid-body dynamics, as the controller models them: inverse dynamics by
//! recursive Newton-Euler (Craig's outward/inward recursion over the modified-DH frames of
//! [`crate::panda`]), and from it gravity, Coriolis and centrifugal torques, the joint-space
//! mass matrix and the operational-space inertia. Tested against the Lagrangian computed
//! from the kinematics alone.

use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3};

use crate::panda::{DOF, JointVector, MassMatrix, Panda, dh_fixed};

impl Panda {
    /// Inverse dynamics by recursive Newton-Euler: the torques that give `qdd` at `(q, qd)`
    /// under gravity `g` (base frame).
    pub fn rnea(
        &self,
        q: &JointVector,
        qd: &JointVector,
        qdd: &JointVector,
        g: &Vector3<f64>,
    ) -> JointVector {
        let z = Vector3::z();
        let mut rot = [Matrix3::identity(); DOF];
        let mut pos = [Vector3::zeros(); DOF];
        let mut force = [Vector3::zeros(); DOF];
        let mut moment = [Vector3::zeros(); DOF];
        let (mut w, mut wd, mut vd) = (Vector3::zeros(), Vector3::zeros(), -g);
        for i in 0..DOF {
            let (r, p) = dh_fixed(i);
            let r = *(r * Rotation3::from_axis_angle(&Vector3::z_axis(), q[i])).matrix();
            let rt = r.transpose();
            vd = rt * (wd.cross(&p) + w.cross(&w.cross(&p)) + vd);
            let w_prev = rt * w;
            wd = rt * wd + w_prev.cross(&(z * qd[i])) + z * qdd[i];
            w = w_prev + z * qd[i];
            let l = &self.link(i);
            let vdc = wd.cross(&l.com) + w.cross(&w.cross(&l.com)) + vd;
            force[i] = l.mass * vdc;
            moment[i] = l.inertia * wd + w.cross(&(l.inertia * w));
            rot[i] = r;
            pos[i] = p;
        }
        let mut tau = JointVector::zeros();
        let (mut f, mut n) = (Vector3::zeros(), Vector3::zeros());
        for i in (0..DOF).rev() {
            let (f_child, n_child) = if i + 1 < DOF {
                (
                    rot[i + 1] * f,
                    rot[i + 1] * n + pos[i + 1].cross(&(rot[i + 1] * f)),
                )
            } else {
                (Vector3::zeros(), Vector3::zeros())
            };
            let l = &self.link(i);
            n = moment[i] + n_child + l.com.cross(&force[i]);
            f = force[i] + f_child;
            tau[i] = n.dot(&z);
        }
        tau
    }

    /// Gravity torques `g(q)`.
    pub fn gravity(&self, q: &JointVector) -> JointVector {
        self.rnea(
            q,
            &JointVector::zeros(),
            &JointVector::zeros(),
            &self.gravity_vector(),
        )
    }

    /// Coriolis and centrifugal torques `c(q, qd) = C(q, qd) qd`.
    pub fn coriolis(&self, q: &JointVector, qd: &JointVector) -> JointVector {
        self.rnea(q, qd, &JointVector::zeros(), &Vector3::zeros())
    }

    /// The joint-space mass matrix `M(q)`, column by column from RNEA.
    pub fn mass_matrix(&self, q: &JointVector) -> MassMatrix {
        let mut m = MassMatrix::zeros();
        let zero = JointVector::zeros();
        for i in 0..DOF {
            let col = self.rnea(q, &zero, &JointVector::ith(i, 1.0), &Vector3::zeros());
            m.set_column(i, &col);
        }
        // RNEA gives a symmetric matrix up to rounding; make it exactly symmetric.
        (m + m.transpose()) * 0.5
    }

    /// Operational-space inertia `Lambda = (J M^-1 J^T)^-1` at `q`, `None` at a singularity.
    pub fn op_space_inertia(&self, q: &JointVector) -> Option<Matrix6<f64>> {
        let j = self.jacobian(q);
        let m_inv = self.mass_matrix(q).cholesky()?.inverse();
        (j * m_inv * j.transpose()).try_inverse()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::panda::{HAND, Q_MAX, Q_MIN, Q_READY, hand_in_link7, tcp_in_link7};
    use ergodic_engine::rng::Rng;

    fn random_q(rng: &mut Rng) -> JointVector {
        // Inside the limits with a margin, so finite differences stay inside too.
        JointVector::from_fn(|i, _| rng.uniform_in(Q_MIN[i] + 0.1, Q_MAX[i] - 0.1))
    }

    /// Centres of mass and orientations of each link in the base frame.
    fn coms(arm: &Panda, q: &JointVector) -> Vec<(Vector3<f64>, Rotation3<f64>)> {
        arm.link_frames(q)
            .iter()
            .enumerate()
            .map(|(i, t)| {
                (
                    (t * nalgebra::Point3::from(arm.link(i).com)).coords,
                    t.rotation.to_rotation_matrix(),
                )
            })
            .collect()
    }

    #[test]
    fn gravity_is_the_gradient_of_the_potential_energy() {
        // V(q) = -sum m_i g . c_i(q) from forward kinematics alone; tau_g = dV/dq.
        let arm = Panda::with_payload(&HAND.transformed(&hand_in_link7()), tcp_in_link7());
        let potential = |q: &JointVector| -> f64 {
            coms(&arm, q)
                .iter()
                .enumerate()
                .map(|(i, (c, _))| -arm.link(i).mass * arm.gravity_vector().dot(c))
                .sum()
        };
        let mut rng = Rng::new(3);
        let h = 1e-5;
        for _ in 0..20 {
            let q = random_q(&mut rng);
            let g = arm.gravity(&q);
            for i in 0..DOF {
                let d = (potential(&(q + JointVector::ith(i, h)))
                    - potential(&(q - JointVector::ith(i, h))))
                    / (2.0 * h);
                // V ~ 100 J: rounding 1e-14 / h = 1e-9, truncation ~ h^2 V''' = 1e-8.
                assert!((d - g[i]).abs() < 1e-6, "joint {i}: {d} vs {}", g[i]);
            }
        }
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite_and_gives_the_kinetic_energy() {
        let arm = Panda::with_payload(&HAND.transformed(&hand_in_link7()), tcp_in_link7());
        let mut rng = Rng::new(4);
        let h = 1e-4;
        for _ in 0..20 {
            let q = random_q(&mut rng);
            let qd = JointVector::from_fn(|_, _| rng.uniform_in(-1.0, 1.0));
            let m = arm.mass_matrix(&q);
            // Symmetry of the raw RNEA columns (before symmetrisation), to rounding.
            let mut raw = MassMatrix::zeros();
            for i in 0..DOF {
                raw.set_column(
                    i,
                    &arm.rnea(
                        &q,
                        &JointVector::zeros(),
                        &JointVector::ith(i, 1.0),
                        &Vector3::zeros(),
                    ),
                );
            }
            assert!((raw - raw.transpose()).abs().max() < 1e-12);
            let eig = m.symmetric_eigenvalues();
            // The smallest eigenvalue is the wrist's, ~ 1e-2 kg m^2 (link 7 + hand about z7).
            assert!(eig.min() > 1e-3, "{eig}");
            // Kinetic energy from link velocities by finite differences of forward kinematics.
            let (a, b) = (coms(&arm, &(q + qd * h)), coms(&arm, &(q - qd * h)));
            let mut ke = 0.0;
            for i in 0..DOF {
                let v = (a[i].0 - b[i].0) / (2.0 * h);
                let w_world = (a[i].1 * b[i].1.transpose()).scaled_axis() / (2.0 * h);
                let w = coms(&arm, &q)[i].1.transpose() * w_world;
                ke += 0.5 * arm.link(i).mass * v.norm_squared()
                    + 0.5 * w.dot(&(arm.link(i).inertia * w));
            }
            let ke_m = 0.5 * qd.dot(&(m * qd));
            // Central differences with h = 1e-4: truncation O(h^2) ~ 1e-9 J; a smaller h loses
            // to rounding in the rotation differences (1e-5 J at h = 1e-6, measured).
            assert!((ke - ke_m).abs() < 1e-7 * ke_m.max(1.0), "{ke} vs {ke_m}");
        }
    }

    #[test]
    fn coriolis_matches_the_lagrangian() {
        // c(q, qd) = Mdot qd - 1/2 d/dq (qd^T M qd), both by central differences of M.
        let arm = Panda::with_payload(&HAND.transformed(&hand_in_link7()), tcp_in_link7());
        let mut rng = Rng::new(5);
        let h = 1e-6;
        for _ in 0..20 {
            let q = random_q(&mut rng);
            let qd = JointVector::from_fn(|_, _| rng.uniform_in(-1.5, 1.5));
            let mdot =
                (arm.mass_matrix(&(q + qd * h)) - arm.mass_matrix(&(q - qd * h))) / (2.0 * h);
            let mut grad = JointVector::zeros();
            for i in 0..DOF {
                let e = JointVector::ith(i, h);
                let (mp, mm) = (arm.mass_matrix(&(q + e)), arm.mass_matrix(&(q - e)));
                grad[i] = 0.5 * (qd.dot(&(mp * qd)) - qd.dot(&(mm * qd))) / (2.0 * h);
            }
            let reference = mdot * qd - grad;
            let c = arm.coriolis(&q, &qd);
            // |c| ~ 1-10 N m; rounding of M (1e-16 * |M| ~ 1e-16) / h ~ 1e-10.
            assert!((reference - c).abs().max() < 1e-7, "{reference} vs {c}");
        }
    }

    #[test]
    fn operational_space_inertia_inverts_the_task_mobility() {
        let arm = Panda::with_payload(&HAND.transformed(&hand_in_link7()), tcp_in_link7());
        let q = JointVector::from_row_slice(&Q_READY);
        let lambda = arm.op_space_inertia(&q).unwrap();
        let j = arm.jacobian(&q);
        let mobility = j * arm.mass_matrix(&q).try_inverse().unwrap() * j.transpose();
        assert!((mobility * lambda - Matrix6::identity()).abs().max() < 1e-9);
        assert!((lambda - lambda.transpose()).abs().max() < 1e-9 * lambda.abs().max());
        assert!(lambda.symmetric_eigenvalues().min() > 0.0);
    }
}
