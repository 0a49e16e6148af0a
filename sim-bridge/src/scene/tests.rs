//! The physics against the controller's model: a pose held with gravity torques does not
//! drift, rapier accelerates and places link 7 as the model says, impedance converges, and
//! the peg meets the hole as the geometry says (slides in aligned, rests 5 mm off, jams tilted).
#![allow(clippy::unwrap_used, clippy::expect_used)]
use super::*;
use crate::impedance::{Gains, Impedance};
use crate::panda::{Q_READY, TAU_MAX};
use ergodic_engine::rng::Rng;

fn ready() -> JointVector {
    JointVector::from_row_slice(&Q_READY)
}

/// The joint configuration that puts the nominal tip at `tip`.
fn arm_at(g: &Geometry, tip: &Isometry3<f64>) -> JointVector {
    g.controller_model().ik(tip, &ready()).expect("reachable")
}

#[test]
fn a_pose_held_with_gravity_torques_does_not_drift() {
    // tau = g(q) + c(q, 0) = g(q) from the controller's model, with the same payload as
    // the physics (no grasp error). Any mismatch in kinematics, inertials, the torque
    // mapping or rapier's damping would accelerate the arm: 1e-3 N m of error on the wrist
    // (~0.02 kg m^2) gives ~0.05 rad/s^2, 0.1 rad in 2 s. What remains is rounding
    // (measured 3e-14 rad); the bound, 1e-9 rad over 2 s, is 1e8 times below a 1e-3 N m
    // error and leaves rounding four orders of magnitude.
    let g = Geometry::default();
    let model = g.controller_model();
    let mut rng = Rng::new(11);
    for trial in 0..3 {
        let q0 = if trial == 0 {
            ready()
        } else {
            ready() + JointVector::from_fn(|_, _| rng.uniform_in(-0.5, 0.5))
        };
        // The rigid grasp: a compliant peg is a separate body whose spring sags under
        // gravity, which the model (a rigid peg) does not have.
        let mut scene =
            Scene::new(&SceneConfig::rigid_grasp(), &g, &Isometry3::identity(), &q0).unwrap();
        let mut drift: f64 = 0.0;
        for _ in 0..2000 {
            let (q, qd) = scene.joints();
            scene.step(&(model.gravity(&q) + model.coriolis(&q, &qd)));
            drift = drift.max((scene.joints().0 - q0).abs().max());
        }
        assert!(drift < 1e-9, "configuration {trial}: drift {drift:e} rad");
    }
}

#[test]
fn without_gravity_torques_the_arm_falls() {
    // The converse, so the hold above cannot pass by a frozen simulation.
    let g = Geometry::default();
    let mut scene = Scene::new(
        &SceneConfig::default(),
        &g,
        &Isometry3::identity(),
        &ready(),
    )
    .unwrap();
    for _ in 0..200 {
        scene.step(&JointVector::zeros());
    }
    assert!((scene.joints().0 - ready()).abs().max() > 1e-2);
}

#[test]
fn rapier_accelerates_as_the_model_says() {
    // tau = M qdd + c + g for a chosen qdd at a moving state: after one short step the
    // velocity change over dt must be qdd. rapier integrates the Coriolis term
    // semi-implicitly, so the error is O(dt): at dt = 1e-5 s and |qd| ~ 1 rad/s, ~1e-4
    // relative (measured 0.6-2.6e-4); the bound is 1e-3 of |qdd|.
    let g = Geometry::default();
    let model = g.controller_model();
    // The rigid grasp: with a compliant one the peg's inertia reaches link 7 only through
    // the grasp's spring, not within one 10 us step.
    let config = SceneConfig {
        dt: 1e-5,
        ..SceneConfig::rigid_grasp()
    };
    let mut rng = Rng::new(12);
    for _ in 0..5 {
        let q = ready() + JointVector::from_fn(|_, _| rng.uniform_in(-0.4, 0.4));
        let qd = JointVector::from_fn(|_, _| rng.uniform_in(-1.0, 1.0));
        let qdd = JointVector::from_fn(|_, _| rng.uniform_in(-2.0, 2.0));
        let mut scene = Scene::new(&config, &g, &Isometry3::identity(), &q).unwrap();
        scene.set_joints(&q, &qd);
        let tau = model.mass_matrix(&q) * qdd + model.coriolis(&q, &qd) + model.gravity(&q);
        scene.step(&tau);
        let got = (scene.joints().1 - qd) / config.dt;
        assert!(
            (got - qdd).abs().max() < 1e-3 * qdd.abs().max(),
            "{got} vs {qdd}"
        );
    }
}

