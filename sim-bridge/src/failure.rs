//! Why a trial failed, sorted into the kinds a fix would differ for: the peg never reached
//! the mouth, reached it tilted, reached it aligned but did not go in, or went in and stopped
//! short. Judged from where the actual peg tip went at every physics step (the simulation's
//! truth, for the record only: nothing here reaches a policy).

use nalgebra::Isometry3;

use crate::geometry::{Geometry, tip_relative_to_hole};

/// How far above the mouth the tip counts as at the mouth, m (the diagnosis line's band).
pub const MOUTH_BAND: f64 = 0.003;

/// Largest tilt from which a 20 mm insertion is geometrically possible with the Siemens
/// clearance, degrees (two-point contact: (D_b - D cos t) / sin t >= 20 mm).
pub const MAX_TILT_DEG: f64 = 2.5;

/// Where the actual tip went during a trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    /// The deepest the tip went below the mouth while within the bore's radius, m (-inf:
    /// never within it).
    pub deepest: f64,
    /// The closest the tip came to the bore's axis at the mouth (within [`MOUTH_BAND`]
    /// above it, or lower), m (inf: never there).
    pub closest: f64,
    /// The least tilt the peg had while its tip was within the capture at the mouth,
    /// degrees (inf: never there).
    pub least_tilt: f64,
}

/// Why a trial did not insert.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failure {
    /// The tip never came within the capture (clearance plus chamfer) at the mouth.
    Missed,
    /// It did, but never with the peg tilted less than [`MAX_TILT_DEG`].
    Tilted,
    /// It was within the capture at the mouth and aligned, and still did not go in.
    Aligned,
    /// The tip went below the chamfer into the bore and stopped short of the success depth
    /// (jammed, or pulled back out).
    Entered,
}

impl Failure {
    /// Every kind, in the order the summary prints them.
    pub const ALL: [Failure; 4] = [
        Failure::Missed,
        Failure::Tilted,
        Failure::Aligned,
        Failure::Entered,
    ];

    /// The name in the CSV's `failure` column.
    pub fn name(self) -> &'static str {
        match self {
            Failure::Missed => "missed",
            Failure::Tilted => "tilted",
            Failure::Aligned => "aligned",
            Failure::Entered => "entered",
        }
    }

    /// What it means, for the summary line.
    pub fn meaning(self) -> &'static str {
        match self {
            Failure::Missed => "never reached the mouth",
            Failure::Tilted => "reached it tilted",
            Failure::Aligned => "reached it aligned but did not go in",
            Failure::Entered => "went in and stopped short",
        }
    }
}

impl Default for Reach {
    fn default() -> Self {
        Self {
            deepest: f64::NEG_INFINITY,
            closest: f64::INFINITY,
            least_tilt: f64::INFINITY,
        }
    }
}

impl Reach {
    /// Takes in the actual tip frame at one instant.
    pub fn see(&mut self, g: &Geometry, tip: &Isometry3<f64>) {
        let (lateral, depth, tilt) = tip_relative_to_hole(g, tip);
        if lateral <= g.bore_radius {
            self.deepest = self.deepest.max(depth);
        }
        if depth >= -MOUTH_BAND {
            self.closest = self.closest.min(lateral);
            if lateral <= capture(g) {
                self.least_tilt = self.least_tilt.min(tilt);
            }
        }
    }

    /// Why a trial that went this way failed (the first kind that applies, from the
    /// deepest: a peg that went in had also reached the mouth).
    pub fn failure(&self, g: &Geometry) -> Failure {
        if self.deepest > g.chamfer {
            Failure::Entered
        } else if self.least_tilt <= MAX_TILT_DEG {
            Failure::Aligned
        } else if self.closest <= capture(g) {
            Failure::Tilted
        } else {
            Failure::Missed
        }
    }
}

/// How far off the axis a tip at the mouth can be and still be guided in: the radial
/// clearance plus the chamfer, m.
pub fn capture(g: &Geometry) -> f64 {
    g.bore_radius - g.peg_radius + g.chamfer
}

/// Counts the failures of each kind among `failures`, as "N never reached the mouth, ...",
/// kinds with none left out ("none" for no failure).
pub fn summary(failures: &[Failure]) -> String {
    let parts: Vec<String> = Failure::ALL
        .iter()
        .filter_map(|k| {
            let n = failures.iter().filter(|f| *f == k).count();
            (n > 0).then(|| format!("{n} {}", k.meaning()))
        })
        .collect();
    if parts.is_empty() {
        "none".to_string()
    } else {
        parts.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// The tip `depth` below the mouth, `off` from the axis, tilted `tilt_deg` about x.
    fn tip(g: &Geometry, depth: f64, off: f64, tilt_deg: f64) -> Isometry3<f64> {
        Translation3::new(off, 0.0, 0.0)
            * g.tip_in_hole(depth)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt_deg.to_radians())
    }

    fn reach(g: &Geometry, path: &[(f64, f64, f64)]) -> Reach {
        let mut r = Reach::default();
        for &(depth, off, tilt) in path {
            r.see(g, &tip(g, depth, off, tilt));
        }
        r
    }

    #[test]
    fn each_kind_follows_from_where_the_tip_went() {
        let g = Geometry::default();
        // Capture: 0.445 mm clearance + 1 mm chamfer = 1.445 mm.
        assert!((capture(&g) - 0.001445).abs() < 1e-9);
        // Over the plate 5 mm off the axis, and 1 mm off it but 10 mm above the mouth.
        let r = reach(&g, &[(0.0, 0.005, 0.0), (-0.01, 0.001, 0.0)]);
        assert_eq!(r.failure(&g), Failure::Missed);
        assert!((r.closest - 0.005).abs() < 1e-12 && r.least_tilt.is_infinite());
        // 1 mm off the axis at the mouth, tilted 4 degrees.
        let r = reach(&g, &[(-0.002, 0.001, 4.0), (0.0, 0.005, 1.0)]);
        assert_eq!(r.failure(&g), Failure::Tilted);
        assert!((r.least_tilt - 4.0).abs() < 1e-9, "{r:?}");
        // The same, and once 2 degrees: aligned, yet not in (the chamfer's depth is not in).
        let r = reach(&g, &[(-0.002, 0.001, 4.0), (0.0009, 0.001, 2.0)]);
        assert_eq!(r.failure(&g), Failure::Aligned);
        // 8 mm in at 8 degrees, and out again.
        let r = reach(&g, &[(0.008, 0.0002, 8.0), (-0.02, 0.0, 8.0)]);
        assert_eq!(r.failure(&g), Failure::Entered);
        assert!((r.deepest - 0.008).abs() < 1e-12);
    }

    #[test]
    fn a_tip_beside_the_bore_does_not_count_as_in_it() {
        // 2 mm below the mouth's plane but 20 mm off the axis cannot happen through the
        // plate; if the physics ever put it there it is not an entry.
        let g = Geometry::default();
        let r = reach(&g, &[(0.002, 0.02, 0.0)]);
        assert!(r.deepest.is_infinite());
        assert_eq!(r.failure(&g), Failure::Missed);
    }

    #[test]
    fn the_summary_counts_each_kind_in_order_and_leaves_out_the_absent() {
        use Failure::*;
        assert_eq!(summary(&[]), "none");
        assert_eq!(
            summary(&[Entered, Missed, Entered, Tilted]),
            "1 never reached the mouth, 1 reached it tilted, 2 went in and stopped short"
        );
    }
}
