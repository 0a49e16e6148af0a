//! One insertion trial: a fresh grasp error, the arm started above the hole, the 1 kHz
//! impedance loop, and at 100 Hz a policy that sets the desired pose through the
//! [`Watchdog`]. Success is the actual peg tip at least `success_depth` inside the bore.

use std::time::{Duration, Instant};

use ergodic_engine::control::SpeedUnits;
use ergodic_engine::rng::Rng;
use nalgebra::{Isometry3, Translation3, Vector3};

use crate::geometry::{Geometry, tip_relative_to_hole};
use crate::grasp::{self, GraspLimits, Reference};
use crate::impedance::{Gains, Impedance};
use crate::panda::{DOF, JointVector, Q_MAX, Q_MIN, Q_READY};
use crate::safety::{SafetyCounters, Watchdog};
use crate::scene::{Scene, SceneConfig, SceneError};
use crate::views::{SimFrame, Tick};
use ergodic_viz::SinkHandle;

/// Why a trial could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    /// The scene could not be built.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// The start pose is out of the arm's reach.
    #[error("no joint configuration reaches the start pose")]
    Unreachable,
    /// The policy failed (the daemon did not answer, say).
    #[error("policy: {0}")]
    Policy(String),
}

/// A desired pose offered by a policy for the state stamped `stamp_ns`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Offer {
    /// Stamp of the state the command answers (same clock as the trial's `now_ns`).
    pub stamp_ns: u64,
    /// Position.
    pub position: [f64; 3],
    /// Orientation `[w, x, y, z]`.
    pub orientation: [f64; 4],
}

impl Offer {
    /// An offer of `pose` made at `stamp_ns`.
    pub fn of(stamp_ns: u64, pose: &Isometry3<f64>) -> Self {
        let (p, q) = (pose.translation.vector, pose.rotation);
        Self {
            stamp_ns,
            position: [p.x, p.y, p.z],
            orientation: [q.w, q.i, q.j, q.k],
        }
    }
}

/// What sets the desired pose at 100 Hz.
pub trait Policy {
    /// Starts a trial (reset the session, draw new samples).
    fn start(&mut self) -> Result<(), TrialError>;
    /// The next desired pose, given the observed pose at `now_ns`; `None` when no command
    /// came (the arm holds).
    fn command(
        &mut self,
        now_ns: u64,
        observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError>;
    /// The clock the trial reads `now_ns` from after the command (lockstep: simulated time).
    fn now_ns(&self, sim_ns: u64, wall_ns: u64) -> u64 {
        let _ = wall_ns;
        sim_ns
    }
    /// The wall-clock seconds the last [`Policy::command`] waited for its answer, for a
    /// policy that asks someone (the daemon).
    fn round_trip_s(&self) -> Option<f64> {
        None
    }
}

/// Where a trial's frames go, and the tick count they continue from.
pub struct Watch<'a> {
    /// The sink.
    pub sink: &'a SinkHandle<SimFrame>,
    /// Policy ticks before this trial (the `step` timeline runs on across trials).
    pub step0: u64,
}

impl Watch<'_> {
    /// Lockstep runs wait for room in the queue (nothing is lost and no real-time loop
    /// waits); real-time runs drop and count.
    fn send(&self, pacing: Pacing, frame: SimFrame) {
        match pacing {
            Pacing::Lockstep => self.sink.send_wait(frame),
            Pacing::RealTime => self.sink.send(frame),
        }
    }
}

/// How the simulation is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// The sim waits for each command: deterministic, as fast as the machine allows.
    Lockstep,
    /// Paced by the wall clock; commands' ages are wall-clock ages.
    RealTime,
}

/// Settings of a trial.
#[derive(Debug, Clone)]
pub struct TrialConfig {
    /// Scene settings.
    pub scene: SceneConfig,
    /// Peg and hole.
    pub geometry: Geometry,
    /// Impedance gains.
    pub gains: Gains,
    /// Grasp error bounds.
    pub grasp: GraspLimits,
    /// Longest trial, s of simulated time.
    pub max_time: f64,
    /// Depth of the actual tip in the bore that counts as inserted, m.
    pub success_depth: f64,
    /// Policy period, s (100 Hz).
    pub policy_dt: f64,
    /// Commands older than this are not applied, ns.
    pub max_age_ns: u64,
    /// Height of the nominal tip above the mouth at the start, m.
    pub start_height: f64,
    /// Pacing.
    pub pacing: Pacing,
    /// Record a [`TraceRow`] every this many policy periods (0: none).
    pub trace_every: usize,
}

