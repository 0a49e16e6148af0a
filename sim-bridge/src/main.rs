//! `sim-bridge`: a simulated Franka Panda doing sensorless peg-in-hole through `ergodicd`.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use ergodic_client::{Client, peer_config};
use ergodic_engine::control::SpeedUnits;
use ergodic_engine::rng::Rng;
use ergodic_protocol::{Observation, Pose, State};
use ergodic_sim_bridge::geometry::{self, Geometry};
use ergodic_sim_bridge::grasp::{self, Reference};
use ergodic_sim_bridge::scene::{GraspModel, SceneConfig};
use ergodic_sim_bridge::trial::{
    self, Offer, Pacing, Policy, TrialConfig, TrialError, TrialOutcome,
};
use ergodic_sim_bridge::views::{self, SimFrame};
use ergodic_sim_bridge::{leash, plunge, policies};
use nalgebra::Isometry3;

#[derive(Parser)]
#[command(about = "A simulated Franka Panda doing sensorless peg-in-hole through ergodicd")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
enum Strategy {
    /// The online ergodic controller fed the observed pose.
    ClosedLoop,
    /// A trajectory generated offline by the same controller, then tracked.
    OpenLoop,
    /// Samples of the reference tracked one after another.
    Sampling,
}

impl Strategy {
    fn name(self) -> &'static str {
        match self {
            Self::ClosedLoop => "closed-loop",
            Self::OpenLoop => "open-loop",
            Self::Sampling => "sampling",
        }
    }
}

/// What the closed loop's desired pose is.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
enum Lead {
    /// The ergodic trajectory's own state, moved by the daemon's velocity and kept within a
    /// leash of the observed pose (1 cm, 0.05 rad).
    Desired,
    /// The daemon's `observed + u dt` (0.5 mm ahead at 0.05 m/s).
    Observed,
}

/// How the closed loop talks to the daemon.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Transport {
    /// Publish the state on `<session>/state`, take the command from `<session>/command`.
    Pubsub,
    /// Query `<session>/step` (request/response).
    Query,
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
        /// One CSV row per trial.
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
        /// Pace by the wall clock instead of waiting for each command.
        #[arg(long)]
        realtime: bool,
        /// What the closed loop commands: its own integrated state (`desired`) or the
        /// daemon's one-step lookahead of the observed pose (`observed`).
        #[arg(long, value_enum, default_value = "desired")]
        lead: Lead,
        /// With `--lead desired`: how far the desired position may lead the observed one, m.
        #[arg(long, default_value_t = leash::Leash::default().position)]
        leash_position: f64,
        /// ... and the desired orientation, rad (in the tangent space).
        #[arg(long, default_value_t = leash::Leash::default().orientation)]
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
        /// How long a plunge presses without descending 2 mm before it lets go, s.
        #[arg(long, default_value_t = plunge::Plunge::PATIENCE)]
        plunge_patience: f64,
        /// While plunging, hold the hand's orientation instead of turning it toward the one
        /// the demonstrations held at the observed position (Gaussian mixture regression of
        /// the reference).
        #[arg(long)]
        no_plunge_align: bool,
    },
}

/// The online controller: each observed pose goes to the daemon, its answer is the next
/// desired pose.
struct Daemon<'a> {
    rt: &'a tokio::runtime::Runtime,
    client: &'a Client,
    session: String,
    seq: u64,
    pacing: Pacing,
    wall: Instant,
    lead: Lead,
    leash: leash::Leash,
    reference: Reference,
    desired: Option<[f64; 6]>,
    dt: f64,
    round_trip_s: Option<f64>,
    /// With [`Transport::Pubsub`], the session's command subscription.
    commands: Option<ergodic_client::CommandSubscriber>,
    plunge: Option<plunge::Plunge>,
    /// Turn the hand toward the demonstrations' orientation while plunging.
    plunge_align: bool,
}

/// How long the lockstep loop waits for a command before it publishes the state again (the
/// daemon answers a repeated `(agent, seq)` with the logged command, applying nothing).
const RESEND_AFTER: Duration = Duration::from_secs(1);

