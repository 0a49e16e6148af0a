//! The controller's model of a Franka Emika Panda, like libfranka's: Franka's published
//! modified-DH kinematics and flange, the joint limits, the identified inertial parameters
//! (Gaz et al. 2019, as shipped in `franka_description/robots/common/inertial.yaml`), the hand
//! and the peg as a payload on link 7; forward kinematics, the geometric Jacobian and
//! inverse kinematics. Its dynamics (gravity, Coriolis and the mass matrix by recursive
//! Newton-Euler, the operational-space inertia) are in [`crate::dynamics`].
//!
//! Frames: frame `i` (1..7) is the modified-DH frame of link `i`, its z axis joint `i`'s axis;
//! `T_{i-1,i} = RotX(alpha) TransX(a) RotZ(q_i) TransZ(d)` (Craig's convention). The base
//! frame (link 0) is the world frame.

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3,
};

/// Joints of the arm.
pub const DOF: usize = 7;
/// A joint-space vector.
pub type JointVector = SVector<f64, DOF>;
/// The 6 x 7 geometric Jacobian, linear rows first.
pub type Jacobian = SMatrix<f64, 6, DOF>;
/// The 7 x 7 joint-space mass matrix.
pub type MassMatrix = SMatrix<f64, DOF, DOF>;

/// Standard gravity, m/s^2, along -z of the base.
pub const GRAVITY: f64 = 9.81;

/// Modified-DH parameters `(a, d, alpha)` of joints 1..7, m and rad (Franka's robot and
/// interface specifications, "Denavit-Hartenberg parameters").
pub const DH: [(f64, f64, f64); DOF] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
];
/// Flange offset along z of frame 7, m.
pub const FLANGE_D: f64 = 0.107;
/// Rotation of the Franka Hand about the flange's z axis, rad (franka_description's `hand` joint).
pub const HAND_YAW: f64 = -std::f64::consts::FRAC_PI_4;
/// The hand's TCP (between the fingertips) along the hand's z axis, m (libfranka's default `F_T_EE`).
pub const HAND_TCP_D: f64 = 0.1034;

/// Lower joint position limits, rad (Franka's specifications).
pub const Q_MIN: [f64; DOF] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
/// Upper joint position limits, rad.
pub const Q_MAX: [f64; DOF] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
/// Joint velocity limits, rad/s.
pub const DQ_MAX: [f64; DOF] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// Joint torque limits, N m.
pub const TAU_MAX: [f64; DOF] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];
/// Franka's "ready" configuration (`franka_example_controllers`' start pose), rad.
pub const Q_READY: [f64; DOF] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// A rigid body's mass, centre of mass and inertia about that centre, in some frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass, m.
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass, kg m^2, in the same frame's axes.
    pub inertia: Matrix3<f64>,
}

impl Inertial {
    /// From franka_description's layout: mass, origin xyz, and `xx yy zz xy xz yz`.
    pub const fn from_yaml(mass: f64, com: [f64; 3], i: [f64; 6]) -> Self {
        let [xx, yy, zz, xy, xz, yz] = i;
        Self {
            mass,
            com: Vector3::new(com[0], com[1], com[2]),
            inertia: Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz),
        }
    }

    /// No mass.
    pub fn zero() -> Self {
        Self {
            mass: 0.0,
            com: Vector3::zeros(),
            inertia: Matrix3::zeros(),
        }
    }

    /// The same body described in the parent frame, where this body's frame sits at `pose`.
    pub fn transformed(&self, pose: &Isometry3<f64>) -> Self {
        let r = pose.rotation.to_rotation_matrix();
        Self {
            mass: self.mass,
            com: (pose * nalgebra::Point3::from(self.com)).coords,
            inertia: r.matrix() * self.inertia * r.matrix().transpose(),
        }
    }

    /// The same shape `k` times as heavy: mass and inertia times `k`, the centre of mass
    /// where it was.
    pub fn scaled(&self, k: f64) -> Self {
        Self {
            mass: self.mass * k,
            com: self.com,
            inertia: self.inertia * k,
        }
    }

    /// Two rigidly joined bodies as one (parallel-axis theorem).
    pub fn combined(&self, other: &Self) -> Self {
        let mass = self.mass + other.mass;
        if mass <= 0.0 {
            return Self::zero();
        }
        let com = (self.com * self.mass + other.com * other.mass) / mass;
        let shift = |b: &Self| {
            let r = b.com - com;
            b.inertia + b.mass * (Matrix3::identity() * r.norm_squared() - r * r.transpose())
        };
        Self {
            mass,
            com,
            inertia: shift(self) + shift(other),
        }
    }
}

