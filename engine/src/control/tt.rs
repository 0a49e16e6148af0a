//! Paper Algorithm 2: W-hat, Lambda and W(t) as tensor trains.
//!
//! W(t) is kept as the train Y(t) = Lambda^(1/2) (.) W(t): the coefficients in the metric's
//! own coordinates, where the metric is a plain squared distance, ||Y - Y-hat||^2. Rounding Y
//! under a rank cap therefore drops what matters least to the metric; rounding W itself would
//! spend the rank on high frequencies that Lambda all but ignores and starve the controller.
//! A step adds Lambda^(1/2) (.) Phi(x) (rank r_L) to Y and rounds back under the cap in place,
//! then computes every b_i with one right and one left sweep of partial contractions:
//! O(d K r^2 r_L) for the gradient, O(d K r^3) for the rounding, instead of O(d K^d).
//! Nothing is allocated after construction. Two updates compute that step: the fast one
//! (`tt/block_add.rs`, `tt/gram.rs`, `control/gradient.rs`) and the first phase's, kept as
//! the reference it is tested against and for sessions stored before it (`WUpdate`); a
//! third, `splitting` (`tt/splitting.rs`), keeps the ranks fixed between roundings, and a
//! fourth, `batched`, holds the samples of [`BATCH_STEPS`] steps exactly (`control/held.rs`)
//! and folds them in with one splitting sweep.

use super::gradient::{Dots, Sweeps};
use super::held::{Held, HeldTerm, HeldWeight};
use super::{ControlError, Controller, Kinematics, Motion, Step};
use crate::spectral::{CosineBasis, SpectralError, lambda_power_tt};
use crate::tt::{
    BlockAddScratch, Core, CrossReport, GramWorkspace, OrthoScratch, RoundWorkspace,
    SplittingScratch, TensorTrain, Truncation, scratch_vecs,
};

/// Accuracy and size settings of the TT controller.
#[derive(Debug, Clone, PartialEq)]
pub struct TtControllerOptions {
    /// Rank cap of W(t); `None` picks [`default_w_rank`].
    pub w_max_rank: Option<usize>,
    /// Relative tolerance of each rounding of W(t).
    pub w_tolerance: f64,
    /// Cross tolerance of Lambda^(1/2). The controller minimises the metric whose weights are
    /// the square of this approximation; at the default 5e-2 (rank 3) the paths it makes are
    /// as good, judged with the exact Lambda, as with 1e-2 (rank 4-6) and the step is cheaper
    /// (docs/BENCHMARKS.md).
    pub lambda_tolerance: f64,
    /// Rounding tolerance of the products Lambda^(1/2) (.) W-hat and Lambda (.) W-hat.
    pub product_tolerance: f64,
    /// How each step rounds W(t) back under the cap.
    pub update: WUpdate,
    /// The metric is recomputed every this many steps (1: every step); a command between
    /// carries the last one computed. The control law never reads it.
    pub metric_every: u32,
}

/// How a step rounds W(t) back under its rank cap after adding the new sample (the spec's
/// `[controller] update`: `batched`, the default since 2026-12-25, `fast`, the default
/// before, `reference` or `splitting`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WUpdate {
    /// The first phase's update, kept as the tested reference: an SVD of every core
    /// (faer's kernels) after each addition.
    Reference,
    /// The new columns orthogonalised block by block, each bond truncated from its Gram
    /// matrix (Jacobi), the gradient's sweeps transposed: the same rounding up to roundoff.
    Fast,
    /// Fixed ranks by projector splitting (`tt/splitting.rs`): a step adds the new sample's
    /// tangent-space part in one QR sweep at the ranks W(t) has. Once every bond is at its
    /// largest (the cap, or the full rank of a smaller unfolding), every step; below that,
    /// after the first [`SPLIT_ROUNDS_FIRST`] steps, every step but each
    /// [`SPLIT_ROUND_EVERY`]-th, a fast update that lets the ranks follow the tolerance
    /// (and with `w_tolerance` under [`SPLIT_EXACT_TOLERANCE`], an exact path asked for,
    /// none: the fast update until the full ranks).
    Splitting,
    /// The splitting update every [`BATCH_STEPS`] steps: in between, a step holds its sample
    /// exactly (Y is only scaled) and the gradient adds each held sample's part to Y's, so
    /// the control law sees W(t) whole; each step that is a multiple of [`BATCH_STEPS`] folds
    /// the held samples into Y with one splitting sweep (and a reference change at once).
    /// Where the splitting update would round (below the full ranks, after the first
    /// [`SPLIT_ROUNDS_FIRST`] steps), each [`SPLIT_ROUND_EVERY`]-th fold takes its last
    /// sample with the fast update instead;
    /// the first steps, and every step of a tight tolerance below the full ranks, are fast
    /// updates. The metric is W(t)'s as of the last fold, computed there when one of the
    /// batch's steps was due by `metric_every` (so it lags by at most a batch).
    #[default]
    Batched,
}

/// The batched update's batch: a fold every this many steps.
pub const BATCH_STEPS: usize = 10;

/// Below its full ranks, the splitting update rounds W(t) with the fast update every this
/// many steps (counted from the start): often enough that the ranks grow as the tolerance
/// asks within a few steps of it, rarely enough to leave most steps at the splitting cost.
pub const SPLIT_ROUND_EVERY: u64 = 10;

/// Below its full ranks, the splitting update rounds each of the first this many steps: a
/// sample then still carries at least 1 % of W(t) (its weight is 1 / steps), too much to
/// drop what of it lies outside the tangent space.
pub const SPLIT_ROUNDS_FIRST: u64 = 100;

