//! What a trial looks like in Rerun: the arm, the peg and the hole in 3D with the actual and
//! desired end-effector paths, the reference (demonstrations and the GMM's ellipsoids) in
//! position space and in the orientation's tangent space, and the insertion's time series.
//!
//! Entities, under `sim/`:
//! - `world/panda` (capsules between the joints), `world/peg` (cylinder), `world/hole`
//!   (the plate's outline and the bore's rims and walls), `world/ee` (the end-effector's axes);
//! - `world/path/actual`, `world/path/desired` (line strips), `world/path/frames` (axes every
//!   0.25 s along the actual path);
//! - `world/reference/demos` (points, green inside the bore) and `world/reference/gmm`
//!   (2-sigma ellipsoids of the position block);
//! - `orientation/...`: the same for the tangent-space block (rad), with `path/actual` and
//!   `path/desired`;
//! - `depth_mm`, `lateral_mm`, `round_trip_ms`: time series; `log`: one line per trial.
//!
//! Timelines: `step` (policy ticks over the whole run) and `time` (simulated seconds since
//! the trial began, the daemon's `time` for the same session).

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

use crate::geometry::Geometry;
use crate::grasp::Reference;
use crate::panda::DOF;

/// Points kept per path (older ones scroll off).
pub const PATH_POINTS: usize = 4000;
/// Paths are logged whole every this many ticks.
pub const PATH_EVERY: u64 = 10;
/// The arm, the peg and the end-effector's axes are logged every this many ticks (25 Hz).
pub const POSE_EVERY: u64 = 4;
/// An orientation frame is left along the path every this many ticks.
pub const FRAME_EVERY: u64 = 25;

/// One thing to show.
// Ticks are nearly every frame: boxing the large variant would allocate once per tick.
#[allow(clippy::large_enum_variant)]
pub enum SimFrame {
    /// The scene and the reference, once per run.
    Setup {
        /// Peg and hole.
        geometry: Geometry,
        /// The fitted reference.
        reference: Box<Reference>,
        /// Which demonstrations had the peg inside the bore.
        inside: Vec<bool>,
    },
    /// A trial begins.
    Trial {
        /// Trial number, from 0.
        n: usize,
        /// Policy ticks before this trial.
        step: u64,
        /// The grasp error, `[dx, dy, dz, rx, ry, rz]` (m, rad).
        grasp: [f64; 6],
    },
    /// One policy tick.
    Tick(Tick),
    /// A trial ended.
    Outcome {
        /// Trial number.
        n: usize,
        /// Simulated seconds to insertion, on success.
        time_s: Option<f64>,
    },
}

/// The state of the simulation at one policy tick.
#[derive(Debug, Clone)]
pub struct Tick {
    /// Policy ticks since the run began.
    pub step: u64,
    /// Simulated seconds since the trial began.
    pub t: f64,
    /// Base -> links 1..7, from the measured joints.
    pub links: [Isometry3<f64>; DOF],
    /// The observed end-effector (nominal tip) pose.
    pub observed: Isometry3<f64>,
    /// The desired pose the impedance controller tracks.
    pub desired: Isometry3<f64>,
    /// The actual peg tip (with the grasp error).
    pub peg_tip: Isometry3<f64>,
    /// The observed and desired poses in the reference's R^6.
    pub observed_r6: [f64; 6],
    /// ...
    pub desired_r6: [f64; 6],
    /// The last daemon round trip, s, when this tick asked the daemon.
    pub round_trip_s: Option<f64>,
}

/// Turns [`SimFrame`]s into Rerun entities.
pub struct SimViews {
    rec: rerun::RecordingStream,
    geometry: Geometry,
    actual: Vec<[f32; 3]>,
    desired: Vec<[f32; 3]>,
    actual_rot: Vec<[f32; 3]>,
    desired_rot: Vec<[f32; 3]>,
    frames: Vec<Isometry3<f64>>,
}

fn f3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn quat(q: &UnitQuaternion<f64>) -> rerun::components::RotationQuat {
    let c = q.coords;
    rerun::components::RotationQuat(rerun::datatypes::Quaternion::from_xyzw([
        c.x as f32, c.y as f32, c.z as f32, c.w as f32,
    ]))
}

