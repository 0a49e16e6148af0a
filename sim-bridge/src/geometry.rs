//! The peg and the hole of the Siemens gear benchmark: their dimensions, the peg as a
//! payload of the hand, where a tip frame is relative to the bore, and whether pressing
//! from it inserts. Shared by the physics ([`crate::scene`]), the demonstrations, the trial
//! runner and the views.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::panda::{self, Inertial, Panda};

/// Density of the aluminium peg, kg/m^3.
pub const PEG_DENSITY: f64 = 2700.0;

/// The peg and the hole (Siemens gear benchmark: 25.4 mm peg, 26.29 mm bore, 47 mm deep).
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    /// Peg radius, m.
    pub peg_radius: f64,
    /// Peg length, m.
    pub peg_length: f64,
    /// Distance from the hand's TCP to the peg's tip along the TCP's z axis (nominal grasp), m.
    pub tip_beyond_tcp: f64,
    /// Bore radius, m.
    pub bore_radius: f64,
    /// Bore depth, m.
    pub bore_depth: f64,
    /// 45-degree chamfer at the bore's mouth, m.
    pub chamfer: f64,
    /// Half-width of the square plate the bore is cut into, m.
    pub plate_half_width: f64,
    /// Sectors the bore's wall is made of (a multiple of 8, so the plate's corners fall on
    /// sector boundaries and every sector is convex).
    pub sectors: usize,
    /// The centre of the bore's mouth, world frame; the bore's axis is world z.
    pub hole_top: Vector3<f64>,
}

impl Default for Geometry {
    fn default() -> Self {
        Self {
            peg_radius: 0.0254 / 2.0,
            peg_length: 0.09,
            tip_beyond_tcp: 0.06,
            bore_radius: 0.02629 / 2.0,
            bore_depth: 0.047,
            chamfer: 0.001,
            plate_half_width: 0.1,
            sectors: 64,
            hole_top: Vector3::new(0.5, 0.0, 0.15),
        }
    }
}

impl Geometry {
    /// The peg as a payload in frame 7 at grasp `error` (applied in the peg-tip frame).
    pub fn peg_inertial(&self, error: &Isometry3<f64>) -> Inertial {
        let r = self.peg_radius;
        let l = self.peg_length;
        let mass = PEG_DENSITY * std::f64::consts::PI * r * r * l;
        let ixx = mass * (3.0 * r * r + l * l) / 12.0;
        let izz = mass * r * r / 2.0;
        let local = Inertial {
            mass,
            com: Vector3::new(0.0, 0.0, -l / 2.0),
            inertia: nalgebra::Matrix3::from_diagonal(&Vector3::new(ixx, ixx, izz)),
        };
        local.transformed(&(self.nominal_tip_in_link7() * error))
    }

    /// Frame 7 -> the peg's tip at the nominal grasp (z along the peg, out of the hand).
    pub fn nominal_tip_in_link7(&self) -> Isometry3<f64> {
        panda::tcp_in_link7() * Isometry3::translation(0.0, 0.0, self.tip_beyond_tcp)
    }

    /// The hand and the peg (at grasp `error`) as one payload on link 7.
    pub fn payload(&self, error: &Isometry3<f64>) -> Inertial {
        self.payload_with(error, 1.0)
    }

    /// [`Geometry::payload`] with a peg `peg_mass_scale` times as heavy (mass and inertia).
    pub fn payload_with(&self, error: &Isometry3<f64>, peg_mass_scale: f64) -> Inertial {
        panda::HAND
            .transformed(&panda::hand_in_link7())
            .combined(&self.peg_inertial(error).scaled(peg_mass_scale))
    }

    /// The controller's model: the arm with the hand and a peg at the nominal grasp, the tool
    /// frame at the nominal peg tip. It does not know the grasp error.
    pub fn controller_model(&self) -> Panda {
        Panda::with_payload(
            &self.payload(&Isometry3::identity()),
            self.nominal_tip_in_link7(),
        )
    }

    /// How deep the tip at `tip` is inside the bore (negative above the mouth); `None` when
    /// the tip is not within the bore's radius.
    pub fn insertion_depth(&self, tip: &Vector3<f64>) -> Option<f64> {
        let d = tip - self.hole_top;
        let lateral = (d.x * d.x + d.y * d.y).sqrt();
        (lateral <= self.bore_radius).then_some(-d.z)
    }

    /// The tip frame that puts the peg `depth` inside the bore, on its axis, pointing down.
    pub fn tip_in_hole(&self, depth: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.hole_top - Vector3::z() * depth),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        )
    }
}

/// Distance to the axis, depth below the mouth and tilt (degrees) of a peg tip frame.
pub fn tip_relative_to_hole(g: &Geometry, tip: &Isometry3<f64>) -> (f64, f64, f64) {
    let d = tip.translation.vector - g.hole_top;
    let axis = tip.rotation * Vector3::z();
    let tilt = axis
        .dot(&-Vector3::z())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    ((d.x * d.x + d.y * d.y).sqrt(), -d.z, tilt)
}

/// Whether a tip frame is one from which pressing along the bore's axis inserts: the tip
/// over the chamfer's capture (radial clearance plus chamfer) and tilted at most `max_tilt_deg`.
pub fn insertable(g: &Geometry, tip: &Isometry3<f64>, max_tilt_deg: f64) -> bool {
    let (lateral, _, tilt) = tip_relative_to_hole(g, tip);
    lateral <= g.bore_radius - g.peg_radius + g.chamfer && tilt <= max_tilt_deg
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hole_relative_measures_see_depth_offset_and_tilt() {
        let g = Geometry::default();
        let (lat, depth, tilt) = tip_relative_to_hole(&g, &g.tip_in_hole(0.01));
        assert!(lat < 1e-12 && (depth - 0.01).abs() < 1e-12 && tilt < 1e-6);
        assert!(insertable(&g, &g.tip_in_hole(0.0), 2.5));
        // 1 mm off the axis is within the capture (0.445 mm clearance + 1 mm chamfer), 2 mm
        // is not; a 3 degree tilt about a horizontal axis is not insertable at 2.5 degrees.
        let off = |d: f64| Translation3::new(d, 0.0, 0.0) * g.tip_in_hole(0.0);
        assert!(insertable(&g, &off(0.001), 2.5) && !insertable(&g, &off(0.002), 2.5));
        let tilted = g.tip_in_hole(0.0)
            * nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 3f64.to_radians());
        let (_, _, t) = tip_relative_to_hole(&g, &tilted);
        assert!((t - 3.0).abs() < 1e-9, "{t}");
        assert!(!insertable(&g, &tilted, 2.5));
    }
}