impl Default for TrialConfig {
    fn default() -> Self {
        Self {
            scene: SceneConfig::default(),
            geometry: Geometry::default(),
            gains: Gains::default(),
            grasp: GraspLimits::default(),
            max_time: 40.0,
            success_depth: 0.02,
            policy_dt: 0.01,
            max_age_ns: 100_000_000,
            start_height: 0.03,
            pacing: Pacing::Lockstep,
            trace_every: 0,
        }
    }
}

/// What happened in a trial.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialOutcome {
    /// The grasp error, `[dx, dy, dz, rx, ry, rz]`.
    pub grasp: [f64; 6],
    /// Simulated time to insertion, s, on success.
    pub time_s: Option<f64>,
    /// Refused commands.
    pub safety: SafetyCounters,
    /// Physics steps at which some torque was clamped.
    pub torque_saturated_steps: u64,
    /// Physics steps with some joint within 0.05 rad of its limit.
    pub joint_limit_steps: u64,
    /// Simulated seconds run.
    pub sim_s: f64,
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// The trace, when asked for.
    pub trace: Vec<TraceRow>,
}

/// Where the actual peg is, and where the desired pose would put it, at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceRow {
    /// Simulated time, s.
    pub t: f64,
    /// The actual tip's distance to the bore's axis, m.
    pub lateral: f64,
    /// The actual tip's depth below the mouth, m (negative above).
    pub depth: f64,
    /// Angle between the actual peg's axis and the bore's, degrees.
    pub tilt_deg: f64,
    /// Desired minus observed end-effector position, norm, m.
    pub gap: f64,
    /// Desired minus observed end-effector position, vertical component, m.
    pub gap_z: f64,
    /// Angle between desired and observed end-effector orientations, degrees.
    pub gap_deg: f64,
    /// Where the desired pose would put the actual tip (with this grasp): distance to the axis, m.
    pub desired_lateral: f64,
    /// ... its depth below the mouth, m.
    pub desired_depth: f64,
    /// ... and the peg's tilt, degrees.
    pub desired_tilt_deg: f64,
    /// The deepest overlap of the peg with the hole, m ([`Scene::peg_penetration`]).
    pub penetration: f64,
}

/// The nominal tip at the start: `height` above the mouth, pointing down.
pub fn start_pose(g: &Geometry, height: f64) -> Isometry3<f64> {
    g.tip_in_hole(-height)
}

/// The workspace box the watchdog allows: the reference's position box widened by 5 cm.
pub fn workspace(r: &Reference) -> (Vector3<f64>, Vector3<f64>) {
    let m = 0.05;
    (
        Vector3::new(r.lower[0] - m, r.lower[1] - m, r.lower[2] - m),
        Vector3::new(r.upper[0] + m, r.upper[1] + m, r.upper[2] + m),
    )
}

/// Runs one trial with grasp error `error`.
pub fn run_trial(
    config: &TrialConfig,
    reference: &Reference,
    error: &Isometry3<f64>,
    policy: &mut dyn Policy,
) -> Result<TrialOutcome, TrialError> {
    run_trial_watched(config, reference, error, policy, None)
}

