//! The update method a stored session continues with. A create request is stored (the
//! daemon's `create.json`, a recording's first line) with `controller.update` named, so a
//! later default cannot change how a session steps; a stored request without it predates the
//! field and was stepped with the reference update, which its restore and replay keep.

use ergodic_engine::control::WUpdate;
use ergodic_protocol::CreateSession;

/// A new request as it is stored: a missing `controller.update` becomes today's default.
pub fn pin_new(mut req: CreateSession) -> CreateSession {
    req.spec.controller.update.get_or_insert(WUpdate::default());
    req
}

/// A stored request as it is restored or replayed: a missing `controller.update` is the
/// reference update, the only one there was when it was stored.
pub fn pin_stored(mut req: CreateSession) -> CreateSession {
    req.spec.controller.update.get_or_insert(WUpdate::Reference);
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