#[test]
fn the_physics_link7_sits_where_the_model_says() {
    let g = Geometry::default();
    let q = ready();
    let scene = Scene::new(&SceneConfig::default(), &g, &Isometry3::identity(), &q).unwrap();
    let model = g.controller_model();
    let a = scene.link7_pose();
    let b = model.link_frames(&q)[DOF - 1];
    assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
    assert!((a.rotation * b.rotation.conjugate()).angle() < 1e-12);
}

/// Runs the impedance law at every physics step towards `target(t)` for `seconds`.
fn run(
    scene: &mut Scene,
    ctl: &Impedance,
    seconds: f64,
    target: impl Fn(f64) -> Isometry3<f64>,
) -> usize {
    let mut saturated = 0;
    let steps = (seconds / 1e-3).round() as usize;
    for _ in 0..steps {
        let (q, qd) = scene.joints();
        let cmd = ctl.torque(&q, &qd, &target(scene.time()));
        saturated += usize::from(cmd.saturated());
        assert!(cmd.tau.iter().zip(TAU_MAX).all(|(t, m)| t.abs() <= m));
        scene.step(&cmd.tau);
    }
    saturated
}

#[test]
fn impedance_control_converges_to_a_nearby_pose() {
    // Free space, 4 cm and 8 degrees away. With the model matching the physics the steady
    // state has no error but the solver's; after 3 s (Kp/Kd gives a time constant of
    // ~0.1-0.3 s with the arm's ~3-10 kg apparent mass) 0.5 mm and 0.1 degree.
    let g = Geometry::default();
    let start = g.tip_in_hole(-0.10);
    let q0 = arm_at(&g, &start);
    let mut scene = Scene::new(&SceneConfig::default(), &g, &Isometry3::identity(), &q0).unwrap();
    let ctl = Impedance::new(g.controller_model(), Gains::default(), q0);
    let target = Isometry3::from_parts(
        Translation3::from(start.translation.vector + Vector3::new(0.03, -0.02, 0.0173)),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.1, -0.08, 0.06)) * start.rotation,
    );
    run(&mut scene, &ctl, 3.0, |_| target);
    let model = g.controller_model();
    let got = model.tool_pose(&scene.joints().0);
    let dp = (got.translation.vector - target.translation.vector).norm();
    let dr = (got.rotation * target.rotation.conjugate()).angle();
    assert!(dp < 5e-4, "position error {dp} m");
    assert!(dr < 0.1f64.to_radians(), "orientation error {dr} rad");
}

#[test]
fn an_aligned_peg_slides_to_full_depth() {
    // Start 2 cm above the mouth, move the desired tip down at 2 cm/s to 10 mm past the
    // bottom: the impedance pushes ~5 N at the end. The peg must reach the floor (47 mm)
    // within 0.5 mm: the polygonal bore circumscribes the nominal circle, so nothing but
    // friction holds it back.
    let g = Geometry::default();
    let q0 = arm_at(&g, &g.tip_in_hole(-0.02));
    let mut scene = Scene::new(&SceneConfig::default(), &g, &Isometry3::identity(), &q0).unwrap();
    let ctl = Impedance::new(g.controller_model(), Gains::default(), q0);
    let t0 = std::time::Instant::now();
    run(&mut scene, &ctl, 5.0, |t| {
        g.tip_in_hole((-0.02 + 0.02 * t).min(g.bore_depth + 0.01))
    });
    let wall = t0.elapsed().as_secs_f64();
    let depth = g
        .insertion_depth(&scene.peg_tip().translation.vector)
        .expect("inside the bore");
    eprintln!(
        "aligned insertion: depth {:.2} mm, {:.1}x real time",
        depth * 1e3,
        scene.time() / wall
    );
    assert!(depth > g.bore_depth - 5e-4, "depth {depth}");
    assert!(depth < g.bore_depth + 1e-4, "through the floor: {depth}");
}

