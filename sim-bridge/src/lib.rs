//! # ergodic-sim-bridge
//!
//! A simulated Franka Emika Panda doing sensorless peg-in-hole insertion (paper section VI):
//! a torque-controlled arm holding a peg with an unknown grasp error explores the 6D pose of
//! its end effector under a Cartesian impedance controller, with no force sensing.
//!
//! - [`panda`]: the controller's model of the arm (DH kinematics, limits, identified inertial
//!   parameters, RNEA gravity/Coriolis/mass matrix, Jacobian, operational-space inertia).
//! - [`scene`]: the physics, a rapier3d-f64 multibody with a peg and the benchmark's hole,
//!   with every non-default rapier setting and its reason in one config.
//! - [`grasp`]: grasp errors, synthetic demonstrations, the fitted reference and the session.
//! - [`impedance`]: the Cartesian impedance law of section VI-B, evaluated at 1 kHz.
//! - [`safety`]: the watchdog between the daemon and the arm (stale, non-finite, outside).
//! - [`trial`]: one insertion trial per strategy (closed loop, open loop, sampling).
//! - [`views`]: the trial in Rerun (arm, peg, hole, paths, reference, depth) and the
//!   demo's blueprint.
//!
//! Determinism: rapier is deterministic on one platform and every computation here is
//! sequential, so a scripted run gives the same bits twice.

pub mod dynamics;
pub mod geometry;
pub mod grasp;
pub mod impedance;
pub mod leash;
pub mod panda;
pub mod plunge;
pub mod policies;
pub mod safety;
pub mod scene;
pub mod trial;
pub mod views;
