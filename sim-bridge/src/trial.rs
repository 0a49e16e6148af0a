//! One insertion trial: a fresh grasp error, the arm started above the hole, the 1 kHz
//! impedance loop, and at 100 Hz a policy that sets the desired pose through the
//! [`Watchdog`]. Success is the actual peg tip at least `success_depth` inside the bore.
//!
//! The trial's grasp error is a [`TrueGrasp`], which only this module reads: it goes to the
//! physics ([`Scene`]) and to the trial's record (the outcome's grasp, the trace's desired
//! tip), never to the [`Policy`], which is given the clock and the pose the controller's
//! model computes from the joint encoders, as on a real arm.

use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Vector3};

use crate::disturbances::{Delay, Disturbances, Noise};
use crate::failure::{Failure, Reach};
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

/// The trial's true grasp error (the peg in the nominal peg-tip frame): what the simulated
/// fingers hold the peg at, which a real robot cannot measure. Its field is private to this
/// file and it has no accessor, `Debug` or comparison, so nothing outside the trial runner
/// (the policies, the closed loop, the plunge, the reference) can read it.
#[derive(Clone)]
pub struct TrueGrasp(Isometry3<f64>);

impl TrueGrasp {
    /// The trial's grasp is `error`.
    pub fn new(error: Isometry3<f64>) -> Self {
        Self(error)
    }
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
    /// Encoder noise, torque noise and command delay (none by default).
    pub disturbances: Disturbances,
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
            disturbances: Disturbances::default(),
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
    /// Where the actual tip went, at every physics step.
    pub reach: Reach,
    /// Why it failed (None on success), from `reach`.
    pub failure: Option<Failure>,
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

/// Runs one trial with the peg held at `grasp`; `seed` seeds its noise
/// ([`TrialConfig::disturbances`]).
pub fn run_trial(
    config: &TrialConfig,
    reference: &Reference,
    grasp: &TrueGrasp,
    seed: u64,
    policy: &mut dyn Policy,
) -> Result<TrialOutcome, TrialError> {
    run_trial_watched(config, reference, grasp, seed, policy, None)
}

/// [`run_trial`], showing every policy tick on `watch` when given (never blocking: frames
/// that find the sink's queue full are dropped and counted there).
pub fn run_trial_watched(
    config: &TrialConfig,
    reference: &Reference,
    grasp: &TrueGrasp,
    seed: u64,
    policy: &mut dyn Policy,
    watch: Option<Watch<'_>>,
) -> Result<TrialOutcome, TrialError> {
    let error = &grasp.0;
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
    let mut noise = Noise::new(&config.disturbances, seed);
    let mut line = Delay::new(config.disturbances.command_delay_ns);
    let mut reach = Reach::default();
    for k in 0..steps {
        // `q` is the arm's; the controller reads `q_read`, through the encoders' noise.
        let (q, qd) = scene.joints();
        let q_read = noise.encoders(&q);
        let sim_ns = (scene.time() * 1e9).round() as u64;
        let observed = (k % per_policy == 0).then(|| model.tool_pose(&q_read));
        if let Some(observed) = &observed {
            if config.trace_every > 0 && (k / per_policy).is_multiple_of(config.trace_every) {
                trace.push(trace_row(g, &scene, observed, dog.safe_pose(), error));
            }
            if let Some(offer) = policy.command(sim_ns, observed)? {
                line.send(sim_ns, offer);
            }
        }
        // A command reaches the watchdog and the impedance law once its delay is over.
        while let Some(offer) = line.due(sim_ns) {
            let now = policy.now_ns(sim_ns, wall.elapsed().as_nanos() as u64);
            let _ = dog.offer(now, offer.stamp_ns, offer.position, offer.orientation);
        }
        if let Some(observed) = observed {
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
        let cmd = ctl.torque(&q_read, &qd, dog.safe_pose());
        saturated += u64::from(cmd.saturated());
        at_limit += u64::from((0..DOF).any(|i| q[i] < Q_MIN[i] + 0.05 || q[i] > Q_MAX[i] - 0.05));
        scene.step(&noise.torques(&cmd.tau));
        let tip = scene.peg_tip();
        reach.see(g, &tip);
        if g.insertion_depth(&tip.translation.vector)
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
        reach,
        failure: time_s.is_none().then(|| reach.failure(g)),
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

#[cfg(test)]
mod tests;