/// Pushes the peg `off` the axis 20 mm below the surface (~10 N) for 4 s; returns the
/// contact count, the worst penetration of the plate after the first second and the tip's
/// height above the surface at the end.
fn press_off_axis(config: &SceneConfig, off: Vector3<f64>) -> (usize, f64, f64) {
    let g = Geometry::default();
    let above = g.tip_in_hole(-0.02);
    let q0 = arm_at(&g, &(Translation3::from(off) * above));
    let mut scene = Scene::new(config, &g, &Isometry3::identity(), &q0).unwrap();
    let ctl = Impedance::new(g.controller_model(), Gains::default(), q0);
    let mut worst: f64 = 0.0;
    let steps = 4000;
    for k in 0..steps {
        let (q, qd) = scene.joints();
        let t = scene.time();
        let target = Translation3::from(off) * g.tip_in_hole((-0.02 + 0.02 * t).min(0.02));
        scene.step(&ctl.torque(&q, &qd, &target).tau);
        if k > 1000 {
            worst = worst.max(scene.surface_penetration());
        }
    }
    let tip = scene.peg_tip().translation.vector;
    (scene.peg_contacts(), worst, tip.z - g.hole_top.z)
}

#[test]
fn a_peg_5mm_off_rests_on_the_surface() {
    // 5 mm off the axis the peg's face overlaps the plate; pushing 20 mm below the surface
    // (~10 N) must leave it on the surface, penetrating less than 0.03 mm (measured 2e-3 mm),
    // not in the bore. The rigid grasp: with the compliant one a small offset along the
    // fingers' soft axis tips the peg into the bore (measured: 3 mm enters, 5 and 7 mm do
    // not), which is what the compliance is for.
    let (contacts, worst, height) =
        press_off_axis(&SceneConfig::rigid_grasp(), Vector3::new(0.005, 0.0, 0.0));
    eprintln!("rigid, 5 mm off: penetration {worst} m, tip {height} m");
    assert!(contacts > 0, "the peg is not touching anything");
    assert!(worst < 3e-5, "penetration {worst} m");
    assert!(height.abs() < 1e-3, "tip {height} m from the surface");
    // Compliant, 10 mm off along world x (the tip frame's x: the soft axis turns the tip
    // along it): the peg stays on the surface, and still (measured 1.5e-5 m of penetration,
    // 3e-6 m of height; with rapier's 4 solver iterations it hopped 1-5 mm at about 10 Hz).
    let (contacts, worst, height) =
        press_off_axis(&SceneConfig::default(), Vector3::new(0.010, 0.0, 0.0));
    eprintln!("compliant, 10 mm off: penetration {worst} m, tip {height} m");
    assert!(contacts > 0, "the peg is not touching anything");
    assert!(worst < 3e-5, "penetration {worst} m");
    assert!(height.abs() < 1e-3, "tip {height} m from the surface");
}

#[test]
fn a_compliant_grasp_lets_the_bore_straighten_a_tilted_peg() {
    // The peg held 4 degrees off about the fingers' closing axis (TCP y, the soft one), the
    // desired pose putting the actual tip on the bore's axis but not correcting the tilt:
    // rigidly held, no insertion past ~14.5 mm is possible from 4 degrees (the jam test's
    // closed form; 2.7 degrees is the limit for 20 mm); with the compliant grasp the chamfer
    // and the wall turn the peg in the fingers and it reaches 30 mm. The arm's desired pose
    // stays straight: it is the one that would be right for an untilted peg.
    let g = Geometry::default();
    let error = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 4f64.to_radians()),
    );
    // The nominal tip, pointing straight down, that puts the actual tip at `depth` on the
    // axis (the tilt uncorrected).
    let target = |depth: f64| {
        let nominal = g.tip_in_hole(depth);
        let actual = nominal * error;
        Translation3::from(nominal.translation.vector - actual.translation.vector) * nominal
    };
    let depth_after = |config: &SceneConfig| {
        let q0 = arm_at(&g, &target(-0.02));
        let mut scene = Scene::new(config, &g, &error, &q0).unwrap();
        let ctl = Impedance::new(g.controller_model(), Gains::default(), q0);
        run(&mut scene, &ctl, 4.0, |t| {
            target((-0.02 + 0.02 * t).min(0.04))
        });
        let tip = scene.peg_tip().translation.vector;
        (tip.z - g.hole_top.z, scene.grasp_deflection())
    };
    let (rigid, none) = depth_after(&SceneConfig::rigid_grasp());
    let (compliant, turned) = depth_after(&SceneConfig::default());
    assert_eq!(none, 0.0);
    assert!(rigid > -0.02, "rigid grasp: tip {rigid} m below the mouth");
    assert!(
        compliant < -0.03,
        "compliant grasp: tip {compliant} m below the mouth"
    );
    assert!(
        turned > 1f64.to_radians(),
        "turned {turned} rad in the fingers"
    );
}

