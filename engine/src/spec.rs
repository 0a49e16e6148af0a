//! The exploration spec (the TOML a user writes, and what a session is created from) and its
//! validation into a [`ValidSpec`]: parse, don't validate. Every error names the field and
//! the value, in the spec's own terms (`reference.covariances[2]`, `controller.x0[1]`).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::cancel::{Cancel, Stopped};
use crate::control::{ControlError, Dynamics, DynamicsKind, SpeedUnits, WUpdate, default_damping};
use crate::density::{DensityError, FitOptions, Gmm};
use crate::spectral::{CosineBasis, Domain, Marginals, Resolution};

/// Caps that keep any spec (from a file or the network) from allocating without bound.
pub mod limits {
    /// Largest dimension.
    pub const MAX_DIM: usize = crate::density::MAX_DIM;
    /// Largest number of basis functions per axis.
    pub const MAX_K: usize = 256;
    /// Largest number of quadrature nodes per axis.
    pub const MAX_NODES: usize = 512;
    /// Largest TT rank anywhere.
    pub const MAX_RANK: usize = 512;
    /// Largest number of mixture components.
    pub const MAX_COMPONENTS: usize = 64;
    /// Largest number of demonstration samples.
    pub const MAX_SAMPLES: usize = 1_000_000;
}

/// One value for every axis, or one per axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "a positive integer, or a list of them (one per axis)"
)]
pub enum PerAxis {
    /// The same for every axis.
    One(usize),
    /// One per axis.
    Many(Vec<usize>),
}

impl PerAxis {
    /// The values as written: one for every axis, or one per axis.
    pub fn values(&self) -> &[usize] {
        match self {
            Self::One(k) => std::slice::from_ref(k),
            Self::Many(v) => v,
        }
    }
}

/// `[domain]`: the box explored, in the user's units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DomainSpec {
    /// Lower corner.
    pub lower: Vec<f64>,
    /// Upper corner.
    pub upper: Vec<f64>,
}

/// How W-hat is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Method 2: cross of the density at Gauss-Legendre nodes (any density).
    #[default]
    Quadrature,
    /// Method 1: cross of a mixture's closed-form cosine transform.
    ClosedForm,
}

/// `[basis]`: the cosine basis and the accuracy of the TT approximations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BasisSpec {
    /// Basis functions per axis (K).
    pub k: PerAxis,
    /// Gauss-Legendre nodes per axis (N) for method 2; default max(2K, 16), or for a mixture
    /// the fewest from there up that resolve it (see [`ValidSpec::quadrature_warning`]).
    #[serde(default)]
    pub quadrature: Option<usize>,
    /// Relative tolerance of the cross and roundings of W-hat; default 1e-3.
    #[serde(default)]
    pub tolerance: Option<f64>,
    /// Rank cap of W-hat; default 64.
    #[serde(default)]
    pub max_rank: Option<usize>,
    /// `quadrature` (default) or `closed_form`.
    #[serde(default)]
    pub method: Method,
}

/// `[reference]`: the density to match.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ReferenceSpec {
    /// A Gaussian mixture, in domain coordinates.
    Gmm {
        /// Component weights (>= 0, summing to 1).
        weights: Vec<f64>,
        /// Component means.
        means: Vec<Vec<f64>>,
        /// Full covariance matrices.
        covariances: Vec<Vec<Vec<f64>>>,
    },
    /// Uniform over the whole domain. (A variant of no fields rather than a unit one, so
    /// that a field given with it is refused, not ignored.)
    Uniform {},
    /// A mixture fitted by EM to demonstration samples.
    Samples {
        /// CSV file of samples, one point a row (read by the caller, not the engine).
        #[serde(default)]
        file: Option<String>,
        /// The samples themselves (inline, or filled in from `file`).
        #[serde(default)]
        samples: Option<Vec<Vec<f64>>>,
        /// Mixture components; default 8.
        #[serde(default)]
        components: Option<usize>,
        /// Isotropic covariance prior; default 5e-3 (in unit-box coordinates).
        #[serde(default)]
        regularization: Option<f64>,
        /// EM seed; default 0.
        #[serde(default)]
        seed: Option<u64>,
    },
}

