//! Untrusted requests become checked values here, before anything reaches the engine. Every
//! refusal is an [`ErrorReply`] naming the field.

use ergodic_engine::cancel::{Cancel, Stopped};
use ergodic_engine::manifold::{Pose as EnginePose, pose_to_r6};
use ergodic_engine::preprocess::{WorkEstimate, estimate};
use ergodic_engine::spec::{ReferenceSpec, ValidSpec};
use ergodic_engine::spectral::Domain;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::keys::check_session;
use crate::message::{CreateSession, ErrorCode, ErrorReply, Observation, Orientation, State};

/// Sizes a request may ask for, and what its preprocessing may cost: each size alone is
/// capped, and so is the product, as [`estimate`] bounds it before anything runs (a spec
/// within every size can still ask for hours of work: d = 20, K = 32, N = 64, rank 64).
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
    /// Most flops the preprocessing may need, by its upper-bound [`estimate`] (density or
    /// coefficient evaluations times their cost, plus the cross's SVDs).
    pub max_work: u64,
    /// Most bytes the preprocessing may hold at once, by its [`estimate`].
    pub max_memory_bytes: u64,
}

/// Default [`Limits::max_work`]: 2e13 flops. The estimate assumes every rank reaches its cap,
/// so it overstates real runs by orders of magnitude (`insertion-6d`: 2.4e11 estimated, 0.1 s
/// measured; a correlated 6D mixture of K = 16 that preprocesses in seconds estimates 2.2e12):
/// the limit refuses what cannot end, the time budget stops the rest. The create that ran for
/// ever (issue 18) estimates 3.8e13 flops and 1.3 GiB.
pub const DEFAULT_MAX_WORK: u64 = 20_000_000_000_000;

/// Default [`Limits::max_memory_bytes`]: 1 GiB.
pub const DEFAULT_MAX_MEMORY_BYTES: u64 = 1 << 30;

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_dim: 20,
            max_k: 32,
            max_nodes: 64,
            max_rank: 64,
            max_components: 32,
            max_samples: 100_000,
            max_work: DEFAULT_MAX_WORK,
            max_memory_bytes: DEFAULT_MAX_MEMORY_BYTES,
        }
    }
}

impl Limits {
    /// No limit at all (for re-running a request a daemon already accepted).
    pub fn unlimited() -> Self {
        Self {
            max_dim: usize::MAX,
            max_k: usize::MAX,
            max_nodes: usize::MAX,
            max_rank: usize::MAX,
            max_components: usize::MAX,
            max_samples: usize::MAX,
            max_work: u64::MAX,
            max_memory_bytes: u64::MAX,
        }
    }
}

/// Refuses a spec whose preprocessing estimate is over the work or memory limit: `field` is
/// the limit's key (`limits.max_work`, `limits.max_memory_bytes`), the message gives the
/// estimate, the limit and what to lower.
fn check_work(est: &WorkEstimate, limits: &Limits) -> Result<(), ErrorReply> {
    let lower = "lower basis.max_rank, basis.quadrature (method 2), basis.k (method 1), \
                 the number of components or the dimension";
    if est.peak_bytes > limits.max_memory_bytes {
        return Err(ErrorReply::new(
            ErrorCode::TooLarge,
            format!(
                "the preprocessing may need {} bytes ({:.1} MiB) at once, over this daemon's \
                 limit of {} bytes (limits.max_memory_bytes): {lower}",
                est.peak_bytes,
                est.peak_bytes as f64 / (1u64 << 20) as f64,
                limits.max_memory_bytes
            ),
        )
        .with_field("limits.max_memory_bytes"));
    }
    if est.flops > limits.max_work {
        return Err(ErrorReply::new(
            ErrorCode::TooLarge,
            format!(
                "the preprocessing may need {:.2e} flops ({:.2e} evaluations of {} flops, \
                 {:.2e} in SVDs), over this daemon's limit of {:.2e} (limits.max_work): {lower}",
                est.flops as f64,
                est.evaluations as f64,
                est.flops_per_evaluation,
                est.linear_algebra_flops as f64,
                limits.max_work as f64
            ),
        )
        .with_field("limits.max_work"));
    }
    Ok(())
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
    check_create_with(req, limits, &Cancel::never())
}

