//! The update method and quadrature nodes a stored session continues with. A create request
//! is stored (the daemon's `create.json`, a recording's first line) with `controller.update`
//! and `basis.quadrature` named, so a later default cannot change how a session steps or
//! what its reference updates compute; a stored request without them predates the fields'
//! pinning and used the defaults of then, which its restore and replay keep.

use ergodic_engine::control::WUpdate;
use ergodic_engine::spec::{Method, ValidSpec, fixed_default_nodes};
use ergodic_protocol::CreateSession;

/// A new request as it is stored: a missing `controller.update` becomes today's default.
pub fn pin_new(mut req: CreateSession) -> CreateSession {
    req.spec.controller.update.get_or_insert(WUpdate::default());
    req
}

/// A stored request as it is restored or replayed: a missing `controller.update` is the
/// reference update, the only one there was when it was stored, and a missing
/// `basis.quadrature` (method 2) the default of then, max(2K, 16), so that a reference
/// update or an absence replayed from its log is computed on the same nodes.
pub fn pin_stored(mut req: CreateSession) -> CreateSession {
    req.spec.controller.update.get_or_insert(WUpdate::Reference);
    let basis = &mut req.spec.basis;
    if basis.method == Method::Quadrature && basis.quadrature.is_none() {
        basis.quadrature = Some(fixed_default_nodes(basis.k.values()));
    }
    req
}

/// A new request as it is stored once its spec is validated: a missing `basis.quadrature`
/// (method 2) becomes the nodes validation chose, so that a later default cannot change the
/// nodes its reference updates and absences are computed on.
pub fn pin_nodes(mut req: CreateSession, spec: &ValidSpec) -> CreateSession {
    let basis = &mut req.spec.basis;
    if basis.method == Method::Quadrature {
        basis.quadrature.get_or_insert(spec.nodes);
    }
    req
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(update: &str) -> CreateSession {
        serde_json::from_str(&format!(
            r#"{{"session": "s", "orientation": null, "spec": {{
                "domain": {{"lower": [0, 0], "upper": [1, 1]}}, "basis": {{"k": 4}},
                "reference": {{"kind": "uniform"}},
                "controller": {{"u_max": 0.2, "dt": 0.1, "x0": [0.5, 0.5]{update}}}}}}}"#
        ))
        .unwrap()
    }

    /// A stored request without nodes gets those of then, max(2K, 16); a new one those its
    /// validation chose; nodes named are kept; closed form gets none.
    #[test]
    fn missing_quadrature_nodes_are_pinned() {
        let stored = pin_stored(request(""));
        assert_eq!(stored.spec.basis.quadrature, Some(16));
        let narrow: CreateSession = serde_json::from_str(
            r#"{"session": "s", "orientation": null, "spec": {
                "domain": {"lower": [0, -3], "upper": [2, 5]}, "basis": {"k": 8},
                "reference": {"kind": "gmm", "weights": [1.0], "means": [[0.5, 0.3]],
                              "covariances": [[[0.001, 0.0], [0.0, 0.001]]]},
                "controller": {"u_max": 0.2, "dt": 0.1, "x0": [0.5, 0.5]}}}"#,
        )
        .unwrap();
        let valid = narrow.spec.validate().unwrap();
        assert!(valid.nodes > 16);
        let new = pin_nodes(narrow.clone(), &valid);
        assert_eq!(new.spec.basis.quadrature, Some(valid.nodes));
        assert_eq!(pin_stored(new).spec.basis.quadrature, Some(valid.nodes));
        assert_eq!(pin_stored(narrow.clone()).spec.basis.quadrature, Some(16));
        let mut closed = narrow;
        closed.spec.basis.method = Method::ClosedForm;
        assert_eq!(pin_stored(closed.clone()).spec.basis.quadrature, None);
        let valid = closed.spec.validate().unwrap();
        assert_eq!(pin_nodes(closed, &valid).spec.basis.quadrature, None);
    }

    #[test]
    fn a_missing_update_is_batched_when_new_and_reference_when_stored() {
        assert_eq!(
            pin_new(request("")).spec.controller.update,
            Some(WUpdate::Batched)
        );
        assert_eq!(
            pin_stored(request("")).spec.controller.update,
            Some(WUpdate::Reference)
        );
        // A named update is kept either way.
        let named = request(r#", "update": "reference""#);
        assert_eq!(
            pin_new(named.clone()).spec.controller.update,
            Some(WUpdate::Reference)
        );
        let named = request(r#", "update": "fast""#);
        assert_eq!(
            pin_stored(named).spec.controller.update,
            Some(WUpdate::Fast)
        );
    }
}
