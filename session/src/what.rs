//! W-hat for a checked request: the preprocessing a create runs, and an update too, with the
//! daemon's refusals for a cancelled or overlong run.

use ergodic_engine::cancel::{Cancel, Stopped};
use ergodic_engine::preprocess::{PreprocessError, preprocess_with};
use ergodic_engine::tt::TensorTrain;
use ergodic_protocol::{CheckedCreate, ErrorCode, ErrorReply, stopped_reply};

/// Runs the preprocessing of a checked request: W-hat and its wall time in microseconds.
/// `cancel` stops it: raised at shutdown (`unavailable`, retry on the next daemon), or past its
/// deadline, the time budget `limits.max_preprocess_s` (`too_large`).
pub fn compute_what(
    checked: &CheckedCreate,
    cancel: &Cancel,
) -> Result<(TensorTrain, u64), ErrorReply> {
    let pre = preprocess_with(&checked.spec, cancel).map_err(|e| match e {
        PreprocessError::Cancelled => stopped_reply(Stopped::Cancelled),
        PreprocessError::DeadlineExceeded => stopped_reply(Stopped::DeadlineExceeded),
        PreprocessError::Spectral(e) => {
            ErrorReply::new(ErrorCode::InvalidSpec, format!("preprocessing failed: {e}"))
        }
    })?;
    Ok((pre.what, pre.elapsed.as_micros() as u64))
}