/// [`run_trial`], showing every policy tick on `watch` when given (never blocking: frames
/// that find the sink's queue full are dropped and counted there).
pub fn run_trial_watched(
    config: &TrialConfig,
    reference: &Reference,
    error: &Isometry3<f64>,
    policy: &mut dyn Policy,
    watch: Option<Watch<'_>>,
) -> Result<TrialOutcome, TrialError> {
    let g = &config.geometry;
    let model = g.controller_model();
    let start = start_pose(g, config.start_height);
    let q0 = model
        .ik(&start, &JointVector::from_row_slice(&Q_READY))
        .ok_or(TrialError::Unreachable)?;
    let mut scene = Scene::new(&config.scene, g, error, &q0)?;
    let ctl = Impedance::new(model.clone(), config.gains.clone(), q0);
    let (lo, hi) = workspace(reference);
    let mut dog = Watchdog::new(config.max_age_ns, lo, hi, start);
    policy.start()?;
    let per_policy = (config.policy_dt / config.scene.dt).round().max(1.0) as usize;
    let steps = (config.max_time / config.scene.dt).round() as usize;
    let wall = Instant::now();
    let (mut saturated, mut at_limit) = (0u64, 0u64);
    let mut time_s = None;
    let mut trace = Vec::new();
    for k in 0..steps {
        let (q, qd) = scene.joints();
        if k % per_policy == 0 {
            let observed = model.tool_pose(&q);
            if config.trace_every > 0 && (k / per_policy).is_multiple_of(config.trace_every) {
                trace.push(trace_row(g, &scene, &observed, dog.safe_pose(), error));
            }
            let sim_ns = (scene.time() * 1e9).round() as u64;
            if let Some(offer) = policy.command(sim_ns, &observed)? {
                let now = policy.now_ns(sim_ns, wall.elapsed().as_nanos() as u64);
                let _ = dog.offer(now, offer.stamp_ns, offer.position, offer.orientation);
            }
            if let Some(w) = &watch
                && w.sink.enabled()
            {
                let desired = *dog.safe_pose();
                w.send(
                    config.pacing,
                    SimFrame::Tick(Tick {
                        step: w.step0 + (k / per_policy) as u64,
                        t: scene.time(),
                        links: model.link_frames(&q),
                        observed,
                        desired,
                        peg_tip: scene.peg_tip(),
                        observed_r6: reference.to_r6(&observed),
                        desired_r6: reference.to_r6(&desired),
                        round_trip_s: policy.round_trip_s(),
                    }),
                );
            }
            if config.pacing == Pacing::RealTime {
                let ahead = scene.time() - wall.elapsed().as_secs_f64();
                if ahead > 0.0 {
                    std::thread::sleep(Duration::from_secs_f64(ahead));
                }
            }
        }
        let cmd = ctl.torque(&q, &qd, dog.safe_pose());
        saturated += u64::from(cmd.saturated());
        at_limit += u64::from((0..DOF).any(|i| q[i] < Q_MIN[i] + 0.05 || q[i] > Q_MAX[i] - 0.05));
        scene.step(&cmd.tau);
        if g.insertion_depth(&scene.peg_tip().translation.vector)
            .is_some_and(|d| d >= config.success_depth)
        {
            time_s = Some(scene.time());
            break;
        }
    }
    let outcome = TrialOutcome {
        grasp: grasp::grasp_row(error),
        time_s,
        safety: dog.counters(),
        torque_saturated_steps: saturated,
        joint_limit_steps: at_limit,
        sim_s: scene.time(),
        wall_s: wall.elapsed().as_secs_f64(),
        trace,
    };
    if outcome.safety.total() > 0 {
        tracing::warn!(?outcome.safety, "commands refused by the watchdog; the arm held its last safe pose");
    }
    if saturated > 0 || at_limit > 0 {
        tracing::warn!(
            saturated,
            at_limit,
            "torque or joint limits reached (steps)"
        );
    }
    Ok(outcome)
}

fn trace_row(
    g: &Geometry,
    scene: &Scene,
    observed: &Isometry3<f64>,
    desired: &Isometry3<f64>,
    error: &Isometry3<f64>,
) -> TraceRow {
    let (lateral, depth, tilt_deg) = tip_relative_to_hole(g, &scene.peg_tip());
    let (desired_lateral, desired_depth, desired_tilt_deg) =
        tip_relative_to_hole(g, &(desired * error));
    let gap = desired.translation.vector - observed.translation.vector;
    TraceRow {
        t: scene.time(),
        lateral,
        depth,
        tilt_deg,
        gap: gap.norm(),
        gap_z: gap.z,
        gap_deg: (desired.rotation * observed.rotation.conjugate())
            .angle()
            .to_degrees(),
        desired_lateral,
        desired_depth,
        desired_tilt_deg,
        penetration: scene.peg_penetration(),
    }
}

