//! Ergodic controllers for a first-order point mass x' = u, |u| = u_max.
//!
//! Each step takes the observed state, adds Phi(x) to the running time average W(t), and
//! returns the velocity u = -u_max b/|b|, b_i = <Lambda (W - W-hat), d Phi / d x_i (x)>, which
//! lowers the ergodic metric, with the next desired point x + u dt kept inside the box.
//! [`TtController`] is the paper's Algorithm 2 (everything in TT form); [`DenseController`] is
//! Algorithm 1 on full tensors, the reference it is checked against.

mod dense;
mod gradient;
mod tt;

pub use dense::{DENSE_MAX_DIM, DenseController};
pub use tt::{TtController, TtControllerOptions, TtState, WUpdate, default_w_rank};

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
        })
    }

    /// The same motion with `u_max` measured in `units`.
    pub fn with_units(self, units: SpeedUnits) -> Self {
        Self { units, ..self }
    }
}

/// The result of one step, borrowed from the controller's buffers (no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step<'a> {
    /// Commanded velocity, domain units per second.
    pub velocity: &'a [f64],
    /// Next desired point x + u dt, inside the box.
    pub next: &'a [f64],
    /// Ergodic metric after adding this state to W(t), or as last computed (`metric_every`).
    pub metric: f64,
}

/// A controller: both algorithms behind one interface.
pub trait Controller: Send {
    /// Dimension of the state.
    fn dim(&self) -> usize;
    /// Adds the observed state `x` (domain coordinates; clamped into the box, [`FACE_MARGIN`]
    /// off its faces) to W(t) and
    /// returns the command. Checks the state's size and finiteness, nothing else.
    fn step(&mut self, x: &[f64]) -> Result<Step<'_>, ControlError>;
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
    velocity: Vec<f64>,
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
            velocity: vec![0.0; d],
            next: vec![0.0; d],
            steps: 0,
        }
    }

    /// Validates x, maps it to the unit box (clamped), fills phi/dphi, advances time;
    /// returns alpha = dt / t, the weight of the new sample in the running average.
    pub(crate) fn observe(&mut self, x: &[f64]) -> Result<f64, ControlError> {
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

    /// u = -u_max g/|g| with g the gradient in domain units (b_i / L_i), or in the unit box
    /// (b_i, then u_i scaled by L_i) with [`SpeedUnits::UnitBox`]; next = clamp(x + u dt).
    pub(crate) fn command(&mut self, metric: f64) -> Step<'_> {
        let dom = &self.motion.domain;
        let units = self.motion.units;
        let d = self.b.len();
        let mut norm = 0.0;
        for i in 0..d {
            let g = match units {
                SpeedUnits::Domain => self.b[i] / dom.length(i),
                SpeedUnits::UnitBox => self.b[i],
            };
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
            let (lo, len) = (dom.lower()[i], dom.length(i));
            self.velocity[i] *= match units {
                SpeedUnits::Domain => scale,
                SpeedUnits::UnitBox => scale * len,
            };
            let x = lo + self.y[i] * len;
            let (a, b) = (lo + FACE_MARGIN * len, lo + (1.0 - FACE_MARGIN) * len);
            self.next[i] = (x + self.velocity[i] * self.motion.dt).clamp(a, b);
        }
        Step {
            velocity: &self.velocity,
            next: &self.next,
            metric,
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

#[cfg(test)]
mod tests;
