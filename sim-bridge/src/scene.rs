//! The physics: the Panda as a rapier3d-f64 multibody (reduced coordinates) driven by joint
//! torques under gravity, a cylindrical peg held in the hand at the trial's grasp error (by
//! default through a compliant grasp that lets it turn in the fingers, [`GraspModel`]), and
//! the Siemens-gear-benchmark hole as a compound of convex sectors with a chamfer.
//!
//! Every rapier setting that differs from its default is in [`SceneConfig`] with the reason.
//! The arm's links carry no colliders: only the peg touches the hole (the fingers and links
//! never come near it in this task).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d_f64::prelude::*;

use crate::geometry::{Geometry, PEG_DENSITY};
use crate::panda::{self, DOF, JointVector};

/// How the fingers hold the peg in the physics. The controller's model always believes the
/// peg is rigid at the nominal grasp ([`Geometry::controller_model`]); this is only what the
/// simulated world does.
#[derive(Debug, Clone, PartialEq)]
pub enum GraspModel {
    /// The peg is welded to link 7 at the grasp error (its mass in link 7's mass properties):
    /// the dynamics then match the controller's model exactly, which the tests of the
    /// model (gravity hold, accelerations) need.
    Rigid,
    /// The peg is its own rigid body (aluminium, its own mass and inertia) held at the
    /// point between the fingertips (the TCP) by a joint that locks translation and has an
    /// angular spring-damper about each TCP axis, rest pose the grasp error.
    ///
    /// Translation is locked: two fingers at up to 70 N (the Franka Hand's continuous force)
    /// and dry friction 0.3 hold ~40 N along the peg, eight times the 5 N the leashed
    /// impedance presses with. Rotation is not: a cylinder pinched between two fingertips
    /// turns about the axis through the two contacts (the fingers' closing axis, TCP y)
    /// against only the torsional friction and the pads' shear compliance (a soft-finger
    /// contact of a few mm radius carries at most (2/3) mu F a ~ 0.05-0.1 N m per finger),
    /// so that axis is soft; tilting across the pads (about TCP x) compresses the line
    /// contacts along the pads' ~2 cm and is stiffer; turning about the peg's own axis does
    /// not move a cylinder's surface. These stiffnesses are estimates of that mechanism,
    /// not measurements of a Franka Hand.
    Compliant {
        /// Rotational stiffness about the TCP's x, y, z axes, N m/rad.
        stiffness: [f64; 3],
        /// Rotational damping about the same axes, N m s/rad.
        damping: [f64; 3],
    },
}

/// [`GraspModel::default`]'s stiffness about the TCP's x, y, z, N m/rad.
pub const GRASP_STIFFNESS: [f64; 3] = [20.0, 2.0, 2.0];
/// [`GraspModel::default`]'s damping, N m s/rad.
pub const GRASP_DAMPING: [f64; 3] = [0.1, 0.03, 0.03];

impl Default for GraspModel {
    /// 20 N m/rad across the pads, 2 N m/rad about the closing axis and the peg's axis:
    /// the 0.3 N m that 5 N at the peg's tip (6 cm below the fingertips) exerts turns it
    /// 0.9 and 8.6 degrees, so the chamfer and the bore's wall can straighten a tilted peg,
    /// which with the arm's 80 N m/rad alone they cannot (0.2 degrees). Damping ~critical
    /// for the peg's 1.2e-4 kg m^2 about the fingertips (0.1 and 0.03 N m s/rad).
    fn default() -> Self {
        Self::Compliant {
            stiffness: GRASP_STIFFNESS,
            damping: GRASP_DAMPING,
        }
    }
}

impl GraspModel {
    /// A compliant grasp with `stiffness` (N m/rad about the TCP's x, y, z) and damping
    /// that keeps the default's ratio to critical (`c ~ sqrt(k)`).
    pub fn with_stiffness(stiffness: [f64; 3]) -> Self {
        let (k0, c0) = (GRASP_STIFFNESS, GRASP_DAMPING);
        Self::Compliant {
            stiffness,
            damping: std::array::from_fn(|i| c0[i] * (stiffness[i] / k0[i]).sqrt()),
        }
    }
}