/// `[controller]`: the point mass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSpec {
    /// Speed, in `speed_units` per second.
    pub u_max: f64,
    /// Time step, seconds.
    pub dt: f64,
    /// Start point, inside the domain.
    pub x0: Vec<f64>,
    /// Rank cap of W(t); default see `control::default_w_rank`.
    #[serde(default)]
    pub max_rank: Option<usize>,
    /// What `u_max` measures: `domain` units (the default) or `unit_box` sides.
    #[serde(default)]
    pub speed_units: Option<SpeedUnits>,
    /// Steps between two computations of the ergodic metric (default 1: every step). The
    /// control law never reads the metric; a command in between carries the last one.
    #[serde(default)]
    pub metric_every: Option<u32>,
    /// How each step rounds W(t): `batched` (the default: samples held exactly and folded in
    /// with one splitting sweep every tenth step), `fast` (the default before 2026-12-25:
    /// each step rounds), `reference` (the first update, which sessions stored before
    /// `update` existed continue with) or `splitting` (fixed ranks, rounded every tenth step
    /// until they reach the cap); see `control::WUpdate`.
    #[serde(default)]
    pub update: Option<WUpdate>,
    /// `first_order` (the default: the command is a velocity) or `second_order` (the command
    /// is an acceleration bounded by `a_max`, the speed still by `u_max`).
    #[serde(default)]
    pub dynamics: Option<DynamicsKind>,
    /// Acceleration bound of second-order dynamics, `speed_units` per second.
    #[serde(default)]
    pub a_max: Option<f64>,
    /// Damping constant c of second-order dynamics (default `control::default_damping`:
    /// 10 u_max / a_max).
    #[serde(default)]
    pub damping: Option<f64>,
    /// Relative tolerance of the products the TT control law steers by, G = Lambda (.) W-hat
    /// and Y-hat (default [`DEFAULT_PRODUCT_TOLERANCE`]). Its rounding sets the level a long
    /// path's metric levels off at; 1e-4 with `max_rank = 8` tracks the dense controller
    /// over 160,000 steps in 3D, at a slower step.
    #[serde(default)]
    pub product_tolerance: Option<f64>,
}

/// The product tolerance of a spec that names none (`controller.product_tolerance`).
pub const DEFAULT_PRODUCT_TOLERANCE: f64 = 1e-3;

/// The product tolerances a spec may name: tighter than 1e-12 the roundings keep roundoff,
/// looser than 1e-1 the law steers to another density.
pub const PRODUCT_TOLERANCE_RANGE: (f64, f64) = (1e-12, 1e-1);

impl ControllerSpec {
    /// The point mass with every optional key left out (a spec's defaults).
    pub fn new(u_max: f64, dt: f64, x0: Vec<f64>) -> Self {
        Self {
            u_max,
            dt,
            x0,
            max_rank: None,
            speed_units: None,
            metric_every: None,
            update: None,
            dynamics: None,
            a_max: None,
            damping: None,
            product_tolerance: None,
        }
    }
}

/// The whole spec, as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// The box.
    pub domain: DomainSpec,
    /// The basis.
    pub basis: BasisSpec,
    /// The reference density.
    pub reference: ReferenceSpec,
    /// The point mass.
    pub controller: ControllerSpec,
}

/// A spec that failed validation: which field, with what value (left out of the message
/// when there is no one value to show), and why.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("{field}{}: {why}", if value.is_empty() { String::new() } else { format!(" = {value}") })]
pub struct SpecError {
    /// Dotted path of the field, as in the TOML.
    pub field: String,
    /// The offending value, printed.
    pub value: String,
    /// What is wrong.
    pub why: String,
    /// Set when nothing was wrong but the samples' fit was stopped
    /// ([`Spec::validate_with`]'s token): why it stopped.
    pub stopped: Option<Stopped>,
}

/// Above this share of a mixture's marginal mass missed on some axis, a rule of quadrature
/// nodes gets a warning ([`ValidSpec::quadrature_warning`]): W-hat then describes another
/// density.
pub const MAX_MASS_MISSED: f64 = 0.25;

/// The default quadrature nodes of every spec stored before the default followed the
/// mixture (2026-12-25), and still of a spec without a mixture: max(2K, 16).
pub fn fixed_default_nodes(k: &[usize]) -> usize {
    (2 * k.iter().copied().max().unwrap_or(1)).max(16)
}

