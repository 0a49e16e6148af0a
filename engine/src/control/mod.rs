//! Ergodic controllers for a point mass, first order (x' = u, |u| = u_max) or second order
//! (x'' = a, |a| <= a_max, |x'| <= u_max).
//!
//! Each step takes the observed state, adds Phi(x) to the running time average W(t), and
//! returns the velocity u = -u_max b/|b|, b_i = <Lambda (W - W-hat), d Phi / d x_i (x)>, which
//! lowers the ergodic metric, with the next desired point x + u dt kept inside the box. With
//! second-order dynamics the command is an acceleration instead, Mathew and Mezic's
//! a = -a_max (c v + t b)/|c v + t b| (see [`Dynamics`]).
//! [`TtController`] is the paper's Algorithm 2 (everything in TT form); [`DenseController`] is
//! Algorithm 1 on full tensors, the reference it is checked against.

mod dense;
mod gradient;
mod held;
mod tt;

pub use dense::{DENSE_MAX_DIM, DenseController};
pub use held::HeldTerm;
pub use tt::{
    BATCH_STEPS, SPLIT_EXACT_TOLERANCE, SPLIT_ROUND_EVERY, SPLIT_ROUNDS_FIRST, TtController,
    TtControllerOptions, TtState, WUpdate, default_w_rank,
};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::spectral::{Domain, SpectralError};

/// What can go wrong building or stepping a controller.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ControlError {
    /// A setting is out of range.
    #[error("{field} = {value} is invalid: {why}")]
    Setting {
        /// The setting, as named in the spec.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is wrong.
        why: &'static str,
    },
    /// The state has the wrong number of coordinates.
    #[error("state has {got} coordinates, the session has {expected}")]
    Dimension {
        /// Expected dimension.
        expected: usize,
        /// Given dimension.
        got: usize,
    },
    /// A coordinate of the state is NaN or infinite.
    #[error("state coordinate {index} is not finite ({value})")]
    NonFinite {
        /// Coordinate index.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The velocity has the wrong number of coordinates.
    #[error("velocity has {got} coordinates, the session has {expected}")]
    VelocityDimension {
        /// Expected dimension.
        expected: usize,
        /// Given dimension.
        got: usize,
    },
    /// A coordinate of the velocity is NaN or infinite.
    #[error("velocity coordinate {index} is not finite ({value})")]
    NonFiniteVelocity {
        /// Coordinate index.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The dense algorithm is limited to small d.
    #[error("the dense controller supports d <= {max} (got d = {d}): it stores K^d coefficients")]
    TooManyDimensions {
        /// Requested dimension.
        d: usize,
        /// Largest supported.
        max: usize,
    },
    /// Preprocessing failed.
    #[error(transparent)]
    Spectral(#[from] SpectralError),
}

/// What `u_max` measures, and so in which metric the command is the steepest descent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpeedUnits {
    /// Domain units per second: u = -u_max g/|g| with g the gradient in domain units. An
    /// axis's share of the speed grows as its side shrinks, so in a box of mixed units (m and
    /// rad) the short sides are explored far faster, relative to their extent, than the long.
    #[default]
    Domain,
    /// Box sides per second: the steepest descent in the unit box (the paper's Omega with
    /// L = 1), mapped back; every axis moves in proportion to its side.
    UnitBox,
}

/// Which dynamics a spec asks for (`[controller] dynamics`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DynamicsKind {
    /// x' = u: the command is a velocity.
    #[default]
    FirstOrder,
    /// x'' = a: the command is an acceleration, the state a position and a velocity.
    SecondOrder,
}

/// The point mass's dynamics.
///
/// Second order is Mathew and Mezic's feedback for x'' = a (Physica D 2011):
/// a = -a_max (c v + B)/|c v + B|, B_i = sum_k Lambda_k S_k d f_k / d x_i with the unnormalised
/// S_k = t (W_k - W-hat_k). Our first-order b uses W - W-hat, so B = t b: with b in place of B
/// the damping term c v would outgrow the shrinking b and the law would only brake. S_k stays
/// bounded along an ergodic path (the metric decays like 1/t^2 at best), so B, unlike b, does
/// not vanish, and c keeps one meaning over a whole run. The new velocity v + a dt is capped
/// at `u_max` (the robot's speed bound); the next point is x + v' dt, kept inside the box.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub enum Dynamics {
    /// x' = u, |u| = u_max.
    #[default]
    FirstOrder,
    /// x'' = a, |a| = a_max, |x'| <= u_max.
    SecondOrder {
        /// Acceleration bound, `units` per second squared.
        a_max: f64,
        /// The damping constant c (default [`default_damping`]).
        damping: f64,
    },
}

