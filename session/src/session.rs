//! One session: a checked spec, its TT controller, and each agent's last command and
//! observation. Applying a state is deterministic, so a log of applied states rebuilds the
//! session bit for bit; the daemon's restore and `ergodic replay` both rely on it.

use std::collections::HashMap;

use ergodic_engine::cancel::Cancel;
use ergodic_engine::control::{Controller, TtController};
use ergodic_engine::manifold::r6_to_pose;
use ergodic_engine::preprocess::tt_controller;
use ergodic_engine::spec::ReferenceSpec;
use ergodic_engine::spectral::Domain;
use ergodic_engine::tt::TensorTrain;
use ergodic_protocol::recording::{RecordLine, ReferenceChange};
use ergodic_protocol::{
    CheckedCreate, Command, CreateSession, ErrorCode, ErrorReply, Limits, Observation, Pose,
    SessionInfo, State, UpdateReference, check_state, check_update,
};

use nalgebra::UnitQuaternion;

use crate::agent::{
    AgentLast, Kept, Last, copy_observation, copy_velocity, same_bits, same_floats, same_velocity,
};
use crate::change::{Current, Prepared, prepare};
use crate::record::{self, Logged};

/// A live session.
pub struct Session {
    id: String,
    /// The request, with the reference explored now (a reference update replaces it).
    request: CreateSession,
    checked: CheckedCreate,
    /// Whether the reference or W-hat differ from the stored request's (a snapshot keeps them).
    changed: bool,
    domain: Domain,
    x0: Vec<f64>,
    dt: f64,
    u_max: f64,
    orientation: Option<(usize, UnitQuaternion<f64>)>,
    ctrl: TtController,
    preprocess_us: u64,
    agents: HashMap<u32, Last>,
    next_index: u64,
}

/// What a state is to the session, by the retry rule of protocol version 2.
#[derive(Debug)]
pub enum Seen<'a> {
    /// A new state: check and apply it.
    New,
    /// The agent's last applied state again (same seq and observation, bit for bit): answer
    /// with its command, apply nothing.
    Retry(&'a Command),
    /// The agent's last seq with another observation: a client bug, refused `seq_reused`.
    SeqReused,
}

/// The same decisions, bit for bit: velocity, next point, metric, pose and acceleration. The
/// fields a command echoes from its state, and `compute_us` (a measurement), are not
/// decisions.
pub fn same_decisions(a: &Command, b: &Command) -> bool {
    let pose = match (&a.pose, &b.pose) {
        (Some(p), Some(q)) => {
            same_floats(&p.position, &q.position) && same_floats(&p.orientation, &q.orientation)
        }
        (None, None) => true,
        _ => false,
    };
    same_floats(&a.velocity, &b.velocity)
        && same_floats(&a.next, &b.next)
        && a.metric.to_bits() == b.metric.to_bits()
        && pose
        && same_velocity(a.acceleration.as_deref(), b.acceleration.as_deref())
}

fn internal(e: impl std::fmt::Display) -> ErrorReply {
    ErrorReply::new(ErrorCode::Internal, e.to_string())
}

impl Session {
    /// A session from a checked request and its W-hat.
    pub fn new(
        checked: CheckedCreate,
        request: CreateSession,
        what: TensorTrain,
        preprocess_us: u64,
    ) -> Result<Self, ErrorReply> {
        let spec = &checked.spec;
        let ctrl = tt_controller(spec, what).map_err(|e| {
            ErrorReply::new(ErrorCode::InvalidSpec, e.to_string()).with_field("controller")
        })?;
        Ok(Self {
            id: checked.session.clone(),
            request,
            changed: false,
            domain: spec.domain.clone(),
            x0: spec.x0.clone(),
            dt: spec.dt,
            u_max: spec.u_max,
            orientation: checked.orientation,
            ctrl,
            preprocess_us,
            agents: HashMap::new(),
            next_index: 0,
            checked,
        })
    }

    /// What the next reference change starts from.
    pub fn current(&self) -> Current {
        Current {
            request: self.request.clone(),
            checked: self.checked.clone(),
            what: self.ctrl.what().clone(),
        }
    }

    /// The reference and W-hat, when a change made them differ from the stored request's (a
    /// snapshot keeps them, so a restore does not recompute every change since the create).
    pub fn changed_reference(&self) -> Option<(&ReferenceSpec, &TensorTrain)> {
        self.changed
            .then(|| (&self.request.spec.reference, self.ctrl.what()))
    }