/// Under this `w_tolerance` the splitting update waits for the full ranks (the fast update
/// until then): a tolerance that tight asks for W(t) to roundoff, which a fixed-rank step
/// below the full ranks does not give.
pub const SPLIT_EXACT_TOLERANCE: f64 = 1e-10;

impl Default for TtControllerOptions {
    fn default() -> Self {
        Self {
            w_max_rank: None,
            w_tolerance: 1e-6,
            lambda_tolerance: 5e-2,
            product_tolerance: crate::spec::DEFAULT_PRODUCT_TOLERANCE,
            update: WUpdate::default(),
            metric_every: 1,
        }
    }
}

/// The default rank cap of W(t). The paper's d x rank(W-hat) starves rank-1 references (a
/// uniform one) and explodes for rich ones. With W(t) rounded in the metric's coordinates,
/// d + 2 (at least 4) keeps the metric within a factor 2 of the dense controller's for every reference we
/// measured, uniform included (see the controller tests and docs/BENCHMARKS.md).
pub fn default_w_rank(d: usize) -> usize {
    (d + 2).max(4)
}

/// The TT ergodic controller.
#[derive(Debug)]
pub struct TtController {
    kin: Kinematics,
    what: TensorTrain,
    half_report: CrossReport,
    /// The fixed trains in both mode orders; Y(t) is stored in one or the other.
    fwd: Fixed,
    rev: Fixed,
    yhat_norm2: f64,
    /// Y(t) = Lambda^(1/2) (.) W(t), in `rev` mode order when `reversed`.
    y: TensorTrain,
    reversed: bool,
    /// Whether Y's cores 0..d-2 (in its stored order) are left-orthonormal, so that the
    /// next update can skip re-orthogonalising them.
    canonical: bool,
    y_norm: f64,
    trunc: Truncation,
    ws: RoundWorkspace,
    gram: GramWorkspace,
    ortho: OrthoScratch,
    blocks: BlockAddScratch,
    split: SplittingScratch,
    /// The largest rank of each bond of W(t) in the modes' own order: min(cap, the product
    /// of the mode sizes on either side). Once every bond is there, the splitting update no
    /// longer rounds.
    full_bonds: Vec<usize>,
    buf: Buffers,
    sweeps: Sweeps,
    dots: Dots,
    held: Held,
    /// phi, dphi and b in reversed mode order.
    phi_rev: Vec<Vec<f64>>,
    dphi_rev: Vec<Vec<f64>>,
    b_rev: Vec<f64>,
    metric: f64,
    /// The options it was built with (its update and metric schedule; and
    /// [`TtController::with_reference`] builds alike).
    options: TtControllerOptions,
}

/// Lambda^(1/2), the all-ones train, Y-hat = Lambda^(1/2) (.) W-hat, G = Lambda (.) W-hat
/// and L2 = Lambda^(1/2) (.) Lambda^(1/2) (the held samples' weight, mode-major).
#[derive(Debug, Clone)]
struct Fixed {
    half: TensorTrain,
    ones: TensorTrain,
    yhat: TensorTrain,
    g: TensorTrain,
    l2: HeldWeight,
}

impl Fixed {
    fn reversed(&self, scratch: &mut Vec<f64>) -> Self {
        let mut r = self.clone();
        for t in [&mut r.half, &mut r.ones, &mut r.yhat, &mut r.g] {
            t.reverse_in_place(scratch);
        }
        r.l2 = self.l2.reversed();
        r
    }
}

/// Everything needed to continue a controller exactly (a snapshot).
#[derive(Debug, Clone, PartialEq)]
pub struct TtState {
    /// Y(t) as stored (in reversed mode order when `reversed`).
    pub y: TensorTrain,
    /// Steps taken.
    pub steps: u64,
    /// Mode order of `y`.
    pub reversed: bool,
    /// Whether `y` is left-orthogonal in its stored order.
    pub canonical: bool,
    /// The metric as last computed (`None`: recompute it from `y`, as a state taken before
    /// `metric_every` existed, when the metric was computed every step, needs).
    pub metric: Option<f64>,
    /// The batched update's samples not yet folded into `y` (empty for the other updates).
    pub held: Vec<HeldTerm>,
}

/// Preallocated sweep storage.
#[derive(Debug)]
struct Buffers {
    scratch: Vec<f64>,
    left: Vec<Vec<f64>>,
    right: Vec<Vec<f64>>,
    tmp: Vec<f64>,
    mid: Vec<f64>,
    m: Vec<f64>,
    m_next: Vec<f64>,
    t: Vec<f64>,
}

impl Buffers {
    fn new(d: usize, r: usize, rl: usize, n: usize) -> Self {
        let mat = r * rl;
        Self {
            scratch: Vec::with_capacity(n * r * r),
            left: scratch_vecs(d + 1, mat),
            right: scratch_vecs(d + 1, mat),
            tmp: Vec::with_capacity(n * mat),
            mid: Vec::with_capacity(mat),
            m: Vec::with_capacity(r * r),
            m_next: Vec::with_capacity(r * r),
            t: Vec::with_capacity(n * r * r),
        }
    }
}

fn tt_err(e: crate::tt::TtError) -> ControlError {
    ControlError::Spectral(SpectralError::from(e))
}

