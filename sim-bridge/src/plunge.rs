//! The closed loop's plunge: once the arm's own pose says the peg is in the bore, press it
//! in on a short leash, doing with the hand's orientation what [`Turn`] says (by default a
//! widening cone of tilt that frees a jammed peg), and let go when the arm does not descend.

use nalgebra::Isometry3;

use crate::geometry::Geometry;
use crate::grasp::GraspLimits;
use crate::leash::{Leash, pull_within};

/// What the closed loop does once the observed pose says the peg is in the bore: press it
/// in with a short lateral and angular leash. The test is proprioception only (the arm's own
/// joint angles, the plate's height the demonstrations show and the grasp-error bound), never
/// force or contact sensing, and never the true grasp error. With `margin >= 0` it is a
/// proof: for every grasp within the limits the actual tip is below the surface, which only
/// the bore allows. A negative margin starts on likelihood instead, and the plunge is then
/// checked by its own result: an arm that does not go `progress` deeper within `patience`
/// is resting on the plate (the grasp holds the peg higher than assumed) or jammed in the
/// bore, so the plunge lets go and waits until the arm is `progress` below where that
/// happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plunge {
    /// Height of the plate's surface (the bore's mouth), world z, m.
    pub surface_z: f64,
    /// Per-axis bound of the grasp's position error, m.
    pub grasp_position: f64,
    /// How far below the surface the actual tip must be, for every grasp within the
    /// bound, m; negative: how much less than that suffices.
    pub margin: f64,
    /// The leash once inside: position (applied across only; `lateral` is not read), m,
    /// and orientation, rad. Vertically the desired pose is put the full outside leash below
    /// the observed one, so the impedance keeps pressing the peg in instead of the
    /// exploration pulling it out laterally.
    pub inside: Leash,
    /// How long a plunge presses without descending `progress` before it lets go, s.
    pub patience: f64,
    /// The descent that keeps a plunge going, m.
    pub progress: f64,
    /// The cone of [`Turn::Wiggle`].
    pub wiggle: Wiggle,
    state: PlungeState,
}

/// What a plunge does with the hand's orientation while it presses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Turn {
    /// Hold it within the inside leash.
    Hold,
    /// Turn it toward this orientation (tangent space) within the outside leash.
    Toward([f64; 3]),
    /// Let it follow the observed one: no rotational stiffness against the bore's walls,
    /// so they may turn the peg as it is pressed in (a remote centre compliance at the
    /// nominal tip). Measured, it frees few jams: one held in friction needs no moment.
    Yield,
    /// Sweep the hand's tilt in a widening cone about the orientation it had when the
    /// plunge last started or descended ([`Plunge::wiggle`]): a peg jammed at some tilt
    /// comes free when the sweep passes the orientation the bore needs, whatever the grasp.
    Wiggle,
}

/// The cone [`Turn::Wiggle`] sweeps: one turn per `period`, its half-angle growing at
/// `rate` up to `max` (rad of the hand's tilt).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wiggle {
    /// Seconds per turn of the cone.
    pub period: f64,
    /// Growth of the cone's half-angle, rad/s.
    pub rate: f64,
    /// Largest half-angle, rad.
    pub max: f64,
}

/// Where a plunge started pressing, and where the last one was refuted.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct PlungeState {
    /// Time and observed height when the plunge last started or made progress.
    since: Option<(f64, f64)>,
    /// Observed height at which the last plunge was refuted.
    floor: Option<f64>,
    /// The orientation (tangent space) the hand had when `since` was last set.
    centre: [f64; 3],
}

impl Plunge {
    /// [`Plunge::new`]'s patience, s.
    pub const PATIENCE: f64 = 1.0;
    /// The patience that suits [`Turn::Wiggle`], s: its cone reaches
    /// [`Plunge::WIGGLE_MAX_DEG`] in 3.5 s and turns four times (chosen on seeds 0-4 with new
    /// grasps: docs/PEG_IN_HOLE.md).
    pub const WIGGLE_PATIENCE: f64 = 4.0;
    /// The wiggle's largest tilt, degrees: beyond the grasp's 10-degree rotation bound, since
    /// the pegs that stayed jammed under an 8-degree cone had entered tilted 9 degrees at the
    /// median (docs/PEG_IN_HOLE.md).
    pub const WIGGLE_MAX_DEG: f64 = 14.0;

