//! The `sim-bridge trials` flags and the [`Config`] they are validated into: every number
//! checked before anything starts, each refusal naming its flag.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};
use ergodic_engine::control::{SpeedUnits, WUpdate};

use crate::closed_loop::{self, Lead, PlungeOrientation, Transport};
use crate::grasp::{self, Approach};
use crate::leash::Leash;
use crate::plunge::Plunge;
use crate::scene::{GraspModel, SceneConfig};
use crate::trial::{Pacing, TrialConfig};

mod checks;
pub use checks::ConfigError;
use checks::{positive, robustness, within};

/// The command line of `sim-bridge`.
#[derive(Parser)]
#[command(
    about = "A simulated Franka Panda doing sensorless peg-in-hole through ergodicd",
    long_about = None
)]
pub struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
/// How a trial sets the desired pose.
pub enum Strategy {
    /// The online ergodic controller fed the observed pose.
    ClosedLoop,
    /// A trajectory generated offline by the same controller, then tracked.
    OpenLoop,
    /// Samples of the reference tracked one after another.
    Sampling,
}

impl Strategy {
    /// The strategy's name in Table IV and the CSV (its flag value).
    pub fn name(self) -> &'static str {
        match self {
            Self::ClosedLoop => "closed-loop",
            Self::OpenLoop => "open-loop",
            Self::Sampling => "sampling",
        }
    }
}

/// What `--u-max` measures ([`SpeedUnits`]).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
enum SpeedArg {
    /// Domain units (m, tangent rad) per second.
    Domain,
    /// Box sides per second.
    UnitBox,
}

impl SpeedArg {
    /// `--u-max` when it is not given. 3 box sides per second: on seeds 0-19 the closed
    /// loop's mean time fell from 7.4 s at 1 to 4.0 s at 3, and not further at 5 or 10
    /// (docs/PEG_IN_HOLE.md); the leash still bounds the lead to 1 cm / 0.05 rad. 0.05 m
    /// (or rad) per second in domain units, the default before.
    fn default_u_max(self) -> f64 {
        match self {
            Self::Domain => 0.05,
            Self::UnitBox => 3.0,
        }
    }
}

impl From<SpeedArg> for SpeedUnits {
    fn from(a: SpeedArg) -> Self {
        match a {
            SpeedArg::Domain => SpeedUnits::Domain,
            SpeedArg::UnitBox => SpeedUnits::UnitBox,
        }
    }
}

/// How the session's steps round W(t) (`[controller] update`).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
enum UpdateArg {
    /// Each step adds its sample and rounds (the daemon's default before 2026-12-25, and
    /// the update of every trial docs/PEG_IN_HOLE.md reports before that date).
    Fast,
    /// Nine steps in ten hold their sample, the tenth folds them in (the daemon's default).
    Batched,
    /// Fixed ranks by projector splitting.
    Splitting,
    /// The first phase's update.
    Reference,
}

impl From<UpdateArg> for WUpdate {
    fn from(a: UpdateArg) -> Self {
        match a {
            UpdateArg::Fast => WUpdate::Fast,
            UpdateArg::Batched => WUpdate::Batched,
            UpdateArg::Splitting => WUpdate::Splitting,
            UpdateArg::Reference => WUpdate::Reference,
        }
    }
}

/// What the session's point mass is (`[controller] dynamics`).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
enum DynamicsArg {
    /// The command is a velocity.
    FirstOrder,
    /// The command is an acceleration bounded by `--a-max`.
    SecondOrder,
}

/// How the simulated fingers hold the peg.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
enum GraspArg {
    /// `GraspModel::default()`: the peg turns in the fingers against angular springs.
    Compliant,
    /// The peg welded to the hand.
    Rigid,
}