impl TtController {
    /// A controller from W-hat in TT form (orthonormal cosine basis on the unit box).
    pub fn new(
        motion: Motion,
        basis: &CosineBasis,
        what: TensorTrain,
        options: &TtControllerOptions,
    ) -> Result<Self, ControlError> {
        let d = basis.dim();
        if motion.domain.dim() != d || what.shape() != basis.sizes() {
            return Err(ControlError::Dimension {
                expected: d,
                got: what.ndim(),
            });
        }
        for (field, v) in [
            ("controller.w_tolerance", options.w_tolerance),
            ("controller.lambda_tolerance", options.lambda_tolerance),
            ("controller.product_tolerance", options.product_tolerance),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(ControlError::Setting {
                    field,
                    value: v,
                    why: "must be in [0, 1)",
                });
            }
        }
        if options.metric_every == 0 {
            return Err(ControlError::Setting {
                field: "controller.metric_every",
                value: 0.0,
                why: "must be >= 1",
            });
        }
        let cap = options.w_max_rank.unwrap_or_else(|| default_w_rank(d));
        if cap == 0 || cap > 512 {
            return Err(ControlError::Setting {
                field: "controller.max_rank",
                value: cap as f64,
                why: "must be in 1..=512",
            });
        }
        let (half, half_report) =
            lambda_power_tt(basis.sizes(), 0.5, options.lambda_tolerance.max(1e-14), 32)?;
        Self::build(motion, basis, what, options, cap, half, half_report)
    }

    /// A controller on another W-hat with this one's motion, options and Lambda^(1/2) (no new
    /// cross), and a fresh history: what [`Self::new`] would build, bit for bit, at the cost
    /// of the products with W-hat only. For a reference that changes often (each look of a
    /// sensor that saw nothing); hand it the old history with [`Self::take_history`].
    pub fn with_reference(&self, what: TensorTrain) -> Result<Self, ControlError> {
        if what.shape() != self.what.shape() {
            return Err(ControlError::Dimension {
                expected: self.what.ndim(),
                got: what.ndim(),
            });
        }
        let basis = CosineBasis::new(self.what.shape())?;
        Self::build(
            self.kin.motion.clone(),
            &basis,
            what,
            &self.options,
            self.trunc.max_rank,
            self.fwd.half.clone(),
            self.half_report.clone(),
        )
    }

    /// [`Self::new`] once Lambda^(1/2) is known and the options checked.
    fn build(
        motion: Motion,
        basis: &CosineBasis,
        what: TensorTrain,
        options: &TtControllerOptions,
        cap: usize,
        half: TensorTrain,
        half_report: CrossReport,
    ) -> Result<Self, ControlError> {
        let d = basis.dim();
        let prod = Truncation::tolerance(options.product_tolerance);
        let yhat = half
            .hadamard(&what)
            .and_then(|p| p.round(prod))
            .map_err(tt_err)?;
        let g = half
            .hadamard(&yhat)
            .and_then(|p| p.round(prod))
            .map_err(tt_err)?;
        let yhat_norm2 = yhat.dot(&yhat).map_err(tt_err)?;
        let ones = TensorTrain::rank1(
            &basis
                .sizes()
                .iter()
                .map(|&k| vec![1.0; k])
                .collect::<Vec<_>>(),
        )
        .map_err(tt_err)?;
        let batched = options.update == WUpdate::Batched;
        // The held samples' weight, for the batched update only (the other updates hold no
        // samples, so a rank-1 stand-in that is never read).
        let l2 = if batched {
            half.hadamard(&half)
                .and_then(|p| p.round(prod))
                .map_err(tt_err)?
        } else {
            ones.clone()
        };
        let n = basis.sizes().iter().copied().max().unwrap_or(1);
        let rl = half.max_rank();
        let r = (cap + rl).max(g.max_rank()).max(yhat.max_rank());
        let mut y = TensorTrain::zeros(basis.sizes()).map_err(tt_err)?;
        y.reserve_ranks(cap + rl);
        let held = Held::new(
            basis.sizes(),
            if batched { BATCH_STEPS } else { 0 },
            l2.max_rank(),
            r * rl,
        );
        let term = if batched { BATCH_STEPS * rl } else { rl };
        let fwd = Fixed {
            half,
            ones,
            yhat,
            g,
            l2: HeldWeight::new(&l2),
        };
        let mut scratch = Vec::new();
        let rev = fwd.reversed(&mut scratch);
        let kin = Kinematics::new(motion, basis.sizes());
        let phi_rev = kin.phi.iter().rev().cloned().collect();
        let dphi_rev = kin.dphi.iter().rev().cloned().collect();
        let sizes = basis.sizes();
        let full_bonds = (0..d - 1)
            .map(|j| {
                let left = sizes[..=j].iter().fold(1usize, |p, &k| p.saturating_mul(k));
                let right = sizes[j + 1..]
                    .iter()
                    .fold(1usize, |p, &k| p.saturating_mul(k));
                cap.min(left).min(right)
            })
            .collect();
        Ok(Self {
            kin,
            ws: RoundWorkspace::new(cap + rl, n),
            gram: GramWorkspace::new(cap + rl, n),
            ortho: OrthoScratch::new(d, cap + rl, n),
            blocks: BlockAddScratch::new(cap + rl, n, rl),
            split: SplittingScratch::new(d, cap, n, term),
            full_bonds,
            buf: Buffers::new(d, r, rl, n),
            sweeps: Sweeps::new(d, r, rl, n),
            dots: Dots::new(d, r, rl, n),
            held,
            trunc: Truncation::new(options.w_tolerance, cap),
            what,
            half_report,
            fwd,
            rev,
            yhat_norm2,
            y,
            reversed: false,
            canonical: false,
            y_norm: 0.0,
            phi_rev,
            dphi_rev,
            b_rev: vec![0.0; d],
            metric: f64::NAN,
            options: options.clone(),
        })
    }

    /// Y(t) in the modes' own order (allocates when it is stored reversed).
    fn y_forward(&self) -> TensorTrain {
        let mut y = self.y.clone();
        if self.reversed {
            y.reverse_in_place(&mut Vec::new());
        }
        y
    }

    /// W(t) as a train: Lambda^(-1/2) (.) Y(t), rounded to `tolerance` (for display and
    /// export; allocates).
    pub fn w(&self, tolerance: f64) -> Result<TensorTrain, ControlError> {
        let sizes = self.what.shape();
        let (inv, _) = lambda_power_tt(&sizes, -0.5, tolerance.max(1e-12), 64)?;
        let mut w = inv.hadamard(&self.y_forward()).map_err(tt_err)?;
        // The held samples: W(t) = Lambda^(-1/2) (.) Y + sum_s w_s Phi(x_s).
        for term in self.held_trains() {
            w = w.add(&term?).map_err(tt_err)?;
        }
        w.round(Truncation::tolerance(tolerance)).map_err(tt_err)
    }

    /// Each held sample as the rank-1 train w_s Phi(x_s), in the modes' own order
    /// (allocates).
    fn held_trains(&self) -> impl Iterator<Item = Result<TensorTrain, ControlError>> {
        self.held.terms().into_iter().map(|t| {
            let mut phi = t.phi;
            phi[0].iter_mut().for_each(|x| *x *= t.weight);
            TensorTrain::rank1(&phi).map_err(tt_err)
        })
    }

    /// Everything a snapshot needs to continue this controller bit for bit.
    pub fn state(&self) -> TtState {
        TtState {
            y: self.y.clone(),
            steps: self.kin.steps(),
            reversed: self.reversed,
            canonical: self.canonical,
            metric: Some(self.metric),
            held: self.held.terms(),
        }
    }

    /// Restores a state taken with [`Self::state`]; ranks above the cap are rounded away.
    pub fn restore(&mut self, state: TtState) -> Result<(), ControlError> {
        let mut want = self.what.shape();
        if state.reversed {
            want.reverse();
        }
        if state.y.shape() != want {
            return Err(ControlError::Dimension {
                expected: self.what.ndim(),
                got: state.y.ndim(),
            });
        }
        // The splitting sweep of a fold needs every bond within the ranks of its unfoldings
        // (which any rounded train is): a state above them is refused, not failed on later.
        if self.options.update == WUpdate::Batched {
            let cores = state.y.cores();
            for (j, pair) in cores.windows(2).enumerate() {
                let r = pair[0].r1();
                if r > pair[0].r0() * pair[0].n() || r > pair[1].n() * pair[1].r1() {
                    return Err(ControlError::Setting {
                        field: "y",
                        value: j as f64,
                        why: "a batched state's bond is above the rank of its unfoldings",
                    });
                }
            }
        }
        let sizes = self.what.shape();
        if state.held.len() >= self.held.capacity().max(1)
            || (!state.held.is_empty() && !state.canonical)
        {
            return Err(ControlError::Setting {
                field: "held",
                value: state.held.len() as f64,
                why: "a state holds fewer samples than a batch, and only for the batched update, whose Y is left-orthogonal",
            });
        }
        for t in &state.held {
            let shape_ok =
                t.phi.len() == sizes.len() && t.phi.iter().zip(&sizes).all(|(p, &n)| p.len() == n);
            if !shape_ok || !t.weight.is_finite() || t.phi.iter().flatten().any(|x| !x.is_finite())
            {
                return Err(ControlError::Setting {
                    field: "held",
                    value: t.weight,
                    why: "a held sample has the basis's shape and finite values",
                });
            }
        }
        self.held.set(&state.held);
        self.y = state.y;
        self.reversed = state.reversed;
        self.canonical = state.canonical;
        self.y
            .reserve_ranks(self.trunc.max_rank + self.fwd.half.max_rank());
        // A state within the cap is taken as it is, so the next steps are bit for bit those
        // of the controller it came from.
        self.y_norm = if self.y.max_rank() > self.trunc.max_rank {
            self.canonical = true;
            self.y
                .round_in_place(self.trunc, &mut self.ws)
                .map_err(tt_err)?
        } else if self.canonical {
            self.last_core_norm()
        } else {
            self.y.norm()
        };
        self.kin.set_steps(state.steps);
        self.metric = match state.metric {
            Some(m) => m,
            None if state.steps == 0 => f64::NAN,
            None => self.current_metric(),
        };
        Ok(())
    }

    /// Continues `old`'s exploration on this controller's reference (a reference update):
    /// W(t), the time, the velocity and the mode order move over from `old` without
    /// allocating, so the next step is the one `old` would have taken, against the new W-hat.
    /// `old` is left with this controller's fresh history. Both must come from the same spec
    /// but for the reference (same basis, rank cap and Lambda).
    pub fn take_history(&mut self, old: &mut TtController) -> Result<(), ControlError> {
        if old.what.shape() != self.what.shape()
            || old.trunc != self.trunc
            || old.fwd.half.ranks() != self.fwd.half.ranks()
            || old.kin.motion != self.kin.motion
            || old.options.update != self.options.update
        {
            return Err(ControlError::Setting {
                field: "reference",
                value: self.what.ndim() as f64,
                why: "a new reference keeps the session's basis, motion, rank caps and update",
            });
        }
        // A batched history folds its held samples first (on `old`, so that a failure leaves
        // both controllers as they were), and the metric below is then W(t)'s against the
        // new reference; the next fold is still on the next multiple of BATCH_STEPS.
        old.fold()?;
        std::mem::swap(&mut self.kin, &mut old.kin);
        std::mem::swap(&mut self.y, &mut old.y);
        std::mem::swap(&mut self.reversed, &mut old.reversed);
        std::mem::swap(&mut self.canonical, &mut old.canonical);
        std::mem::swap(&mut self.y_norm, &mut old.y_norm);
        std::mem::swap(&mut self.held, &mut old.held);
        self.metric = if self.kin.steps() == 0 {
            f64::NAN
        } else {
            self.current_metric()
        };
        Ok(())
    }

    /// W-hat.
    pub fn what(&self) -> &TensorTrain {
        &self.what
    }

    /// Lambda^(1/2) in TT form and the cross report that states its error.
    pub fn lambda_half(&self) -> (&TensorTrain, &CrossReport) {
        (&self.fwd.half, &self.half_report)
    }

    /// Max ranks of Lambda^(1/2), Y-hat and G = Lambda (.) W-hat: what a step contracts with.
    pub fn reference_ranks(&self) -> (usize, usize, usize) {
        (
            self.fwd.half.max_rank(),
            self.fwd.yhat.max_rank(),
            self.fwd.g.max_rank(),
        )
    }

    /// Y(t) = Lambda^(1/2) (.) W(t) in the modes' own order, the batched update's held
    /// samples added unrounded (for display; allocates).
    pub fn y(&self) -> Result<TensorTrain, ControlError> {
        let mut y = self.y_forward();
        for term in self.held_trains() {
            let term = self.fwd.half.hadamard(&term?).map_err(tt_err)?;
            y = y.add(&term).map_err(tt_err)?;
        }
        Ok(y)
    }

    /// Steps since the start or the last reset.
    pub fn steps(&self) -> u64 {
        self.kin.steps()
    }

    /// The rank cap of W(t).
    pub fn w_max_rank(&self) -> usize {
        self.trunc.max_rank
    }

    /// Whether every bond of Y is at its largest rank (`full_bonds`), in either mode order.
    pub(super) fn at_full_bonds(&self) -> bool {
        let d = self.full_bonds.len() + 1;
        self.y.cores()[..d - 1].iter().enumerate().all(|(j, c)| {
            let k = if self.reversed { d - 2 - j } else { j };
            c.r1() == self.full_bonds[k]
        })
    }

    /// Whether the `step`-th step (counted from 1) is a splitting one, given Y's ranks now:
    /// see [`WUpdate::Splitting`]. A function of the options, the step count and Y's ranks
    /// alone, so that a restored state steps as the controller it came from.
    pub(super) fn splits_at(&self, step: u64) -> bool {
        self.options.update == WUpdate::Splitting
            && self.canonical
            && (self.at_full_bonds()
                || (self.options.w_tolerance >= SPLIT_EXACT_TOLERANCE
                    && step > SPLIT_ROUNDS_FIRST
                    && !step.is_multiple_of(SPLIT_ROUND_EVERY)))
    }

    /// The fast (or reference) update: adds alpha Lambda^(1/2) (.) Phi(x) and rounds.
    fn round_update(&mut self, alpha: f64) -> Result<(), ControlError> {
        let (fixed, phi) = if self.reversed {
            (&self.rev, &self.phi_rev)
        } else {
            (&self.fwd, &self.kin.phi)
        };
        if self.canonical {
            // Y is left-orthogonal: orthogonalise only the new columns, then reversing the
            // mode order makes it right-orthogonal, ready for the truncating sweep.
            match self.options.update {
                WUpdate::Reference => self.y.add_left_orthogonal(
                    1.0 - alpha,
                    alpha,
                    Some(&fixed.half),
                    phi,
                    &mut self.ortho,
                ),
                WUpdate::Fast | WUpdate::Splitting | WUpdate::Batched => {
                    self.y.add_left_orthogonal_blocks(
                        1.0 - alpha,
                        alpha,
                        Some(&fixed.half),
                        phi,
                        &mut self.blocks,
                    )
                }
            }
            self.y.reverse_in_place(&mut self.buf.scratch);
            self.reversed = !self.reversed;
            self.y_norm = match self.options.update {
                WUpdate::Reference => self.y.truncate_sweep(self.trunc, &mut self.ws),
                WUpdate::Fast | WUpdate::Splitting | WUpdate::Batched => {
                    self.y.truncate_sweep_gram(self.trunc, &mut self.gram)
                }
            }
            .map_err(tt_err)?;
        } else {
            self.y.axpby_weighted(
                1.0 - alpha,
                alpha,
                Some(&fixed.half),
                phi,
                &mut self.buf.scratch,
            );
            self.y_norm = self
                .y
                .round_in_place(self.trunc, &mut self.ws)
                .map_err(tt_err)?;
            self.canonical = true;
        }
        Ok(())
    }

    /// Whether this step is one of the batched update's (a function of the options, the
    /// step count, Y's ranks and the samples held, all of which a snapshot carries).
    fn batches(&self, step: u64) -> bool {
        self.options.update == WUpdate::Batched
            && (!self.held.is_empty()
                || (self.canonical
                    && (self.at_full_bonds()
                        || (self.options.w_tolerance >= SPLIT_EXACT_TOLERANCE
                            && step > SPLIT_ROUNDS_FIRST))))
    }

    /// A batched step: holds the sample and scales Y, and on a multiple of [`BATCH_STEPS`]
    /// folds the samples into Y with one splitting sweep (below the full ranks, each
    /// [`SPLIT_ROUND_EVERY`]-th fold takes its last sample with the fast update, so the
    /// ranks can grow). True when it folded.
    fn step_batched(&mut self, alpha: f64, step: u64) -> Result<bool, ControlError> {
        // Folds fall on the multiples of BATCH_STEPS, whenever the batch began (at the full
        // ranks, or after a reference change folded early), so that every
        // SPLIT_ROUND_EVERY-th of them can take its last sample with the fast update.
        let folds =
            step.is_multiple_of(BATCH_STEPS as u64) || self.held.len() + 1 == self.held.capacity();
        let grows = folds
            && !self.at_full_bonds()
            && step.is_multiple_of(SPLIT_ROUND_EVERY * BATCH_STEPS as u64);
        if grows {
            self.fold()?;
            self.round_update(alpha)?;
            return Ok(true);
        }
        if self.held.len() >= self.held.capacity() {
            // Only after a fold that failed: fold before holding more.
            self.fold()?;
        }
        let d = self.y.ndim();
        // Y is left-orthogonal: its last stored core carries the scale.
        self.y.cores_mut()[d - 1].scale(1.0 - alpha);
        self.y_norm *= (1.0 - alpha).abs();
        self.held.scale(1.0 - alpha);
        self.held.push(alpha, &self.kin.phi);
        if folds {
            self.fold()?;
        }
        Ok(folds)
    }

    /// Folds the held samples into Y (one splitting sweep; Y ends left-orthogonal in the
    /// other mode order).
    fn fold(&mut self) -> Result<(), ControlError> {
        if self.held.is_empty() {
            return Ok(());
        }
        // The samples whose gradient did not leave their left interfaces (this step's, or
        // all after a restore): the same sweep's arithmetic, on the same cores 0..d-2 of Y.
        let reversed = self.reversed;
        let fixed = if reversed { &self.rev } else { &self.fwd };
        for t in 0..self.held.len() {
            if !self.held.kept(t) {
                let held = &self.held;
                super::gradient::left_interfaces(
                    &self.y,
                    &fixed.half,
                    |j| held.phi(t, j, reversed),
                    &mut self.dots,
                );
                self.held.keep_lefts(t, self.dots.lefts());
            }
        }
        self.y.reverse_in_place(&mut self.buf.scratch);
        self.reversed = !self.reversed;
        let reversed = self.reversed;
        let fixed = if reversed { &self.rev } else { &self.fwd };
        let (held, d) = (&self.held, self.y.ndim());
        let swept = self.y.add_splitting_terms_from(
            1.0,
            held.weights(),
            &fixed.half,
            |t, j| held.phi(t, j, reversed),
            |t, j| held.left(t, d - j),
            &mut self.split,
        );
        if let Err(e) = swept {
            // The sweep checks before it changes anything: undo the reversal.
            self.y.reverse_in_place(&mut self.buf.scratch);
            self.reversed = !self.reversed;
            return Err(tt_err(e));
        }
        // The norm as a restore computes it, so that a metric taken before the next fold
        // (a reference change) has the same bits either way.
        self.y_norm = self.last_core_norm();
        self.held.clear();
        Ok(())
    }

    /// Whether step `step` recomputes the metric: every `metric_every` steps from the
    /// first; with the batched update only when nothing is held, at a fold when one of the
    /// batch's steps was due (the metric is then W(t)'s as folded).
    fn metric_due(&self, step: u64, folded: bool) -> bool {
        let every = u64::from(self.options.metric_every);
        let due = |s: u64| s >= 1 && (s - 1).is_multiple_of(every);
        if !self.held.is_empty() {
            false
        } else if folded {
            (step.saturating_sub(BATCH_STEPS as u64 - 1)..=step).any(due)
        } else {
            due(step)
        }
    }

    /// ||Y|| from its last stored core, for a Y left-orthogonal in its stored order.
    fn last_core_norm(&self) -> f64 {
        let last = &self.y.cores()[self.y.ndim() - 1];
        last.data().iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    /// ||Y - Y-hat||^2 = ||Y||^2 - 2 <Y, Y-hat> + ||Y-hat||^2 (allocation-free).
    fn current_metric(&mut self) -> f64 {
        let yhat = if self.reversed {
            &self.rev.yhat
        } else {
            &self.fwd.yhat
        };
        let cross = dot2(&self.y, yhat, &mut self.buf);
        (self.y_norm * self.y_norm - 2.0 * cross + self.yhat_norm2).max(0.0)
    }
}