    /// The plate's surface from `g`, the bound from `limits`, a margin of minus the bound
    /// (a peg pointing straight down starts once its nominal tip is below the surface), a
    /// 1 mm / 0.005 rad leash inside (a tenth of the outside one), and 2 mm of descent
    /// within 1 s to keep going (a free peg pressed with 5 N against 40 N s/m of damping
    /// descends that in about 20 ms; a wedged one may take longer to come free).
    pub fn new(g: &Geometry, limits: &GraspLimits) -> Self {
        Self {
            surface_z: g.hole_top.z,
            grasp_position: limits.position,
            margin: -limits.position,
            inside: Leash {
                position: 0.001,
                lateral: None,
                orientation: 0.005,
            },
            patience: Self::PATIENCE,
            progress: 0.002,
            wiggle: Wiggle {
                period: 1.0,
                rate: 4f64.to_radians(),
                max: Self::WIGGLE_MAX_DEG.to_radians(),
            },
            state: PlungeState::default(),
        }
    }

    /// Forgets the trial's plunges.
    pub fn reset(&mut self) {
        self.state = PlungeState::default();
    }

    /// Whether the nominal tip at `observed` puts every grasp's actual tip `margin` below
    /// the surface: the actual tip is `observed * error`, whose height is at most the
    /// nominal one plus `grasp_position` times the 1-norm of the rotation's third row.
    pub fn inside(&self, observed: &Isometry3<f64>) -> bool {
        self.inside_by(observed, 0.0)
    }

    /// [`Plunge::inside`] with `slack` m more height allowed.
    fn inside_by(&self, observed: &Isometry3<f64>, slack: f64) -> bool {
        let r = observed.rotation.to_rotation_matrix();
        let reach = self.grasp_position * (0..3).map(|k| r[(2, k)].abs()).sum::<f64>();
        observed.translation.z + reach < self.surface_z - self.margin + slack
    }

    /// How much more height the inside test allows while a wiggle presses: the most the
    /// cone's own tilt can add to the grasp bound's reach (the bound times sqrt(2) sin of the
    /// cone's largest tilt). Without it the sweep itself ended the plunge once a turn, at the
    /// phase where the tilt raised the reach past the threshold, and the cone restarted from
    /// nothing (a trace in docs/PEG_IN_HOLE.md).
    fn wiggle_slack(&self, turn: Turn) -> f64 {
        match (turn, self.state.since) {
            (Turn::Wiggle, Some(_)) => {
                self.grasp_position * std::f64::consts::SQRT_2 * self.wiggle.max.sin()
            }
            _ => 0.0,
        }
    }

    /// `desired` (from [`crate::leash::lead`]) as the plunge has it at time `t` (s) when `observed` (the
    /// pose, and `x_obs` the same in R^6) is inside and not refuted; unchanged otherwise.
    /// `turn` says what happens to the hand's orientation meanwhile.
    pub fn apply(
        &mut self,
        t: f64,
        desired: [f64; 6],
        observed: &Isometry3<f64>,
        x_obs: &[f64; 6],
        outside: &Leash,
        turn: Turn,
    ) -> [f64; 6] {
        if !self.inside_by(observed, self.wiggle_slack(turn)) {
            self.reset();
            return desired;
        }
        let z = observed.translation.z;
        let st = &mut self.state;
        if st.floor.is_some_and(|f| z > f - self.progress) {
            return desired;
        }
        st.floor = None;
        match st.since {
            Some((t0, z0)) if z > z0 - self.progress => {
                if t - t0 > self.patience {
                    st.since = None;
                    st.floor = Some(z);
                    return desired;
                }
            }
            _ => {
                st.since = Some((t, z));
                st.centre = [x_obs[3], x_obs[4], x_obs[5]];
            }
        }
        let mut x = desired;
        pull_within(&mut x, x_obs, 0..2, self.inside.position);
        match turn {
            Turn::Hold => pull_within(&mut x, x_obs, 3..6, self.inside.orientation),
            Turn::Toward(o) => {
                x[3..6].copy_from_slice(&o);
                pull_within(&mut x, x_obs, 3..6, outside.orientation);
            }
            Turn::Yield => x[3..6].copy_from_slice(&x_obs[3..6]),
            Turn::Wiggle => {
                let s = st.since.map_or(0.0, |(t0, _)| t - t0);
                let w = &self.wiggle;
                // The tangent space holds half the rotation angle (paper eq. 9); dimensions
                // 3 and 4 turn the hand about the two axes across the peg, 5 about it.
                let half = 0.5 * (w.rate * s).min(w.max);
                let phase = std::f64::consts::TAU * s / w.period;
                x[3] = st.centre[0] + half * phase.cos();
                x[4] = st.centre[1] + half * phase.sin();
                x[5] = st.centre[2];
            }
        }
        x[2] = x_obs[2] - outside.position;
        x
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn a_wiggle_under_way_is_not_ended_by_the_reach_its_own_tilt_adds() {
        let g = Geometry::default();
        let mut p = Plunge::new(&g, &GraspLimits::default());
        let (leash, obs, desired) = (Leash::default(), [0.0; 6], [0.0; 6]);
        // Tilted 10 degrees at 2 mm deep the bound's reach puts the nominal tip above the
        // threshold (it grows by ~2.4 mm): a plunge would not start there.
        let tilt =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 10f64.to_radians());
        let tilted = g.tip_in_hole(0.002) * tilt;
        assert!(!p.inside(&tilted));
        // A wiggle that started straight (pressing: the desired pose is put below the arm)
        // keeps pressing when its sweep tilts the hand so.
        let pressing = |x: [f64; 6]| x[2] == obs[2] - leash.position;
        let at = |p: &mut Plunge, t: f64, pose: &Isometry3<f64>, turn: Turn| {
            p.apply(t, desired, pose, &obs, &leash, turn)
        };
        let straight = g.tip_in_hole(0.002);
        assert!(pressing(at(&mut p, 0.0, &straight, Turn::Wiggle)));
        assert!(pressing(at(&mut p, 0.5, &tilted, Turn::Wiggle)));
        // Clearly out (20 mm above the mouth) it lets go; holding, the tilt alone ends it.
        assert_eq!(
            at(&mut p, 0.6, &g.tip_in_hole(-0.02), Turn::Wiggle),
            desired
        );
        p.reset();
        assert!(pressing(at(&mut p, 0.0, &straight, Turn::Hold)));
        assert_eq!(at(&mut p, 0.5, &tilted, Turn::Hold), desired);
    }