/// The default damping constant c of second-order dynamics, `10 u_max / a_max`: ten times
/// the time the agent takes to stop from full speed. Chosen by `ergodic study dynamics`'s
/// sweep (the metric after 60 s over random mixtures in 2D and 3D, a_max from 0.5 to 8 with
/// u_max = 0.2, seeds no reported figure uses): within 1.5x of the sweep's best c in every
/// setting, where a c fixed across a_max is 6x worse at its low end (README, "Second-order
/// dynamics").
pub fn default_damping(u_max: f64, a_max: f64) -> f64 {
    10.0 * u_max / a_max
}

/// The largest `a_max` or `damping` taken: far past any robot, and small enough that the
/// law's products of bounded inputs stay finite.
const MAX_SETTING: f64 = 1e9;

impl Dynamics {
    /// Second-order dynamics, checked: `a_max` in (0, 1e9], `damping` in [0, 1e9].
    pub fn second_order(a_max: f64, damping: f64) -> Result<Self, ControlError> {
        if !(a_max.is_finite() && a_max > 0.0 && a_max <= MAX_SETTING) {
            return Err(ControlError::Setting {
                field: "controller.a_max",
                value: a_max,
                why: "must be > 0 and at most 1e9",
            });
        }
        if !(damping.is_finite() && (0.0..=MAX_SETTING).contains(&damping)) {
            return Err(ControlError::Setting {
                field: "controller.damping",
                value: damping,
                why: "must be >= 0 and at most 1e9",
            });
        }
        Ok(Self::SecondOrder { a_max, damping })
    }

    /// True for second order (the command is an acceleration).
    pub fn is_second_order(&self) -> bool {
        matches!(self, Self::SecondOrder { .. })
    }
}

/// Speed limit and time step shared by both controllers.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// The box the state lives in.
    pub domain: Domain,
    /// Speed, in `units` per second.
    pub u_max: f64,
    /// Time step (seconds).
    pub dt: f64,
    /// What `u_max` measures; [`Motion::new`] sets domain units.
    pub units: SpeedUnits,
    /// First or second order; [`Motion::new`] sets first order.
    pub dynamics: Dynamics,
}

impl Motion {
    /// Checks u_max and dt.
    pub fn new(domain: Domain, u_max: f64, dt: f64) -> Result<Self, ControlError> {
        if !(u_max.is_finite() && u_max > 0.0) {
            return Err(ControlError::Setting {
                field: "controller.u_max",
                value: u_max,
                why: "must be finite and > 0",
            });
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ControlError::Setting {
                field: "controller.dt",
                value: dt,
                why: "must be finite and > 0",
            });
        }
        Ok(Self {
            domain,
            u_max,
            dt,
            units: SpeedUnits::Domain,
            dynamics: Dynamics::FirstOrder,
        })
    }

    /// The same motion with `u_max` measured in `units`.
    pub fn with_units(self, units: SpeedUnits) -> Self {
        Self { units, ..self }
    }

    /// The same motion with `dynamics`.
    pub fn with_dynamics(self, dynamics: Dynamics) -> Self {
        Self { dynamics, ..self }
    }
}

/// The result of one step, borrowed from the controller's buffers (no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step<'a> {
    /// Commanded velocity, domain units per second (with second-order dynamics: the velocity
    /// after the step).
    pub velocity: &'a [f64],
    /// Next desired point x + u dt, inside the box.
    pub next: &'a [f64],
    /// Ergodic metric after adding this state to W(t), or as last computed (`metric_every`).
    pub metric: f64,
    /// The commanded acceleration, domain units per second squared: second-order dynamics
    /// only.
    pub acceleration: Option<&'a [f64]>,
}