impl Daemon<'_> {
    /// Publishes `state` and waits for the command answering its `seq`: in lockstep until it
    /// comes (resending it a few times), in real time at most the command's 100 ms shelf
    /// life, after which `None` (the arm holds).
    fn publish_and_wait(
        &self,
        state: State,
    ) -> Result<Option<ergodic_protocol::Command>, TrialError> {
        let Some(sub) = &self.commands else {
            return Err(TrialError::Policy("no command subscription".into()));
        };
        let seq = state.seq;
        let (tries, wait) = match self.pacing {
            Pacing::Lockstep => (5, RESEND_AFTER),
            Pacing::RealTime => (1, Duration::from_millis(100)),
        };
        for _ in 0..tries {
            self.client
                .publish_state(state.clone())
                .map_err(|e| TrialError::Policy(e.to_string()))?;
            let deadline = tokio::time::Instant::now() + wait;
            let got = self.rt.block_on(async {
                loop {
                    let sample = match tokio::time::timeout_at(deadline, sub.recv_async()).await {
                        Err(_) => return Ok(None),
                        Ok(Err(e)) => {
                            return Err(TrialError::Policy(format!("command subscription: {e}")));
                        }
                        Ok(Ok(s)) => s,
                    };
                    match ergodic_client::decode_sample(&sample) {
                        Ok(ergodic_protocol::Message::Command(c)) if c.seq == seq => {
                            return Ok(Some(c));
                        }
                        Ok(ergodic_protocol::Message::Error(e)) if e.seq == Some(seq) => {
                            return Err(TrialError::Policy(format!(
                                "the daemon refused state {seq}: {}",
                                e.message
                            )));
                        }
                        // Older commands, other agents' commands, undecodable samples: not ours.
                        _ => {}
                    }
                }
            })?;
            if got.is_some() {
                return Ok(got);
            }
        }
        match self.pacing {
            Pacing::Lockstep => Err(TrialError::Policy(format!(
                "no command for state {seq} after {tries} tries of {wait:?}"
            ))),
            Pacing::RealTime => Ok(None),
        }
    }
}

impl Daemon<'_> {
    fn wall_ns(&self) -> u64 {
        self.wall.elapsed().as_nanos() as u64
    }
}

impl Policy for Daemon<'_> {
    fn start(&mut self) -> Result<(), TrialError> {
        self.wall = Instant::now();
        self.desired = None;
        if let Some(p) = &mut self.plunge {
            p.reset();
        }
        self.rt
            .block_on(self.client.reset(&self.session))
            .map_err(|e| TrialError::Policy(e.to_string()))
    }

    fn command(
        &mut self,
        now_ns: u64,
        observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        let stamp_ns = if self.pacing == Pacing::RealTime {
            self.wall_ns()
        } else {
            now_ns
        };
        let Offer {
            position,
            orientation,
            ..
        } = Offer::of(stamp_ns, observed);
        self.seq += 1;
        let state = State {
            session: self.session.clone(),
            agent: 0,
            seq: self.seq,
            stamp_ns,
            observation: Observation::Pose(Pose {
                position,
                orientation,
            }),
        };
        let asked = Instant::now();
        let cmd = if self.commands.is_some() {
            match self.publish_and_wait(state)? {
                Some(c) => c,
                None => {
                    self.round_trip_s = None;
                    return Ok(None);
                }
            }
        } else {
            self.rt
                .block_on(self.client.step(state))
                .map_err(|e| TrialError::Policy(e.to_string()))?
        };
        self.round_trip_s = Some(asked.elapsed().as_secs_f64());
        if self.lead == Lead::Observed {
            return Ok(cmd.pose.map(|p| Offer {
                stamp_ns: cmd.stamp_ns,
                position: p.position,
                orientation: p.orientation,
            }));
        }
        let x_obs = self.reference.to_r6(observed);
        let mut x = leash::lead(self.desired, &x_obs, &cmd.velocity, self.dt, &self.leash);
        if let Some(p) = &mut self.plunge {
            // The regression is needed only where the plunge may press.
            let align = (self.plunge_align && p.inside(observed))
                .then(|| {
                    self.reference
                        .orientation_at(&[x_obs[0], x_obs[1], x_obs[2]])
                })
                .flatten();
            x = p.apply(
                now_ns as f64 * 1e-9,
                x,
                observed,
                &x_obs,
                &self.leash,
                align.as_ref(),
            );
        }
        let x = self.reference.clamp(&x);
        self.desired = Some(x);
        Ok(Some(Offer::of(cmd.stamp_ns, &self.reference.to_pose(&x))))
    }

    fn now_ns(&self, sim_ns: u64, _wall_ns: u64) -> u64 {
        if self.pacing == Pacing::RealTime {
            self.wall_ns()
        } else {
            sim_ns
        }
    }

    fn round_trip_s(&self) -> Option<f64> {
        self.round_trip_s
    }
}