/// Rapier settings, each with the reason it is not the default.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// Physics step, s: 1 kHz, the rate libfranka's torque loop runs at; the impedance law
    /// is evaluated at every step (a 100 Hz zero-order hold of the torque oscillates).
    pub dt: f64,
    /// Off: a recycled contact keeps points up to `contact_recycle_distance` (5 cm by default)
    /// stale, far more than the 0.445 mm radial clearance, so the peg jams on phantom contacts.
    pub contact_recycling: bool,
    /// 0: a skin is a margin added around each collider, and any skin of the order of the
    /// clearance closes the gap between peg and bore.
    pub contact_skin: f64,
    /// 0 on every joint: rapier gives each multibody joint 0.1 N m s/rad of damping by default,
    /// a torque the controller's model does not have (it would fight the impedance law and
    /// bias the gravity hold).
    pub joint_damping: f64,
    /// Friction coefficient peg/hole (aluminium on aluminium, dry ~ 0.3-0.6; lubricated lower).
    pub friction: f64,
    /// The contacts' softness, natural frequency (Hz) and damping ratio, for the peg against
    /// the hole (rapier's `static_contact_softness`, also used for `contact_softness`).
    /// Rapier's defaults (60 Hz, damping ratio 10, against a fixed body) let a tilted peg go
    /// 0.4-0.7 mm deeper than the geometry admits, and in the closed loop a jammed peg sank
    /// 0.5 mm into the bore's wall (more than the 0.445 mm clearance) and crept in at 7-9
    /// degrees; 1 kHz holds a jam where the closed form puts it, within 0.03 mm.
    pub contact_softness: (f64, f64),
    /// Solver iterations per step: 8. With rapier's 4 the light peg, held by the compliant
    /// grasp's joint between the arm and the plate, hops 1-5 mm at about 10 Hz while pressed
    /// onto the surface; 8 hold it within 0.03 mm.
    pub solver_iterations: usize,
    /// How the fingers hold the peg (the simulated world's, not the controller's model).
    pub grasp: GraspModel,
    /// The simulated peg's mass and inertia are this many times the nominal aluminium
    /// peg's (`--peg-mass-scale`); the controller's model keeps the nominal peg. 1 by default.
    pub peg_mass_scale: f64,
}

impl SceneConfig {
    /// The default with the peg welded to the hand (dynamics identical to the model's).
    pub fn rigid_grasp() -> Self {
        Self {
            grasp: GraspModel::Rigid,
            ..Self::default()
        }
    }
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            dt: 1e-3,
            contact_recycling: false,
            contact_skin: 0.0,
            joint_damping: 0.0,
            friction: 0.3,
            contact_softness: (1000.0, 10.0),
            solver_iterations: 8,
            grasp: GraspModel::default(),
            peg_mass_scale: 1.0,
        }
    }
}

fn v(x: &Vector3<f64>) -> Vector {
    Vector::new(x.x, x.y, x.z)
}

fn nv(x: Vector) -> Vector3<f64> {
    Vector3::new(x.x, x.y, x.z)
}

/// Rotation taking x to z (rapier's revolute axis is its joint frame's x).
fn x_to_z() -> Pose {
    Pose::from_rotation(Rotation::from_axis_angle(
        Vector::Y,
        -std::f64::consts::FRAC_PI_2,
    ))
}

/// The simulated world.
pub struct Scene {
    world: PhysicsWorld,
    links: [RigidBodyHandle; DOF],
    joint: MultibodyJointHandle,
    peg: ColliderHandle,
    peg_tip_in_link7: Isometry3<f64>,
    /// The peg's own body, with a compliant grasp, and its pose in link 7 at rest.
    peg_body: Option<(RigidBodyHandle, Isometry3<f64>)>,
    geometry: Geometry,
    time: f64,
}

/// Why a scene could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The sector count is not a positive multiple of 8.
    #[error("geometry.sectors = {0}: must be a positive multiple of 8")]
    Sectors(usize),
    /// A sector of the hole is degenerate.
    #[error("hole sector {0} has no convex hull")]
    Hull(usize),
    /// Rapier refused the multibody.
    #[error("rapier refused joint {0} of the multibody")]
    Joint(usize),
}

impl Scene {
    /// Builds the arm at `q0` with the peg at grasp `error` (in the nominal peg-tip frame).
    pub fn new(
        config: &SceneConfig,
        geometry: &Geometry,
        error: &Isometry3<f64>,
        q0: &JointVector,
    ) -> Result<Self, SceneError> {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -panda::GRAVITY);
        let p = &mut world.integration_parameters;
        p.dt = config.dt;
        p.contact_recycling = config.contact_recycling;
        p.num_solver_iterations = config.solver_iterations;
        let (hz, zeta) = config.contact_softness;
        p.contact_softness = SpringCoefficients::new(hz, zeta);
        p.static_contact_softness = p.contact_softness;

