//! Untrusted requests become checked values here, before anything reaches the engine. Every
//! refusal is an [`ErrorReply`] naming the field.

use ergodic_engine::manifold::{Pose as EnginePose, pose_to_r6};
use ergodic_engine::spec::{PerAxis, ReferenceSpec, ValidSpec};
use ergodic_engine::spectral::Domain;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::keys::check_session;
use crate::message::{CreateSession, ErrorCode, ErrorReply, Observation, Orientation, State};

/// Sizes a request may ask for: together they bound what a create request can make the
/// daemon allocate (the cross's largest supercore holds max_rank^2 x max_nodes^2 values).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Limits {
    /// Largest dimension.
    pub max_dim: usize,
    /// Largest K per axis.
    pub max_k: usize,
    /// Largest number of quadrature nodes per axis.
    pub max_nodes: usize,
    /// Largest rank cap (of W-hat and of W(t)).
    pub max_rank: usize,
    /// Largest number of mixture components.
    pub max_components: usize,
    /// Largest number of demonstration samples.
    pub max_samples: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_dim: 20,
            max_k: 32,
            max_nodes: 64,
            max_rank: 64,
            max_components: 32,
            max_samples: 100_000,
        }
    }
}

fn too_large(field: &str, value: usize, max: usize) -> ErrorReply {
    ErrorReply::new(
        ErrorCode::TooLarge,
        format!("{field} = {value} is over this daemon's limit of {max}"),
    )
    .with_field(field)
}

/// A create request that passed every check.
#[derive(Debug, Clone)]
pub struct CheckedCreate {
    /// The session id.
    pub session: String,
    /// The validated spec.
    pub spec: ValidSpec,
    /// The orientation dimensions and base, if any.
    pub orientation: Option<(usize, UnitQuaternion<f64>)>,
}

/// Checks a create request against the limits, then validates the spec.
pub fn check_create(req: &CreateSession, limits: &Limits) -> Result<CheckedCreate, ErrorReply> {
    check_session(&req.session).map_err(|e| {
        ErrorReply::new(ErrorCode::InvalidSpec, e.to_string()).with_field("session")
    })?;
    let spec = &req.spec;
    let d = spec.domain.lower.len();
    if d > limits.max_dim {
        return Err(too_large("domain.lower", d, limits.max_dim));
    }
    let ks: Vec<usize> = match &spec.basis.k {
        PerAxis::One(k) => vec![*k],
        PerAxis::Many(v) => v.clone(),
    };
    if ks.len() > limits.max_dim {
        return Err(too_large("basis.k", ks.len(), limits.max_dim));
    }
    if let Some(&k) = ks.iter().max().filter(|&&k| k > limits.max_k) {
        return Err(too_large("basis.k", k, limits.max_k));
    }
    if let Some(n) = spec.basis.quadrature.filter(|&n| n > limits.max_nodes) {
        return Err(too_large("basis.quadrature", n, limits.max_nodes));
    }
    if let Some(r) = spec.basis.max_rank.filter(|&r| r > limits.max_rank) {
        return Err(too_large("basis.max_rank", r, limits.max_rank));
    }
    if let Some(r) = spec.controller.max_rank.filter(|&r| r > limits.max_rank) {
        return Err(too_large("controller.max_rank", r, limits.max_rank));
    }
    match &spec.reference {
        ReferenceSpec::Gmm { weights, .. } if weights.len() > limits.max_components => {
            return Err(too_large(
                "reference.weights",
                weights.len(),
                limits.max_components,
            ));
        }
        ReferenceSpec::Samples { file: Some(_), .. } => {
            return Err(ErrorReply::new(
                ErrorCode::InvalidSpec,
                "reference.file cannot be read by the daemon: send the samples inline",
            )
            .with_field("reference.file"));
        }
        ReferenceSpec::Samples {
            samples,
            components,
            ..
        } => {
            let n = samples.as_ref().map_or(0, Vec::len);
            if n > limits.max_samples {
                return Err(too_large("reference.samples", n, limits.max_samples));
            }
            if let Some(k) = components.filter(|&k| k > limits.max_components) {
                return Err(too_large("reference.components", k, limits.max_components));
            }
        }
        _ => {}
    }
    let valid = spec.validate().map_err(|e| {
        ErrorReply::new(ErrorCode::InvalidSpec, e.to_string()).with_field(e.field.clone())
    })?;
    // Defaults filled in by validation must respect the limits too.
    if valid.nodes > limits.max_nodes {
        return Err(too_large("basis.quadrature", valid.nodes, limits.max_nodes));
    }
    if valid.max_rank > limits.max_rank {
        return Err(too_large("basis.max_rank", valid.max_rank, limits.max_rank));
    }
    let orientation = req
        .orientation
        .as_ref()
        .map(|o| check_orientation(o, d))
        .transpose()?;
    Ok(CheckedCreate {
        session: req.session.clone(),
        spec: valid,
        orientation,
    })
}

