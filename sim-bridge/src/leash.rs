//! How far the closed loop's desired pose may run ahead of the arm: the [`Leash`], and
//! [`lead`], the ergodic trajectory's own state moved by the daemon's velocity and kept on
//! it, so that a blocked arm does not wind the command up.

/// How far the closed loop's desired pose may run ahead of the observed one: in position
/// (world x, y, z, m) and in orientation (the tangent space, rad, Euclidean over the three).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leash {
    /// Position, m: the vertical bound when `lateral` is set, else the bound of the whole
    /// position as one distance (a ball).
    pub position: f64,
    /// The horizontal bound (world x, y), m, kept apart from the vertical one (a cylinder),
    /// so that a peg pressed on the plate keeps its lateral lead and the impedance can drag
    /// it across. `None`: one ball of radius `position`, the leash before, in which a press
    /// held at the full bound leaves almost no lateral lead and a peg on the plate barely
    /// slides (docs/PEG_IN_HOLE.md).
    pub lateral: Option<f64>,
    /// Orientation, rad.
    pub orientation: f64,
}

impl Leash {
    /// [`Leash::default`]'s horizontal bound, m: against a peg held on the plate the
    /// impedance (500 N/m) pulls with at most 2.5 N across, above the plate's dry friction
    /// under the 5 N press (0.3 x 5 N = 1.5 N), so the peg slides, slowly enough to drop into
    /// the chamfer (chosen on seeds 0-4: docs/PEG_IN_HOLE.md).
    pub const LATERAL: f64 = 0.005;
}

impl Default for Leash {
    /// 1 cm vertically, [`Leash::LATERAL`] horizontally and 0.05 rad: against a blocked arm
    /// the impedance (500 N/m, 160 N m/rad) then presses with at most 5 N down, 2.5 N across
    /// and 8 N m, enough to slide the peg over the chamfer and across the plate.
    fn default() -> Self {
        Self {
            position: 0.01,
            lateral: Some(Self::LATERAL),
            orientation: 0.05,
        }
    }
}

/// The closed loop's desired point after one period: the ergodic trajectory's own state
/// `desired` moved by the daemon's velocity `u` (computed from the observed history), then
/// pulled back to within `leash` of `observed` (what the arm reached) so that a blocked arm
/// does not wind the command up. `None` as `desired` starts at the observed point.
pub fn lead(
    desired: Option<[f64; 6]>,
    observed: &[f64; 6],
    u: &[f64],
    dt: f64,
    leash: &Leash,
) -> [f64; 6] {
    let mut x = desired.unwrap_or(*observed);
    for (i, xi) in x.iter_mut().enumerate() {
        *xi += u.get(i).copied().unwrap_or(0.0) * dt;
    }
    match leash.lateral {
        Some(lateral) => {
            pull_within(&mut x, observed, 0..2, lateral);
            pull_within(&mut x, observed, 2..3, leash.position);
        }
        None => pull_within(&mut x, observed, 0..3, leash.position),
    }
    pull_within(&mut x, observed, 3..6, leash.orientation);
    x
}

/// Pulls the coordinates `range` of `x` back along the line to `center` until they are
/// within `max` of it (Euclidean over the range).
pub(crate) fn pull_within(
    x: &mut [f64; 6],
    center: &[f64; 6],
    range: std::ops::Range<usize>,
    max: f64,
) {
    let n = range
        .clone()
        .map(|i| (x[i] - center[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    if n > max {
        for i in range {
            x[i] = center[i] + (x[i] - center[i]) * max / n;
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_lead_integrates_its_own_state_and_stays_on_the_leash() {
        let leash = Leash::default();
        let u = [0.05, 0.0, -0.05, 0.0, 0.0, 0.1];
        // A free arm that is exactly where it was told: the desired point moves by u dt.
        let x = lead(None, &[0.0; 6], &u, 0.01, &leash);
        assert!((x[0] - 5e-4).abs() < 1e-15 && (x[2] + 5e-4).abs() < 1e-15);
        assert!((x[5] - 1e-3).abs() < 1e-15);
        // A blocked arm (the observed point never moves): after 10 s the desired point has
        // run ahead by exactly the leash in each of the horizontal and the vertical, not by
        // u * 10 s.
        let mut d = None;
        for _ in 0..1000 {
            d = Some(lead(d, &[0.0; 6], &u, 0.01, &leash));
        }
        let d = d.unwrap();
        assert!((d[0] - Leash::LATERAL).abs() < 1e-12, "{d:?}");
        assert!(
            (d[2] + leash.position).abs() < 1e-12 && d[1] == 0.0,
            "{d:?}"
        );
        assert!((d[5] - leash.orientation).abs() < 1e-12);
    }

    #[test]
    fn a_blocked_descent_keeps_the_lateral_lead_in_a_cylinder_and_eats_it_in_a_ball() {
        // The peg on the plate: the daemon asks down and across, the arm does not descend
        // but has not moved across either (friction holds it).
        let u = [0.02, 0.0, -0.2, 0.0, 0.0, 0.0];
        let run = |lateral| {
            let leash = Leash {
                lateral,
                ..Leash::default()
            };
            let mut d = None;
            for _ in 0..100 {
                d = Some(lead(d, &[0.0; 6], &u, 0.01, &leash));
            }
            d.unwrap()
        };
        let c = run(Some(0.004));
        assert!(
            (c[0] - 0.004).abs() < 1e-12 && (c[2] + 0.01).abs() < 1e-12,
            "{c:?}"
        );
        // In a ball the lead points along u: across is a tenth of down, and the 1 cm is
        // mostly spent on the descent the plate blocks.
        let b = run(None);
        let n = (b[0] * b[0] + b[2] * b[2]).sqrt();
        assert!((n - 0.01).abs() < 1e-12, "{b:?}");
        assert!((b[0] / -b[2] - 0.1).abs() < 1e-9 && b[0] < 0.0011, "{b:?}");
    }
}