/// A controller: both algorithms behind one interface.
pub trait Controller: Send {
    /// Dimension of the state.
    fn dim(&self) -> usize;
    /// Adds the observed state `x` (domain coordinates; clamped into the box, [`FACE_MARGIN`]
    /// off its faces) to W(t) and returns the command. `v` is the agent's velocity (domain
    /// units per second), read by second-order dynamics only; `None` is at rest. Checks the
    /// sizes and finiteness, nothing else.
    fn step_moving(&mut self, x: &[f64], v: Option<&[f64]>) -> Result<Step<'_>, ControlError>;
    /// [`Controller::step_moving`] at rest (or first order).
    fn step(&mut self, x: &[f64]) -> Result<Step<'_>, ControlError> {
        self.step_moving(x, None)
    }
    /// Time covered so far (steps x dt).
    fn time(&self) -> f64;
    /// Ergodic metric as last computed (of the current W(t), unless a TT controller's
    /// `metric_every` skips steps; the dense controller computes it every step); NaN before
    /// the first step.
    fn metric(&self) -> f64;
    /// Forgets the trajectory: W(t) = 0, t = 0.
    fn reset(&mut self);
    /// Bond ranks of W(t) (empty for the dense controller).
    fn w_ranks(&self) -> Vec<usize>;
}

/// Margin, as a fraction of each side, that keeps the state off the box's faces. Every cosine
/// has zero normal derivative on a face, so a state exactly on one (a start at z = 0, say)
/// would get no push inward and slide along the face forever.
pub const FACE_MARGIN: f64 = 1e-3;

/// Shared per-step arithmetic: maps x into the unit box and turns a unit-box gradient into a
/// velocity and the next point.
#[derive(Debug, Clone)]
pub(crate) struct Kinematics {
    motion: Motion,
    pub(crate) y: Vec<f64>,
    pub(crate) phi: Vec<Vec<f64>>,
    pub(crate) dphi: Vec<Vec<f64>>,
    pub(crate) b: Vec<f64>,
    /// The agent's velocity as observed (zero: at rest).
    v: Vec<f64>,
    velocity: Vec<f64>,
    acceleration: Vec<f64>,
    next: Vec<f64>,
    steps: u64,
}

impl Kinematics {
    pub(crate) fn new(motion: Motion, sizes: &[usize]) -> Self {
        let d = motion.domain.dim();
        Self {
            motion,
            y: vec![0.0; d],
            phi: sizes.iter().map(|&k| vec![0.0; k]).collect(),
            dphi: sizes.iter().map(|&k| vec![0.0; k]).collect(),
            b: vec![0.0; d],
            v: vec![0.0; d],
            velocity: vec![0.0; d],
            acceleration: vec![0.0; d],
            next: vec![0.0; d],
            steps: 0,
        }
    }