#[derive(Subcommand)]
enum Cmd {
    /// Runs insertion trials and prints the paper's Table IV.
    Trials {
        #[arg(long, value_enum, default_value = "closed-loop")]
        strategy: Strategy,
        #[arg(long, default_value_t = 10)]
        trials: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// One CSV row per trial: its outcome, why it failed (missed, tilted, aligned,
        /// entered), where the actual tip went, and its true grasp error.
        #[arg(long)]
        out: Option<std::path::PathBuf>,
        /// The daemon's Zenoh endpoint.
        #[arg(long, default_value = "tcp/127.0.0.1:7447")]
        connect: String,
        #[arg(long, default_value = "ergodic")]
        prefix: String,
        #[arg(long, default_value = "sim-bridge")]
        session: String,
        /// Longest trial, simulated seconds.
        #[arg(long, default_value_t = 40.0)]
        max_time: f64,
        /// Tip depth in the bore that counts as inserted, m.
        #[arg(long, default_value_t = 0.02)]
        success_depth: f64,
        /// Exploration speed, per second, in `--speed-units` (default 3 box sides, or 0.05 in
        /// domain units).
        #[arg(long)]
        u_max: Option<f64>,
        /// What `--u-max` measures: `unit-box` sides (the steepest descent in the unit box,
        /// the paper's Omega with L = 1: every axis moves in proportion to its side) or
        /// `domain` units (m and tangent rad: the short position sides get most of the speed).
        #[arg(long, value_enum, default_value = "unit-box")]
        speed_units: SpeedArg,
        /// The session's dynamics: `second-order` commands accelerations bounded by `--a-max`
        /// (the speed still by `--u-max`): acceleration-limited desired poses.
        #[arg(long, value_enum, default_value = "first-order")]
        dynamics: DynamicsArg,
        /// With `--dynamics second-order`: the acceleration bound, per second squared in
        /// `--speed-units` (default 10 u_max per second: full speed in 0.1 s).
        #[arg(long)]
        a_max: Option<f64>,
        /// How the session's steps round W(t): `fast` (each step rounds; the update of the
        /// trials docs/PEG_IN_HOLE.md reports before 2026-12-25, so they reproduce),
        /// `batched` (the daemon's default: nine steps in ten hold their sample),
        /// `splitting` or `reference`.
        #[arg(long, value_enum, default_value = "fast")]
        update: UpdateArg,
        /// Pace by the wall clock instead of waiting for each command.
        #[arg(long)]
        realtime: bool,
        /// What the closed loop commands: its own integrated state (`desired`) or the
        /// daemon's one-step lookahead of the observed pose (`observed`).
        #[arg(long, value_enum, default_value = "desired")]
        lead: Lead,
        /// With `--lead desired`: how far the desired position may lead the observed one
        /// vertically (how hard a blocked arm presses: 500 N/m of impedance), m.
        #[arg(long, default_value_t = Leash::default().position)]
        leash_position: f64,
        /// ... and horizontally, m, bounded apart from the vertical, so that a peg pressed on
        /// the plate keeps its lateral lead and slides across it.
        #[arg(long, default_value_t = Leash::LATERAL, conflicts_with = "leash_ball")]
        leash_lateral: f64,
        /// Bound the whole position lead by `--leash-position` as one distance instead (the
        /// leash before `--leash-lateral`: a press at the full bound left almost no lateral
        /// lead, and a peg on the plate barely slid).
        #[arg(long)]
        leash_ball: bool,
        /// With `--lead desired`: how far the desired orientation may lead the observed one,
        /// rad (in the tangent space).
        #[arg(long, default_value_t = Leash::default().orientation)]
        leash_orientation: f64,
        /// Write each trial's trace (10 Hz) to DIR/trial-N.csv.
        #[arg(long)]
        trace: Option<std::path::PathBuf>,
        /// Trials cycle through the grasps the demonstrations were made with (the paper's
        /// trials used two grasps it had demonstrated) instead of drawing new ones.
        #[arg(long)]
        demonstrated_grasps: bool,
        /// How many grasps the 204 demonstrations are made with.
        #[arg(long, default_value_t = 12)]
        grasps: usize,
        /// The GMM's isotropic covariance prior in the unit box (the paper's 5e-3).
        #[arg(long, default_value_t = 5e-3)]
        prior: f64,
        /// How the closed loop reaches the daemon: publish states and subscribe to commands,
        /// or query the step.
        #[arg(long, value_enum, default_value = "pubsub")]
        transport: Transport,
        /// Rerun views: `off`, a file ending in `.rrd`, or a viewer's URL
        /// (`rerun+http://127.0.0.1:9876/proxy`).
        #[arg(long, default_value = "off")]
        rerun: ergodic_viz::Target,
        /// The Rerun recording id; `ergodicd` logging under the same id (its
        /// `rerun_recording_id`) is merged with this run into one recording.
        #[arg(long)]
        rerun_recording_id: Option<String>,
        /// The reference's box: the demonstrations' bounding box padded by this share of
        /// its extent on each side.
        #[arg(long, default_value_t = 0.25)]
        box_pad: f64,
        /// How the simulated fingers hold the peg: `compliant` (it turns in them, the
        /// default) or `rigid` (welded to the hand, as before).
        #[arg(long, value_enum, default_value = "compliant")]
        grasp: GraspArg,
        /// With `--grasp compliant`: the rotational stiffness about the TCP's x (across the
        /// pads), y (the fingers' closing axis) and z (the peg's axis), N m/rad, instead of
        /// `GraspModel::default()`'s; the damping is scaled to stay as near critical.
        #[arg(long, value_delimiter = ',')]
        grasp_stiffness: Option<Vec<f64>>,
        /// Largest distance from the bore's axis of the approach demonstrations' tip, m.
        #[arg(long, default_value_t = grasp::Approach::default().radius)]
        approach_radius: f64,
        /// Largest height above the surface of the approach demonstrations' tip, m.
        #[arg(long, default_value_t = grasp::Approach::default().lift)]
        approach_lift: f64,
        /// The closed loop does not shrink its leash and press down once the observed pose
        /// says the peg is in the bore (`plunge::Plunge`).
        #[arg(long)]
        no_plunge: bool,
        /// How far below the plate's surface the plunge needs the actual tip to be for every
        /// grasp within the limits before it presses, m (`0.001`: a proof). The default is
        /// minus the grasp bound: a peg pointing down presses once its nominal tip is below
        /// the surface, and lets go if the arm does not descend (it is on the plate, or jammed).
        #[arg(long, allow_hyphen_values = true)]
        plunge_margin: Option<f64>,
        /// How long a plunge presses without descending 2 mm before it lets go, s; by default
        /// 4 with `--plunge-orientation wiggle` (time for the cone to widen to 14 degrees and
        /// turn four times), 1 otherwise.
        #[arg(long)]
        plunge_patience: Option<f64>,
        /// What the plunge does with the hand's orientation: while the peg does not descend,
        /// sweep the hand's tilt in a cone widening by 4 degrees a second up to `--wiggle-max`,
        /// one turn a second, about the orientation it had when it last descended (`wiggle`, so a peg
        /// that entered tilted comes free whatever the grasp); turn it toward the one the
        /// demonstrations held at the observed position (`demonstrations`, Gaussian mixture
        /// regression of the reference: the default before, best on demonstrated grasps); hold
        /// it (`hold`); or let it follow the observed one with no rotational stiffness
        /// (`yield`).
        #[arg(long, value_enum, default_value = "wiggle")]
        plunge_orientation: PlungeOrientation,
        /// The same as `--plunge-orientation hold` (kept for the commands in
        /// docs/PEG_IN_HOLE.md).
        #[arg(long, conflicts_with = "plunge_orientation")]
        no_plunge_align: bool,
        /// The wiggle's largest tilt of the hand, degrees (above the grasp's 10-degree bound;
        /// 8 before). More than 0, at most 45.
        #[arg(long, value_name = "DEG", default_value_t = Plunge::WIGGLE_MAX_DEG)]
        wiggle_max: f64,
        /// Zero-mean Gaussian noise of this standard deviation, rad, on every joint position
        /// the controller reads (the impedance law and the observed pose the policy gets),
        /// drawn from the trial's seed; 0: none. At most 0.01.
        #[arg(long, value_name = "RAD", default_value_t = 0.0)]
        encoder_noise: f64,
        /// Each commanded joint torque is multiplied by 1 + FRACTION * N(0, 1), drawn from the
        /// trial's seed; 0: none. At most 1.
        #[arg(long, value_name = "FRACTION", default_value_t = 0.0)]
        torque_noise: f64,
        /// Every desired pose the policy sets reaches the impedance controller this many
        /// milliseconds of simulated time later (at the first 1 ms physics step at or after); 0:
        /// at once. At most 100, the watchdog's limit on a command's age.
        #[arg(long, value_name = "MS", default_value_t = 0.0)]
        command_delay_ms: f64,
        /// The simulated peg's mass and inertia times X; the controller's model keeps the
        /// nominal peg. 1: as modelled. More than 0, at most 10.
        #[arg(long, value_name = "X", default_value_t = 1.0)]
        peg_mass_scale: f64,
    },
}