/// Identified inertial parameters of links 1..7 in their DH frames (Gaz et al. 2019, as in
/// franka_description's `inertial.yaml`).
pub const LINKS: [Inertial; DOF] = [
    Inertial::from_yaml(
        4.970684,
        [0.003875, 0.002081, -0.04762],
        [0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169],
    ),
    Inertial::from_yaml(
        0.646926,
        [-0.003141, -0.02872, 0.003495],
        [0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704],
    ),
    Inertial::from_yaml(
        3.228604,
        [0.027518, 0.039252, -0.066502],
        [0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805],
    ),
    Inertial::from_yaml(
        3.587895,
        [-0.05317, 0.104419, 0.027454],
        [0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641],
    ),
    Inertial::from_yaml(
        1.225946,
        [-0.011953, 0.041065, -0.038437],
        [0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229],
    ),
    Inertial::from_yaml(
        1.666555,
        [0.060149, -0.014117, -0.010517],
        [0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341],
    ),
    Inertial::from_yaml(
        0.735522,
        [0.010517, -0.004252, 0.061597],
        [
            0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741,
        ],
    ),
];
/// The Franka Hand in its own frame (franka_description's `hand`).
pub const HAND: Inertial = Inertial::from_yaml(
    0.73,
    [-0.01, 0.0, 0.03],
    [0.001, 0.0025, 0.0017, 0.0, 0.0, 0.0],
);

/// Frame 7 -> flange.
pub fn flange_in_link7() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, FLANGE_D),
        UnitQuaternion::identity(),
    )
}

/// Frame 7 -> the hand's frame.
pub fn hand_in_link7() -> Isometry3<f64> {
    flange_in_link7()
        * Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), HAND_YAW),
        )
}

/// Frame 7 -> the hand's TCP (libfranka's default end effector with a Franka Hand).
pub fn tcp_in_link7() -> Isometry3<f64> {
    hand_in_link7() * Isometry3::translation(0.0, 0.0, HAND_TCP_D)
}

/// The fixed part `RotX(alpha) TransX(a) TransZ(d)` of joint `i`'s transform, and the
/// translation `p` of frame `i` in frame `i-1` it contains.
pub(crate) fn dh_fixed(i: usize) -> (Rotation3<f64>, Vector3<f64>) {
    let (a, d, alpha) = DH[i];
    let (s, c) = alpha.sin_cos();
    (
        Rotation3::from_axis_angle(&Vector3::x_axis(), alpha),
        Vector3::new(a, -s * d, c * d),
    )
}

/// Frame `i-1` -> frame `i` at joint angle `q` (modified DH).
pub fn joint_transform(i: usize, q: f64) -> Isometry3<f64> {
    let (r, p) = dh_fixed(i);
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), q);
    Isometry3::from_parts(
        Translation3::from(p),
        UnitQuaternion::from_rotation_matrix(&(r * rz)),
    )
}

/// The arm with a payload rigidly attached to link 7 and a tool frame.
#[derive(Debug, Clone)]
pub struct Panda {
    links: [Inertial; DOF],
    tool: Isometry3<f64>,
    gravity: Vector3<f64>,
}

impl Panda {
    /// The bare arm; tool = flange.
    pub fn bare() -> Self {
        Self {
            links: LINKS,
            tool: flange_in_link7(),
            gravity: Vector3::new(0.0, 0.0, -GRAVITY),
        }
    }

