//! What a snapshot keeps beside Y(t) that the session's first files do not hold: a changed
//! reference, and a batched session's samples not yet folded in. Shared by the layout
//! written (`snapshot.rs`) and the older ones (`snapshot_old.rs`).

use ergodic_engine::control::HeldTerm;
use serde::{Deserialize, Serialize};

use super::train::TrainData;

/// A reference that differs from the stored request's, as a snapshot keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredReference {
    /// The reference, as the JSON of a spec's `[reference]` table.
    pub reference: String,
    /// W-hat after every change so far.
    pub what: TrainData,
}

/// A batched session's sample not yet folded into Y, as a snapshot keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredHeld {
    /// Its weight in W(t).
    pub weight: f64,
    /// Its basis values on each axis, in the modes' own order.
    pub phi: Vec<Vec<f64>>,
}

impl From<HeldTerm> for StoredHeld {
    fn from(t: HeldTerm) -> Self {
        Self {
            weight: t.weight,
            phi: t.phi,
        }
    }
}

impl From<&StoredHeld> for HeldTerm {
    fn from(h: &StoredHeld) -> Self {
        Self {
            weight: h.weight,
            phi: h.phi.clone(),
        }
    }
}