/// Below this the cosines' errors are the sums' roundoff, which more nodes do not lower.
const ROUNDOFF: f64 = 1e-12;

/// The default nodes for a mixture: the fewest from max(2K, 16) up, by quarters, that resolve
/// its marginals' first K cosines to `tolerance` of their mass (or [`ROUNDOFF`], or the most
/// allowed), and how well they do.
fn resolving_nodes(marginals: &Marginals<'_>, k: &[usize], tolerance: f64) -> (usize, Resolution) {
    let mut n = fixed_default_nodes(k).min(limits::MAX_NODES);
    let mut r = marginals.resolution(n);
    while r.coefficient > tolerance.max(ROUNDOFF) && n < limits::MAX_NODES {
        n = (n + n.div_ceil(4)).min(limits::MAX_NODES);
        r = marginals.resolution(n);
    }
    (n, r)
}

impl ValidSpec {
    /// For a mixture by quadrature whose nodes get its mass wrong by more than
    /// [`MAX_MASS_MISSED`] on some axis: what is wrong, and the nodes that would do. (Not an
    /// error: a spec stored with such nodes must still restore, and fewer nodes than a
    /// mixture needs are the user's choice.)
    pub fn quadrature_warning(&self) -> Option<String> {
        let ValidReference::Gmm(g) = &self.reference else {
            return None;
        };
        if self.method != Method::Quadrature {
            return None;
        }
        let k = self.basis.sizes();
        let marginals = Marginals::new(g, &self.domain, k);
        let at = marginals.resolution(self.nodes);
        if at.mass <= MAX_MASS_MISSED {
            return None;
        }
        let (auto, r) = resolving_nodes(&marginals, k, self.tolerance);
        let j = at.axis;
        let narrowest = marginals.narrowest(j);
        let fix = if r.mass <= MAX_MASS_MISSED {
            format!(
                "basis.quadrature = {auto} resolves its cosines to {:.0e} of its mass",
                r.coefficient.max(self.tolerance)
            )
        } else {
            format!("even {} nodes do not", limits::MAX_NODES)
        };
        let nodes = self.nodes;
        Some(format!(
            "basis.quadrature = {nodes}: a Gauss-Legendre rule of {nodes} node{} per axis gets the \
             mixture's mass on axis {j} wrong by {:.0} % (its narrowest component there has \
             standard deviation {} against a side of {}), so W-hat describes another density: \
             {fix}; method = \"closed_form\" needs no nodes",
            if nodes == 1 { "" } else { "s" },
            100.0 * at.mass,
            short(narrowest),
            short(self.domain.length(j)),
        ))
    }
}

impl ReferenceSpec {
    /// For samples of which some lie outside `domain`: how many, the first of them, and what
    /// that does. (Not an error: demonstrations stray past a box's edge, and a spec stored
    /// with such samples must still restore; but samples in other units land far outside.)
    pub fn samples_warning(&self, domain: &Domain) -> Option<String> {
        let ReferenceSpec::Samples {
            samples: Some(rows),
            ..
        } = self
        else {
            return None;
        };
        let outside = |row: &[f64]| {
            let lo_hi = domain.lower().iter().zip(domain.upper());
            row.iter()
                .zip(lo_hi)
                .position(|(v, (lo, hi))| !(lo..=hi).contains(&v))
                .map(|j| (j, row[j]))
        };
        let mut out = rows
            .iter()
            .enumerate()
            .filter_map(|(i, r)| Some((i, outside(r)?)));
        let (row, (j, v)) = out.next()?;
        let n = 1 + out.count();
        Some(format!(
            "reference.samples: {n} of {} rows {} outside the domain (the first, \
             reference.samples[{row}], has x{j} = {} against [{}, {}]); the mixture is fitted \
             to them all, and the mass it puts outside the domain is never explored: are the \
             samples in the domain's units?",
            rows.len(),
            if n == 1 { "lies" } else { "lie" },
            short(v),
            short(domain.lower()[j]),
            short(domain.upper()[j]),
        ))
    }
}

/// Four decimals in plain notation for 0 and from 1e-3 to 1e4, scientific notation outside.
fn short(x: f64) -> String {
    if x == 0.0 || (1e-3..1e4).contains(&x.abs()) {
        format!("{}", (x * 1e4).round() / 1e4)
    } else {
        format!("{x:.3e}")
    }
}

