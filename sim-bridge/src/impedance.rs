//! Cartesian impedance control (paper section VI-B):
//! `f = Kp [p_d - p; Log(q_d * conj(q))] - Kd [v; w]`,
//! `tau = J^T f + g + c + (I - J^T J#^T) tau_0`, with a null-space posture torque `tau_0` and
//! the dynamically consistent pseudo-inverse `J# = M^-1 J^T Lambda`, clamped to the Panda's
//! torque limits. It is evaluated at every 1 kHz physics step; the 100 Hz policy only sets
//! the desired pose.
//!
//! `Log` is the paper's eq. 9 (half the rotation angle times the axis), so the rotational
//! stiffness is `Kp_rot / 2` N m per radian of rotation, as in the paper.

use ergodic_engine::manifold;
use nalgebra::{Isometry3, SMatrix, Vector6};

use crate::panda::{DOF, JointVector, MassMatrix, Panda, TAU_MAX};

/// Gains of the law.
#[derive(Debug, Clone, PartialEq)]
pub struct Gains {
    /// Stiffness, N/m (x, y, z) then N m (rotation, per unit of eq. 9's Log).
    pub kp: [f64; 6],
    /// Damping, N s/m then N m s/rad.
    pub kd: [f64; 6],
    /// Null-space posture stiffness, N m/rad.
    pub null_kp: f64,
    /// Null-space posture damping, N m s/rad.
    pub null_kd: f64,
}

impl Default for Gains {
    /// The paper's: Kp = diag(500, 500, 500, 160, 160, 160), Kd = diag(40, 40, 40, 10, 10, 10);
    /// a weak posture term (franka_example_controllers' default is 0.5 N m/rad, here a little
    /// stiffer so the elbow does not wander during minutes of exploration).
    fn default() -> Self {
        Self {
            kp: [500.0, 500.0, 500.0, 160.0, 160.0, 160.0],
            kd: [40.0, 40.0, 40.0, 10.0, 10.0, 10.0],
            null_kp: 5.0,
            null_kd: 1.0,
        }
    }
}

/// One evaluation of the law.
#[derive(Debug, Clone, PartialEq)]
pub struct TorqueCommand {
    /// The torques to apply, within the limits.
    pub tau: JointVector,
    /// Joints whose torque was clamped to its limit (reported, never silent).
    pub clamped: [bool; DOF],
}

impl TorqueCommand {
    /// Whether any joint was clamped.
    pub fn saturated(&self) -> bool {
        self.clamped.iter().any(|c| *c)
    }
}

/// The controller: the arm's model, the gains and the posture the null space is pulled to.
#[derive(Debug, Clone)]
pub struct Impedance {
    model: Panda,
    gains: Gains,
    posture: JointVector,
}

impl Impedance {
    /// A controller over `model` pulling the null space towards `posture`.
    pub fn new(model: Panda, gains: Gains, posture: JointVector) -> Self {
        Self {
            model,
            gains,
            posture,
        }
    }

    /// The model used.
    pub fn model(&self) -> &Panda {
        &self.model
    }

    /// The torques at `(q, qd)` towards the desired tool pose `desired`.
    pub fn torque(
        &self,
        q: &JointVector,
        qd: &JointVector,
        desired: &Isometry3<f64>,
    ) -> TorqueCommand {
        let m = &self.model;
        let pose = m.tool_pose(q);
        let j = m.jacobian(q);
        let twist = j * qd;
        let dp = desired.translation.vector - pose.translation.vector;
        let dr = manifold::log(&(desired.rotation * pose.rotation.conjugate()));
        let err = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
        let kp = Vector6::from_row_slice(&self.gains.kp);
        let kd = Vector6::from_row_slice(&self.gains.kd);
        let f = kp.component_mul(&err) - kd.component_mul(&twist);
        let mut tau = j.transpose() * f + m.gravity(q) + m.coriolis(q, qd);
        let tau0 = (self.posture - q) * self.gains.null_kp - qd * self.gains.null_kd;
        if let Some(p) = null_projector(&m.mass_matrix(q), &j) {
            tau += p * tau0;
        }
        let mut clamped = [false; DOF];
        for i in 0..DOF {
            let lim = TAU_MAX[i];
            if !tau[i].is_finite() {
                tau[i] = 0.0;
                clamped[i] = true;
            } else if tau[i].abs() > lim {
                tau[i] = tau[i].clamp(-lim, lim);
                clamped[i] = true;
            }
        }
        TorqueCommand { tau, clamped }
    }
}

/// `I - J^T J#^T` with `J# = M^-1 J^T Lambda`: torques it passes make no task-space force.
/// `None` at a singularity.
fn null_projector(mass: &MassMatrix, j: &SMatrix<f64, 6, DOF>) -> Option<SMatrix<f64, DOF, DOF>> {
    let m_inv = mass.cholesky()?.inverse();
    let lambda = (j * m_inv * j.transpose()).try_inverse()?;
    let j_pinv = m_inv * j.transpose() * lambda;
    Some(SMatrix::<f64, DOF, DOF>::identity() - j.transpose() * j_pinv.transpose())
}
