//! Scripted changes of a run's reference (a spec file's `[[events]]`): a new reference, or a
//! look of a sensor that saw nothing, each applied before a given step. As written
//! ([`EventSpec`]), checked against the run's spec ([`validate`] gives [`Event`]s, every
//! error naming `events[3].sigma[1]`), and applied to either controller
//! ([`Event::apply_tt`], [`Event::apply_dense`]).
//!
//! The events live beside the spec, not in it: [`Spec`] is embedded byte for byte in stored
//! sessions and the wire protocol, so a reader takes `events` out of the file first.

use thiserror::Error;

use crate::control::{ControlError, DenseController, TtController};
use crate::preprocess::{
    motion, observe_absence, observe_absence_dense, preprocess, preprocess_dense,
};
use crate::spec::{ReferenceSpec, Spec, SpecError, ValidSpec};
use crate::spectral::{Absence, SpectralError};

/// One `[[events]]` entry as written. Its TOML is read key by key by the command line
/// (`tools/src/specfile.rs`, whose errors name `events[3].sigma[1]`), the one reader, so it
/// has no serde derive of its own to drift from that.
#[derive(Debug, Clone, PartialEq)]
pub enum EventSpec {
    /// A new reference, in the spec's domain and basis.
    Update {
        /// Applied before this step (0-based).
        step: u64,
        /// The new reference, as `[reference]` is written.
        reference: ReferenceSpec,
        /// true (the default): W(t) and the time are kept; false: a fresh start (W(t) = 0,
        /// t = 0) on the new reference from where the agent is.
        keep_history: bool,
    },
    /// A sensor looked at `center` and saw nothing.
    Absence {
        /// Applied before this step (0-based).
        step: u64,
        /// Where it looked, domain units.
        center: Vec<f64>,
        /// The footprint's widths, domain units, one per axis.
        sigma: Vec<f64>,
        /// The probability it would have detected a target at `center`.
        p_detect: f64,
    },
}

impl EventSpec {
    /// The step it is applied before.
    pub fn step(&self) -> u64 {
        match self {
            Self::Update { step, .. } | Self::Absence { step, .. } => *step,
        }
    }
}

/// What a checked event does.
#[derive(Debug, Clone)]
pub enum Action {
    /// Switch to the reference of `spec` (the run's spec with the new `[reference]`).
    Update {
        /// The run's spec with the new reference, validated.
        spec: Box<ValidSpec>,
        /// Keep W(t) and the time (true) or start afresh (false).
        keep_history: bool,
    },
    /// Fold in a look that saw nothing; the history is always kept.
    Absence(Absence),
}

/// A checked event.
#[derive(Debug, Clone)]
pub struct Event {
    /// Applied before this step (0-based).
    pub step: u64,
    /// Its position in the file (`events[index]`), for messages.
    pub index: usize,
    /// What it does.
    pub action: Action,
}

/// Why applying an event failed.
#[derive(Debug, Error)]
pub enum EventError {
    /// W-hat of the new reference, or after the look, could not be computed (the why is
    /// the source, which an error chain prints after this).
    #[error("events[{index}]")]
    Spectral {
        /// Which event.
        index: usize,
        /// Why.
        source: SpectralError,
    },
    /// The controller on the new W-hat could not be built.
    #[error("events[{index}]")]
    Control {
        /// Which event.
        index: usize,
        /// Why.
        source: ControlError,
    },
}

fn field_err(field: String, value: impl std::fmt::Display, why: impl Into<String>) -> SpecError {
    SpecError {
        field,
        value: value.to_string(),
        why: why.into(),
        stopped: None,
    }
}