/// How many demonstrations the reference is fitted to.
pub const DEMONSTRATIONS: usize = 204;

/// A `sim-bridge trials` run, validated.
#[derive(Debug, Clone)]
pub struct Config {
    /// How the trials set the desired pose.
    pub strategy: Strategy,
    /// How many trials.
    pub trials: usize,
    /// Seeds the demonstrations, the reference's fit, the grasps and the sampling.
    pub seed: u64,
    /// One CSV row per trial (`--out`).
    pub out: Option<PathBuf>,
    /// The daemon's Zenoh endpoint.
    pub connect: String,
    /// The daemon's key prefix.
    pub prefix: String,
    /// The session the closed and open loops create.
    pub session: String,
    /// One trial's settings (time limit, success depth, pacing, trace, the grasp's physics,
    /// the robustness flags' disturbances and peg mass).
    pub trial: TrialConfig,
    /// Exploration speed, per second in `speed_units`.
    pub u_max: f64,
    /// What `u_max` measures.
    pub speed_units: SpeedUnits,
    /// The acceleration bound of a second-order session (`--dynamics second-order`), per
    /// second squared in `speed_units`; `None`: first order.
    pub a_max: Option<f64>,
    /// How the session's steps round W(t).
    pub update: WUpdate,
    /// The closed loop's lead, leash, transport and plunge.
    pub closed_loop: closed_loop::Settings,
    /// Where each trial's trace goes (`DIR/trial-N.csv`).
    pub trace: Option<PathBuf>,
    /// Trials cycle through the demonstrated grasps instead of drawing new ones.
    pub demonstrated_grasps: bool,
    /// How many grasps the demonstrations are made with.
    pub grasps: usize,
    /// The GMM's isotropic covariance prior in the unit box.
    pub prior: f64,
    /// The reference box's padding, a share of the demonstrations' extent on each side.
    pub box_pad: f64,
    /// Where the approach demonstrations put the tip.
    pub approach: Approach,
    /// Where the Rerun views go.
    pub rerun: ergodic_viz::Target,
    /// The Rerun recording id.
    pub rerun_recording_id: Option<String>,
}