fn err(
    field: impl Into<String>,
    value: impl std::fmt::Display,
    why: impl Into<String>,
) -> SpecError {
    SpecError {
        field: field.into(),
        value: value.to_string(),
        why: why.into(),
        stopped: None,
    }
}

/// The reference after validation (samples already fitted), in domain coordinates.
#[derive(Debug, Clone)]
pub enum ValidReference {
    /// A validated mixture (given, or fitted with the report).
    Gmm(Gmm),
    /// Uniform on the domain.
    Uniform,
}

/// A spec that passed validation; the engine builds from this only.
#[derive(Debug, Clone)]
pub struct ValidSpec {
    /// The box.
    pub domain: Domain,
    /// The basis.
    pub basis: CosineBasis,
    /// Quadrature nodes per axis.
    pub nodes: usize,
    /// Tolerance of W-hat.
    pub tolerance: f64,
    /// Rank cap of W-hat.
    pub max_rank: usize,
    /// Method for W-hat.
    pub method: Method,
    /// The density.
    pub reference: ValidReference,
    /// Speed.
    pub u_max: f64,
    /// What the speed measures.
    pub speed_units: SpeedUnits,
    /// Time step.
    pub dt: f64,
    /// Start point.
    pub x0: Vec<f64>,
    /// Rank cap of W(t), if set.
    pub w_max_rank: Option<usize>,
    /// Steps between two computations of the metric (>= 1).
    pub metric_every: u32,
    /// How each step rounds W(t).
    pub update: WUpdate,
    /// First or second order.
    pub dynamics: Dynamics,
    /// The TT control law's product tolerance (`controller.product_tolerance`).
    pub product_tolerance: f64,
}

/// `dynamics`, `a_max` and `damping`: `a_max` is needed by second order and, like `damping`,
/// refused with first order (where it would be silently ignored).
fn validate_dynamics(c: &ControllerSpec) -> Result<Dynamics, SpecError> {
    match c.dynamics.unwrap_or_default() {
        DynamicsKind::FirstOrder => {
            for (field, v) in [
                ("controller.a_max", c.a_max),
                ("controller.damping", c.damping),
            ] {
                if let Some(v) = v {
                    return Err(err(field, v, "only with dynamics = \"second_order\""));
                }
            }
            Ok(Dynamics::FirstOrder)
        }
        DynamicsKind::SecondOrder => {
            let a_max = c.a_max.ok_or_else(|| {
                err(
                    "controller.a_max",
                    "missing",
                    "dynamics = \"second_order\" needs an acceleration bound",
                )
            })?;
            let damping = c.damping.unwrap_or(default_damping(c.u_max, a_max));
            Dynamics::second_order(a_max, damping).map_err(|e| match e {
                // A default damping out of range comes from a_max: say so, naming both.
                ControlError::Setting { field, value, why }
                    if field == "controller.damping" && c.damping.is_none() =>
                {
                    err(
                        "controller.a_max",
                        a_max,
                        format!(
                            "gives the default damping 10 u_max / a_max = {value}, which {why}; \
                             set a larger a_max or a damping"
                        ),
                    )
                }
                ControlError::Setting { field, value, why } => err(field, value, why),
                other => err("controller", "", other.to_string()),
            })
        }
    }
}

fn check_finite(field: &str, v: &[f64]) -> Result<(), SpecError> {
    for (i, x) in v.iter().enumerate() {
        if !x.is_finite() {
            return Err(err(format!("{field}[{i}]"), x, "must be a finite number"));
        }
    }
    Ok(())
}

impl Spec {
    /// The same spec with another reference (a reference update: the domain, basis and
    /// controller stay, so the controller built from it can take the old one's history).
    pub fn with_reference(&self, reference: ReferenceSpec) -> Self {
        Self {
            domain: self.domain.clone(),
            basis: self.basis.clone(),
            reference,
            controller: self.controller.clone(),
        }
    }

    /// Checks every field and fits the mixture for `kind = "samples"`.
    pub fn validate(&self) -> Result<ValidSpec, SpecError> {
        self.validate_with(&Cancel::never())
    }