/// Half-sizes and rotation of the `sigmas`-sigma ellipsoid of a 3x3 covariance.
fn ellipsoid(cov: &Matrix3<f64>, sigmas: f64) -> ([f32; 3], UnitQuaternion<f64>) {
    let e = cov.symmetric_eigen();
    let mut v = e.eigenvectors;
    if v.determinant() < 0.0 {
        v.column_mut(2).neg_mut();
    }
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(v));
    let h = e.eigenvalues.map(|l| sigmas * l.max(0.0).sqrt());
    (f3(&h), r)
}

/// The axes of `pose` as three arrows of `len` (x red, y green, z blue).
fn axes(poses: &[Isometry3<f64>], len: f64) -> rerun::Arrows3D {
    let mut origins = Vec::with_capacity(3 * poses.len());
    let mut vectors = Vec::with_capacity(3 * poses.len());
    let mut colors = Vec::with_capacity(3 * poses.len());
    for p in poses {
        for (axis, color) in [
            (Vector3::x(), [230, 60, 60]),
            (Vector3::y(), [60, 200, 60]),
            (Vector3::z(), [70, 110, 240]),
        ] {
            origins.push(f3(&p.translation.vector));
            vectors.push(f3(&(p.rotation * axis * len)));
            colors.push(rerun::Color::from_rgb(color[0], color[1], color[2]));
        }
    }
    rerun::Arrows3D::from_vectors(vectors)
        .with_origins(origins)
        .with_colors(colors)
}

fn push(path: &mut Vec<[f32; 3]>, p: [f32; 3]) {
    if path.len() >= PATH_POINTS {
        path.drain(..PATH_POINTS / 2);
    }
    path.push(p);
}

impl SimViews {
    /// Views logging to `rec`.
    pub fn new(rec: rerun::RecordingStream) -> Self {
        Self {
            rec,
            geometry: Geometry::default(),
            actual: Vec::new(),
            desired: Vec::new(),
            actual_rot: Vec::new(),
            desired_rot: Vec::new(),
            frames: Vec::new(),
        }
    }