/// Tracks a precomputed trajectory of R^6 points, one per policy period (open loop).
pub struct Trajectory {
    points: Vec<[f64; 6]>,
    reference: Reference,
    k: usize,
}

impl Trajectory {
    /// The trajectory to track.
    pub fn new(points: Vec<[f64; 6]>, reference: Reference) -> Self {
        Self {
            points,
            reference,
            k: 0,
        }
    }
}

impl Policy for Trajectory {
    fn start(&mut self) -> Result<(), TrialError> {
        self.k = 0;
        Ok(())
    }

    fn command(
        &mut self,
        now_ns: u64,
        _observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        let Some(x) = self
            .points
            .get(self.k.min(self.points.len().saturating_sub(1)))
        else {
            return Ok(None);
        };
        self.k += 1;
        Ok(Some(Offer::of(now_ns, &self.reference.to_pose(x))))
    }
}

/// Tracks samples of the reference one after another at `u_max` (`units` per second: the
/// straight line is measured in domain units or in box sides), drawing the next when the
/// desired point reaches the current one.
pub struct Sampling {
    reference: Reference,
    rng: Rng,
    seed: u64,
    u_max: f64,
    dt: f64,
    /// What a unit of distance is on each axis.
    unit: [f64; 6],
    desired: Option<[f64; 6]>,
    goal: [f64; 6],
}

impl Sampling {
    /// A sampler seeded with `seed`.
    pub fn new(reference: Reference, seed: u64, u_max: f64, units: SpeedUnits, dt: f64) -> Self {
        let unit = match units {
            SpeedUnits::Domain => [1.0; 6],
            SpeedUnits::UnitBox => std::array::from_fn(|i| reference.upper[i] - reference.lower[i]),
        };
        Self {
            unit,
            reference,
            rng: Rng::new(seed),
            seed,
            u_max,
            dt,
            desired: None,
            goal: [0.0; 6],
        }
    }

    fn draw(&mut self) -> [f64; 6] {
        let s = self.reference.gmm.sample(&mut self.rng, 1);
        let x: [f64; 6] = std::array::from_fn(|i| s.first().map_or(0.0, |v| v[i]));
        self.reference.clamp(&x)
    }
}

impl Policy for Sampling {
    fn start(&mut self) -> Result<(), TrialError> {
        self.seed = self.seed.wrapping_add(1);
        self.rng = Rng::new(self.seed);
        self.desired = None;
        self.goal = self.draw();
        Ok(())
    }