/// The open-loop trajectory: the daemon's controller fed its own commands, offline.
fn offline_trajectory(
    rt: &tokio::runtime::Runtime,
    client: &Client,
    session: &str,
    x0: [f64; 6],
    steps: usize,
) -> Result<Vec<[f64; 6]>> {
    rt.block_on(client.reset(session))?;
    let mut x = x0;
    let mut out = Vec::with_capacity(steps);
    for seq in 0..steps as u64 {
        let state = State {
            session: session.to_string(),
            agent: 0,
            seq: seq + 1,
            stamp_ns: seq * 10_000_000,
            observation: Observation::Point(x.to_vec()),
        };
        let cmd = rt.block_on(client.step(state))?;
        x = std::array::from_fn(|i| cmd.next.get(i).copied().unwrap_or(x[i]));
        out.push(x);
    }
    Ok(out)
}

/// Largest tilt from which a 20 mm insertion is geometrically possible with the
/// Siemens clearance, degrees (two-point contact: (D_b - D cos t) / sin t >= 20 mm).
const MAX_TILT_DEG: f64 = 2.5;

/// Prints, for one trial: the reference's mass that is insertable for this grasp and inside
/// the bore, the share of the time the desired pose was insertable, the closest the actual
/// tip came to the axis near the mouth, the deepest it went, and the mean command gap.
fn diagnose(g: &Geometry, r: &Reference, e: &Isometry3<f64>, o: &TrialOutcome, seed: u64) {
    let mut rng = Rng::new(seed);
    let ins = r.mass_where(&mut rng, 20_000, |p| {
        geometry::insertable(g, &(p * e), MAX_TILT_DEG)
    });
    let inside = r.mass_where(&mut rng, 20_000, |p| {
        let tip = p * e;
        geometry::insertable(g, &tip, MAX_TILT_DEG)
            && geometry::tip_relative_to_hole(g, &tip).1 > 0.0
    });
    if o.trace.is_empty() {
        eprintln!(
            "  reference: {:.4} insertable, {:.4} inside for this grasp",
            ins, inside
        );
        return;
    }
    let n = o.trace.len() as f64;
    let capture = g.bore_radius - g.peg_radius + g.chamfer;
    let des_ins = o
        .trace
        .iter()
        .filter(|t| t.desired_lateral <= capture && t.desired_tilt_deg <= MAX_TILT_DEG)
        .count() as f64
        / n;
    let act_ins = o
        .trace
        .iter()
        .filter(|t| t.lateral <= capture && t.tilt_deg <= MAX_TILT_DEG)
        .count() as f64
        / n;
    let near = o
        .trace
        .iter()
        .filter(|t| t.depth > -0.003)
        .map(|t| t.lateral)
        .fold(f64::INFINITY, f64::min);
    let deepest = o
        .trace
        .iter()
        .map(|t| t.depth)
        .fold(f64::NEG_INFINITY, f64::max);
    let min_tilt = o
        .trace
        .iter()
        .map(|t| t.tilt_deg)
        .fold(f64::INFINITY, f64::min);
    let gap = o.trace.iter().map(|t| t.gap).sum::<f64>() / n;
    let gap_z = o.trace.iter().map(|t| t.gap_z).sum::<f64>() / n;
    eprintln!(
        "  reference: {ins:.4} insertable, {inside:.4} inside for this grasp; desired insertable \
         {des_ins:.3} of the time, actual {act_ins:.3}; closest to the axis within 3 mm of the \
         mouth {:.1} mm; deepest {:.1} mm; least tilt {min_tilt:.1} deg; mean gap {:.2} mm \
         (vertical {:.2} mm)",
        near * 1e3,
        deepest * 1e3,
        gap * 1e3,
        gap_z * 1e3
    );
}