/// The refusal of a request whose computation `cancel` stopped: at the daemon's shutdown
/// (`unavailable`: retry on the next daemon) or past the time budget (`too_large`).
pub fn stopped_reply(why: Stopped) -> ErrorReply {
    match why {
        Stopped::Cancelled => ErrorReply::new(
            ErrorCode::Unavailable,
            "the daemon is shutting down: preprocessing was cancelled, nothing was created \
             or changed",
        ),
        Stopped::DeadlineExceeded => ErrorReply::new(
            ErrorCode::TooLarge,
            "preprocessing ran past its time budget (limits.max_preprocess_s): nothing was \
             created or changed; ask for less (smaller K, N, ranks, fewer components or \
             samples)",
        )
        .with_field("limits.max_preprocess_s"),
    }
}

/// [`check_create`], with a samples reference's fit (the one long part of a check) within
/// `cancel`: stopped, it is refused as [`stopped_reply`] says.
pub fn check_create_with(
    req: &CreateSession,
    limits: &Limits,
    cancel: &Cancel,
) -> Result<CheckedCreate, ErrorReply> {
    check_session(&req.session).map_err(|e| {
        ErrorReply::new(ErrorCode::InvalidSpec, e.to_string()).with_field("session")
    })?;
    let spec = &req.spec;
    let d = spec.domain.lower.len();
    if d > limits.max_dim {
        return Err(too_large("domain.lower", d, limits.max_dim));
    }
    let ks = spec.basis.k.values();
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
    let valid = spec.validate_with(cancel).map_err(|e| match e.stopped {
        Some(why) => stopped_reply(why),
        None => ErrorReply::new(ErrorCode::InvalidSpec, e.to_string()).with_field(e.field),
    })?;
    // Defaults filled in by validation must respect the limits too.
    if valid.nodes > limits.max_nodes && spec.basis.quadrature.is_none() {
        return Err(ErrorReply::new(
            ErrorCode::TooLarge,
            format!(
                "basis.quadrature: the mixture needs {} Gauss-Legendre nodes per axis (the \
                 default follows its narrowest component), over this daemon's limit of {} \
                 (limits.max_nodes): \
                 give basis.quadrature (at most {}; W-hat then resolves the mixture less \
                 well), or method = \"closed_form\"",
                valid.nodes, limits.max_nodes, limits.max_nodes
            ),
        )
        .with_field("basis.quadrature"));
    }
    if valid.nodes > limits.max_nodes {
        return Err(too_large("basis.quadrature", valid.nodes, limits.max_nodes));
    }
    if valid.max_rank > limits.max_rank {
        return Err(too_large("basis.max_rank", valid.max_rank, limits.max_rank));
    }
    check_work(&estimate(&valid), limits)?;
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

/// A finite non-zero quaternion normalised (by its largest entry first, so that no square
/// overflows or underflows); `None` otherwise.
pub(crate) fn unit_quaternion(q: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let m = q.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    (q.iter().all(|v| v.is_finite()) && m > 0.0).then(|| {
        UnitQuaternion::new_normalize(Quaternion::new(q[0] / m, q[1] / m, q[2] / m, q[3] / m))
    })
}

/// The largest speed a state may report along an axis, in box lengths per second.
pub const MAX_VELOCITY_SIDES: f64 = 1e6;

/// Checks a state for a session and returns its point in the domain's units (and its
/// velocity, when it has one: one finite number per dimension, at most
/// [`MAX_VELOCITY_SIDES`] box lengths per second).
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
    if let Some(v) = &state.velocity {
        if v.len() != d {
            return Err(refuse(
                format!("velocity has {} coordinates, the session has {d}", v.len()),
                "velocity".into(),
            ));
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(refuse(
                format!("velocity[{i}] = {} is not finite", v[i]),
                format!("velocity[{i}]"),
            ));
        }
        // As for positions, a bound that only a wrong frame or unit breaks (and that keeps the
        // second-order law's products finite).
        if let Some(i) = (0..d).find(|&i| v[i].abs() > MAX_VELOCITY_SIDES * domain.length(i)) {
            return Err(refuse(
                format!(
                    "velocity[{i}] = {} is more than {MAX_VELOCITY_SIDES:e} box lengths per second",
                    v[i]
                ),
                format!("velocity[{i}]"),
            ));
        }
    }
    Ok(point)
}

#[cfg(test)]
mod work_tests {
    use super::*;
    use ergodic_engine::spec::{BasisSpec, ControllerSpec, DomainSpec, Method, PerAxis, Spec};