    fn setup(
        &mut self,
        g: &Geometry,
        r: &Reference,
        inside: &[bool],
    ) -> Result<(), rerun::RecordingStreamError> {
        self.geometry = g.clone();
        let rec = &self.rec;
        rec.log_static("sim/world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
        rec.log_static(
            "sim/orientation",
            &rerun::ViewCoordinates::RIGHT_HAND_Z_UP(),
        )?;
        // The hole: the plate's outline, the chamfer's and the bore's rims, the bottom, walls.
        let top = g.hole_top;
        let w = g.plate_half_width;
        let ring = |radius: f64, z: f64| -> Vec<[f32; 3]> {
            (0..=64)
                .map(|k| {
                    let a = k as f64 / 64.0 * std::f64::consts::TAU;
                    f3(&Vector3::new(
                        top.x + radius * a.cos(),
                        top.y + radius * a.sin(),
                        z,
                    ))
                })
                .collect()
        };
        let mut strips = vec![
            [(-w, -w), (w, -w), (w, w), (-w, w), (-w, -w)]
                .iter()
                .map(|&(x, y)| f3(&Vector3::new(top.x + x, top.y + y, top.z)))
                .collect::<Vec<_>>(),
            ring(g.bore_radius + g.chamfer, top.z),
            ring(g.bore_radius, top.z - g.chamfer),
            ring(g.bore_radius, top.z - g.bore_depth),
        ];
        for k in 0..8 {
            let a = k as f64 / 8.0 * std::f64::consts::TAU;
            let (x, y) = (g.bore_radius * a.cos(), g.bore_radius * a.sin());
            strips.push(vec![
                f3(&Vector3::new(top.x + x, top.y + y, top.z - g.chamfer)),
                f3(&Vector3::new(top.x + x, top.y + y, top.z - g.bore_depth)),
            ]);
        }
        rec.log_static(
            "sim/world/hole",
            &rerun::LineStrips3D::new(strips)
                .with_radii([0.0006])
                .with_colors([rerun::Color::from_rgb(150, 150, 160)]),
        )?;
        // The demonstrations and the mixture, in position space and in the tangent space.
        let colors: Vec<rerun::Color> = inside
            .iter()
            .map(|&i| {
                if i {
                    rerun::Color::from_rgb(40, 200, 90)
                } else {
                    rerun::Color::from_rgb(190, 190, 190)
                }
            })
            .collect();
        let gmm = &r.gmm;
        for (base, offset) in [("sim/world/reference", 0), ("sim/orientation/reference", 3)] {
            let pts: Vec<[f32; 3]> = r
                .points
                .iter()
                .map(|p| [p[offset] as f32, p[offset + 1] as f32, p[offset + 2] as f32])
                .collect();
            rec.log_static(
                format!("{base}/demos"),
                &rerun::Points3D::new(pts)
                    .with_colors(colors.clone())
                    .with_radii([0.0015]),
            )?;
            let (mut centers, mut halves, mut rots) = (Vec::new(), Vec::new(), Vec::new());
            for c in 0..gmm.n_components() {
                let m = &gmm.means()[c];
                let cov = gmm.covariance(c);
                let block = Matrix3::from_fn(|i, j| cov[offset + i][offset + j]);
                let (h, q) = ellipsoid(&block, 2.0);
                centers.push([m[offset] as f32, m[offset + 1] as f32, m[offset + 2] as f32]);
                halves.push(h);
                rots.push(quat(&q));
            }
            let alpha: Vec<rerun::Color> = gmm
                .weights()
                .iter()
                .map(|w| {
                    rerun::Color::from_unmultiplied_rgba(
                        255,
                        170,
                        40,
                        (60.0 + 600.0 * w).min(255.0) as u8,
                    )
                })
                .collect();
            rec.log_static(
                format!("{base}/gmm"),
                &rerun::Ellipsoids3D::from_centers_and_half_sizes(centers, halves)
                    .with_quaternions(rots)
                    .with_colors(alpha),
            )?;
        }
        Ok(())
    }

    fn clear_paths(&mut self) -> Result<(), rerun::RecordingStreamError> {
        self.actual.clear();
        self.desired.clear();
        self.actual_rot.clear();
        self.desired_rot.clear();
        self.frames.clear();
        let empty = rerun::LineStrips3D::new(Vec::<Vec<[f32; 3]>>::new());
        for p in [
            "sim/world/path/actual",
            "sim/world/path/desired",
            "sim/orientation/path/actual",
            "sim/orientation/path/desired",
        ] {
            self.rec.log(p, &empty)?;
        }
        self.rec.log("sim/world/path/frames", &axes(&[], 0.0))
    }

    fn tick(&mut self, k: &Tick) -> Result<(), rerun::RecordingStreamError> {
        let rec = &self.rec;
        rec.set_time_sequence("step", k.step as i64);
        rec.set_duration_secs("time", k.t);
        let g = &self.geometry;
        push(&mut self.actual, f3(&k.observed.translation.vector));
        push(&mut self.desired, f3(&k.desired.translation.vector));
        push(
            &mut self.actual_rot,
            [
                k.observed_r6[3] as f32,
                k.observed_r6[4] as f32,
                k.observed_r6[5] as f32,
            ],
        );
        push(
            &mut self.desired_rot,
            [
                k.desired_r6[3] as f32,
                k.desired_r6[4] as f32,
                k.desired_r6[5] as f32,
            ],
        );
        if k.step.is_multiple_of(FRAME_EVERY) {
            if self.frames.len() >= PATH_POINTS / 10 {
                self.frames.drain(..PATH_POINTS / 20);
            }
            self.frames.push(k.observed);
        }
        let (lateral, depth, _) = crate::geometry::tip_relative_to_hole(g, &k.peg_tip);
        rec.log("sim/depth_mm", &rerun::Scalars::single(depth * 1e3))?;
        rec.log("sim/lateral_mm", &rerun::Scalars::single(lateral * 1e3))?;
        if let Some(rt) = k.round_trip_s {
            rec.log("sim/round_trip_ms", &rerun::Scalars::single(rt * 1e3))?;
        }
        if k.step.is_multiple_of(POSE_EVERY) {
            // The arm: capsules from the base through every joint to the flange and the tool.
            let mut joints = vec![Point3::origin()];
            joints.extend(k.links.iter().map(|l| Point3::from(l.translation.vector)));
            let flange = k.links[DOF - 1] * crate::panda::flange_in_link7();
            joints.push(Point3::from(flange.translation.vector));
            let (mut lengths, mut trans, mut rots, mut radii) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for (i, pair) in joints.windows(2).enumerate() {
                let d = pair[1] - pair[0];
                if d.norm() < 1e-6 {
                    continue;
                }
                let q = UnitQuaternion::rotation_between(&Vector3::z(), &d).unwrap_or_else(|| {
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                });
                lengths.push(d.norm() as f32);
                trans.push(f3(&pair[0].coords));
                rots.push(quat(&q));
                radii.push(if i < 4 { 0.055 } else { 0.04 });
            }
            rec.log(
                "sim/world/panda",
                &rerun::Capsules3D::from_lengths_and_radii(lengths, radii)
                    .with_translations(trans)
                    .with_quaternions(rots)
                    .with_colors([rerun::Color::from_unmultiplied_rgba(235, 235, 240, 200)]),
            )?;
            // The peg extends from its tip up its own z axis by its length.
            let center = k.peg_tip * Point3::new(0.0, 0.0, -g.peg_length / 2.0);
            rec.log(
                "sim/world/peg",
                &rerun::Cylinders3D::from_lengths_and_radii(
                    [g.peg_length as f32],
                    [g.peg_radius as f32],
                )
                .with_centers([f3(&center.coords)])
                .with_quaternions([quat(&k.peg_tip.rotation)])
                .with_colors([rerun::Color::from_rgb(90, 140, 230)]),
            )?;
            rec.log(
                "sim/world/ee",
                &axes(std::slice::from_ref(&k.observed), 0.03),
            )?;
            rec.log(
                "sim/orientation/now",
                &rerun::Points3D::new([*self.actual_rot.last().unwrap_or(&[0.0; 3])])
                    .with_radii([0.003])
                    .with_colors([rerun::Color::from_rgb(90, 140, 230)]),
            )?;
        }
        if k.step.is_multiple_of(PATH_EVERY) {
            for (path, pts, color) in [
                ("sim/world/path/actual", &self.actual, [90, 140, 230]),
                ("sim/world/path/desired", &self.desired, [240, 120, 40]),
                (
                    "sim/orientation/path/actual",
                    &self.actual_rot,
                    [90, 140, 230],
                ),
                (
                    "sim/orientation/path/desired",
                    &self.desired_rot,
                    [240, 120, 40],
                ),
            ] {
                let r = if path.starts_with("sim/world") {
                    0.0005
                } else {
                    0.0008
                };
                rec.log(
                    path,
                    &rerun::LineStrips3D::new([pts.clone()])
                        .with_radii([r])
                        .with_colors([rerun::Color::from_rgb(color[0], color[1], color[2])]),
                )?;
            }
            if k.step.is_multiple_of(FRAME_EVERY) {
                rec.log("sim/world/path/frames", &axes(&self.frames, 0.012))?;
            }
        }
        Ok(())
    }

    /// Logs one frame; failures are logged at debug level and skipped.
    pub fn log(&mut self, frame: SimFrame) {
        let r = match frame {
            SimFrame::Setup {
                geometry,
                reference,
                inside,
            } => self.setup(&geometry, &reference, &inside),
            SimFrame::Trial { n, step, grasp } => {
                self.rec.set_time_sequence("step", step as i64);
                self.rec.set_duration_secs("time", 0.0);
                self.clear_paths().and_then(|_| {
                    self.rec.log(
                        "sim/log",
                        &rerun::TextLog::new(format!(
                            "trial {n}: grasp error {:.1} {:.1} {:.1} mm, {:.1} {:.1} {:.1} deg",
                            grasp[0] * 1e3,
                            grasp[1] * 1e3,
                            grasp[2] * 1e3,
                            grasp[3].to_degrees(),
                            grasp[4].to_degrees(),
                            grasp[5].to_degrees()
                        )),
                    )
                })
            }
            SimFrame::Tick(k) => self.tick(&k),
            SimFrame::Outcome { n, time_s } => self.rec.log(
                "sim/log",
                &rerun::TextLog::new(match time_s {
                    Some(t) => format!("trial {n}: inserted after {t:.2} s"),
                    None => format!("trial {n}: not inserted"),
                }),
            ),
        };
        if let Err(e) = r {
            tracing::debug!("rerun: {e}");
        }
    }
}

impl ergodic_viz::Show for SimViews {
    type Frame = SimFrame;
    fn show(&mut self, frame: SimFrame) {
        self.log(frame);
    }
    fn finish(self) {
        if let Err(e) = self.rec.flush_blocking() {
            tracing::warn!("rerun flush: {e}");
        }
    }
}

/// The layout the demo opens with: the arm; the peg, the hole and the reference close up;
/// the orientation's tangent space; the coverage images of session `session` (reference
/// beside trajectory, for each of `pairs`); and the time series.
pub fn blueprint(session: &str, pairs: &[(usize, usize)]) -> rerun::blueprint::Blueprint {
    use rerun::blueprint::components::{PanelState, PlayState};
    use rerun::blueprint::{
        Blueprint, BlueprintPanel, ContainerLike, Grid, Horizontal, SelectionPanel, Spatial2DView,
        Spatial3DView, TimePanel, TimeSeriesView, Vertical,
    };
    let s = format!("sessions/{session}");
    let scene: Vec<ContainerLike> = vec![
        Spatial3DView::new("Arm, peg and hole")
            .with_origin("sim/world")
            .into(),
        Spatial3DView::new("Peg, hole and the reference (position, m)")
            .with_origin("sim/world")
            .with_contents([
                "+ sim/world/hole/**",
                "+ sim/world/peg/**",
                "+ sim/world/path/**",
                "+ sim/world/reference/**",
            ])
            .into(),
        Spatial3DView::new("Orientation (tangent space, rad)")
            .with_origin("sim/orientation")
            .into(),
    ];
    let mut coverage: Vec<ContainerLike> = Vec::new();
    for (i, j) in pairs {
        for which in ["reference", "trajectory"] {
            coverage.push(
                Spatial2DView::new(format!("x{i}-x{j} {which}"))
                    .with_origin(format!("{s}/coverage/{i}_{j}/{which}"))
                    .into(),
            );
        }
    }
    let series: Vec<ContainerLike> = vec![
        TimeSeriesView::new("Insertion depth and offset (mm)")
            .with_contents(["+ sim/depth_mm", "+ sim/lateral_mm"])
            .into(),
        TimeSeriesView::new("Ergodic metric")
            .with_contents([format!("+ {s}/metric")])
            .into(),
        TimeSeriesView::new("Step compute (us)")
            .with_contents([format!("+ {s}/compute_us")])
            .into(),
        TimeSeriesView::new("Round trip (ms)")
            .with_contents(["+ sim/round_trip_ms"])
            .into(),
        TimeSeriesView::new("TT rank of W(t)")
            .with_contents([format!("+ {s}/w_rank")])
            .into(),
    ];
    Blueprint::new(
        Vertical::new([
            Horizontal::new(scene)
                .with_column_shares([3.0, 3.0, 2.0])
                .into(),
            Grid::new(coverage)
                .with_grid_columns(2 * pairs.len().max(1) as u32)
                .into(),
            Horizontal::new(series).into(),
        ])
        .with_row_shares([5.0, 2.0, 2.0]),
    )
    .with_auto_views(false)
    // The views fill the window; the panels are one click away. Time follows the newest
    // data, so a live run and a finished recording both open at the latest state.
    .with_blueprint_panel(BlueprintPanel::from_state(PanelState::Collapsed))
    .with_selection_panel(SelectionPanel::from_state(PanelState::Collapsed))
    .with_time_panel(
        TimePanel::new()
            .with_state(PanelState::Collapsed)
            .with_timeline("time")
            .with_play_state(PlayState::Following),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipsoid_axes_are_the_covariance_eigen_decomposition() {
        // A covariance with known axes: 0.04 along (1,1,0)/sqrt2, 0.01 along (1,-1,0)/sqrt2,
        // 0.0025 along z.
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_4);
        let cov = r.matrix()
            * Matrix3::from_diagonal(&Vector3::new(0.04, 0.01, 0.0025))
            * r.matrix().transpose();
        let (h, q) = ellipsoid(&cov, 2.0);
        // The ellipsoid rebuilt from half-sizes and rotation is the covariance (2 sigma).
        let s =
            Matrix3::from_diagonal(&(Vector3::new(h[0] as f64, h[1] as f64, h[2] as f64) / 2.0));
        let m = q.to_rotation_matrix();
        let back = m.matrix() * s * s * m.matrix().transpose();
        assert!((back - cov).abs().max() < 1e-7, "{back} vs {cov}");
        assert!(q.to_rotation_matrix().matrix().determinant() > 0.0);
    }
}