/// Checks every event against the run's spec (`raw` as written, `valid` after validation),
/// in file order, and returns them sorted by step, file order kept among equal steps.
pub fn validate(
    events: &[EventSpec],
    raw: &Spec,
    valid: &ValidSpec,
) -> Result<Vec<Event>, SpecError> {
    let mut out = Vec::with_capacity(events.len());
    // An update keeps the run's quadrature nodes, as a daemon's session keeps those it was
    // created with.
    let mut raw = raw.clone();
    if raw.basis.method == crate::spec::Method::Quadrature {
        raw.basis.quadrature.get_or_insert(valid.nodes);
    }
    for (index, e) in events.iter().enumerate() {
        let at = |f: &str| format!("events[{index}].{f}");
        let action = match e {
            EventSpec::Update {
                reference,
                keep_history,
                ..
            } => {
                let spec =
                    raw.with_reference(reference.clone())
                        .validate()
                        .map_err(|mut err| {
                            err.field = format!("events[{index}].{}", err.field);
                            err
                        })?;
                Action::Update {
                    spec: Box::new(spec),
                    keep_history: *keep_history,
                }
            }
            EventSpec::Absence {
                center,
                sigma,
                p_detect,
                ..
            } => Action::Absence(check_absence(valid, center, sigma, *p_detect, &at)?),
        };
        out.push(Event {
            step: e.step(),
            index,
            action,
        });
    }
    out.sort_by_key(|e| e.step);
    Ok(out)
}

/// Every field of an absence, named ([`Absence::new`] checks them), and the centre inside the
/// domain.
fn check_absence(
    spec: &ValidSpec,
    center: &[f64],
    sigma: &[f64],
    p_detect: f64,
    at: &dyn Fn(&str) -> String,
) -> Result<Absence, SpecError> {
    let dom = &spec.domain;
    let look =
        Absence::new(center.to_vec(), sigma.to_vec(), p_detect, dom).map_err(|e| match e {
            SpectralError::Absence { field, value, why } => field_err(at(&field), value, why),
            e => field_err(at("kind"), "absence", e.to_string()),
        })?;
    for (i, &c) in center.iter().enumerate() {
        let (lo, hi) = (dom.lower()[i], dom.upper()[i]);
        if !(lo..=hi).contains(&c) {
            return Err(field_err(
                at(&format!("center[{i}]")),
                c,
                format!("is outside the domain [{lo}, {hi}]"),
            ));
        }
    }
    Ok(look)
}

impl Event {
    fn spectral(&self, source: SpectralError) -> EventError {
        EventError::Spectral {
            index: self.index,
            source,
        }
    }

    fn control(&self, source: ControlError) -> EventError {
        EventError::Control {
            index: self.index,
            source,
        }
    }

    /// Applies the event to a TT controller of `spec` (the run's spec): the controller on the
    /// new W-hat (built with `ctrl`'s options and Lambda^(1/2),
    /// [`TtController::with_reference`]) replaces `ctrl`, with its history unless an update
    /// says `keep_history = false`. An absence is rounded as `spec` rounds W-hat.
    pub fn apply_tt(&self, spec: &ValidSpec, ctrl: &mut TtController) -> Result<(), EventError> {
        let (what, keep) = match &self.action {
            Action::Update { spec, keep_history } => (
                preprocess(spec).map_err(|e| self.spectral(e))?.what,
                *keep_history,
            ),
            Action::Absence(look) => (
                observe_absence(spec, ctrl.what(), look).map_err(|e| self.spectral(e))?,
                true,
            ),
        };
        let mut next = ctrl.with_reference(what).map_err(|e| self.control(e))?;
        if keep {
            next.take_history(ctrl).map_err(|e| self.control(e))?;
        }
        *ctrl = next;
        Ok(())
    }

    /// The same on a dense controller of `spec`: a dense W-hat of the new reference (within
    /// `limit_bytes`), or [`observe_absence_dense`] of the current one.
    pub fn apply_dense(
        &self,
        spec: &ValidSpec,
        ctrl: &mut DenseController,
        limit_bytes: u128,
    ) -> Result<(), EventError> {
        let (what, keep) = match &self.action {
            Action::Update { spec, keep_history } => (
                preprocess_dense(spec, limit_bytes).map_err(|e| self.spectral(e))?,
                *keep_history,
            ),
            Action::Absence(look) => (
                observe_absence_dense(spec, ctrl.what(), look).map_err(|e| self.spectral(e))?,
                true,
            ),
        };
        let m = motion(spec).map_err(|e| self.control(e))?;
        let mut next =
            DenseController::new(m, &spec.basis, what, limit_bytes).map_err(|e| self.control(e))?;
        if keep {
            next.take_history(ctrl).map_err(|e| self.control(e))?;
        }
        *ctrl = next;
        Ok(())
    }

