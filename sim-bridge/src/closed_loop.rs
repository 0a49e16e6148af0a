//! The closed loop, the bridge's heart: at every policy tick the observed pose goes to
//! `ergodicd` as a [`State`], and the daemon's [`Command`] becomes the next desired pose.
//!
//! [`Steering`] is what the loop does with the answers and needs no daemon (the sequence
//! numbers, the lead on its [`Leash`], the [`Plunge`]); [`ClosedLoop`] adds the transport:
//! request/response or publish/subscribe, paced in lockstep or by the wall clock.

use std::time::{Duration, Instant};

use ergodic_client::{Client, ClientError, CommandSubscriber};
use ergodic_protocol::{Command, Message, Observation, Pose, State};
use nalgebra::Isometry3;

use crate::grasp::Reference;
use crate::leash::{Leash, lead};
use crate::plunge::{Plunge, Turn};
use crate::trial::{Offer, Pacing, Policy, TrialError};

/// What the closed loop's desired pose is.
#[derive(Clone, Copy, PartialEq, Eq, Debug, clap::ValueEnum)]
pub enum Lead {
    /// The ergodic trajectory's own state, moved by the daemon's velocity and kept within a
    /// leash of the observed pose (1 cm down, 5 mm across, 0.05 rad).
    Desired,
    /// The daemon's `observed + u dt` (0.5 mm ahead at 0.05 m/s).
    Observed,
}

/// What the plunge does with the hand's orientation while it presses the peg in.
#[derive(Clone, Copy, PartialEq, Eq, Debug, clap::ValueEnum)]
pub enum PlungeOrientation {
    /// Turn it toward the orientation the demonstrations held at the observed position
    /// (Gaussian mixture regression of the reference).
    Demonstrations,
    /// Hold it where it is (within 0.005 rad).
    Hold,
    /// Let it follow the observed orientation, with no rotational stiffness against the
    /// bore's walls (`plunge::Turn::Yield`).
    Yield,
    /// Sweep its tilt in a widening cone while the peg does not descend, about the
    /// orientation it had when it last did (`plunge::Turn::Wiggle`).
    Wiggle,
}

/// How the closed loop talks to the daemon.
#[derive(Clone, Copy, PartialEq, Eq, Debug, clap::ValueEnum)]
pub enum Transport {
    /// Publish the state on `<session>/state`, take the command from `<session>/command`.
    Pubsub,
    /// Query `<session>/step` (request/response).
    Query,
}

/// How the closed loop is set up (from the `sim-bridge trials` flags).
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// What the desired pose is.
    pub lead: Lead,
    /// How far the desired pose may run ahead of the observed one (with [`Lead::Desired`]).
    pub leash: Leash,
    /// How the daemon is reached.
    pub transport: Transport,
    /// Pressing the peg in once the observed pose says it is in the bore; `None`: never.
    pub plunge: Option<Plunge>,
    /// What the plunge does with the hand's orientation.
    pub plunge_orientation: PlungeOrientation,
}

/// How long the lockstep loop waits for a command before it publishes the state again (the
/// daemon answers a repeated `(agent, seq)` with the logged command, applying nothing).
pub const RESEND_AFTER: Duration = Duration::from_secs(1);

/// How often a published state is sent and how long each try waits for its command: in
/// lockstep 5 tries of [`RESEND_AFTER`], in real time one try of the command's 100 ms shelf
/// life.
pub fn patience(pacing: Pacing) -> (usize, Duration) {
    match pacing {
        Pacing::Lockstep => (5, RESEND_AFTER),
        Pacing::RealTime => (1, Duration::from_millis(100)),
    }
}

/// What a message on the command subscription means while waiting for the answer to state
/// `seq`: the command answering it, the daemon's refusal of it, or `None` (older commands,
/// other agents' commands: not ours).
pub fn answer(message: Message, seq: u64) -> Option<Result<Command, TrialError>> {
    match message {
        Message::Command(c) if c.seq == seq => Some(Ok(c)),
        Message::Error(e) if e.seq == Some(seq) => Some(Err(TrialError::Policy(format!(
            "the daemon refused state {seq}: {}",
            e.message
        )))),
        _ => None,
    }
}

/// The clock states are stamped with and the trial reads: simulated time in lockstep, the
/// wall clock since the trial started in real time.
pub fn clock_ns(pacing: Pacing, sim_ns: u64, wall_ns: u64) -> u64 {
    match pacing {
        Pacing::Lockstep => sim_ns,
        Pacing::RealTime => wall_ns,
    }
}