    /// A spec of the given shape: `comps` isotropic components (0: uniform).
    fn shaped(d: usize, k: usize, n: Option<usize>, comps: usize, method: Method) -> CreateSession {
        let eye = |v: f64| -> Vec<Vec<f64>> {
            (0..d)
                .map(|i| (0..d).map(|j| if i == j { v } else { 0.0 }).collect())
                .collect()
        };
        let reference = if comps == 0 {
            ReferenceSpec::Uniform {}
        } else {
            ReferenceSpec::Gmm {
                weights: vec![1.0 / comps as f64; comps],
                means: (0..comps)
                    .map(|c| {
                        (0..d)
                            .map(|i| 0.3 + 0.4 * ((c + i) % 3) as f64 / 2.0)
                            .collect()
                    })
                    .collect(),
                covariances: vec![eye(0.005); comps],
            }
        };
        CreateSession {
            session: "s".into(),
            spec: Spec {
                domain: DomainSpec {
                    lower: vec![0.0; d],
                    upper: vec![1.0; d],
                },
                basis: BasisSpec {
                    k: PerAxis::One(k),
                    quadrature: n,
                    tolerance: Some(1e-2),
                    max_rank: None,
                    method,
                },
                reference,
                controller: ControllerSpec::new(0.1, 0.01, vec![0.5; d]),
            },
            orientation: None,
        }
    }

    #[test]
    fn the_shipped_examples_and_the_papers_cases_fit_the_default_limits() {
        let limits = Limits::default();
        let (q, c) = (Method::Quadrature, Method::ClosedForm);
        let mut cases = vec![
            // examples/gmm-2d.toml (and with method = "closed_form"), uniform-3d.toml,
            // insertion-6d.toml (8 components fitted to the demonstrations)
            ("gmm-2d", shaped(2, 10, Some(20), 2, q)),
            ("gmm-2d closed form", shaped(2, 10, Some(20), 2, c)),
            ("uniform-3d", shaped(3, 10, None, 0, q)),
            ("insertion-6d", shaped(6, 10, Some(10), 8, q)),
            ("insertion-6d closed form", shaped(6, 10, Some(10), 8, c)),
            // `ergodic bench targets`: 15D, K = 5, 8 components
            ("targets 15D", shaped(15, 5, Some(10), 8, q)),
        ];
        // Table II: d = 5..7, K = 10, N = 16, 2/4/6 components and uniform
        for d in 5..=7 {
            for comps in [2, 4, 6, 0] {
                cases.push(("Table II", shaped(d, 10, Some(16), comps, q)));
            }
        }
        // Fig. 4: K = 5, N = 10, one component, d = 2..20
        for d in 2..=20 {
            cases.push(("Fig. 4", shaped(d, 5, Some(10), 1, q)));
        }
        let mut most = (0u64, 0u64);
        for (what, req) in &cases {
            let d = req.spec.domain.lower.len();
            let checked = check_create(req, &limits);
            let est = estimate(&req.spec.validate().unwrap());
            most = (most.0.max(est.flops), most.1.max(est.peak_bytes));
            assert!(
                checked.is_ok(),
                "{what} (d = {d}): {:?}, {est:?}",
                checked.err()
            );
        }
        // Margin: the largest admitted case is well inside both limits.
        assert!(most.0 <= limits.max_work / 2, "{most:?}");
        assert!(most.1 <= limits.max_memory_bytes / 4, "{most:?}");
    }

    #[test]
    fn a_create_within_every_size_but_hours_of_work_is_refused_at_once() {
        // Issue 18, defect 3: all within the default size limits, still preprocessing after
        // 600 s.
        let req = shaped(20, 32, Some(64), 32, Method::Quadrature);
        let mut req = req;
        req.spec.basis.max_rank = Some(64);
        req.spec.controller.max_rank = Some(64);
        let limits = Limits::default();
        let t0 = std::time::Instant::now();
        let e = check_create(&req, &limits).unwrap_err();
        assert!(t0.elapsed() < std::time::Duration::from_secs(2));
        assert_eq!(e.code, ErrorCode::TooLarge);
        assert_eq!(
            e.field.as_deref(),
            Some("limits.max_memory_bytes"),
            "{}",
            e.message
        );
        assert!(e.message.contains("basis.max_rank"), "{}", e.message);
        assert!(
            e.message.contains(&limits.max_memory_bytes.to_string()),
            "{}",
            e.message
        );
        // With memory to spare, the work is what is too much.
        let roomy = Limits {
            max_memory_bytes: u64::MAX,
            ..Limits::default()
        };
        let e = check_create(&req, &roomy).unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::TooLarge, Some("limits.max_work"))
        );
        assert!(e.message.contains("3.8"), "the estimate: {}", e.message);
        assert!(e.message.contains("2.00e13"), "{}", e.message);
        // Lowering the rank cap, as the message suggests, brings it within both.
        req.spec.basis.max_rank = Some(4);
        req.spec.controller.max_rank = Some(4);
        assert!(check_create(&req, &limits).is_ok());
        assert!(check_create(&req, &Limits::unlimited()).is_ok());
    }
}
