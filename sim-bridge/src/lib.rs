//! # ergodic-sim-bridge
//!
//! A simulated Franka Emika Panda doing sensorless peg-in-hole insertion (paper section VI):
//! a torque-controlled arm holding a peg with an unknown grasp error explores the 6D pose of
//! its end effector under a Cartesian impedance controller, with no force sensing.
//!
//! The arm and the world:
//! - [`panda`]: the controller's model of the arm (DH kinematics, limits, identified inertial
//!   parameters, Jacobian, inverse kinematics); [`dynamics`]: its RNEA gravity, Coriolis,
//!   mass matrix and operational-space inertia.
//! - [`geometry`]: the peg and the benchmark's hole, and where a tip is relative to the bore.
//! - [`scene`]: the physics, a rapier3d-f64 multibody with the peg and the hole, with every
//!   non-default rapier setting and its reason in one config.
//! - [`grasp`]: grasp errors, synthetic demonstrations, the fitted reference and the session.
//! - [`impedance`]: the Cartesian impedance law of section VI-B, evaluated at 1 kHz.
//! - [`safety`]: the watchdog between the daemon and the arm (stale, non-finite, outside).
//! - [`disturbances`]: what a real arm adds, each off by default: encoder noise, torque
//!   noise, a command delay (and, in [`scene`], a heavier peg than the model's).
//!
//! A trial and its policies:
//! - [`trial`]: one insertion trial (the 1 kHz loop, a policy at 100 Hz), the policy trait,
//!   and the trial's true grasp ([`trial::TrueGrasp`]), which only the trial runner reads.
//! - [`closed_loop`]: the online controller through `ergodicd`, the bridge's heart, on its
//!   [`leash`] and with its [`plunge`].
//! - [`policies`]: the policies without a daemon (open loop, sampling, scripted).
//!
//! The command:
//! - [`cli`]: the `sim-bridge trials` flags, validated into a [`cli::Config`].
//! - [`run`]: one run (reference, session, trials); [`report`]: Table IV, CSVs, diagnoses;
//!   [`failure`]: why a trial failed, sorted by kind.
//! - [`views`]: the trial in Rerun (arm, peg, hole, paths, reference, depth) and the
//!   demo's blueprint.
//!
//! Determinism: rapier is deterministic on one platform and every computation here is
//! sequential, so a scripted run gives the same bits twice.

pub mod cli;
pub mod closed_loop;
pub mod disturbances;
pub mod dynamics;
pub mod failure;
pub mod geometry;
pub mod grasp;
pub mod impedance;
pub mod leash;
pub mod panda;
pub mod plunge;
pub mod policies;
pub mod report;
pub mod run;
pub mod safety;
pub mod scene;
pub mod trial;
pub mod views;