    fn command(
        &mut self,
        now_ns: u64,
        observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        let mut x = self
            .desired
            .unwrap_or_else(|| self.reference.to_r6(observed));
        let d: [f64; 6] = std::array::from_fn(|i| self.goal[i] - x[i]);
        let n = (0..6)
            .map(|i| (d[i] / self.unit[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let step = self.u_max * self.dt;
        if n <= step {
            x = self.goal;
            self.goal = self.draw();
        } else {
            for i in 0..6 {
                x[i] += d[i] / n * step;
            }
        }
        self.desired = Some(x);
        Ok(Some(Offer::of(now_ns, &self.reference.to_pose(&x))))
    }
}

/// How far the closed loop's desired pose may run ahead of the observed one: `position` m
/// in the first three dimensions, `orientation` in the tangent space (rad) in the last three.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leash {
    /// Position, m.
    pub position: f64,
    /// Orientation, rad.
    pub orientation: f64,
}

impl Default for Leash {
    /// 1 cm and 0.05 rad: against a blocked arm the impedance (500 N/m, 160 N m/rad) then
    /// presses with at most 5 N and 8 N m, enough to slide the peg over the chamfer.
    fn default() -> Self {
        Self {
            position: 0.01,
            orientation: 0.05,
        }
    }
}

/// The closed loop's desired point after one period: the ergodic trajectory's own state
/// `desired` moved by the daemon's velocity `u` (computed from the observed history), then
/// pulled back to within `leash` of `observed` (what the arm reached) so that a blocked arm
/// does not wind the command up. `None` as `desired` starts at the observed point.
pub fn lead(
    desired: Option<[f64; 6]>,
    observed: &[f64; 6],
    u: &[f64],
    dt: f64,
    leash: &Leash,
) -> [f64; 6] {
    let mut x = desired.unwrap_or(*observed);
    for (i, xi) in x.iter_mut().enumerate() {
        *xi += u.get(i).copied().unwrap_or(0.0) * dt;
    }
    for (range, max) in [(0..3, leash.position), (3..6, leash.orientation)] {
        pull_within(&mut x, observed, range, max);
    }
    x
}

/// Pulls the coordinates `range` of `x` back along the line to `center` until they are
/// within `max` of it (Euclidean over the range).
fn pull_within(x: &mut [f64; 6], center: &[f64; 6], range: std::ops::Range<usize>, max: f64) {
    let n = range
        .clone()
        .map(|i| (x[i] - center[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    if n > max {
        for i in range {
            x[i] = center[i] + (x[i] - center[i]) * max / n;
        }
    }
}

/// What the closed loop does once the observed pose says the peg is in the bore: press it
/// in with a short lateral and angular leash. The test is proprioception only (the arm's own
/// joint angles, the plate's height the demonstrations show and the grasp-error bound), never
/// force or contact sensing, and never the true grasp error. With `margin >= 0` it is a
/// proof: for every grasp within the limits the actual tip is below the surface, which only
/// the bore allows. A negative margin starts on likelihood instead, and the plunge is then
/// checked by its own result: an arm that does not go `progress` deeper within `patience`
/// is resting on the plate (the grasp holds the peg higher than assumed) or jammed in the
/// bore, so the plunge lets go and waits until the arm is `progress` below where that
/// happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plunge {
    /// Height of the plate's surface (the bore's mouth), world z, m.
    pub surface_z: f64,
    /// Per-axis bound of the grasp's position error, m.
    pub grasp_position: f64,
    /// How far below the surface the actual tip must be, for every grasp within the
    /// bound, m; negative: how much less than that suffices.
    pub margin: f64,
    /// The leash once inside: position (lateral), m, and orientation, rad. Vertically the
    /// desired pose is put the full position leash below the observed one, so the impedance
    /// keeps pressing the peg in instead of the exploration pulling it out laterally.
    pub inside: Leash,
    /// How long a plunge presses without descending `progress` before it lets go, s.
    pub patience: f64,
    /// The descent that keeps a plunge going, m.
    pub progress: f64,
    state: PlungeState,
}

/// Where a plunge started pressing, and where the last one was refuted.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct PlungeState {
    /// Time and observed height when the plunge last started or made progress.
    since: Option<(f64, f64)>,
    /// Observed height at which the last plunge was refuted.
    floor: Option<f64>,
}

impl Plunge {
    /// [`Plunge::new`]'s patience, s.
    pub const PATIENCE: f64 = 1.0;

    /// The plate's surface from `g`, the bound from `limits`, a margin of minus the bound
    /// (a peg pointing straight down starts once its nominal tip is below the surface), a
    /// 1 mm / 0.005 rad leash inside (a tenth of the outside one), and 2 mm of descent
    /// within 1 s to keep going (a free peg pressed with 5 N against 40 N s/m of damping
    /// descends that in about 20 ms; a wedged one may take longer to come free).
    pub fn new(g: &Geometry, limits: &GraspLimits) -> Self {
        Self {
            surface_z: g.hole_top.z,
            grasp_position: limits.position,
            margin: -limits.position,
            inside: Leash {
                position: 0.001,
                orientation: 0.005,
            },
            patience: Self::PATIENCE,
            progress: 0.002,
            state: PlungeState::default(),
        }
    }

    /// Forgets the trial's plunges.
    pub fn reset(&mut self) {
        self.state = PlungeState::default();
    }

    /// Whether the nominal tip at `observed` puts every grasp's actual tip `margin` below
    /// the surface: the actual tip is `observed * error`, whose height is at most the
    /// nominal one plus `grasp_position` times the 1-norm of the rotation's third row.
    pub fn inside(&self, observed: &Isometry3<f64>) -> bool {
        let r = observed.rotation.to_rotation_matrix();
        let reach = self.grasp_position * (0..3).map(|k| r[(2, k)].abs()).sum::<f64>();
        observed.translation.z + reach < self.surface_z - self.margin
    }

    /// `desired` (from [`lead`]) as the plunge has it at time `t` (s) when `observed` (the
    /// pose, and `x_obs` the same in R^6) is inside and not refuted; unchanged otherwise.
    /// With `align` (an orientation in the tangent space, where the demonstrations held the
    /// hand at this position) the plunge turns the hand toward it within the outside
    /// orientation leash instead of holding the orientation.
    pub fn apply(
        &mut self,
        t: f64,
        desired: [f64; 6],
        observed: &Isometry3<f64>,
        x_obs: &[f64; 6],
        outside: &Leash,
        align: Option<&[f64; 3]>,
    ) -> [f64; 6] {
        if !self.inside(observed) {
            self.reset();
            return desired;
        }
        let z = observed.translation.z;
        let st = &mut self.state;
        if st.floor.is_some_and(|f| z > f - self.progress) {
            return desired;
        }
        st.floor = None;
        match st.since {
            Some((t0, z0)) if z > z0 - self.progress => {
                if t - t0 > self.patience {
                    st.since = None;
                    st.floor = Some(z);
                    return desired;
                }
            }
            _ => st.since = Some((t, z)),
        }
        let mut x = desired;
        pull_within(&mut x, x_obs, 0..2, self.inside.position);
        match align {
            Some(o) => {
                x[3..6].copy_from_slice(o);
                pull_within(&mut x, x_obs, 3..6, outside.orientation);
            }
            None => pull_within(&mut x, x_obs, 3..6, self.inside.orientation),
        }
        x[2] = x_obs[2] - outside.position;
        x
    }
}

/// A fixed desired pose (scripted tests).
pub struct Hold(pub Isometry3<f64>);

impl Policy for Hold {
    fn start(&mut self) -> Result<(), TrialError> {
        Ok(())
    }
    fn command(
        &mut self,
        now_ns: u64,
        _observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        Ok(Some(Offer::of(now_ns, &self.0)))
    }
}

/// Moves the peg's desired tip straight down into the hole at 2 cm/s (a scripted insertion
/// that compensates the grasp error exactly: an oracle, for tests).
pub fn oracle_target(
    g: &Geometry,
    error: &Isometry3<f64>,
    t: f64,
    start_height: f64,
) -> Isometry3<f64> {
    let depth = (-start_height + 0.02 * t).min(g.bore_depth + 0.01);
    Translation3::identity() * g.tip_in_hole(depth) * error.inverse()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::grasp::demonstrations;

    fn reference() -> Reference {
        let g = Geometry::default();
        Reference::fit(
            &demonstrations(&g, &mut Rng::new(1), 204, 12, &GraspLimits::default()),
            0,
        )
        .unwrap()
    }

    #[test]
    fn sampling_moves_u_max_dt_per_period_in_its_units() {
        // In domain units each period's step is u_max dt long in metres and radians; in box
        // sides it is u_max dt long once every axis is divided by its side.
        let r = reference();
        let side: [f64; 6] = std::array::from_fn(|i| r.upper[i] - r.lower[i]);
        let start = start_pose(&Geometry::default(), 0.03);
        for (units, scale) in [(SpeedUnits::Domain, [1.0; 6]), (SpeedUnits::UnitBox, side)] {
            let mut s = Sampling::new(r.clone(), 3, 0.5, units, 0.01);
            s.start().unwrap();
            let mut full = 0;
            for k in 0..200 {
                let before = s.desired;
                let goal = s.goal;
                s.command(k, &start).unwrap();
                let (Some(a), Some(b)) = (before, s.desired) else {
                    continue;
                };
                if b == goal {
                    continue; // the step that reaches a sample may be shorter
                }
                let n = (0..6)
                    .map(|i| ((b[i] - a[i]) / scale[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!((n - 0.005).abs() < 1e-12, "{units:?} step {k}: {n}");
                full += 1;
            }
            assert!(full > 100, "{units:?}: {full} full steps");
        }
    }

    /// An oracle that knows the grasp error.
    struct Oracle(Geometry, Isometry3<f64>);
    impl Policy for Oracle {
        fn start(&mut self) -> Result<(), TrialError> {
            Ok(())
        }
        fn command(
            &mut self,
            now_ns: u64,
            _o: &Isometry3<f64>,
        ) -> Result<Option<Offer>, TrialError> {
            Ok(Some(Offer::of(
                now_ns,
                &oracle_target(&self.0, &self.1, now_ns as f64 * 1e-9, 0.03),
            )))
        }
    }

    #[test]
    fn an_oracle_that_knows_the_grasp_inserts_and_holding_above_does_not() {
        let config = TrialConfig {
            max_time: 5.0,
            ..TrialConfig::default()
        };
        let r = reference();
        let e = grasp::sample_grasp(&mut Rng::new(9), &config.grasp);
        let ok = run_trial(&config, &r, &e, &mut Oracle(config.geometry.clone(), e)).unwrap();
        assert!(ok.time_s.is_some(), "{ok:?}");
        assert_eq!(ok.safety.total(), 0);
        let hold = start_pose(&config.geometry, config.start_height);
        let miss = run_trial(
            &TrialConfig {
                max_time: 1.0,
                ..config
            },
            &r,
            &e,
            &mut Hold(hold),
        )
        .unwrap();
        assert!(miss.time_s.is_none());
    }

    #[test]
    fn the_lead_integrates_its_own_state_and_stays_on_the_leash() {
        let leash = Leash::default();
        let u = [0.05, 0.0, -0.05, 0.0, 0.0, 0.1];
        // A free arm that is exactly where it was told: the desired point moves by u dt.
        let x = lead(None, &[0.0; 6], &u, 0.01, &leash);
        assert!((x[0] - 5e-4).abs() < 1e-15 && (x[2] + 5e-4).abs() < 1e-15);
        assert!((x[5] - 1e-3).abs() < 1e-15);
        // A blocked arm (the observed point never moves): after 10 s the desired point has
        // run ahead by exactly the leash, in the direction of u, not by u * 10 s.
        let mut d = None;
        for _ in 0..1000 {
            d = Some(lead(d, &[0.0; 6], &u, 0.01, &leash));
        }
        let d = d.unwrap();
        let p = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!((p - leash.position).abs() < 1e-12, "{d:?}");
        assert!((d[0] + d[2]).abs() < 1e-12 && d[0] > 0.0);
        assert!((d[5] - leash.orientation).abs() < 1e-12);
    }

    #[test]
    fn the_plunge_starts_below_the_surface_or_with_a_margin_on_proof() {
        let g = Geometry::default();
        let lim = GraspLimits::default();
        let mut p = Plunge::new(&g, &lim);
        // By default a peg pointing straight down starts once its nominal tip is below the
        // surface, where the actual one is below it for some grasps within the limits.
        assert!(!p.inside(&g.tip_in_hole(-0.0005)));
        assert!(p.inside(&g.tip_in_hole(0.0005)));
        // With a 1 mm margin it is a proof. Pointing straight down, the actual tip is at most
        // 15 mm lower or higher than the nominal one: a nominal tip 15.5 mm deep may still
        // have the peg on the surface, one 16.5 mm deep cannot.
        p.margin = 0.001;
        assert!(!p.inside(&g.tip_in_hole(0.0155)));
        assert!(p.inside(&g.tip_in_hole(0.0165)));
        // Tilted 10 degrees, the bound grows by 15 mm * (|sin| + cos - 1) ~ 2.4 mm.
        let tilt =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 10f64.to_radians());
        assert!(!p.inside(&(g.tip_in_hole(0.0175) * tilt)));
        assert!(p.inside(&(g.tip_in_hole(0.0195) * tilt)));
        // Inside: the lateral and angular lead shrink to the inside leash, the vertical one
        // is the full leash downwards; outside nothing changes.
        let leash = Leash::default();
        let obs = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0];
        let desired = [0.006, 0.008, 0.105, 0.03, 0.0, 0.04];
        let x = p.apply(0.0, desired, &g.tip_in_hole(0.02), &obs, &leash, None);
        assert!(
            (x[0].hypot(x[1]) - p.inside.position).abs() < 1e-12,
            "{x:?}"
        );
        assert!((x[2] - (obs[2] - leash.position)).abs() < 1e-15);
        assert!((x[3].hypot(x[5]) - p.inside.orientation).abs() < 1e-12);
        // Aligning, the orientation goes to the one given, or toward it by the outside
        // leash when it is farther.
        let inside = g.tip_in_hole(0.02);
        let mut aligned = |o: [f64; 3]| p.apply(0.0, desired, &inside, &obs, &leash, Some(&o));
        let near = [0.01, 0.0, -0.02];
        assert_eq!(&aligned(near)[3..6], &near);
        let x = aligned([0.2, 0.0, 0.0]);
        assert!((x[3] - leash.orientation).abs() < 1e-12 && x[4] == 0.0 && x[5] == 0.0);
        assert_eq!(
            p.apply(0.0, desired, &g.tip_in_hole(0.0), &obs, &leash, None),
            desired
        );
    }

    #[test]
    fn a_plunge_that_does_not_descend_lets_go_until_the_arm_is_lower() {
        let g = Geometry::default();
        // The default margin: any nominal tip below the surface starts a plunge. A patience
        // of 0.5 s.
        let mut p = Plunge::new(&g, &GraspLimits::default());
        p.patience = 0.5;
        let leash = Leash::default();
        let (obs, desired) = ([0.0; 6], [0.006, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let pressed = |x: [f64; 6]| x != desired;
        // Resting on the plate with the nominal tip 5 mm below the surface: it presses for
        // the patience, then lets go and stays let go at that height.
        let rest = g.tip_in_hole(0.005);
        for k in 0..50 {
            assert!(
                pressed(p.apply(k as f64 * 0.01, desired, &rest, &obs, &leash, None)),
                "{k}"
            );
        }
        for k in 52..200 {
            assert!(
                !pressed(p.apply(k as f64 * 0.01, desired, &rest, &obs, &leash, None)),
                "{k}"
            );
        }
        // 1 mm lower is not enough; 2.5 mm lower (the peg found the bore) presses again,
        // and a plunge that keeps descending keeps pressing past the patience.
        assert!(!pressed(p.apply(
            2.0,
            desired,
            &g.tip_in_hole(0.006),
            &obs,
            &leash,
            None
        )));
        for k in 0..100 {
            let pose = g.tip_in_hole(0.0075 + 0.0005 * k as f64);
            assert!(
                pressed(p.apply(2.0 + k as f64 * 0.01, desired, &pose, &obs, &leash, None)),
                "{k}"
            );
        }
        // Leaving the zone forgets the refutation: back at the old height it presses.
        p.apply(4.0, desired, &g.tip_in_hole(-0.01), &obs, &leash, None);
        assert!(pressed(p.apply(4.1, desired, &rest, &obs, &leash, None)));
    }

    /// Offers poses from a clock that lags: every command is 150 ms old.
    struct Late(Isometry3<f64>);
    impl Policy for Late {
        fn start(&mut self) -> Result<(), TrialError> {
            Ok(())
        }
        fn command(
            &mut self,
            now_ns: u64,
            _o: &Isometry3<f64>,
        ) -> Result<Option<Offer>, TrialError> {
            Ok(Some(Offer::of(now_ns.saturating_sub(150_000_000), &self.0)))
        }
    }

    #[test]
    fn stale_commands_are_not_applied_and_the_arm_holds() {
        // The late policy asks for a pose 5 cm lower and 2 cm to the side (onto the plate,
        // so that an arm that did follow could not end the trial by inserting); after the
        // first 150 ms every command is stale, so the arm holds the start pose (the first
        // ones are "fresh" because the clock saturates at 0 and are applied: that is the
        // lag, not the data).
        let config = TrialConfig {
            max_time: 1.0,
            ..TrialConfig::default()
        };
        let g = &config.geometry;
        let start = start_pose(g, config.start_height);
        let lower = Translation3::new(0.02, 0.0, -0.05) * start;
        let r = reference();
        let out = run_trial(&config, &r, &Isometry3::identity(), &mut Late(lower)).unwrap();
        assert!(out.safety.stale >= 80, "{:?}", out.safety);
        assert!(out.time_s.is_none());
    }
}