    /// Swaps in a prepared change between two steps, and returns its recording line. The
    /// history moves over to the new controller (or, `keep_history = false`, the session
    /// starts afresh on it, as a session created with the new reference would: W(t), the time
    /// and the agents' last commands are forgotten). Takes one record index, as a reset does.
    /// Nothing is allocated (the old controller is dropped). A controller that cannot take
    /// the history (not built from this session's spec) is refused and nothing changes.
    pub fn apply_change(
        &mut self,
        prepared: Prepared,
        daemon_ns: u64,
    ) -> Result<RecordLine, ErrorReply> {
        let Prepared {
            change,
            current,
            mut ctrl,
            keep_history,
            preprocess_us,
        } = prepared;
        if keep_history {
            ctrl.take_history(&mut self.ctrl).map_err(internal)?;
        } else {
            self.agents.clear();
        }
        self.ctrl = ctrl;
        self.request = current.request;
        self.checked = current.checked;
        if let Some(us) = preprocess_us {
            self.preprocess_us = us;
        }
        self.changed = true;
        let index = self.next_index;
        self.next_index += 1;
        Ok(record::reference(index, daemon_ns, change))
    }

    /// A logged change applied again, exactly as the first time (restore and replay):
    /// prepared from the session's current reference without the work limits (it passed them
    /// when it was made) and swapped in.
    pub fn apply_logged_change(
        &mut self,
        daemon_ns: u64,
        change: ReferenceChange,
    ) -> Result<RecordLine, ErrorReply> {
        let prepared = prepare(
            &self.current(),
            change,
            &Limits::unlimited(),
            &Cancel::never(),
        )?;
        self.apply_change(prepared, daemon_ns)
    }

    /// Takes a stored changed reference back (a snapshot's): the controller is rebuilt on
    /// `what` under the request with `reference`, before the snapshot's state is restored.
    pub fn restore_reference(
        &mut self,
        reference: ReferenceSpec,
        what: TensorTrain,
    ) -> Result<(), ErrorReply> {
        let update = UpdateReference {
            session: self.id.clone(),
            reference,
            keep_history: true,
        };
        let (request, checked) = check_update(&self.request, &update, &Limits::unlimited())?;
        self.ctrl = tt_controller(&checked.spec, what).map_err(internal)?;
        self.request = request;
        self.checked = checked;
        self.changed = true;
        Ok(())
    }

    /// The session id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The request that made it.
    pub fn request(&self) -> &CreateSession {
        &self.request
    }

    /// The controller (for snapshots).
    pub fn controller(&self) -> &TtController {
        &self.ctrl
    }

    /// Control time step, seconds.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Index the next applied record gets.
    pub fn next_index(&self) -> u64 {
        self.next_index
    }

    /// Each agent's last command and observation, for a snapshot (sorted by agent, so the
    /// same session always writes the same bytes).
    pub fn agents(&self) -> Vec<AgentLast> {
        let mut v: Vec<AgentLast> = self
            .agents
            .iter()
            .map(|(&agent, l)| AgentLast {
                agent,
                command: l.command.clone(),
                observation: l.observation.clone(),
                velocity: l.velocity.get().map(<[f64]>::to_vec),
            })
            .collect();
        v.sort_by_key(|a| a.agent);
        v
    }

    /// Continues from a snapshot.
    pub fn restore(
        &mut self,
        state: ergodic_engine::control::TtState,
        next_index: u64,
        agents: Vec<AgentLast>,
    ) -> Result<(), ErrorReply> {
        self.ctrl.restore(state).map_err(internal)?;
        self.next_index = next_index;
        self.agents = agents
            .into_iter()
            .map(|a| {
                (
                    a.agent,
                    Last {
                        command: a.command,
                        observation: a.observation,
                        velocity: Kept::of(a.velocity),
                    },
                )
            })
            .collect();
        Ok(())
    }

    /// Checks a state and returns its point in domain coordinates.
    pub fn check(&self, state: &State) -> Result<Vec<f64>, ErrorReply> {
        check_state(state, &self.domain, self.orientation.as_ref())
    }