impl Controller for TtController {
    fn dim(&self) -> usize {
        self.kin.phi.len()
    }

    fn step_moving(&mut self, x: &[f64], v: Option<&[f64]>) -> Result<Step<'_>, ControlError> {
        let alpha = self.kin.observe(x, v)?;
        let d = self.kin.phi.len();
        for j in 0..d {
            self.phi_rev[d - 1 - j].copy_from_slice(&self.kin.phi[j]);
            self.dphi_rev[d - 1 - j].copy_from_slice(&self.kin.dphi[j]);
        }
        let step = self.kin.steps();
        let split = self.splits_at(step);
        let (mut folded, mut holds) = (false, false);
        if split {
            // Y is left-orthogonal: reversing the mode order makes it right-orthogonal, as
            // the splitting sweep needs; the fixed trains and phi then in the new order.
            self.y.reverse_in_place(&mut self.buf.scratch);
            self.reversed = !self.reversed;
            let (fixed, phi) = if self.reversed {
                (&self.rev, &self.phi_rev)
            } else {
                (&self.fwd, &self.kin.phi)
            };
            self.y_norm = self
                .y
                .add_splitting(1.0 - alpha, alpha, &fixed.half, phi, &mut self.split)
                .map_err(tt_err)?;
        } else if self.batches(step) {
            folded = self.step_batched(alpha, step)?;
            // Without a fold, this step's sample is the newest held.
            holds = !folded;
        } else {
            self.round_update(alpha)?;
        }
        let (fixed, phi, dphi) = if self.reversed {
            (&self.rev, &self.phi_rev, &self.dphi_rev)
        } else {
            (&self.fwd, &self.kin.phi, &self.kin.dphi)
        };
        let b = &mut self.b_rev;
        b.iter_mut().for_each(|v| *v = 0.0);
        match self.options.update {
            WUpdate::Reference => {
                let buf = &mut self.buf;
                gradient(&self.y, &fixed.half, phi, dphi, b, 1.0, buf);
                gradient(&fixed.g, &fixed.ones, phi, dphi, b, -1.0, buf);
            }
            WUpdate::Fast | WUpdate::Splitting => {
                let s = &mut self.sweeps;
                if split {
                    // The sweep left Y's left interfaces with Lambda^(1/2) (.) Phi(x), alpha
                    // times over.
                    let lefts = self.split.left_interfaces();
                    let (y, half) = (&self.y, &fixed.half);
                    super::gradient::gradient_from_left(
                        y, half, lefts, alpha, phi, dphi, b, 1.0, s,
                    );
                } else {
                    super::gradient::gradient(&self.y, &fixed.half, phi, dphi, b, 1.0, s);
                }
                super::gradient::gradient(&fixed.g, &fixed.ones, phi, dphi, b, -1.0, s);
            }
            WUpdate::Batched => {
                let s = &mut self.dots;
                super::gradient::gradient_dots(&self.y, &fixed.half, phi, dphi, b, 1.0, s);
                if holds {
                    // The sweep's left interfaces are the fold's right ones for this sample.
                    self.held.keep_lefts(self.held.len() - 1, s.lefts());
                }
                self.held.gradient(&fixed.l2, self.reversed, phi, dphi, b);
                super::gradient::gradient_dots(&fixed.g, &fixed.ones, phi, dphi, b, -1.0, s);
            }
        }
        for j in 0..d {
            self.kin.b[j] = if self.reversed { b[d - 1 - j] } else { b[j] };
        }
        if self.metric_due(step, folded) {
            self.metric = self.current_metric();
        }
        Ok(self.kin.command(self.metric))
    }

    fn time(&self) -> f64 {
        self.kin.time()
    }

    fn metric(&self) -> f64 {
        self.metric
    }

    fn reset(&mut self) {
        self.kin.reset();
        if self.reversed {
            self.y.reverse_in_place(&mut self.buf.scratch);
            self.reversed = false;
        }
        self.y.set_zero();
        self.held.clear();
        self.canonical = false;
        self.y_norm = 0.0;
        self.metric = f64::NAN;
    }

    fn w_ranks(&self) -> Vec<usize> {
        let mut r = self.y.ranks();
        if self.reversed {
            r.reverse();
        }
        r
    }
}

