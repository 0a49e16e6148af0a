//! How far the closed loop's desired pose may run ahead of the arm: the [`Leash`], and
//! [`lead`], the ergodic trajectory's own state moved by the daemon's velocity and kept on
//! it, so that a blocked arm does not wind the command up.

/// How far the closed loop's desired pose may run ahead of the observed one: `position` m
/// in the first three dimensions, `orientation` in the tangent space (rad) in the last three.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leash {
    /// Position, m.
    pub position: f64,
    /// Orientation, rad.
    pub orientation: f64,
}

impl Default for Leash {
    /// 1 cm and 0.05 rad: against a blocked arm the impedance (500 N/m, 160 N m/rad) then
    /// presses with at most 5 N and 8 N m, enough to slide the peg over the chamfer.
    fn default() -> Self {
        Self {
            position: 0.01,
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
    for (range, max) in [(0..3, leash.position), (3..6, leash.orientation)] {
        pull_within(&mut x, observed, range, max);
    }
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
        // run ahead by exactly the leash, in the direction of u, not by u * 10 s.
        let mut d = None;
        for _ in 0..1000 {
            d = Some(lead(d, &[0.0; 6], &u, 0.01, &leash));
        }
        let d = d.unwrap();
        let p = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!((p - leash.position).abs() < 1e-12, "{d:?}");
        assert!((d[0] + d[2]).abs() < 1e-12 && d[0] > 0.0);
        assert!((d[5] - leash.orientation).abs() < 1e-12);
    }
}