    /// [`validate`](Self::validate), with the samples' fit (51 s for 100,000 samples and 32
    /// components in 6D on the project's machine) stopped by `cancel` between two of its passes: then the
    /// error is on `reference.samples`, with [`SpecError::stopped`] saying why.
    pub fn validate_with(&self, cancel: &Cancel) -> Result<ValidSpec, SpecError> {
        let d = self.domain.lower.len();
        if d == 0 || d > limits::MAX_DIM {
            return Err(err(
                "domain.lower",
                format!("{} entries", d),
                format!("need 1..={} dimensions", limits::MAX_DIM),
            ));
        }
        if self.domain.upper.len() != d {
            return Err(err(
                "domain.upper",
                format!("{} entries", self.domain.upper.len()),
                format!("domain.lower has {d}"),
            ));
        }
        check_finite("domain.lower", &self.domain.lower)?;
        check_finite("domain.upper", &self.domain.upper)?;
        for i in 0..d {
            if self.domain.lower[i] >= self.domain.upper[i] {
                return Err(err(
                    format!("domain.upper[{i}]"),
                    self.domain.upper[i],
                    format!("must be above domain.lower[{i}] = {}", self.domain.lower[i]),
                ));
            }
        }
        let domain = Domain::new(self.domain.lower.clone(), self.domain.upper.clone())
            .map_err(|e| err("domain", "", e.to_string()))?;
        let k = match &self.basis.k {
            PerAxis::One(k) => vec![*k; d],
            PerAxis::Many(v) => v.clone(),
        };
        if k.len() != d {
            return Err(err(
                "basis.k",
                format!("{} entries", k.len()),
                format!("the domain has {d} dimensions"),
            ));
        }
        for (i, &ki) in k.iter().enumerate() {
            if ki == 0 || ki > limits::MAX_K {
                return Err(err(
                    format!("basis.k[{i}]"),
                    ki,
                    format!("must be in 1..={}", limits::MAX_K),
                ));
            }
        }
        let basis = CosineBasis::new(k.clone()).map_err(|e| err("basis.k", "", e.to_string()))?;
        if let Some(nodes) = self.basis.quadrature
            && (nodes == 0 || nodes > limits::MAX_NODES)
        {
            return Err(err(
                "basis.quadrature",
                nodes,
                format!("must be in 1..={}", limits::MAX_NODES),
            ));
        }
        let tolerance = self.basis.tolerance.unwrap_or(1e-3);
        if !(tolerance.is_finite() && tolerance > 0.0 && tolerance < 1.0) {
            return Err(err("basis.tolerance", tolerance, "must be in (0, 1)"));
        }
        let max_rank = self.basis.max_rank.unwrap_or(64);
        if max_rank == 0 || max_rank > limits::MAX_RANK {
            return Err(err(
                "basis.max_rank",
                max_rank,
                format!("must be in 1..={}", limits::MAX_RANK),
            ));
        }
        let reference = self.validate_reference(d, &domain, cancel)?;
        let nodes = match (self.basis.quadrature, &reference, self.basis.method) {
            (Some(n), ..) => n,
            (None, ValidReference::Gmm(g), Method::Quadrature) => {
                resolving_nodes(&Marginals::new(g, &domain, &k), &k, tolerance).0
            }
            (None, ..) => fixed_default_nodes(&k),
        };
        if self.basis.method == Method::ClosedForm && !matches!(reference, ValidReference::Gmm(_)) {
            return Err(err(
                "basis.method",
                "closed_form",
                "needs a mixture reference (kind = \"gmm\" or \"samples\")",
            ));
        }
        let c = &self.controller;
        if !(c.u_max.is_finite() && c.u_max > 0.0) {
            return Err(err("controller.u_max", c.u_max, "must be finite and > 0"));
        }
        if !(c.dt.is_finite() && c.dt > 0.0) {
            return Err(err("controller.dt", c.dt, "must be finite and > 0"));
        }
        if c.x0.len() != d {
            return Err(err(
                "controller.x0",
                format!("{} entries", c.x0.len()),
                format!("the domain has {d} dimensions"),
            ));
        }
        check_finite("controller.x0", &c.x0)?;
        for i in 0..d {
            if c.x0[i] < domain.lower()[i] || c.x0[i] > domain.upper()[i] {
                return Err(err(
                    format!("controller.x0[{i}]"),
                    c.x0[i],
                    format!(
                        "is outside the domain [{}, {}]",
                        domain.lower()[i],
                        domain.upper()[i]
                    ),
                ));
            }
        }
        if let Some(r) = c.max_rank
            && (r == 0 || r > limits::MAX_RANK)
        {
            return Err(err(
                "controller.max_rank",
                r,
                format!("must be in 1..={}", limits::MAX_RANK),
            ));
        }
        let metric_every = c.metric_every.unwrap_or(1);
        if metric_every == 0 {
            return Err(err("controller.metric_every", 0, "must be >= 1"));
        }
        let dynamics = validate_dynamics(c)?;
        let product_tolerance = c.product_tolerance.unwrap_or(DEFAULT_PRODUCT_TOLERANCE);
        let (lo, hi) = PRODUCT_TOLERANCE_RANGE;
        if !(lo..=hi).contains(&product_tolerance) {
            return Err(err(
                "controller.product_tolerance",
                product_tolerance,
                format!("must be in [{lo:e}, {hi:e}]"),
            ));
        }
        Ok(ValidSpec {
            domain,
            basis,
            nodes,
            tolerance,
            max_rank,
            method: self.basis.method,
            reference,
            u_max: c.u_max,
            speed_units: c.speed_units.unwrap_or_default(),
            dt: c.dt,
            x0: c.x0.clone(),
            w_max_rank: c.max_rank,
            metric_every,
            update: c.update.unwrap_or_default(),
            dynamics,
            product_tolerance,
        })
    }