    /// The arm carrying `payload` (described in frame 7) with the tool frame at `tool` (in frame 7).
    pub fn with_payload(payload: &Inertial, tool: Isometry3<f64>) -> Self {
        let mut p = Self::bare();
        p.links[DOF - 1] = p.links[DOF - 1].combined(payload);
        p.tool = tool;
        p
    }

    /// The inertial parameters of link `i` (0-based), payload included on the last.
    pub fn link(&self, i: usize) -> &Inertial {
        &self.links[i]
    }

    /// Tool frame in frame 7.
    pub fn tool(&self) -> &Isometry3<f64> {
        &self.tool
    }

    /// Gravity in the base frame.
    pub fn gravity_vector(&self) -> Vector3<f64> {
        self.gravity
    }

    /// Base -> frame `i` for i = 1..7 (index 0..6).
    pub fn link_frames(&self, q: &JointVector) -> [Isometry3<f64>; DOF] {
        let mut out = [Isometry3::identity(); DOF];
        let mut t = Isometry3::identity();
        for i in 0..DOF {
            t *= joint_transform(i, q[i]);
            out[i] = t;
        }
        out
    }

    /// Base -> flange.
    pub fn flange(&self, q: &JointVector) -> Isometry3<f64> {
        self.link_frames(q)[DOF - 1] * flange_in_link7()
    }

    /// Base -> tool.
    pub fn tool_pose(&self, q: &JointVector) -> Isometry3<f64> {
        self.link_frames(q)[DOF - 1] * self.tool
    }