    /// Whether `state` is new, a retry of its agent's last applied state, or a reuse of that
    /// state's seq with another observation (or velocity).
    pub fn seen(&self, state: &State) -> Seen<'_> {
        match self.agents.get(&state.agent) {
            Some(l) if l.command.seq == state.seq => match &l.observation {
                Some(o) if !same_bits(o, &state.observation) => Seen::SeqReused,
                Some(_) if !same_velocity(l.velocity.get(), state.velocity.as_deref()) => {
                    Seen::SeqReused
                }
                _ => Seen::Retry(&l.command),
            },
            _ => Seen::New,
        }
    }

    /// [`Session::apply_moving`] for a state without a velocity.
    pub fn apply(
        &mut self,
        agent: u32,
        seq: u64,
        stamp_ns: u64,
        observation: Option<&Observation>,
        point: &[f64],
    ) -> Result<&Command, ErrorReply> {
        self.apply_moving(agent, seq, stamp_ns, observation, None, point)
    }

    /// Applies a checked point (`observation` is the state's, kept for retries; `None` for a
    /// version-1 log record, which did not keep it): W(t) takes it, and the agent's command
    /// is returned. A second-order session takes the agent's velocity from `velocity` when
    /// the state has one, else from its last command (the robot did what it was told), else
    /// (its first state, or the first after a reset) at rest. The agent's buffers are reused,
    /// so after an agent's first step nothing allocates.
    pub fn apply_moving(
        &mut self,
        agent: u32,
        seq: u64,
        stamp_ns: u64,
        observation: Option<&Observation>,
        velocity: Option<&[f64]>,
        point: &[f64],
    ) -> Result<&Command, ErrorReply> {
        let last = self
            .agents
            .get(&agent)
            .map(|l| l.command.velocity.as_slice());
        let step = self
            .ctrl
            .step_moving(point, velocity.or(last))
            .map_err(|e| ErrorReply::new(ErrorCode::InvalidState, e.to_string()).with_seq(seq))?;
        let id = &self.id;
        let last = self.agents.entry(agent).or_insert_with(|| Last {
            command: Command {
                session: id.clone(),
                agent,
                seq,
                stamp_ns,
                velocity: Vec::with_capacity(step.velocity.len()),
                next: Vec::with_capacity(step.next.len()),
                pose: None,
                metric: 0.0,
                compute_us: 0,
                acceleration: None,
            },
            observation: None,
            velocity: Kept::default(),
        });
        match (&mut last.observation, observation) {
            (Some(o), Some(from)) => copy_observation(o, from),
            (o, from) => *o = from.cloned(),
        }
        last.velocity.set(velocity);
        let cmd = &mut last.command;
        cmd.seq = seq;
        cmd.stamp_ns = stamp_ns;
        cmd.velocity.clear();
        cmd.velocity.extend_from_slice(step.velocity);
        cmd.next.clear();
        cmd.next.extend_from_slice(step.next);
        cmd.metric = step.metric;
        cmd.compute_us = 0;
        copy_velocity(&mut cmd.acceleration, step.acceleration);
        cmd.pose = self.orientation.as_ref().and_then(|(_, base)| {
            let v: [f64; 6] = step.next.try_into().ok()?;
            let p = r6_to_pose(&v, base);
            let q = p.orientation.into_inner();
            Some(Pose {
                position: [p.position.x, p.position.y, p.position.z],
                orientation: [q.w, q.i, q.j, q.k],
            })
        });
        self.next_index += 1;
        Ok(&*cmd)
    }

    /// Sets the compute time of an agent's last command.
    pub fn set_compute_us(&mut self, agent: u32, us: u32) {
        if let Some(l) = self.agents.get_mut(&agent) {
            l.command.compute_us = us;
        }
    }

    /// Applies a logged state exactly as the first time (a version-1 record, without its
    /// observation, keeps a same-seq state a retry as in version 1); its recording line.
    pub fn apply_logged(&mut self, logged: Logged) -> Result<RecordLine, ErrorReply> {
        let command = self
            .apply_moving(
                logged.agent,
                logged.seq,
                logged.stamp_ns,
                logged.observation.as_ref(),
                logged.velocity.as_deref(),
                &logged.point,
            )?
            .clone();
        let state = record::logged_state(&self.id, &logged);
        Ok(record::step(
            logged.index,
            logged.daemon_ns,
            state,
            logged.point,
            command,
        ))
    }

    /// Forgets the trajectory (and the agents' last commands).
    pub fn reset(&mut self) {
        self.ctrl.reset();
        self.agents.clear();
        self.next_index += 1;
    }

    /// The session's description.
    pub fn info(&self) -> SessionInfo {
        let what = self.ctrl.what();
        SessionInfo {
            session: self.id.clone(),
            dims: self.domain.dim() as u32,
            lower: self.domain.lower().to_vec(),
            upper: self.domain.upper().to_vec(),
            x0: self.x0.clone(),
            dt: self.dt,
            u_max: self.u_max,
            what_ranks: bonds(&what.ranks()),
            what_params: what.num_params() as u64,
            w_max_rank: self.ctrl.w_max_rank() as u32,
            w_ranks: bonds(&self.ctrl.w_ranks()),
            preprocess_us: self.preprocess_us,
            steps: self.steps(),
            // The worker fills in what its writer could not log.
            unlogged: 0,
        }
    }

    /// Controller steps since the last reset.
    pub fn steps(&self) -> u64 {
        self.ctrl.steps()
    }
}

fn bonds(ranks: &[usize]) -> Vec<u32> {
    ranks.iter().map(|&r| r as u32).collect()
}

#[cfg(test)]
#[path = "session_tests.rs"]
mod tests;