    fn validate_reference(
        &self,
        d: usize,
        domain: &Domain,
        cancel: &Cancel,
    ) -> Result<ValidReference, SpecError> {
        match &self.reference {
            ReferenceSpec::Uniform {} => Ok(ValidReference::Uniform),
            ReferenceSpec::Gmm {
                weights,
                means,
                covariances,
            } => {
                if weights.len() > limits::MAX_COMPONENTS {
                    return Err(err(
                        "reference.weights",
                        format!("{} entries", weights.len()),
                        format!("at most {} components", limits::MAX_COMPONENTS),
                    ));
                }
                if means.len() != weights.len() || covariances.len() != weights.len() {
                    return Err(err(
                        "reference.means",
                        format!("{} means, {} covariances", means.len(), covariances.len()),
                        format!("need one per weight ({})", weights.len()),
                    ));
                }
                for (c, m) in means.iter().enumerate() {
                    if m.len() != d {
                        return Err(err(
                            format!("reference.means[{c}]"),
                            format!("{} entries", m.len()),
                            format!("the domain has {d} dimensions"),
                        ));
                    }
                }
                let gmm = Gmm::new(weights.clone(), means.clone(), covariances.clone())
                    .map_err(|e| density_err(e, weights, means, covariances))?;
                Ok(ValidReference::Gmm(gmm))
            }
            ReferenceSpec::Samples {
                file,
                samples,
                components,
                regularization,
                seed,
            } => {
                let samples = samples.as_ref().ok_or_else(|| {
                    err(
                        "reference.samples",
                        file.as_deref().unwrap_or("(none)"),
                        "no samples: give `file` (read by the command line) or inline `samples`",
                    )
                })?;
                if samples.is_empty() || samples.len() > limits::MAX_SAMPLES {
                    return Err(err(
                        "reference.samples",
                        format!("{} rows", samples.len()),
                        format!("need 1..={} rows", limits::MAX_SAMPLES),
                    ));
                }
                for (i, s) in samples.iter().enumerate() {
                    if s.len() != d {
                        return Err(err(
                            format!("reference.samples[{i}]"),
                            format!("{} values", s.len()),
                            format!("the domain has {d} dimensions"),
                        ));
                    }
                    check_finite(&format!("reference.samples[{i}]"), s)?;
                }
                let k = components.unwrap_or(8);
                if k == 0 || k > limits::MAX_COMPONENTS {
                    return Err(err(
                        "reference.components",
                        k,
                        format!("must be in 1..={}", limits::MAX_COMPONENTS),
                    ));
                }
                let reg = regularization.unwrap_or(5e-3);
                if !(reg.is_finite() && reg >= 0.0) {
                    return Err(err(
                        "reference.regularization",
                        reg,
                        "must be finite and >= 0",
                    ));
                }
                // Fit in unit-box coordinates (where the prior is stated), then map back.
                let lens = domain.lengths();
                let unit: Vec<Vec<f64>> = samples
                    .iter()
                    .map(|s| {
                        s.iter()
                            .enumerate()
                            .map(|(i, v)| (v - domain.lower()[i]) / lens[i])
                            .collect()
                    })
                    .collect();
                let opts = FitOptions {
                    components: k,
                    regularization: reg,
                    seed: seed.unwrap_or(0),
                    cancel: cancel.clone(),
                    ..FitOptions::default()
                };
                let (fit, _) = Gmm::fit(&unit, &opts).map_err(|e| SpecError {
                    stopped: match e {
                        DensityError::Stopped(why) => Some(why),
                        _ => None,
                    },
                    ..err(
                        "reference.samples",
                        format!("{} rows", samples.len()),
                        e.to_string(),
                    )
                })?;
                let inv: Vec<f64> = lens.iter().map(|l| 1.0 / l).collect();
                let neg: Vec<f64> = domain
                    .lower()
                    .iter()
                    .zip(&lens)
                    .map(|(lo, l)| -lo / l)
                    .collect();
                let gmm = fit
                    .affine(&neg, &inv)
                    .map_err(|e| err("reference", "", e.to_string()))?;
                Ok(ValidReference::Gmm(gmm))
            }
        }
    }
}