        let base = world.bodies.insert(RigidBodyBuilder::fixed().build());
        let payload = match config.grasp {
            GraspModel::Rigid => geometry.payload_with(error, config.peg_mass_scale),
            GraspModel::Compliant { .. } => panda::HAND.transformed(&panda::hand_in_link7()),
        };
        let mut links = [base; DOF];
        let mut parent = base;
        let mut joint = None;
        for i in 0..DOF {
            let l = if i == DOF - 1 {
                panda::LINKS[i].combined(&payload)
            } else {
                panda::LINKS[i]
            };
            let m = &l.inertia;
            let inertia = Matrix::from_cols(
                Vector::new(m[(0, 0)], m[(1, 0)], m[(2, 0)]),
                Vector::new(m[(0, 1)], m[(1, 1)], m[(2, 1)]),
                Vector::new(m[(0, 2)], m[(1, 2)], m[(2, 2)]),
            );
            let props = MassProperties::with_inertia_matrix(v(&l.com), l.mass, inertia);
            let body = RigidBodyBuilder::dynamic()
                .additional_mass_properties(props)
                .can_sleep(false)
                .build();
            let h = world.bodies.insert(body);
            let fixed: Pose = panda::joint_transform(i, 0.0).into();
            let data = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(fixed * x_to_z())
                .local_frame2(x_to_z())
                .limits(JointAxis::AngX, [panda::Q_MIN[i], panda::Q_MAX[i]])
                .contacts_enabled(false)
                .build();
            let jh = world
                .multibody_joints
                .insert(parent, h, data, true)
                .ok_or(SceneError::Joint(i))?;
            joint = Some(jh);
            links[i] = h;
            parent = h;
        }
        let joint = joint.ok_or(SceneError::Joint(0))?;

        let peg_tip_in_link7 = geometry.nominal_tip_in_link7() * error;
        let peg_center = peg_tip_in_link7
            * Isometry3::from_parts(
                Translation3::new(0.0, 0.0, -geometry.peg_length / 2.0),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
            );
        let cylinder = ColliderBuilder::cylinder(geometry.peg_length / 2.0, geometry.peg_radius)
            .friction(config.friction)
            .contact_skin(config.contact_skin);
        let (peg, peg_body) = match &config.grasp {
            GraspModel::Rigid => {
                let c = cylinder
                    .position(peg_center.into())
                    .density(0.0) // its mass is in the link's mass properties (the payload)
                    .build();
                let h = world
                    .colliders
                    .insert_with_parent(c, links[DOF - 1], &mut world.bodies);
                (h, None)
            }
            GraspModel::Compliant { stiffness, damping } => {
                // Placed at its rest pose by `set_joints` below, once link 7 is where q0 puts it.
                let body = world
                    .bodies
                    .insert(RigidBodyBuilder::dynamic().can_sleep(false).build());
                let c = cylinder
                    .density(PEG_DENSITY * config.peg_mass_scale)
                    .build();
                let h = world
                    .colliders
                    .insert_with_parent(c, body, &mut world.bodies);
                let tcp = panda::tcp_in_link7();
                let mut joint = GenericJointBuilder::new(JointAxesMask::LIN_AXES)
                    .local_frame1(tcp.into())
                    .local_frame2((peg_center.inverse() * tcp).into())
                    .contacts_enabled(false);
                // Rapier's angular motor acts on sin(angle / 2) (the quaternion's vector
                // part), so a stiffness K N m/rad is 2 K on that error; damping acts on the
                // angular velocity directly. Force-based: the numbers are N m, not scaled by
                // the bodies' inertia.
                for (i, axis) in [JointAxis::AngX, JointAxis::AngY, JointAxis::AngZ]
                    .into_iter()
                    .enumerate()
                {
                    joint = joint
                        .motor_model(axis, MotorModel::ForceBased)
                        .motor_position(axis, 0.0, 2.0 * stiffness[i], damping[i]);
                }
                world
                    .impulse_joints
                    .insert(links[DOF - 1], body, joint.build(), true);
                (h, Some((body, peg_center)))
            }
        };

        let hole = world.bodies.insert(
            RigidBodyBuilder::fixed()
                .translation(v(&geometry.hole_top))
                .build(),
        );
        for c in hole_sectors(geometry)? {
            let c = c
                .friction(config.friction)
                .contact_skin(config.contact_skin)
                .build();
            world
                .colliders
                .insert_with_parent(c, hole, &mut world.bodies);
        }