#[test]
fn a_rigidly_held_tilted_peg_jams_where_the_geometry_says() {
    // Held rigidly at a tilt and pushed down its axis, the peg wedges between the bottom
    // face's low edge on one wall and its side on the chamfer's lower edge across: the tip
    // stops at depth (2 R - 2 r cos t) / tan t - r sin t + chamfer (a two-point contact,
    // at the tilt measured at the end: the wall's moment turns the impedance-held arm by
    // 0.1-0.2 degrees). Within 0.1 mm (a quarter of the clearance; measured 0.01-0.03 mm):
    // rapier's default contact softness lets it 0.4-0.7 mm deeper, into the wall.
    let g = Geometry::default();
    for deg in [3.0f64, 4.0, 6.0] {
        let error = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), deg.to_radians()),
        );
        // The nominal tip that puts the actual one at `depth` on the axis, tilt uncorrected.
        let target = |depth: f64| {
            let nominal = g.tip_in_hole(depth);
            let actual = nominal * error;
            Translation3::from(nominal.translation.vector - actual.translation.vector) * nominal
        };
        let q0 = arm_at(&g, &target(-0.02));
        let mut scene = Scene::new(&SceneConfig::rigid_grasp(), &g, &error, &q0).unwrap();
        let ctl = Impedance::new(g.controller_model(), Gains::default(), q0);
        let mut worst: f64 = 0.0;
        for _ in 0..4000 {
            let (q, qd) = scene.joints();
            let t = scene.time();
            let cmd = ctl.torque(&q, &qd, &target((-0.02 + 0.02 * t).min(0.04)));
            scene.step(&cmd.tau);
            worst = worst.max(scene.peg_penetration());
        }
        let (_, depth, tilt) = crate::geometry::tip_relative_to_hole(&g, &scene.peg_tip());
        let t = tilt.to_radians();
        let (r, rb) = (g.peg_radius, g.bore_radius);
        let jam = (2.0 * rb - 2.0 * r * t.cos()) / t.tan() - r * t.sin() + g.chamfer;
        eprintln!(
            "{deg} degrees: jammed {:.2} mm deep at {tilt:.2} degrees, closed form {:.2} mm",
            depth * 1e3,
            jam * 1e3
        );
        assert!(
            (depth - jam).abs() < 1e-4,
            "{deg} degrees: tip {depth} m deep at {tilt} degrees, the geometry says {jam} m"
        );
        assert!(worst < 1e-5, "{deg} degrees: {worst} m into the hole");
    }
}

#[test]
fn a_heavier_peg_reaches_the_rapier_body() {
    // `peg_mass_scale` 1.1: the body rapier moves with the peg (the peg's own body with the
    // compliant grasp, link 7 with the rigid one) gains a tenth of the peg's mass, and the
    // peg's own inertia grows by the same factor (the controller's model is built from the
    // geometry alone and is not told). The peg is 0.123 kg; 1e-12 relative is rounding.
    let g = Geometry::default();
    let e = Isometry3::identity();
    let peg = g.peg_inertial(&e).mass;
    let body = |grasp: &GraspModel, scale: f64| {
        let config = SceneConfig {
            grasp: grasp.clone(),
            peg_mass_scale: scale,
            ..SceneConfig::default()
        };
        let mut scene = Scene::new(&config, &g, &e, &ready()).unwrap();
        scene.step(&JointVector::zeros());
        let h = scene.peg_body.map_or(scene.links[DOF - 1], |(h, _)| h);
        let b = &scene.world.bodies[h];
        (
            b.mass(),
            nv(b.mass_properties().local_mprops.principal_inertia()),
        )
    };
    let (m1, i1) = body(&GraspModel::default(), 1.0);
    let (m2, i2) = body(&GraspModel::default(), 1.1);
    assert!((m1 / peg - 1.0).abs() < 1e-12, "{m1} against {peg}");
    assert!((m2 / m1 - 1.1).abs() < 1e-12, "{m2} / {m1}");
    for k in 0..3 {
        assert!((i2[k] / i1[k] - 1.1).abs() < 1e-12, "{i1} {i2}");
    }
    let (r1, _) = body(&GraspModel::Rigid, 1.0);
    let (r2, _) = body(&GraspModel::Rigid, 1.1);
    assert!(((r2 - r1) / (0.1 * peg) - 1.0).abs() < 1e-12, "{r1} {r2}");
}