/// Adds `sign * <L (.) A, d Phi / dy_i>` to b_i for every i: a right sweep of partial
/// contractions with phi, then a left sweep in which core i takes dphi for term i.
fn gradient(
    a: &TensorTrain,
    l: &TensorTrain,
    phi: &[Vec<f64>],
    dphi: &[Vec<f64>],
    b: &mut [f64],
    sign: f64,
    buf: &mut Buffers,
) {
    let d = a.ndim();
    let (ac, lc) = (a.cores(), l.cores());
    buf.right[d].clear();
    buf.right[d].push(1.0);
    for j in (1..d).rev() {
        let (head, tail) = buf.right.split_at_mut(j + 1);
        right_step(
            &ac[j],
            &lc[j],
            &phi[j],
            &tail[0],
            &mut buf.tmp,
            &mut head[j],
        );
    }
    buf.left[0].clear();
    buf.left[0].push(1.0);
    for j in 0..d {
        let (head, tail) = buf.left.split_at_mut(j + 1);
        stage1(&head[j], &ac[j], lc[j].r0(), &mut buf.tmp);
        stage2(&buf.tmp, &ac[j], &lc[j], &dphi[j], &mut buf.mid);
        let val: f64 = buf
            .mid
            .iter()
            .zip(&buf.right[j + 1])
            .map(|(x, y)| x * y)
            .sum();
        b[j] += sign * val;
        if j + 1 < d {
            stage2(&buf.tmp, &ac[j], &lc[j], &phi[j], &mut tail[0]);
        }
    }
}

