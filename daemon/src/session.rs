//! One session: a checked spec, its TT controller, and each agent's last command. Applying
//! a state is deterministic, so a log of applied states rebuilds the session bit for bit.

use std::collections::HashMap;

use ergodic_engine::control::{Controller, TtController};
use ergodic_engine::manifold::r6_to_pose;
use ergodic_engine::preprocess::{preprocess, tt_controller};
use ergodic_engine::spectral::Domain;
use ergodic_engine::tt::TensorTrain;
use ergodic_protocol::{
    CheckedCreate, Command, CreateSession, ErrorCode, ErrorReply, Pose, SessionInfo, State,
    check_state,
};
use nalgebra::UnitQuaternion;

/// A live session.
pub struct Session {
    id: String,
    request: CreateSession,
    domain: Domain,
    x0: Vec<f64>,
    dt: f64,
    u_max: f64,
    orientation: Option<(usize, UnitQuaternion<f64>)>,
    ctrl: TtController,
    preprocess_us: u64,
    agents: HashMap<u32, Command>,
    next_index: u64,
}

fn internal(e: impl std::fmt::Display) -> ErrorReply {
    ErrorReply::new(ErrorCode::Internal, e.to_string())
}

/// Runs the preprocessing of a checked request: W-hat and its wall time in microseconds.
pub fn compute_what(checked: &CheckedCreate) -> Result<(TensorTrain, u64), ErrorReply> {
    let pre = preprocess(&checked.spec).map_err(|e| {
        ErrorReply::new(ErrorCode::InvalidSpec, format!("preprocessing failed: {e}"))
    })?;
    Ok((pre.what, pre.elapsed.as_micros() as u64))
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
            domain: spec.domain.clone(),
            x0: spec.x0.clone(),
            dt: spec.dt,
            u_max: spec.u_max,
            orientation: checked.orientation,
            ctrl,
            preprocess_us,
            agents: HashMap::new(),
            next_index: 0,
        })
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

    /// Each agent's last command.
    pub fn agents(&self) -> impl Iterator<Item = (&u32, &Command)> {
        self.agents.iter()
    }

    /// Continues from a snapshot.
    pub fn restore(
        &mut self,
        state: ergodic_engine::control::TtState,
        next_index: u64,
        agents: Vec<(u32, Command)>,
    ) -> Result<(), ErrorReply> {
        self.ctrl.restore(state).map_err(internal)?;
        self.next_index = next_index;
        self.agents = agents.into_iter().collect();
        Ok(())
    }

    /// Checks a state and returns its point in domain coordinates.
    pub fn check(&self, state: &State) -> Result<Vec<f64>, ErrorReply> {
        check_state(state, &self.domain, self.orientation.as_ref())
    }

    /// The last command of `state`'s agent if `state` repeats its sequence number (a retry).
    pub fn repeated(&self, state: &State) -> Option<&Command> {
        self.agents.get(&state.agent).filter(|c| c.seq == state.seq)
    }

    /// Applies a checked point: W(t) takes it, and the agent's command is returned. The
    /// agent's command buffers are reused, so after an agent's first step nothing allocates.
    pub fn apply(
        &mut self,
        agent: u32,
        seq: u64,
        stamp_ns: u64,
        point: &[f64],
    ) -> Result<&Command, ErrorReply> {
        let step = self
            .ctrl
            .step(point)
            .map_err(|e| ErrorReply::new(ErrorCode::InvalidState, e.to_string()).with_seq(seq))?;
        let id = &self.id;
        let cmd = self.agents.entry(agent).or_insert_with(|| Command {
            session: id.clone(),
            agent,
            seq,
            stamp_ns,
            velocity: Vec::with_capacity(step.velocity.len()),
            next: Vec::with_capacity(step.next.len()),
            pose: None,
            metric: 0.0,
            compute_us: 0,
        });
        cmd.seq = seq;
        cmd.stamp_ns = stamp_ns;
        cmd.velocity.clear();
        cmd.velocity.extend_from_slice(step.velocity);
        cmd.next.clear();
        cmd.next.extend_from_slice(step.next);
        cmd.metric = step.metric;
        cmd.compute_us = 0;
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
        Ok(cmd)
    }

    /// Sets the compute time of an agent's last command.
    pub fn set_compute_us(&mut self, agent: u32, us: u32) {
        if let Some(c) = self.agents.get_mut(&agent) {
            c.compute_us = us;
        }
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