/// The closed loop without its transport: the states it sends and the desired poses it
/// makes of the daemon's answers.
#[derive(Debug, Clone)]
pub struct Steering {
    session: String,
    /// The last state's sequence number; it runs on across trials (the daemon's reset
    /// forgets the session's history, not the agent's numbering).
    seq: u64,
    reference: Reference,
    /// Policy period, s.
    dt: f64,
    settings: Settings,
    /// The ergodic trajectory's own state (with [`Lead::Desired`]); `None` at a trial's start.
    desired: Option<[f64; 6]>,
}

impl Steering {
    /// Steering of `session` in `reference`'s box, every `dt` seconds.
    pub fn new(session: &str, reference: Reference, dt: f64, settings: Settings) -> Self {
        Self {
            session: session.to_string(),
            seq: 0,
            reference,
            dt,
            settings,
            desired: None,
        }
    }

    /// Starts a trial: the trajectory restarts at the observed pose and the plunge forgets.
    pub fn restart(&mut self) {
        self.desired = None;
        if let Some(p) = &mut self.settings.plunge {
            p.reset();
        }
    }

    /// The state reporting `observed` at `stamp_ns`, under the next sequence number.
    pub fn state(&mut self, stamp_ns: u64, observed: &Isometry3<f64>) -> State {
        let Offer {
            position,
            orientation,
            ..
        } = Offer::of(stamp_ns, observed);
        self.seq += 1;
        State {
            session: self.session.clone(),
            agent: 0,
            seq: self.seq,
            stamp_ns,
            observation: Observation::Pose(Pose {
                position,
                orientation,
            }),
            velocity: None,
        }
    }

    /// The desired pose `cmd` asks for, the arm being at `observed` at `now_ns` (the
    /// plunge's clock): with [`Lead::Observed`] the daemon's own pose (`None` if it sent
    /// none); with [`Lead::Desired`] the trajectory's state moved by the command's velocity
    /// on the leash, pressed in by the plunge, clamped to the reference's box.
    pub fn target(
        &mut self,
        now_ns: u64,
        observed: &Isometry3<f64>,
        cmd: &Command,
    ) -> Option<Offer> {
        if self.settings.lead == Lead::Observed {
            return cmd.pose.as_ref().map(|p| Offer {
                stamp_ns: cmd.stamp_ns,
                position: p.position,
                orientation: p.orientation,
            });
        }
        let s = &mut self.settings;
        let x_obs = self.reference.to_r6(observed);
        let mut x = lead(self.desired, &x_obs, &cmd.velocity, self.dt, &s.leash);
        if let Some(p) = &mut s.plunge {
            let turn = match s.plunge_orientation {
                PlungeOrientation::Hold => Turn::Hold,
                PlungeOrientation::Yield => Turn::Yield,
                PlungeOrientation::Wiggle => Turn::Wiggle,
                // The regression is needed only where the plunge may press; far from every
                // demonstration there is none, and the hand holds.
                PlungeOrientation::Demonstrations if p.inside(observed) => self
                    .reference
                    .orientation_at(&[x_obs[0], x_obs[1], x_obs[2]])
                    .map_or(Turn::Hold, Turn::Toward),
                PlungeOrientation::Demonstrations => Turn::Hold,
            };
            x = p.apply(now_ns as f64 * 1e-9, x, observed, &x_obs, &s.leash, turn);
        }
        let x = self.reference.clamp(&x);
        self.desired = Some(x);
        Some(Offer::of(cmd.stamp_ns, &self.reference.to_pose(&x)))
    }
}

/// The online controller as a trial policy: each observed pose goes to the daemon, its
/// answer is the next desired pose.
pub struct ClosedLoop<'a> {
    rt: &'a tokio::runtime::Runtime,
    client: &'a Client,
    session: String,
    pacing: Pacing,
    /// When the trial started (the real-time clock).
    wall: Instant,
    steering: Steering,
    round_trip_s: Option<f64>,
    /// With [`Transport::Pubsub`], the session's command subscription.
    commands: Option<CommandSubscriber>,
}

impl<'a> ClosedLoop<'a> {
    /// The closed loop of `session` (created on the daemon) through `client`, subscribed to
    /// its commands with [`Transport::Pubsub`].
    pub fn new(
        rt: &'a tokio::runtime::Runtime,
        client: &'a Client,
        session: &str,
        pacing: Pacing,
        steering: Steering,
    ) -> Result<Self, ClientError> {
        let commands = match steering.settings.transport {
            Transport::Pubsub => Some(rt.block_on(client.subscribe_commands(session))?),
            Transport::Query => None,
        };
        Ok(Self {
            rt,
            client,
            session: session.to_string(),
            pacing,
            wall: Instant::now(),
            steering,
            round_trip_s: None,
            commands,
        })
    }