/// tmp[(k, b, al)] = sum_a left[a, al] A[a, k, b]   (left: r_A x r_L).
fn stage1(left: &[f64], a: &Core, rl: usize, tmp: &mut Vec<f64>) {
    let (ra, n, na) = (a.r0(), a.n(), a.r1());
    tmp.clear();
    tmp.resize(n * na * rl, 0.0);
    for p in 0..ra {
        let lrow = &left[p * rl..(p + 1) * rl];
        for k in 0..n {
            for (q, &av) in a.fiber(p, k).iter().enumerate() {
                if av == 0.0 {
                    continue;
                }
                let dst = &mut tmp[(k * na + q) * rl..(k * na + q + 1) * rl];
                for (o, lv) in dst.iter_mut().zip(lrow) {
                    *o += lv * av;
                }
            }
        }
    }
}

/// out[b, be] = sum_k v[k] sum_al tmp[k, b, al] L[al, k, be].
fn stage2(tmp: &[f64], a: &Core, l: &Core, v: &[f64], out: &mut Vec<f64>) {
    let (n, na) = (a.n(), a.r1());
    let (rl, nl) = (l.r0(), l.r1());
    out.clear();
    out.resize(na * nl, 0.0);
    for k in 0..n {
        let vk = v[k];
        if vk == 0.0 {
            continue;
        }
        for q in 0..na {
            let dst = &mut out[q * nl..(q + 1) * nl];
            for al in 0..rl {
                let t = vk * tmp[(k * na + q) * rl + al];
                if t == 0.0 {
                    continue;
                }
                for (o, lv) in dst.iter_mut().zip(l.fiber(al, k)) {
                    *o += t * lv;
                }
            }
        }
    }
}