    /// Geometric Jacobian of the tool frame in the base frame: `[v; w] = J qdot`.
    pub fn jacobian(&self, q: &JointVector) -> Jacobian {
        let frames = self.link_frames(q);
        let pe = (frames[DOF - 1] * self.tool).translation.vector;
        let mut j = Jacobian::zeros();
        for i in 0..DOF {
            let z = frames[i].rotation * Vector3::z();
            let o = frames[i].translation.vector;
            let lin = z.cross(&(pe - o));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        j
    }
}

impl Panda {
    /// Inverse kinematics of the tool frame by damped least squares from `seed`, within the
    /// joint limits; `None` if it does not converge to 1e-9 m / 1e-9 rad in 500 iterations.
    pub fn ik(&self, target: &Isometry3<f64>, seed: &JointVector) -> Option<JointVector> {
        let mut q = *seed;
        let lo = JointVector::from_row_slice(&Q_MIN);
        let hi = JointVector::from_row_slice(&Q_MAX);
        for _ in 0..500 {
            let pose = self.tool_pose(&q);
            let dp = target.translation.vector - pose.translation.vector;
            let dr = (target.rotation * pose.rotation.conjugate()).scaled_axis();
            if dp.norm() < 1e-9 && dr.norm() < 1e-9 {
                return Some(q);
            }
            let e = nalgebra::Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            let j = self.jacobian(&q);
            let jjt = j * j.transpose() + Matrix6::identity() * 1e-6;
            let step = j.transpose() * jjt.try_inverse()? * e;
            q = (q + step).sup(&lo).inf(&hi);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use ergodic_engine::rng::Rng;
    use nalgebra::Matrix4;

    fn random_q(rng: &mut Rng) -> JointVector {
        // Inside the limits with a margin, so finite differences stay inside too.
        JointVector::from_fn(|i, _| rng.uniform_in(Q_MIN[i] + 0.1, Q_MAX[i] - 0.1))
    }

    /// exp of the twist (w, v) times theta, as a 4x4 homogeneous matrix (Rodrigues).
    fn screw_exp(w: &Vector3<f64>, point: &Vector3<f64>, theta: f64) -> Matrix4<f64> {
        let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(*w), theta);
        let t = (Matrix3::identity() - r.matrix()) * point;
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        m
    }

    /// Product of exponentials from the arm's geometry at q = 0, read off Franka's dimension
    /// drawing (0.333, 0.316, 0.384, 0.0825, 0.088, 0.107 m): a different algorithm and a
    /// different reading of the numbers than the DH chain it checks.
    fn flange_by_screws(q: &JointVector) -> Matrix4<f64> {
        let (y, z): (Vector3<f64>, Vector3<f64>) = (Vector3::y(), Vector3::z());
        let axes = [
            (z, Vector3::new(0.0, 0.0, 0.333)),
            (y, Vector3::new(0.0, 0.0, 0.333)),
            (z, Vector3::new(0.0, 0.0, 0.649)),
            (-y, Vector3::new(0.0825, 0.0, 0.649)),
            (z, Vector3::new(0.0, 0.0, 1.033)),
            (-y, Vector3::new(0.0, 0.0, 1.033)),
            (-z, Vector3::new(0.088, 0.0, 1.033)),
        ];
        let mut home = Matrix4::identity();
        home.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)));
        home.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(0.088, 0.0, 0.926));
        let mut t = Matrix4::<f64>::identity();
        for (i, (w, p)) in axes.iter().enumerate() {
            t *= screw_exp(w, p, q[i]);
        }
        t * home
    }

    #[test]
    fn forward_kinematics_matches_the_screw_model_and_the_ready_pose() {
        // q = 0: the flange at (0.088, 0, 0.926) pointing down (the sums of the DH offsets).
        let arm = Panda::bare();
        let f0 = arm.flange(&JointVector::zeros());
        assert!((f0.translation.vector - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-12);
        // Random configurations: the two models agree to rounding (1e-12 m on ~1 m chains).
        let mut rng = Rng::new(1);
        for _ in 0..50 {
            let q = random_q(&mut rng);
            let a = arm.flange(&q).to_homogeneous();
            let b = flange_by_screws(&q);
            assert!((a - b).abs().max() < 1e-12, "{a} vs {b}");
        }
        // The ready pose: libfranka reports O_T_EE = (0.307, 0, 0.487) with the hand's
        // default end effector, x along the base's x and z pointing down. The published
        // numbers have 3 decimals, so 1 mm.
        let tcp = Panda::with_payload(&Inertial::zero(), tcp_in_link7());
        let ready = tcp.tool_pose(&JointVector::from_row_slice(&Q_READY));
        assert!(
            (ready.translation.vector - Vector3::new(0.307, 0.0, 0.487)).norm() < 1e-3,
            "{ready}"
        );
        let r = ready.rotation.to_rotation_matrix();
        assert!(
            (r.matrix() - Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)))
                .abs()
                .max()
                < 1e-9
        );
    }

    #[test]
    fn jacobian_is_the_derivative_of_the_tool_pose() {
        let arm = Panda::with_payload(&HAND, tcp_in_link7());
        let mut rng = Rng::new(2);
        let h = 1e-6;
        for _ in 0..20 {
            let q = random_q(&mut rng);
            let j = arm.jacobian(&q);
            for i in 0..DOF {
                let (qp, qm) = (q + JointVector::ith(i, h), q - JointVector::ith(i, h));
                let (tp, tm) = (arm.tool_pose(&qp), arm.tool_pose(&qm));
                let dv = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                let dw = (tp.rotation * tm.rotation.conjugate()).scaled_axis() / (2.0 * h);
                // Central differences: O(h^2) ~ 1e-12 truncation, rounding ~ 1e-16 / h = 1e-10.
                assert!((dv - j.fixed_view::<3, 1>(0, i)).norm() < 1e-8);
                assert!((dw - j.fixed_view::<3, 1>(3, i)).norm() < 1e-8);
            }
        }
    }

    #[test]
    fn ik_reaches_a_pose_it_was_given() {
        let arm = Panda::with_payload(&HAND, tcp_in_link7());
        let mut rng = Rng::new(6);
        let q_true = JointVector::from_row_slice(&Q_READY)
            + JointVector::from_fn(|_, _| rng.uniform_in(-0.3, 0.3));
        let target = arm.tool_pose(&q_true);
        let q = arm
            .ik(&target, &JointVector::from_row_slice(&Q_READY))
            .unwrap();
        let got = arm.tool_pose(&q);
        assert!((got.translation.vector - target.translation.vector).norm() < 1e-8);
        assert!((got.rotation * target.rotation.conjugate()).angle() < 1e-8);
    }
}
