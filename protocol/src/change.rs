//! Checks of the requests that change a session's reference, `update_reference` and
//! `observe_absence`, against the session they are for. Every refusal names the field.

use ergodic_engine::cancel::Cancel;
use ergodic_engine::spectral::{Absence, Domain, SpectralError};

use crate::message::{CreateSession, ErrorCode, ErrorReply, ObserveAbsence, UpdateReference};
use crate::validate::{CheckedCreate, Limits, check_create_with};

/// Checks an update against the session's current request: the request with the new
/// reference must pass [`check_create`] under the same limits as a create (so an update can
/// ask for no more work than a create could). Returns that request and its check.
pub fn check_update(
    current: &CreateSession,
    update: &UpdateReference,
    limits: &Limits,
) -> Result<(CreateSession, CheckedCreate), ErrorReply> {
    check_update_with(current, update, limits, &Cancel::never())
}

/// [`check_update`], with a samples reference's fit within `cancel` (as
/// [`check_create_with`]).
pub fn check_update_with(
    current: &CreateSession,
    update: &UpdateReference,
    limits: &Limits,
    cancel: &Cancel,
) -> Result<(CreateSession, CheckedCreate), ErrorReply> {
    let request = CreateSession {
        session: current.session.clone(),
        spec: current.spec.with_reference(update.reference.clone()),
        orientation: current.orientation.clone(),
    };
    let checked = check_create_with(&request, limits, cancel)?;
    Ok((request, checked))
}

/// Checks a look against the session's domain (`invalid_state`, naming `center[i]`,
/// `sigma[i]` or `p_detect`): the engine's checks ([`Absence::new`]: per dimension one finite
/// centre coordinate and one width of at least
/// [`MIN_SIGMA_FRACTION`](ergodic_engine::spectral::MIN_SIGMA_FRACTION) of its axis;
/// p_detect in [0, 1]), and a centre at most a box length outside the box (as for a state's
/// point: farther is a wrong frame or unit).
pub fn check_absence(look: &ObserveAbsence, domain: &Domain) -> Result<Absence, ErrorReply> {
    let refuse = |msg: String, field: String| {
        ErrorReply::new(ErrorCode::InvalidState, msg).with_field(field)
    };
    let absence = Absence::new(
        look.center.clone(),
        look.sigma.clone(),
        look.p_detect,
        domain,
    )
    .map_err(|e| match e {
        SpectralError::Absence { ref field, .. } => refuse(e.to_string(), field.clone()),
        e => ErrorReply::new(ErrorCode::InvalidState, e.to_string()),
    })?;
    for (i, &c) in look.center.iter().enumerate() {
        let (lo, hi, len) = (domain.lower()[i], domain.upper()[i], domain.length(i));
        if c < lo - len || c > hi + len {
            return Err(refuse(
                format!("center[{i}] = {c} is more than a box length outside [{lo}, {hi}]"),
                format!("center[{i}]"),
            ));
        }
    }
    Ok(absence)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use ergodic_engine::spec::ReferenceSpec;

    fn look(center: Vec<f64>, sigma: Vec<f64>, p_detect: f64) -> ObserveAbsence {
        ObserveAbsence {
            session: "s".into(),
            center,
            sigma,
            p_detect,
        }
    }

    #[test]
    fn a_bad_look_is_refused_naming_its_field() {
        let domain = Domain::new(vec![0.0, -1.0], vec![1.0, 1.0]).unwrap();
        let field = |l: ObserveAbsence| check_absence(&l, &domain).unwrap_err().field.unwrap();
        assert_eq!(field(look(vec![0.5], vec![0.1; 2], 0.5)), "center");
        assert_eq!(field(look(vec![0.5; 2], vec![0.1; 3], 0.5)), "sigma");
        assert_eq!(
            field(look(vec![0.5, f64::NAN], vec![0.1; 2], 0.5)),
            "center[1]"
        );
        // One box length outside is accepted (as a state's point is); beyond, refused.
        assert!(check_absence(&look(vec![-0.9, 2.9], vec![0.1; 2], 0.5), &domain).is_ok());
        assert_eq!(field(look(vec![2.1, 0.0], vec![0.1; 2], 0.5)), "center[0]");
        assert_eq!(field(look(vec![0.5; 2], vec![0.1, 1e-4], 0.5)), "sigma[1]");
        assert_eq!(field(look(vec![0.5; 2], vec![0.1, -1.0], 0.5)), "sigma[1]");
        assert_eq!(field(look(vec![0.5; 2], vec![0.1; 2], -0.1)), "p_detect");
        assert_eq!(
            field(look(vec![0.5; 2], vec![0.1; 2], f64::NAN)),
            "p_detect"
        );
        let ok = check_absence(&look(vec![0.5; 2], vec![0.1; 2], 1.0), &domain).unwrap();
        assert_eq!(ok.p_detect(), 1.0);
    }

    #[test]
    fn an_update_is_checked_as_a_create_with_the_new_reference() {
        let current: CreateSession = serde_json::from_str(
            r#"{"session": "s", "orientation": null, "spec": {
                "domain": {"lower": [0.0, 0.0], "upper": [1.0, 1.0]},
                "basis": {"k": 6},
                "reference": {"kind": "uniform"},
                "controller": {"u_max": 0.2, "dt": 0.1, "x0": [0.5, 0.5]}}}"#,
        )
        .unwrap();
        let gmm = |mean: Vec<f64>| ReferenceSpec::Gmm {
            weights: vec![1.0],
            means: vec![mean],
            covariances: vec![vec![vec![0.01, 0.0], vec![0.0, 0.01]]],
        };
        let update = |reference| UpdateReference {
            session: "s".into(),
            reference,
            keep_history: true,
        };
        let limits = Limits::default();
        let (req, checked) = check_update(&current, &update(gmm(vec![0.3, 0.6])), &limits).unwrap();
        assert_eq!(req.spec.reference, gmm(vec![0.3, 0.6]));
        assert_eq!(
            (req.spec.domain, req.spec.controller),
            (current.spec.domain.clone(), current.spec.controller.clone())
        );
        assert_eq!(checked.session, "s");
        // A mean of the wrong size, and more components than the limits allow.
        let e = check_update(&current, &update(gmm(vec![0.3])), &limits).unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::InvalidSpec, Some("reference.means[0]"))
        );
        let many = ReferenceSpec::Gmm {
            weights: vec![0.01; 100],
            means: vec![vec![0.5, 0.5]; 100],
            covariances: vec![vec![vec![0.01, 0.0], vec![0.0, 0.01]]; 100],
        };
        let e = check_update(&current, &update(many), &limits).unwrap_err();
        assert_eq!(e.code, ErrorCode::TooLarge);
    }
}