/// out[a, al] = sum_k v[k] sum_{b, be} A[a, k, b] L[al, k, be] right[b, be].
fn right_step(
    a: &Core,
    l: &Core,
    v: &[f64],
    right: &[f64],
    tmp: &mut Vec<f64>,
    out: &mut Vec<f64>,
) {
    let (ra, n) = (a.r0(), a.n());
    let (rl, nl) = (l.r0(), l.r1());
    // tmp[(a, k, be)] = sum_b A[a, k, b] right[b, be]
    tmp.clear();
    tmp.resize(ra * n * nl, 0.0);
    for p in 0..ra {
        for k in 0..n {
            if v[k] == 0.0 {
                continue;
            }
            let dst = &mut tmp[(p * n + k) * nl..(p * n + k + 1) * nl];
            for (q, &av) in a.fiber(p, k).iter().enumerate() {
                if av == 0.0 {
                    continue;
                }
                for (o, rv) in dst.iter_mut().zip(&right[q * nl..(q + 1) * nl]) {
                    *o += av * rv;
                }
            }
        }
    }
    out.clear();
    out.resize(ra * rl, 0.0);
    for p in 0..ra {
        for k in 0..n {
            let vk = v[k];
            if vk == 0.0 {
                continue;
            }
            let trow = &tmp[(p * n + k) * nl..(p * n + k + 1) * nl];
            for al in 0..rl {
                let s: f64 = trow.iter().zip(l.fiber(al, k)).map(|(x, y)| x * y).sum();
                out[p * rl + al] += vk * s;
            }
        }
    }
}