    fn wall_ns(&self) -> u64 {
        self.wall.elapsed().as_nanos() as u64
    }

    /// Publishes `state` and waits for the command answering its `seq` ([`patience`]): in
    /// lockstep until it comes, in real time at most the command's shelf life, after which
    /// `None` (the arm holds).
    fn publish_and_wait(
        &self,
        sub: &CommandSubscriber,
        state: State,
    ) -> Result<Option<Command>, TrialError> {
        let seq = state.seq;
        let (tries, wait) = patience(self.pacing);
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
                    // Undecodable samples are not ours either.
                    if let Some(a) = ergodic_client::decode_sample(&sample)
                        .ok()
                        .and_then(|m| answer(m, seq))
                    {
                        return a.map(Some);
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

impl Policy for ClosedLoop<'_> {
    fn start(&mut self) -> Result<(), TrialError> {
        self.wall = Instant::now();
        self.steering.restart();
        self.rt
            .block_on(self.client.reset(&self.session))
            .map_err(|e| TrialError::Policy(e.to_string()))
    }

    fn command(
        &mut self,
        now_ns: u64,
        observed: &Isometry3<f64>,
    ) -> Result<Option<Offer>, TrialError> {
        let stamp_ns = clock_ns(self.pacing, now_ns, self.wall_ns());
        let state = self.steering.state(stamp_ns, observed);
        let asked = Instant::now();
        let cmd = match &self.commands {
            Some(sub) => match self.publish_and_wait(sub, state)? {
                Some(c) => c,
                None => {
                    self.round_trip_s = None;
                    return Ok(None);
                }
            },
            None => self
                .rt
                .block_on(self.client.step(state))
                .map_err(|e| TrialError::Policy(e.to_string()))?,
        };
        self.round_trip_s = Some(asked.elapsed().as_secs_f64());
        Ok(self.steering.target(now_ns, observed, &cmd))
    }

    fn now_ns(&self, sim_ns: u64, _wall_ns: u64) -> u64 {
        clock_ns(self.pacing, sim_ns, self.wall_ns())
    }

    fn round_trip_s(&self) -> Option<f64> {
        self.round_trip_s
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::geometry::Geometry;
    use crate::grasp::{GraspLimits, test_reference as reference};
    use crate::trial::start_pose;
    use ergodic_protocol::{ErrorCode, ErrorReply, SessionRef};

    fn settings(lead: Lead, plunge: Option<Plunge>) -> Settings {
        Settings {
            lead,
            leash: Leash::default(),
            transport: Transport::Query,
            plunge,
            plunge_orientation: PlungeOrientation::Hold,
        }
    }

    fn command(seq: u64, stamp_ns: u64, velocity: [f64; 6], pose: Option<Pose>) -> Command {
        Command {
            session: "s".into(),
            agent: 0,
            seq,
            stamp_ns,
            velocity: velocity.to_vec(),
            next: vec![0.0; 6],
            pose,
            metric: 0.0,
            compute_us: 0,
            acceleration: None,
        }
    }

    /// Where the reference puts an offer, in R^6.
    fn r6(r: &Reference, o: &Offer) -> [f64; 6] {
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            o.orientation[0],
            o.orientation[1],
            o.orientation[2],
            o.orientation[3],
        ));
        let p = o.position;
        r.to_r6(&Isometry3::from_parts(
            nalgebra::Translation3::new(p[0], p[1], p[2]),
            q,
        ))
    }

    #[test]
    fn states_count_up_across_trials_and_report_the_observed_pose() {
        let pose = start_pose(&Geometry::default(), 0.03);
        let mut s = Steering::new("peg", reference(), 0.01, settings(Lead::Desired, None));
        let a = s.state(5, &pose);
        let b = s.state(6, &pose);
        s.restart();
        let c = s.state(7, &pose);
        assert_eq!((a.seq, b.seq, c.seq), (1, 2, 3));
        assert_eq!((a.session.as_str(), a.agent, a.stamp_ns), ("peg", 0, 5));
        let o = Offer::of(5, &pose);
        assert_eq!(
            a.observation,
            Observation::Pose(Pose {
                position: o.position,
                orientation: o.orientation,
            })
        );
    }

    #[test]
    fn leading_by_the_observed_pose_offers_the_daemons_pose_as_it_came() {
        let r = reference();
        let pose = start_pose(&Geometry::default(), 0.03);
        let mut s = Steering::new("peg", r, 0.01, settings(Lead::Observed, None));
        let p = Pose {
            position: [0.4, 0.1, 0.2],
            orientation: [0.0, 1.0, 0.0, 0.0],
        };
        let got = s.target(99, &pose, &command(1, 42, [1.0; 6], Some(p)));
        assert_eq!(
            got,
            Some(Offer {
                stamp_ns: 42,
                position: p.position,
                orientation: p.orientation,
            })
        );
        // A command without a pose (a point session's): nothing to offer, the arm holds.
        assert_eq!(s.target(99, &pose, &command(2, 43, [1.0; 6], None)), None);
    }

    #[test]
    fn the_desired_lead_integrates_the_velocity_on_the_leash_and_restarts_at_the_arm() {
        let r = reference();
        let g = Geometry::default();
        let x0 = r.clamp(&r.to_r6(&start_pose(&g, 0.03)));
        let observed = r.to_pose(&x0);
        let mut s = Steering::new("peg", r.clone(), 0.01, settings(Lead::Desired, None));
        let slow = command(1, 7, [0.01, 0.0, 0.0, 0.0, 0.0, 0.0], None);
        // Each period moves the trajectory's own state by u dt = 0.1 mm, whatever the arm
        // did; the offer answers the command's state (its stamp).
        let first = s.target(0, &observed, &slow).unwrap();
        assert_eq!(first.stamp_ns, 7);
        let second = s.target(0, &observed, &slow).unwrap();
        assert!((r6(&r, &first)[0] - (x0[0] + 1e-4)).abs() < 1e-9);
        assert!((r6(&r, &second)[0] - (x0[0] + 2e-4)).abs() < 1e-9);
        // A new trial starts again at the arm.
        s.restart();
        let again = s.target(0, &observed, &slow).unwrap();
        assert!((r6(&r, &again)[0] - (x0[0] + 1e-4)).abs() < 1e-9);
        // However fast the daemon asks, the offer stays within the leash of the arm.
        let fast = command(2, 8, [100.0, 0.0, 0.0, 0.0, 0.0, 0.0], None);
        for _ in 0..10 {
            let x = r6(&r, &s.target(0, &observed, &fast).unwrap());
            assert!(x[0] - x0[0] <= Leash::default().position + 1e-9, "{x:?}");
        }
    }

    #[test]
    fn the_plunge_presses_down_only_once_the_arm_says_the_peg_is_in_the_bore() {
        let r = reference();
        let g = Geometry::default();
        let plunge = Plunge::new(&g, &GraspLimits::default());
        let still = command(1, 0, [0.0; 6], None);
        let z = |lead: Option<Plunge>, observed: &Isometry3<f64>| {
            let mut s = Steering::new("peg", r.clone(), 0.01, settings(Lead::Desired, lead));
            s.target(0, observed, &still).unwrap().position[2]
        };
        // Above the hole the plunge changes nothing: a still daemon holds the arm's pose.
        let above = start_pose(&g, 0.03);
        assert_eq!(z(Some(plunge), &above), z(None, &above));
        // With the nominal tip 5 mm below the surface it presses: the desired pose goes
        // below the observed one.
        let inside = g.tip_in_hole(0.005);
        let (pressed, held) = (z(Some(plunge), &inside), z(None, &inside));
        assert!(pressed < held - 1e-3, "{pressed} vs {held}");
    }

    #[test]
    fn only_this_states_command_or_refusal_answers_it() {
        let ours = command(3, 0, [0.0; 6], None);
        assert_eq!(
            answer(Message::Command(ours.clone()), 3).unwrap().unwrap(),
            ours
        );
        // An older command (a resent state's late answer) is not ours.
        assert!(answer(Message::Command(command(2, 0, [0.0; 6], None)), 3).is_none());
        let refusal = |seq| {
            let mut e = ErrorReply::new(ErrorCode::InvalidState, "observation[2] is NaN");
            e.seq = seq;
            Message::Error(e)
        };
        match answer(refusal(Some(3)), 3) {
            Some(Err(TrialError::Policy(m))) => {
                assert_eq!(m, "the daemon refused state 3: observation[2] is NaN")
            }
            other => panic!("{other:?}"),
        }
        assert!(answer(refusal(Some(4)), 3).is_none());
        assert!(answer(refusal(None), 3).is_none());
        assert!(
            answer(
                Message::Reset(SessionRef {
                    session: "s".into()
                }),
                3
            )
            .is_none()
        );
    }

    #[test]
    fn lockstep_resends_and_reads_simulated_time_real_time_waits_one_shelf_life() {
        assert_eq!(patience(Pacing::Lockstep), (5, RESEND_AFTER));
        assert_eq!(patience(Pacing::RealTime), (1, Duration::from_millis(100)));
        assert_eq!(clock_ns(Pacing::Lockstep, 10, 20), 10);
        assert_eq!(clock_ns(Pacing::RealTime, 10, 20), 20);
    }
}