    /// A one-line description for a run's log.
    pub fn describe(&self) -> String {
        match &self.action {
            Action::Update { keep_history, .. } => format!(
                "events[{}] at step {}: new reference ({})",
                self.index,
                self.step,
                if *keep_history {
                    "history kept"
                } else {
                    "fresh start"
                }
            ),
            Action::Absence(a) => format!(
                "events[{}] at step {}: nothing seen at {:?} (sigma {:?}, p_detect {})",
                self.index,
                self.step,
                a.center(),
                a.sigma(),
                a.p_detect()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{Controller, TtControllerOptions};
    use crate::preprocess::{dense_controller, tt_controller};
    use crate::spec::{BasisSpec, ControllerSpec, DomainSpec, Method, PerAxis};

    fn gmm(means: [[f64; 2]; 2]) -> ReferenceSpec {
        ReferenceSpec::Gmm {
            weights: vec![0.6, 0.4],
            means: means.iter().map(|m| m.to_vec()).collect(),
            covariances: vec![vec![vec![0.02, 0.0], vec![0.0, 0.01]]; 2],
        }
    }

    /// A 2 x 1 box, K = 8, two mixtures of two components (the second moved), W-hat to `tol`.
    fn spec(tol: f64) -> Spec {
        Spec {
            domain: DomainSpec {
                lower: vec![0.0, 0.0],
                upper: vec![2.0, 1.0],
            },
            basis: BasisSpec {
                k: PerAxis::One(8),
                quadrature: Some(16),
                tolerance: Some(tol),
                max_rank: None,
                method: Method::Quadrature,
            },
            reference: gmm([[0.5, 0.3], [1.4, 0.7]]),
            controller: ControllerSpec::new(0.2, 0.01, vec![1.0, 0.5]),
        }
    }

    fn moved() -> ReferenceSpec {
        gmm([[1.5, 0.3], [0.4, 0.8]])
    }

    fn update(step: u64, keep_history: bool) -> EventSpec {
        EventSpec::Update {
            step,
            reference: moved(),
            keep_history,
        }
    }

    fn look(step: u64, center: Vec<f64>) -> EventSpec {
        EventSpec::Absence {
            step,
            center,
            sigma: vec![0.1, 0.05],
            p_detect: 0.9,
        }
    }

    /// `n` steps from `x`, feeding each command back; the points and metrics' bits.
    fn steps(c: &mut dyn Controller, x: &mut Vec<f64>, n: usize) -> Vec<(Vec<f64>, u64)> {
        (0..n)
            .map(|_| {
                let s = c.step(x).unwrap();
                *x = s.next.to_vec();
                (s.next.to_vec(), s.metric.to_bits())
            })
            .collect()
    }

    fn one(raw: &Spec, e: EventSpec) -> Event {
        let valid = raw.validate().unwrap();
        validate(&[e], raw, &valid).unwrap().remove(0)
    }

    /// keep_history = false: from the event on, the controller is a fresh one of the new
    /// reference started where the agent is, bit for bit (TT and dense).
    #[test]
    fn an_update_without_history_is_a_fresh_start_from_where_the_agent_is() {
        let raw = spec(1e-3);
        let valid = raw.validate().unwrap();
        let fresh_spec = raw.with_reference(moved()).validate().unwrap();
        let e = one(&raw, update(200, false));
        let mut tt = tt_controller(&valid, preprocess(&valid).unwrap().what).unwrap();
        let mut x = valid.x0.clone();
        steps(&mut tt, &mut x, 200);
        e.apply_tt(&valid, &mut tt).unwrap();
        assert_eq!((tt.steps(), tt.time()), (0, 0.0));
        let mut fresh = tt_controller(&fresh_spec, preprocess(&fresh_spec).unwrap().what).unwrap();
        let mut y = x.clone();
        assert_eq!(steps(&mut tt, &mut x, 300), steps(&mut fresh, &mut y, 300));

        let mut dense = dense_controller(&valid, 1 << 30).unwrap();
        let mut x = valid.x0.clone();
        steps(&mut dense, &mut x, 200);
        e.apply_dense(&valid, &mut dense, 1 << 30).unwrap();
        let mut fresh = dense_controller(&fresh_spec, 1 << 30).unwrap();
        let mut y = x.clone();
        assert_eq!(
            steps(&mut dense, &mut x, 300),
            steps(&mut fresh, &mut y, 300)
        );
    }

    /// keep_history = true (the default when left out): the time goes on, and the next steps
    /// are those of a controller of the new reference handed the old history.
    #[test]
    fn an_update_with_history_continues_the_old_time_and_w() {
        let raw = spec(1e-3);
        let valid = raw.validate().unwrap();
        let e = one(&raw, update(150, true));
        let mut tt = tt_controller(&valid, preprocess(&valid).unwrap().what).unwrap();
        let mut twin = tt_controller(&valid, preprocess(&valid).unwrap().what).unwrap();
        let (mut x, mut y) = (valid.x0.clone(), valid.x0.clone());
        assert_eq!(steps(&mut tt, &mut x, 150), steps(&mut twin, &mut y, 150));
        e.apply_tt(&valid, &mut tt).unwrap();
        assert_eq!(tt.steps(), 150);
        assert!((tt.time() - 1.5).abs() < 1e-12);
        let new_spec = raw.with_reference(moved()).validate().unwrap();
        let mut by_hand = tt_controller(&new_spec, preprocess(&new_spec).unwrap().what).unwrap();
        by_hand.take_history(&mut twin).unwrap();
        assert_eq!(
            steps(&mut tt, &mut x, 300),
            steps(&mut by_hand, &mut y, 300)
        );
    }

    /// With W-hat's tolerance and the controller's at roundoff, TT and dense follow the same
    /// path (to 1e-6, as `control::tests::tight_tt_and_dense_trajectories_agree_step_by_step`
    /// holds them) through an absence, an update with history and one without.
    #[test]
    fn tt_and_dense_agree_across_events() {
        let raw = spec(1e-12);
        let valid = raw.validate().unwrap();
        let tight = TtControllerOptions {
            w_max_rank: Some(64),
            w_tolerance: 1e-14,
            lambda_tolerance: 1e-13,
            product_tolerance: 1e-14,
            ..TtControllerOptions::default()
        };
        let what = preprocess(&valid).unwrap().what;
        let mut tt =
            TtController::new(motion(&valid).unwrap(), &valid.basis, what, &tight).unwrap();
        let mut dense = dense_controller(&valid, 1 << 30).unwrap();
        let (mut xt, mut xd) = (valid.x0.clone(), valid.x0.clone());
        let mut worst = 0.0f64;
        let mut compare = |t: &[(Vec<f64>, u64)], d: &[(Vec<f64>, u64)]| {
            for ((p, _), (q, _)) in t.iter().zip(d) {
                for (u, v) in p.iter().zip(q) {
                    worst = worst.max((u - v).abs());
                }
            }
        };
        compare(
            &steps(&mut tt, &mut xt, 300),
            &steps(&mut dense, &mut xd, 300),
        );
        for e in [
            look(300, xt.clone()),
            update(600, true),
            look(900, vec![0.4, 0.8]),
            update(1200, false),
        ] {
            let e = one(&raw, e);
            e.apply_tt(&valid, &mut tt).unwrap();
            e.apply_dense(&valid, &mut dense, 1 << 30).unwrap();
            assert_eq!(tt.time(), dense.time());
            compare(
                &steps(&mut tt, &mut xt, 300),
                &steps(&mut dense, &mut xd, 300),
            );
        }
        assert!(worst < 1e-6, "paths differ by {worst}");
    }

    /// A look changes the path after it and not before: the same run without the event is
    /// the same up to the event's step, and differs after.
    #[test]
    fn an_absence_changes_the_path_after_its_step_only() {
        let raw = spec(1e-3);
        let valid = raw.validate().unwrap();
        let what = preprocess(&valid).unwrap().what;
        let (mut a, mut b) = (
            tt_controller(&valid, what.clone()).unwrap(),
            tt_controller(&valid, what).unwrap(),
        );
        let (mut x, mut y) = (valid.x0.clone(), valid.x0.clone());
        assert_eq!(steps(&mut a, &mut x, 100), steps(&mut b, &mut y, 100));
        let e = one(&raw, look(100, vec![0.5, 0.3]));
        e.apply_tt(&valid, &mut a).unwrap();
        assert_eq!(a.steps(), 100);
        let (pa, pb) = (steps(&mut a, &mut x, 200), steps(&mut b, &mut y, 200));
        assert_ne!(
            pa[0].0, pb[0].0,
            "the first step after the look moved the same way"
        );
        let far = pa
            .iter()
            .zip(&pb)
            .map(|((p, _), (q, _))| (p[0] - q[0]).hypot(p[1] - q[1]))
            .fold(0.0, f64::max);
        // measured 0.030 (15 steps of travel) within the 200 steps: a change of course, far
        // above roundoff, not a reordering of the last digits
        assert!(far > 0.01, "paths only {far} apart after 200 steps");
    }

    #[test]
    fn bad_events_are_refused_with_the_field_named() {
        let raw = spec(1e-3);
        let valid = raw.validate().unwrap();
        let absence = |center: Vec<f64>, sigma: Vec<f64>, p_detect: f64| EventSpec::Absence {
            step: 5,
            center,
            sigma,
            p_detect,
        };
        let cases = [
            (
                absence(vec![0.4], vec![0.1, 0.1], 0.5),
                "events[1].center",
                "1 entries",
            ),
            (
                absence(vec![0.4, 1.5], vec![0.1, 0.1], 0.5),
                "events[1].center[1]",
                "outside",
            ),
            (
                absence(vec![0.4, 0.5], vec![0.1, 0.0], 0.5),
                "events[1].sigma[1]",
                ">=",
            ),
            (
                absence(vec![0.4, 0.5], vec![f64::NAN, 0.1], 0.5),
                "events[1].sigma[0]",
                "finite",
            ),
            (
                absence(vec![0.4, 0.5], vec![0.1, 0.1], 1.5),
                "events[1].p_detect",
                "[0, 1]",
            ),
            (
                EventSpec::Update {
                    step: 5,
                    reference: ReferenceSpec::Gmm {
                        weights: vec![0.6, 0.6],
                        means: vec![vec![0.5, 0.3], vec![1.4, 0.7]],
                        covariances: vec![vec![vec![0.02, 0.0], vec![0.0, 0.01]]; 2],
                    },
                    keep_history: true,
                },
                "events[1].reference.weights",
                "sum",
            ),
        ];
        for (bad, field, why) in cases {
            let err = validate(&[look(3, vec![1.0, 0.5]), bad], &raw, &valid).unwrap_err();
            let msg = err.to_string();
            assert_eq!(err.field, field, "{msg}");
            assert!(msg.contains(why), "{msg}");
        }
    }

    #[test]
    fn events_are_sorted_by_step_keeping_the_file_order_among_equals() {
        let raw = spec(1e-3);
        let valid = raw.validate().unwrap();
        let list = [
            look(9, vec![1.0, 0.5]),
            update(2, true),
            look(9, vec![0.5, 0.5]),
            look(2, vec![0.2, 0.2]),
        ];
        let got = validate(&list, &raw, &valid).unwrap();
        let order: Vec<(u64, usize)> = got.iter().map(|e| (e.step, e.index)).collect();
        assert_eq!(order, [(2, 1), (2, 3), (9, 0), (9, 2)]);
    }
}
