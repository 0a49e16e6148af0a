//! The refusals of `sim-bridge trials`: [`ConfigError`], each naming its flag, and the
//! range checks that raise it.

use crate::disturbances::Disturbances;

/// A flag's value that cannot run; the message names the flag.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// `--trials 0`.
    #[error("--trials must be at least 1")]
    NoTrials,
    /// More grasps than demonstrations, or none.
    #[error("--grasps must be 1..=204 (there are 204 demonstrations), got {0}")]
    Grasps(usize),
    /// A number that must be positive and finite is not.
    #[error("--{flag} must be a positive number, got {value}")]
    NotPositive {
        /// The flag, without its dashes.
        flag: &'static str,
        /// Its value.
        value: f64,
    },
    /// `--plunge-margin` is not finite.
    #[error("--plunge-margin must be a number, got {0}")]
    PlungeMargin(f64),
    /// A recording id Rerun would not take.
    #[error("--rerun-recording-id {0:?}: use 1-64 letters, digits, '-', '_' or '.'")]
    RecordingId(String),
    /// `--grasp-stiffness` without exactly three numbers.
    #[error("--grasp-stiffness takes three numbers (x,y,z), got {0}")]
    GraspStiffness(usize),
    /// `--a-max` without `--dynamics second-order`.
    #[error("--a-max is only for --dynamics second-order")]
    AMaxFirstOrder,
    /// A flag outside its range.
    #[error("--{flag} must be in {range}, got {value}")]
    OutOfRange {
        /// The flag, without its dashes.
        flag: &'static str,
        /// Its value.
        value: f64,
        /// The range it must be in.
        range: &'static str,
    },
    /// `--success-depth` below the bore's bottom.
    #[error("--success-depth {depth} m is deeper than the bore ({bore} m)")]
    DeeperThanBore {
        /// The depth asked for, m.
        depth: f64,
        /// The bore's depth, m.
        bore: f64,
    },
}

pub(super) fn positive(flag: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::NotPositive { flag, value })
    }
}

/// `value` when it is finite and in `[lo, hi]` (`(lo, hi]` with `above_lo`); else the
/// refusal naming `flag` and `range`.
pub(super) fn within(
    flag: &'static str,
    value: f64,
    (lo, hi): (f64, f64),
    above_lo: bool,
    range: &'static str,
) -> Result<f64, ConfigError> {
    let low_ok = if above_lo { value > lo } else { value >= lo };
    if value.is_finite() && low_ok && value <= hi {
        Ok(value)
    } else {
        Err(ConfigError::OutOfRange { flag, value, range })
    }
}

/// The robustness flags validated, as the trial's disturbances and the peg's mass scale.
pub(super) fn robustness(
    encoder_noise: f64,
    torque_noise: f64,
    command_delay_ms: f64,
    peg_mass_scale: f64,
) -> Result<(Disturbances, f64), ConfigError> {
    let encoder_noise = within(
        "encoder-noise",
        encoder_noise,
        (0.0, 0.01),
        false,
        "[0, 0.01] rad",
    )?;
    let torque_noise = within("torque-noise", torque_noise, (0.0, 1.0), false, "[0, 1]")?;
    let delay_ms = within(
        "command-delay-ms",
        command_delay_ms,
        (0.0, 100.0),
        false,
        "[0, 100] ms",
    )?;
    let scale = within(
        "peg-mass-scale",
        peg_mass_scale,
        (0.0, 10.0),
        true,
        "(0, 10]",
    )?;
    let d = Disturbances {
        encoder_noise,
        torque_noise,
        command_delay_ns: (delay_ms * 1e6).round() as u64,
    };
    Ok((d, scale))
}