    #[test]
    fn the_plunge_starts_below_the_surface_or_with_a_margin_on_proof() {
        let g = Geometry::default();
        let lim = GraspLimits::default();
        let mut p = Plunge::new(&g, &lim);
        // By default a peg pointing straight down starts once its nominal tip is below the
        // surface, where the actual one is below it for some grasps within the limits.
        assert!(!p.inside(&g.tip_in_hole(-0.0005)));
        assert!(p.inside(&g.tip_in_hole(0.0005)));
        // With a 1 mm margin it is a proof. Pointing straight down, the actual tip is at most
        // 15 mm lower or higher than the nominal one: a nominal tip 15.5 mm deep may still
        // have the peg on the surface, one 16.5 mm deep cannot.
        p.margin = 0.001;
        assert!(!p.inside(&g.tip_in_hole(0.0155)));
        assert!(p.inside(&g.tip_in_hole(0.0165)));
        // Tilted 10 degrees, the bound grows by 15 mm * (|sin| + cos - 1) ~ 2.4 mm.
        let tilt =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 10f64.to_radians());
        assert!(!p.inside(&(g.tip_in_hole(0.0175) * tilt)));
        assert!(p.inside(&(g.tip_in_hole(0.0195) * tilt)));
        // Inside: the lateral and angular lead shrink to the inside leash, the vertical one
        // is the full leash downwards; outside nothing changes.
        let leash = Leash::default();
        let obs = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0];
        let desired = [0.006, 0.008, 0.105, 0.03, 0.0, 0.04];
        let x = p.apply(0.0, desired, &g.tip_in_hole(0.02), &obs, &leash, Turn::Hold);
        assert!(
            (x[0].hypot(x[1]) - p.inside.position).abs() < 1e-12,
            "{x:?}"
        );
        assert!((x[2] - (obs[2] - leash.position)).abs() < 1e-15);
        assert!((x[3].hypot(x[5]) - p.inside.orientation).abs() < 1e-12);
        // Aligning, the orientation goes to the one given, or toward it by the outside
        // leash when it is farther.
        let inside = g.tip_in_hole(0.02);
        let mut aligned =
            |o: [f64; 3]| p.apply(0.0, desired, &inside, &obs, &leash, Turn::Toward(o));
        let near = [0.01, 0.0, -0.02];
        assert_eq!(&aligned(near)[3..6], &near);
        let x = aligned([0.2, 0.0, 0.0]);
        assert!((x[3] - leash.orientation).abs() < 1e-12 && x[4] == 0.0 && x[5] == 0.0);
        // Yielding, the orientation is the observed one whatever the lead asked for, and
        // the position is pressed as when holding.
        let tilted = [0.0, 0.0, 0.1, 0.02, -0.01, 0.03];
        let x = p.apply(0.0, desired, &inside, &tilted, &leash, Turn::Yield);
        assert_eq!(&x[3..6], &tilted[3..6]);
        assert!((x[2] - (tilted[2] - leash.position)).abs() < 1e-15);
        assert_eq!(
            p.apply(0.0, desired, &g.tip_in_hole(0.0), &obs, &leash, Turn::Hold),
            desired
        );
    }

    #[test]
    fn a_wiggle_sweeps_a_widening_cone_about_where_the_peg_last_descended() {
        let g = Geometry::default();
        let mut p = Plunge::new(&g, &GraspLimits::default());
        p.patience = 10.0;
        let leash = Leash::default();
        let desired = [0.0; 6];
        let centre = [0.0, 0.0, 0.1, 0.01, -0.02, 0.03];
        let stuck = g.tip_in_hole(0.01);
        let mut at = |t: f64, pose: &Isometry3<f64>, obs: &[f64; 6]| {
            p.apply(t, desired, pose, obs, &leash, Turn::Wiggle)
        };
        // At the start the cone is closed; a quarter turn later its half-angle (half of it
        // in the tangent space) is 4 deg/s x 0.25 s, on the second tangent axis.
        assert_eq!(&at(0.0, &stuck, &centre)[3..6], &centre[3..6]);
        let later = [0.0, 0.0, 0.1, 0.05, 0.05, 0.05];
        let x = at(0.25, &stuck, &later);
        let half = 0.5 * 1f64.to_radians();
        assert!((x[3] - centre[3]).abs() < 1e-12, "{x:?}");
        assert!((x[4] - (centre[4] + half)).abs() < 1e-12, "{x:?}");
        assert_eq!(x[5], centre[5], "the turn about the peg is held");
        // After 5 s it is capped at 14 degrees.
        let x = at(5.0, &stuck, &later);
        let tilt = (x[3] - centre[3]).hypot(x[4] - centre[4]);
        assert!((tilt - 0.5 * 14f64.to_radians()).abs() < 1e-12, "{tilt}");
        // The peg descends 3 mm: the cone closes about the orientation it has now.
        let x = at(5.1, &g.tip_in_hole(0.013), &later);
        assert_eq!(&x[3..6], &later[3..6]);
    }

    #[test]
    fn a_plunge_that_does_not_descend_lets_go_until_the_arm_is_lower() {
        let g = Geometry::default();
        // The default margin: any nominal tip below the surface starts a plunge. A patience
        // of 0.5 s.
        let mut p = Plunge::new(&g, &GraspLimits::default());
        p.patience = 0.5;
        let leash = Leash::default();
        let (obs, desired) = ([0.0; 6], [0.006, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let pressed = |x: [f64; 6]| x != desired;
        // Resting on the plate with the nominal tip 5 mm below the surface: it presses for
        // the patience, then lets go and stays let go at that height.
        let rest = g.tip_in_hole(0.005);
        for k in 0..50 {
            assert!(
                pressed(p.apply(k as f64 * 0.01, desired, &rest, &obs, &leash, Turn::Hold)),
                "{k}"
            );
        }
        for k in 52..200 {
            assert!(
                !pressed(p.apply(k as f64 * 0.01, desired, &rest, &obs, &leash, Turn::Hold)),
                "{k}"
            );
        }
        // 1 mm lower is not enough; 2.5 mm lower (the peg found the bore) presses again,
        // and a plunge that keeps descending keeps pressing past the patience.
        assert!(!pressed(p.apply(
            2.0,
            desired,
            &g.tip_in_hole(0.006),
            &obs,
            &leash,
            Turn::Hold
        )));
        for k in 0..100 {
            let pose = g.tip_in_hole(0.0075 + 0.0005 * k as f64);
            assert!(
                pressed(p.apply(
                    2.0 + k as f64 * 0.01,
                    desired,
                    &pose,
                    &obs,
                    &leash,
                    Turn::Hold
                )),
                "{k}"
            );
        }
        // Leaving the zone forgets the refutation: back at the old height it presses.
        p.apply(
            4.0,
            desired,
            &g.tip_in_hole(-0.01),
            &obs,
            &leash,
            Turn::Hold,
        );
        assert!(pressed(p.apply(
            4.1,
            desired,
            &rest,
            &obs,
            &leash,
            Turn::Hold
        )));
    }
}