        let mut scene = Self {
            world,
            links,
            joint,
            peg,
            peg_tip_in_link7,
            peg_body,
            geometry: geometry.clone(),
            time: 0.0,
        };
        if let Some((mb, _)) = scene.world.multibody_joints.get_mut(joint) {
            // The multibody learns that its root is fixed (7 dofs, not 6 + 7) here.
            mb.forward_kinematics(&scene.world.bodies, true);
            let n = mb.damping().len();
            *mb.damping_mut() = nalgebra::DVector::from_element(n, config.joint_damping);
        }
        scene.set_joints(q0, &JointVector::zeros());
        Ok(scene)
    }

    /// Puts the arm at `q` with velocity `qd` (no physics step); a compliant peg is put at
    /// its rest pose in the hand, moving with link 7.
    pub fn set_joints(&mut self, q: &JointVector, qd: &JointVector) {
        let now = self.joints();
        let bodies = &mut self.world.bodies;
        if let Some((mb, _)) = self.world.multibody_joints.get_mut(self.joint) {
            let mut disp = vec![0.0; mb.ndofs()];
            let mut vel = vec![0.0; mb.ndofs()];
            for i in 0..DOF {
                if let Some(link) = mb.link(i + 1) {
                    disp[link.assembly_id()] = q[i] - now.0[i];
                    vel[link.assembly_id()] = qd[i];
                }
            }
            mb.apply_displacements(&disp);
            mb.generalized_velocity_mut().copy_from_slice(&vel);
            mb.forward_kinematics(bodies, false);
            mb.update_rigid_bodies(bodies, true);
        }
        let Some((body, rest)) = self.peg_body else {
            return;
        };
        let Some(link7) = bodies.get(self.links[DOF - 1]) else {
            return;
        };
        let pose: Isometry3<f64> = (*link7.position()).into();
        let (w, com7, v7) = (link7.angvel(), link7.center_of_mass(), link7.linvel());
        if let Some(peg) = bodies.get_mut(body) {
            peg.set_position((pose * rest).into(), true);
            let com = peg.center_of_mass();
            peg.set_linvel(v7 + w.cross(com - com7), true);
            peg.set_angvel(w, true);
        }
    }

    /// Joint positions and velocities.
    pub fn joints(&self) -> (JointVector, JointVector) {
        let mut q = JointVector::zeros();
        let mut qd = JointVector::zeros();
        if let Some((mb, _)) = self.world.multibody_joints.get(self.joint) {
            for i in 0..DOF {
                if let Some(link) = mb.link(i + 1) {
                    q[i] = link.joint().coords()[3];
                }
            }
            for i in 0..DOF {
                if let Some(link) = mb.link(i + 1) {
                    qd[i] = mb.joint_velocity(link)[0];
                }
            }
        }
        (q, qd)
    }

    /// One physics step with joint torques `tau` applied (as equal and opposite torques about
    /// each joint's axis on the two links it joins).
    pub fn step(&mut self, tau: &JointVector) {
        for &h in &self.links {
            if let Some(b) = self.world.bodies.get_mut(h) {
                b.reset_torques(false);
            }
        }
        for i in 0..DOF {
            let Some(child) = self.world.bodies.get(self.links[i]) else {
                continue;
            };
            let pose: Isometry3<f64> = (*child.position()).into();
            let axis = pose.rotation * Vector3::z() * tau[i];
            if let Some(b) = self.world.bodies.get_mut(self.links[i]) {
                b.add_torque(v(&axis), true);
            }
            if i > 0
                && let Some(b) = self.world.bodies.get_mut(self.links[i - 1])
            {
                b.add_torque(v(&-axis), true);
            }
        }
        self.world.step();
        self.time += self.world.integration_parameters.dt;
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The actual peg tip (with the grasp error and, with a compliant grasp, as far as the
    /// peg has turned in the fingers), world frame.
    pub fn peg_tip(&self) -> Isometry3<f64> {
        match self.peg_body {
            Some((body, rest)) => self.body_pose(body) * rest.inverse() * self.peg_tip_in_link7,
            None => self.link7_pose() * self.peg_tip_in_link7,
        }
    }

    /// How far the peg has turned in the fingers from its grasp, rad (0 with a rigid grasp).
    pub fn grasp_deflection(&self) -> f64 {
        match self.peg_body {
            Some((body, rest)) => {
                let at_rest = self.link7_pose() * rest;
                (self.body_pose(body).rotation * at_rest.rotation.conjugate()).angle()
            }
            None => 0.0,
        }
    }

    fn body_pose(&self, h: RigidBodyHandle) -> Isometry3<f64> {
        self.world
            .bodies
            .get(h)
            .map(|b| (*b.position()).into())
            .unwrap_or_else(Isometry3::identity)
    }

    /// Link 7's pose as rapier has it.
    pub fn link7_pose(&self) -> Isometry3<f64> {
        self.world
            .bodies
            .get(self.links[DOF - 1])
            .map(|b| (*b.position()).into())
            .unwrap_or_else(Isometry3::identity)
    }

    /// How far the peg's bottom face is below the plate's top surface, m (0 if above). Only
    /// meaningful where the peg is over the plate, not the bore.
    pub fn surface_penetration(&self) -> f64 {
        let tip = self.peg_tip();
        let axis = tip.rotation * Vector3::z();
        let low =
            tip.translation.z - self.geometry.peg_radius * (1.0 - axis.z * axis.z).max(0.0).sqrt();
        (self.geometry.hole_top.z - low).max(0.0)
    }

    /// Number of contact points between the peg and the hole right now.
    pub fn peg_contacts(&self) -> usize {
        self.world
            .narrow_phase
            .contact_pairs_with(self.peg)
            .map(|p| p.manifolds().iter().map(|m| m.points.len()).sum::<usize>())
            .sum()
    }

    /// The deepest overlap between the peg and the hole right now, m (0 without contact):
    /// how far the solver's soft contacts let the peg into the plate, which a rigid peg
    /// could not enter at all.
    pub fn peg_penetration(&self) -> f64 {
        self.world
            .narrow_phase
            .contact_pairs_with(self.peg)
            .flat_map(|p| p.manifolds().iter())
            .flat_map(|m| m.points.iter())
            .map(|c| -c.dist)
            .fold(0.0, f64::max)
    }

    /// The geometry.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }
}

/// Link 7's world pose `link7` as a position and the rapier vector helpers, for tests.
pub fn to_nalgebra(x: Vector) -> Vector3<f64> {
    nv(x)
}

/// The plate with its bore, in the hole body's frame (origin at the bore's mouth): `sectors`
/// convex wedges whose inner faces circumscribe the bore's circle (so the clearance is never
/// less than nominal) and whose outer faces lie on the plate's square edge, each with a
/// 45-degree chamfer at the mouth, and a floor at the bore's bottom.
fn hole_sectors(g: &Geometry) -> Result<Vec<ColliderBuilder>, SceneError> {
    let n = g.sectors;
    if n == 0 || !n.is_multiple_of(8) {
        return Err(SceneError::Sectors(n));
    }
    let step = std::f64::consts::TAU / n as f64;
    // Inner vertices at r / cos(step/2): the flat inner faces are then tangent to the bore circle.
    let r_in = g.bore_radius / (step / 2.0).cos();
    let r_ch = (g.bore_radius + g.chamfer) / (step / 2.0).cos();
    let h = g.plate_half_width;
    let depth = g.bore_depth;
    let on_square = |theta: f64| {
        let (s, c) = theta.sin_cos();
        let k = h / c.abs().max(s.abs());
        (k * c, k * s)
    };
    let mut out = Vec::with_capacity(n + 1);
    for i in 0..n {
        let mut pts = Vec::with_capacity(10);
        for theta in [i as f64 * step, (i + 1) as f64 * step] {
            let (s, c) = theta.sin_cos();
            let (ox, oy) = on_square(theta);
            pts.push(Vector::new(r_in * c, r_in * s, -depth));
            pts.push(Vector::new(r_in * c, r_in * s, -g.chamfer));
            pts.push(Vector::new(r_ch * c, r_ch * s, 0.0));
            pts.push(Vector::new(ox, oy, 0.0));
            pts.push(Vector::new(ox, oy, -depth));
        }
        out.push(ColliderBuilder::convex_hull(&pts).ok_or(SceneError::Hull(i))?);
    }
    let floor = 0.01;
    out.push(
        ColliderBuilder::cuboid(h, h, floor / 2.0).translation(Vector::new(
            0.0,
            0.0,
            -depth - floor / 2.0,
        )),
    );
    Ok(out)
}

#[cfg(test)]
mod tests;