impl Config {
    /// Validates the parsed command line (in the order of the checks, the first bad flag is
    /// the one named).
    pub fn from_cli(cli: Cli) -> Result<Self, ConfigError> {
        let Cmd::Trials {
            strategy,
            trials,
            seed,
            out,
            connect,
            prefix,
            session,
            max_time,
            success_depth,
            u_max,
            speed_units,
            dynamics,
            a_max,
            update,
            realtime,
            lead,
            leash_position,
            leash_lateral,
            leash_ball,
            leash_orientation,
            trace,
            demonstrated_grasps,
            grasps,
            prior,
            transport,
            rerun,
            rerun_recording_id,
            box_pad,
            grasp: grasp_arg,
            grasp_stiffness,
            approach_radius,
            approach_lift,
            no_plunge,
            plunge_margin,
            plunge_patience,
            plunge_orientation,
            no_plunge_align,
            wiggle_max,
            encoder_noise,
            torque_noise,
            command_delay_ms,
            peg_mass_scale,
        } = cli.command;
        if trials < 1 {
            return Err(ConfigError::NoTrials);
        }
        if !(1..=DEMONSTRATIONS).contains(&grasps) {
            return Err(ConfigError::Grasps(grasps));
        }
        positive("max-time", max_time)?;
        let u_max = u_max.unwrap_or(speed_units.default_u_max());
        positive("u-max", u_max)?;
        let a_max = match (dynamics, a_max) {
            (DynamicsArg::FirstOrder, None) => None,
            (DynamicsArg::FirstOrder, Some(_)) => return Err(ConfigError::AMaxFirstOrder),
            (DynamicsArg::SecondOrder, a) => {
                let a = a.unwrap_or(10.0 * u_max);
                positive("a-max", a)?;
                Some(a)
            }
        };
        positive("leash-position", leash_position)?;
        positive("leash-orientation", leash_orientation)?;
        positive("leash-lateral", leash_lateral)?;
        positive("prior", prior)?;
        if let Some(p) = plunge_patience {
            positive("plunge-patience", p)?;
        }
        let wiggle_max = within("wiggle-max", wiggle_max, (0.0, 45.0), true, "(0, 45]")?;
        let plunge_orientation = if no_plunge_align {
            PlungeOrientation::Hold
        } else {
            plunge_orientation
        };
        if let Some(m) = plunge_margin
            && !m.is_finite()
        {
            return Err(ConfigError::PlungeMargin(m));
        }
        positive("box-pad", box_pad)?;
        positive("success-depth", success_depth)?;
        if let Some(id) = &rerun_recording_id
            && !ergodic_viz::valid_recording_id(id)
        {
            return Err(ConfigError::RecordingId(id.clone()));
        }
        positive("approach-radius", approach_radius)?;
        if let Some(k) = &grasp_stiffness
            && k.len() != 3
        {
            return Err(ConfigError::GraspStiffness(k.len()));
        }
        for k in grasp_stiffness.iter().flatten() {
            positive("grasp-stiffness", *k)?;
        }
        positive("approach-lift", approach_lift)?;
        let (disturbances, peg_mass_scale) = robustness(
            encoder_noise,
            torque_noise,
            command_delay_ms,
            peg_mass_scale,
        )?;
        let bore = TrialConfig::default().geometry.bore_depth;
        if success_depth > bore {
            return Err(ConfigError::DeeperThanBore {
                depth: success_depth,
                bore,
            });
        }
        let trial = TrialConfig {
            max_time,
            success_depth,
            pacing: if realtime {
                Pacing::RealTime
            } else {
                Pacing::Lockstep
            },
            trace_every: if trace.is_some() { 10 } else { 0 },
            disturbances,
            scene: SceneConfig {
                grasp: match (grasp_arg, &grasp_stiffness) {
                    (GraspArg::Rigid, _) => GraspModel::Rigid,
                    (GraspArg::Compliant, None) => GraspModel::default(),
                    (GraspArg::Compliant, Some(k)) => {
                        GraspModel::with_stiffness([k[0], k[1], k[2]])
                    }
                },
                peg_mass_scale,
                ..SceneConfig::default()
            },
            ..TrialConfig::default()
        };
        let plunge = (!no_plunge).then(|| {
            let mut p = Plunge::new(&trial.geometry, &trial.grasp);
            p.margin = plunge_margin.unwrap_or(p.margin);
            p.patience = plunge_patience.unwrap_or(match plunge_orientation {
                PlungeOrientation::Wiggle => Plunge::WIGGLE_PATIENCE,
                _ => Plunge::PATIENCE,
            });
            p.wiggle.max = wiggle_max.to_radians();
            p
        });
        Ok(Self {
            strategy,
            trials,
            seed,
            out,
            connect,
            prefix,
            session,
            u_max,
            speed_units: speed_units.into(),
            a_max,
            update: update.into(),
            closed_loop: closed_loop::Settings {
                lead,
                leash: Leash {
                    position: leash_position,
                    lateral: (!leash_ball).then_some(leash_lateral),
                    orientation: leash_orientation,
                },
                transport,
                plunge,
                plunge_orientation,
            },
            trial,
            trace,
            demonstrated_grasps,
            grasps,
            prior,
            box_pad,
            approach: Approach {
                radius: approach_radius,
                lift: approach_lift,
            },
            rerun,
            rerun_recording_id,
        })
    }
}

#[cfg(test)]
mod tests;