fn write_trace(path: &std::path::Path, o: &TrialOutcome) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut f =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    writeln!(
        f,
        "t,lateral,depth,tilt_deg,gap,gap_z,gap_deg,desired_lateral,desired_depth,desired_tilt_deg,penetration"
    )?;
    for t in &o.trace {
        writeln!(
            f,
            "{:.3},{:.6},{:.6},{:.3},{:.6},{:.6},{:.3},{:.6},{:.6},{:.3},{:.6}",
            t.t,
            t.lateral,
            t.depth,
            t.tilt_deg,
            t.gap,
            t.gap_z,
            t.gap_deg,
            t.desired_lateral,
            t.desired_depth,
            t.desired_tilt_deg,
            t.penetration
        )?;
    }
    Ok(())
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64
    } else {
        0.0
    };
    (m, var.sqrt())
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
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
        realtime,
        lead,
        leash_position,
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
        no_plunge_align,
    } = Cli::parse().command;
    let positive = |flag: &str, v: f64| {
        anyhow::ensure!(
            v.is_finite() && v > 0.0,
            "--{flag} must be a positive number, got {v}"
        );
        Ok(())
    };
    anyhow::ensure!(trials >= 1, "--trials must be at least 1");
    anyhow::ensure!(
        (1..=204).contains(&grasps),
        "--grasps must be 1..=204 (there are 204 demonstrations), got {grasps}"
    );
    positive("max-time", max_time)?;
    let u_max = u_max.unwrap_or(speed_units.default_u_max());
    positive("u-max", u_max)?;
    positive("leash-position", leash_position)?;
    positive("leash-orientation", leash_orientation)?;
    positive("prior", prior)?;
    positive("plunge-patience", plunge_patience)?;
    if let Some(m) = plunge_margin {
        anyhow::ensure!(m.is_finite(), "--plunge-margin must be a number, got {m}");
    }
    positive("box-pad", box_pad)?;
    positive("success-depth", success_depth)?;
    if let Some(id) = &rerun_recording_id {
        anyhow::ensure!(
            ergodic_viz::valid_recording_id(id),
            "--rerun-recording-id {id:?}: use 1-64 letters, digits, '-', '_' or '.'"
        );
    }
    positive("approach-radius", approach_radius)?;
    if let Some(k) = &grasp_stiffness {
        anyhow::ensure!(
            k.len() == 3,
            "--grasp-stiffness takes three numbers (x,y,z), got {}",
            k.len()
        );
    }
    for k in grasp_stiffness.iter().flatten() {
        positive("grasp-stiffness", *k)?;
    }
    positive("approach-lift", approach_lift)?;
    let bore = TrialConfig::default().geometry.bore_depth;
    anyhow::ensure!(
        success_depth <= bore,
        "--success-depth {success_depth} m is deeper than the bore ({bore} m)"
    );
    let config = TrialConfig {
        max_time,
        success_depth,
        pacing: if realtime {
            Pacing::RealTime
        } else {
            Pacing::Lockstep
        },
        trace_every: if trace.is_some() { 10 } else { 0 },
        scene: SceneConfig {
            grasp: match (grasp_arg, &grasp_stiffness) {
                (GraspArg::Rigid, _) => GraspModel::Rigid,
                (GraspArg::Compliant, None) => GraspModel::default(),
                (GraspArg::Compliant, Some(k)) => GraspModel::with_stiffness([k[0], k[1], k[2]]),
            },
            ..SceneConfig::default()
        },
        ..TrialConfig::default()
    };
    let g: Geometry = config.geometry.clone();
    let mut rng = Rng::new(seed);
    let approach = grasp::Approach {
        radius: approach_radius,
        lift: approach_lift,
    };
    let demos = grasp::demonstrations_with(&g, &mut rng, 204, grasps, &config.grasp, &approach);
    let reference = Reference::fit_with(&demos, seed, prior, box_pad)
        .context("fitting the reference to the demonstrations")?;
    let x0 = reference.clamp(&reference.to_r6(&trial::start_pose(&g, config.start_height)));

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let client = rt.block_on(async {
        let c = Client::open(peer_config(std::slice::from_ref(&connect))?, &prefix)
            .await?
            .with_timeout(Duration::from_secs(30));
        c.wait_for_daemon(Duration::from_secs(20)).await?;
        Ok::<_, ergodic_client::ClientError>(c)
    })?;
    if strategy != Strategy::Sampling {
        let _ = rt.block_on(client.delete(&session));
        let info = rt.block_on(client.create(reference.session(
            &session,
            u_max,
            speed_units.into(),
            &x0,
        )))?;
        eprintln!(
            "session {session}: W-hat ranks {:?}, preprocessed in {:.2} s",
            info.what_ranks,
            info.preprocess_us as f64 * 1e-6
        );
    }
    let steps = (max_time / config.policy_dt).round() as usize;
    let mut policy: Box<dyn Policy + '_> = match strategy {
        Strategy::ClosedLoop => Box::new(Daemon {
            rt: &rt,
            client: &client,
            session: session.clone(),
            seq: 0,
            pacing: config.pacing,
            wall: Instant::now(),
            lead,
            leash: leash::Leash {
                position: leash_position,
                orientation: leash_orientation,
            },
            reference: reference.clone(),
            desired: None,
            dt: config.policy_dt,
            round_trip_s: None,
            commands: match transport {
                Transport::Pubsub => Some(rt.block_on(client.subscribe_commands(&session))?),
                Transport::Query => None,
            },
            plunge: (!no_plunge).then(|| {
                let mut p = plunge::Plunge::new(&g, &config.grasp);
                p.margin = plunge_margin.unwrap_or(p.margin);
                p.patience = plunge_patience;
                p
            }),
            plunge_align: !no_plunge_align,
        }),
        Strategy::OpenLoop => {
            let traj = offline_trajectory(&rt, &client, &session, x0, steps)?;
            Box::new(policies::Trajectory::new(traj, reference.clone()))
        }
        Strategy::Sampling => Box::new(policies::Sampling::new(
            reference.clone(),
            seed,
            u_max,
            speed_units.into(),
            config.policy_dt,
        )),
    };

    let sink = ergodic_viz::Sink::start_with(
        &rerun,
        ergodic_viz::StreamOptions {
            recording_id: rerun_recording_id,
            blueprint: Some(views::blueprint(&session, &ergodic_viz::coverage_pairs(6))),
        },
        views::SimViews::new,
    )
    .context("--rerun")?;
    sink.send_wait(SimFrame::Setup {
        geometry: g.clone(),
        reference: Box::new(reference.clone()),
        inside: demos.iter().map(|d| d.inside).collect(),
    });
    let mut step0 = 0u64;
    let mut grasp_rng = Rng::new(seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut rows: Vec<TrialOutcome> = Vec::with_capacity(trials);
    for i in 0..trials {
        let e = if demonstrated_grasps {
            demos[i % demos.len()].grasp
        } else {
            grasp::sample_grasp(&mut grasp_rng, &config.grasp)
        };
        sink.send_wait(SimFrame::Trial {
            n: i,
            step: step0,
            grasp: grasp::grasp_row(&e),
        });
        let handle = sink.handle();
        let watch = trial::Watch {
            sink: &handle,
            step0,
        };
        let o = trial::run_trial_watched(&config, &reference, &e, policy.as_mut(), Some(watch))?;
        step0 += (o.sim_s / config.policy_dt).ceil() as u64 + 1;
        sink.send_wait(SimFrame::Outcome {
            n: i,
            time_s: o.time_s,
        });
        eprintln!(
            "trial {i}: {} ({:.1} s simulated in {:.1} s, {} refused, {} saturated steps)",
            o.time_s
                .map_or("fail".to_string(), |t| format!("inserted at {t:.2} s")),
            o.sim_s,
            o.wall_s,
            o.safety.total(),
            o.torque_saturated_steps
        );
        diagnose(&g, &reference, &e, &o, seed.wrapping_add(i as u64));
        if let Some(dir) = &trace {
            write_trace(&dir.join(format!("trial-{i}.csv")), &o)?;
        }
        rows.push(o);
    }
    if strategy != Strategy::Sampling {
        let _ = rt.block_on(client.delete(&session));
    }
    if sink.enabled() {
        let dropped = sink.dropped();
        sink.close();
        if dropped > 0 {
            eprintln!("rerun: {dropped} frames dropped (the sink's queue was full)");
        }
    }
    let times: Vec<f64> = rows.iter().filter_map(|r| r.time_s).collect();
    let (m, sd) = mean_sd(&times);
    let (sim, wall): (f64, f64) = rows
        .iter()
        .fold((0.0, 0.0), |(s, w), r| (s + r.sim_s, w + r.wall_s));
    println!("| strategy | trials | successes | time to insert (s) |");
    println!("|---|---|---|---|");
    println!(
        "| {} | {} | {} | {:.1} +- {:.1} |",
        strategy.name(),
        trials,
        times.len(),
        m,
        sd
    );
    eprintln!(
        "{:.1} s simulated in {:.1} s of wall time ({:.1}x real time)",
        sim,
        wall,
        sim / wall.max(1e-9)
    );
    if let Some(path) = out {
        let mut f =
            std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        writeln!(
            f,
            "trial,strategy,success,time_s,grasp_dx,grasp_dy,grasp_dz,grasp_rx,grasp_ry,grasp_rz"
        )?;
        for (i, r) in rows.iter().enumerate() {
            let g = r.grasp;
            writeln!(
                f,
                "{i},{},{},{},{},{},{},{},{},{}",
                strategy.name(),
                r.time_s.is_some(),
                r.time_s.map_or(String::new(), |t| format!("{t:.3}")),
                g[0],
                g[1],
                g[2],
                g[3],
                g[4],
                g[5]
            )?;
        }
    }
    Ok(())
}