fn check_orientation(
    o: &Orientation,
    d: usize,
) -> Result<(usize, UnitQuaternion<f64>), ErrorReply> {
    let bad = |msg: String| ErrorReply::new(ErrorCode::InvalidSpec, msg).with_field("orientation");
    if d != 6 || o.first_dim != 3 {
        return Err(bad(format!(
            "orientation needs a 6D session with position in dimensions 0-2 and the tangent \
             orientation in 3-5 (got d = {d}, first_dim = {})",
            o.first_dim
        )));
    }
    let q = unit_quaternion(o.base).ok_or_else(|| {
        bad(format!(
            "orientation.base = {:?} is not a finite non-zero quaternion",
            o.base
        ))
    })?;
    Ok((3, q))
}

fn unit_quaternion(q: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let m = q.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    (q.iter().all(|v| v.is_finite()) && m > 0.0).then(|| {
        UnitQuaternion::new_normalize(Quaternion::new(q[0] / m, q[1] / m, q[2] / m, q[3] / m))
    })
}

/// Checks a state for a session and returns its point in the domain's units.
///
/// Policy for points outside the box: up to one box length outside along each axis the
/// point is accepted (the engine clamps it into the box: contact can push a robot out);
/// farther is refused as a wrong frame or unit.
pub fn check_state(
    state: &State,
    domain: &Domain,
    orientation: Option<&(usize, UnitQuaternion<f64>)>,
) -> Result<Vec<f64>, ErrorReply> {
    let refuse = |msg: String, field: String| {
        ErrorReply::new(ErrorCode::InvalidState, msg)
            .with_field(field)
            .with_seq(state.seq)
    };
    let d = domain.dim();
    let point = match &state.observation {
        Observation::Point(p) => {
            if p.len() != d {
                return Err(refuse(
                    format!(
                        "observation has {} coordinates, the session has {d}",
                        p.len()
                    ),
                    "observation".into(),
                ));
            }
            p.clone()
        }
        Observation::Pose(pose) => {
            let Some((_, base)) = orientation else {
                return Err(refuse(
                    "a pose was sent to a session without an orientation".into(),
                    "observation".into(),
                ));
            };
            if let Some(i) = pose.position.iter().position(|v| !v.is_finite()) {
                return Err(refuse(
                    format!("position[{i}] = {} is not finite", pose.position[i]),
                    format!("observation.position[{i}]"),
                ));
            }
            let q = unit_quaternion(pose.orientation).ok_or_else(|| {
                refuse(
                    format!(
                        "orientation {:?} is not a finite non-zero quaternion",
                        pose.orientation
                    ),
                    "observation.orientation".into(),
                )
            })?;
            let p = EnginePose {
                position: Vector3::from(pose.position),
                orientation: q,
            };
            pose_to_r6(&p, base).to_vec()
        }
    };
    for (i, &v) in point.iter().enumerate() {
        if !v.is_finite() {
            return Err(refuse(
                format!("coordinate {i} = {v} is not finite"),
                format!("observation[{i}]"),
            ));
        }
        let (lo, hi, len) = (domain.lower()[i], domain.upper()[i], domain.length(i));
        if v < lo - len || v > hi + len {
            return Err(refuse(
                format!("coordinate {i} = {v} is more than a box length outside [{lo}, {hi}]"),
                format!("observation[{i}]"),
            ));
        }
    }
    Ok(point)
}
