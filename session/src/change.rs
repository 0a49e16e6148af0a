//! A change of a session's reference (a new reference, or looks that saw nothing), in two
//! halves: [`prepare`] computes the new W-hat and its controller off the step thread (the
//! daemon's blocking pool), and [`Session::apply_change`](crate::Session::apply_change) swaps
//! them in between two steps without allocating. The daemon's restore and `ergodic replay`
//! run both halves for a logged change, so the result is the same bits (the work is
//! deterministic).

use ergodic_engine::cancel::Cancel;
use ergodic_engine::control::TtController;
use ergodic_engine::preprocess::{observe_absence, tt_controller};
use ergodic_engine::tt::TensorTrain;
use ergodic_protocol::recording::ReferenceChange;
use ergodic_protocol::{
    CheckedCreate, CreateSession, ErrorCode, ErrorReply, Limits, check_absence, check_update_with,
};

use crate::what::compute_what;

/// What a change starts from: the session's request with its current reference, that
/// request checked, and the current W-hat (after every change so far).
#[derive(Debug, Clone)]
pub struct Current {
    /// The request, with the reference the session explores now.
    pub request: CreateSession,
    /// The request, checked.
    pub checked: CheckedCreate,
    /// W-hat now.
    pub what: TensorTrain,
}

/// A change computed and ready to swap in.
pub struct Prepared {
    pub(crate) change: ReferenceChange,
    pub(crate) current: Current,
    pub(crate) ctrl: TtController,
    pub(crate) keep_history: bool,
    /// The new W-hat's preprocessing time (an update's; looks keep the session's).
    pub(crate) preprocess_us: Option<u64>,
}

impl Prepared {
    /// What the next change starts from once this one is in.
    pub fn current(&self) -> &Current {
        &self.current
    }

    /// The change, as it is logged and recorded.
    pub fn change(&self) -> &ReferenceChange {
        &self.change
    }
}

/// Computes a change from `from`: for an update, the new request is checked under `limits`
/// (as a create would be) and preprocessed within `cancel`; looks are checked against the
/// domain and applied in order to W-hat. Allocates and may take as long as a create.
pub fn prepare(
    from: &Current,
    change: ReferenceChange,
    limits: &Limits,
    cancel: &Cancel,
) -> Result<Prepared, ErrorReply> {
    let (current, keep_history, preprocess_us) = match &change {
        ReferenceChange::Update(update) => {
            let (request, checked) = check_update_with(&from.request, update, limits, cancel)?;
            let (what, us) = compute_what(&checked, cancel)?;
            let current = Current {
                request,
                checked,
                what,
            };
            (current, update.keep_history, Some(us))
        }
        ReferenceChange::Absences(looks) => {
            let spec = &from.checked.spec;
            let mut what = from.what.clone();
            for (i, look) in looks.iter().enumerate() {
                let absence = check_absence(look, &spec.domain)?;
                what = observe_absence(spec, &what, &absence).map_err(|e| {
                    // The only failure left after the check: the looks so far ruled out
                    // (nearly) all of the reference.
                    let field = match looks.len() {
                        1 => "p_detect".to_string(),
                        _ => format!("absences[{i}].p_detect"),
                    };
                    ErrorReply::new(ErrorCode::InvalidState, e.to_string()).with_field(field)
                })?;
            }
            let current = Current {
                request: from.request.clone(),
                checked: from.checked.clone(),
                what,
            };
            (current, true, None)
        }
    };
    let ctrl = tt_controller(&current.checked.spec, current.what.clone()).map_err(|e| {
        ErrorReply::new(ErrorCode::InvalidSpec, e.to_string()).with_field("controller")
    })?;
    Ok(Prepared {
        change,
        current,
        ctrl,
        keep_history,
        preprocess_us,
    })
}

#[cfg(test)]
#[path = "change_tests.rs"]
mod tests;