    /// Validates x (and v), maps x to the unit box (clamped), keeps v (zero when `None`),
    /// fills phi/dphi, advances time; returns alpha = dt / t, the weight of the new sample in
    /// the running average.
    pub(crate) fn observe(&mut self, x: &[f64], v: Option<&[f64]>) -> Result<f64, ControlError> {
        let d = self.y.len();
        if x.len() != d {
            return Err(ControlError::Dimension {
                expected: d,
                got: x.len(),
            });
        }
        if let Some((index, &value)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(ControlError::NonFinite { index, value });
        }
        match v {
            Some(v) if v.len() != d => {
                return Err(ControlError::VelocityDimension {
                    expected: d,
                    got: v.len(),
                });
            }
            Some(v) => {
                if let Some((index, &value)) = v.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                    return Err(ControlError::NonFiniteVelocity { index, value });
                }
                self.v.copy_from_slice(v);
            }
            None => self.v.iter_mut().for_each(|v| *v = 0.0),
        }
        self.motion.domain.to_unit(x, &mut self.y);
        for i in 0..d {
            self.y[i] = self.y[i].clamp(FACE_MARGIN, 1.0 - FACE_MARGIN);
            crate::spectral::CosineBasis::eval_with_derivative(
                self.y[i],
                &mut self.phi[i],
                &mut self.dphi[i],
            );
        }
        self.steps += 1;
        Ok(1.0 / self.steps as f64)
    }

    /// The command of [`Dynamics`]: first order, u = -u_max g/|g| with g the gradient in
    /// domain units (b_i / L_i), or in the unit box (b_i, then u_i scaled by L_i) with
    /// [`SpeedUnits::UnitBox`]; second order, the acceleration in the same units; then
    /// next = clamp(x + u dt).
    pub(crate) fn command(&mut self, metric: f64) -> Step<'_> {
        let second = match self.motion.dynamics {
            Dynamics::FirstOrder => {
                self.first_order();
                false
            }
            Dynamics::SecondOrder { a_max, damping } => {
                self.second_order(a_max, damping);
                true
            }
        };
        let dom = &self.motion.domain;
        let dt = self.motion.dt;
        for i in 0..self.b.len() {
            let (lo, len) = (dom.lower()[i], dom.length(i));
            let x = lo + self.y[i] * len;
            let (a, b) = (lo + FACE_MARGIN * len, lo + (1.0 - FACE_MARGIN) * len);
            self.next[i] = (x + self.velocity[i] * dt).clamp(a, b);
            // A face stops an agent with inertia: its velocity is what the step moved it (a
            // first-order command keeps its velocity, as it always has, since it carries
            // none over).
            if second && self.next[i] != x + self.velocity[i] * dt {
                self.velocity[i] = (self.next[i] - x) / dt;
            }
        }
        Step {
            velocity: &self.velocity,
            next: &self.next,
            metric,
            acceleration: second.then_some(&self.acceleration[..]),
        }
    }

    /// Side `i` when speeds are in box sides, else 1: a speed in `units` times this is in
    /// domain units.
    fn unit(&self, i: usize) -> f64 {
        match self.motion.units {
            SpeedUnits::Domain => 1.0,
            SpeedUnits::UnitBox => self.motion.domain.length(i),
        }
    }

    /// The gradient in the speed's units: b_i / L_i for domain units, b_i in the unit box.
    fn gradient(&self, i: usize) -> f64 {
        match self.motion.units {
            SpeedUnits::Domain => self.b[i] / self.motion.domain.length(i),
            SpeedUnits::UnitBox => self.b[i],
        }
    }

    /// velocity = -u_max g/|g|, in domain units.
    fn first_order(&mut self) {
        let d = self.b.len();
        let mut norm = 0.0;
        for i in 0..d {
            let g = self.gradient(i);
            self.velocity[i] = g;
            norm += g * g;
        }
        let norm = norm.sqrt();
        let scale = if norm > 0.0 {
            -self.motion.u_max / norm
        } else {
            0.0
        };
        for i in 0..d {
            self.velocity[i] *= scale * self.unit(i);
        }
    }

    /// a = -a_max (c v + t g)/|c v + t g| and velocity = v + a dt capped at u_max, all in
    /// the speed's units, then both in domain units.
    fn second_order(&mut self, a_max: f64, damping: f64) {
        let d = self.b.len();
        let t = self.time();
        let mut big = 0.0f64;
        for i in 0..d {
            let w = damping * self.v[i] / self.unit(i) + t * self.gradient(i);
            self.acceleration[i] = w;
            big = big.max(w.abs());
        }
        // The norm scaled by the largest entry, so that no square overflows (the spec and
        // the state's checks bound every factor, so `big` is finite).
        let norm = big
            * self
                .acceleration
                .iter()
                .map(|w| (w / big).powi(2))
                .sum::<f64>()
                .sqrt();
        let scale = if big > 0.0 { -a_max / norm } else { 0.0 };
        self.acceleration.iter_mut().for_each(|a| *a *= scale);
        within(&mut self.acceleration, a_max);
        let mut speed = 0.0;
        for i in 0..d {
            let v = self.v[i] / self.unit(i) + self.acceleration[i] * self.motion.dt;
            self.velocity[i] = v;
            speed += v * v;
        }
        let speed = speed.sqrt();
        if speed > self.motion.u_max {
            let cap = self.motion.u_max / speed;
            self.velocity.iter_mut().for_each(|v| *v *= cap);
            within(&mut self.velocity, self.motion.u_max);
        }
        for i in 0..d {
            let unit = self.unit(i);
            self.velocity[i] *= unit;
            self.acceleration[i] *= unit;
        }
    }

    pub(crate) fn time(&self) -> f64 {
        self.steps as f64 * self.motion.dt
    }

    pub(crate) fn steps(&self) -> u64 {
        self.steps
    }

    pub(crate) fn set_steps(&mut self, steps: u64) {
        self.steps = steps;
    }

    pub(crate) fn reset(&mut self) {
        self.steps = 0;
    }
}

/// Shrinks `v` (already scaled to norm `max`) by an ulp at a time until its norm, summed in
/// order as a client would check it, is at most `max`: the scaling's rounding can leave it
/// an ulp above (|a| = 2.0000000000000004 for a_max = 2), and a bound is a bound.
fn within(v: &mut [f64], max: f64) {
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    while norm(v) > max {
        v.iter_mut().for_each(|x| *x *= 1.0 - f64::EPSILON);
    }
}

#[cfg(test)]
mod batched_tests;
#[cfg(test)]
mod dynamics_tests;
#[cfg(test)]
mod reference_tests;
#[cfg(test)]
mod splitting_tests;
#[cfg(test)]
mod tests;