/// Translates a mixture error into the spec's field names.
fn density_err(
    e: DensityError,
    weights: &[f64],
    means: &[Vec<f64>],
    covs: &[Vec<Vec<f64>>],
) -> SpecError {
    use DensityError as E;
    match &e {
        E::InvalidWeight { index, value } => {
            err(format!("reference.weights[{index}]"), value, e.to_string())
        }
        E::WeightSum { sum } => err(
            "reference.weights",
            format!("{weights:?} (sum {sum})"),
            "must sum to 1 within 1e-9 (they are used as given, not normalised: write them \
             to 9 digits or more)",
        ),
        E::NotSymmetric { component, .. } | E::NotPositiveDefinite { component } => err(
            format!("reference.covariances[{component}]"),
            shown(covs.get(*component)),
            e.to_string(),
        ),
        E::CovarianceShape { component, .. } => err(
            format!("reference.covariances[{component}]"),
            shown(covs.get(*component)),
            e.to_string(),
        ),
        E::MeanLength { component, .. } => err(
            format!("reference.means[{component}]"),
            shown(means.get(*component)),
            e.to_string(),
        ),
        E::NotFinite { what, index } => err(
            format!("reference.{what}[{index}]"),
            "NaN or infinite",
            e.to_string(),
        ),
        E::NoComponents => err("reference.weights", "[]", e.to_string()),
        _ => err("reference", "", e.to_string()),
    }
}

/// A spec entry as written, or "missing" when the list is shorter.
fn shown(v: Option<&impl std::fmt::Debug>) -> String {
    v.map_or("missing".to_string(), |v| format!("{v:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(rows: Vec<Vec<f64>>) -> ReferenceSpec {
        ReferenceSpec::Samples {
            file: None,
            samples: Some(rows),
            components: None,
            regularization: None,
            seed: None,
        }
    }

    #[test]
    fn samples_outside_the_domain_are_counted_and_the_first_named() {
        let domain = Domain::new(vec![0.0, -1.0], vec![0.5, 1.0]).unwrap();
        let inside = samples(vec![vec![0.0, -1.0], vec![0.5, 1.0], vec![0.2, 0.3]]);
        assert_eq!(inside.samples_warning(&domain), None);
        let mixed = samples(vec![
            vec![0.1, 0.0],
            vec![0.2, 350.0],
            vec![0.6, 0.0],
            vec![0.3, 0.2],
        ]);
        let w = mixed.samples_warning(&domain).unwrap();
        assert!(
            w.contains("2 of 4 rows") && w.contains("samples[1], has x1 = 350 against [-1, 1]"),
            "{w}"
        );
        assert_eq!(ReferenceSpec::Uniform {}.samples_warning(&domain), None);
    }
}