/// <X, Y> on the preallocated buffers (same as [`TensorTrain::dot`], without allocating).
fn dot2(x: &TensorTrain, y: &TensorTrain, buf: &mut Buffers) -> f64 {
    let m = &mut buf.m;
    m.clear();
    m.push(1.0);
    let (mut ra, mut rb) = (1, 1);
    for (xc, yc) in x.cores().iter().zip(y.cores()) {
        let n = xc.n();
        let (na, nb) = (xc.r1(), yc.r1());
        // t[(i, a1, b0)] = sum_a0 m[a0, b0] X[a0, i, a1]
        let t = &mut buf.t;
        t.clear();
        t.resize(n * na * rb, 0.0);
        for a0 in 0..ra {
            let mrow = &m[a0 * rb..(a0 + 1) * rb];
            for i in 0..n {
                for (a1, &xv) in xc.fiber(a0, i).iter().enumerate() {
                    if xv == 0.0 {
                        continue;
                    }
                    let dst = &mut t[(i * na + a1) * rb..(i * na + a1 + 1) * rb];
                    for (o, mv) in dst.iter_mut().zip(mrow) {
                        *o += xv * mv;
                    }
                }
            }
        }
        // m'[(a1, b1)] = sum_{i, b0} t[i, a1, b0] Y[b0, i, b1]
        let next = &mut buf.m_next;
        next.clear();
        next.resize(na * nb, 0.0);
        for i in 0..n {
            for a1 in 0..na {
                let dst = &mut next[a1 * nb..(a1 + 1) * nb];
                for (b0, &tv) in t[(i * na + a1) * rb..(i * na + a1 + 1) * rb]
                    .iter()
                    .enumerate()
                {
                    if tv == 0.0 {
                        continue;
                    }
                    for (o, yv) in dst.iter_mut().zip(yc.fiber(b0, i)) {
                        *o += tv * yv;
                    }
                }
            }
        }
        std::mem::swap(m, next);
        ra = na;
        rb = nb;
    }
    m[0]
}

#[cfg(test)]
mod with_reference_tests {
    use super::super::tests::{mixture, setup};
    use super::*;
    use crate::density::Density;

    /// A controller built by `with_reference` from one that has already stepped is the one
    /// `new` builds on the same W-hat, options included (a rank cap and a metric interval
    /// that are not the defaults): the same commands and metrics, bit for bit, for 500 steps
    /// from a fresh history, and the same Lambda^(1/2).
    #[test]
    fn with_reference_builds_what_new_builds_bit_for_bit() {
        let (a, b) = (mixture(3), mixture(3).affine(&[0.1; 3], &[0.8; 3]).unwrap());
        let (pa, pb) = (|y: &[f64]| a.pdf(y), |y: &[f64]| b.pdf(y));
        let (sa, sb) = (setup(3, 6, &pa, 1e-6), setup(3, 6, &pb, 1e-6));
        let opts = TtControllerOptions {
            w_max_rank: Some(5),
            metric_every: 3,
            lambda_tolerance: 2e-2,
            ..TtControllerOptions::default()
        };
        let mut old = sa.tt(&opts);
        let mut x = vec![0.5; 3];
        for _ in 0..50 {
            x = old.step(&x).unwrap().next.to_vec();
        }
        let mut reused = old.with_reference(sb.tt_what.clone()).unwrap();
        let mut fresh = sb.tt(&opts);
        assert_eq!(reused.steps(), 0);
        assert_eq!(reused.lambda_half().0, fresh.lambda_half().0);
        assert_eq!(reused.w_max_rank(), 5);
        let (mut p, mut q) = (x.clone(), x);
        for k in 0..500 {
            let s = reused.step(&p).unwrap();
            let (np, mp) = (s.next.to_vec(), s.metric.to_bits());
            let s = fresh.step(&q).unwrap();
            assert_eq!(
                (&np, mp),
                (&s.next.to_vec(), s.metric.to_bits()),
                "step {k}"
            );
            (p, q) = (np, s.next.to_vec());
        }
    }

    #[test]
    fn with_reference_refuses_another_basis() {
        let g = mixture(2);
        let pdf = |y: &[f64]| g.pdf(y);
        let (s6, s8) = (setup(2, 6, &pdf, 1e-6), setup(2, 8, &pdf, 1e-6));
        let c = s6.tt(&TtControllerOptions::default());
        assert!(c.with_reference(s8.tt_what.clone()).is_err());
    }
}
