//! Target detection: the ball a strategy has to find, and the first time a path enters it.
//!
//! A path is a sequence of positions one time step apart; between two positions the point
//! moves in a straight line at constant speed, so an entry is found on the segment (a fast
//! pass that crosses the ball between two samples still counts) and its time interpolated.

use ergodic_engine::rng::Rng;

/// Volume of the unit ball in `d` dimensions: V_0 = 1, V_1 = 2, V_d = V_(d-2) 2 pi / d.
pub fn unit_ball_volume(d: usize) -> f64 {
    let (mut even, mut odd) = (1.0, 2.0);
    for k in 2..=d {
        let v = 2.0 * std::f64::consts::PI / k as f64;
        if k.is_multiple_of(2) {
            even *= v;
        } else {
            odd *= v;
        }
    }
    if d.is_multiple_of(2) { even } else { odd }
}

/// Radius of the ball that fills `fraction` of the unit box [0, 1]^d.
pub fn ball_radius(d: usize, fraction: f64) -> f64 {
    (fraction / unit_ball_volume(d)).powf(1.0 / d as f64)
}

/// The target region: a closed ball. It may stick out of the box near a face.
#[derive(Debug, Clone, PartialEq)]
pub struct Ball {
    /// Centre.
    pub centre: Vec<f64>,
    /// Radius.
    pub radius: f64,
}

impl Ball {
    /// Whether `x` is in the (closed) ball.
    pub fn contains(&self, x: &[f64]) -> bool {
        dist2(x, &self.centre) <= self.radius * self.radius
    }

    /// The first s in [0, 1] at which a + s (b - a) is in the ball, if any.
    pub fn entry(&self, a: &[f64], b: &[f64]) -> Option<f64> {
        let (mut ff, mut fv, mut vv) = (0.0, 0.0, 0.0);
        for i in 0..a.len() {
            let f = a[i] - self.centre[i];
            let v = b[i] - a[i];
            ff += f * f;
            fv += f * v;
            vv += v * v;
        }
        let c = ff - self.radius * self.radius;
        if c <= 0.0 {
            return Some(0.0);
        }
        if vv == 0.0 {
            return None;
        }
        // |f + s v|^2 = r^2; with a outside, both roots have the sign of -fv: the smaller one
        // is the entry.
        let disc = fv * fv - vv * c;
        if disc < 0.0 {
            return None;
        }
        let s = (-fv - disc.sqrt()) / vv;
        (0.0..=1.0).contains(&s).then_some(s)
    }
}

/// Squared Euclidean distance.
pub fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Whether a detection needs a coin, and the coins: each entry into the ball (from outside,
/// or being inside at t = 0) detects the target with probability `p`, independently.
#[derive(Debug, Clone)]
pub struct Sensor {
    p: f64,
    coins: Rng,
}

impl Sensor {
    /// A sensor that detects each entry with probability `p` in (0, 1], its coins from `seed`.
    pub fn new(p: f64, seed: u64) -> Self {
        Self {
            p,
            coins: Rng::new(seed),
        }
    }

    /// A perfect sensor: every entry detects.
    #[cfg(test)]
    pub fn perfect() -> Self {
        Self::new(1.0, 0)
    }

    fn detects(&mut self) -> bool {
        // p = 1 draws nothing, so a perfect sensor's runs do not depend on the coin seed.
        self.p >= 1.0 || self.coins.uniform() < self.p
    }
}

/// Walks a path step by step and reports the first detection.
#[derive(Debug, Clone)]
pub struct Detector<'a> {
    ball: &'a Ball,
    dt: f64,
    steps: u64,
    inside: bool,
    started: bool,
}

impl<'a> Detector<'a> {
    /// Watches `ball` on a path sampled every `dt` seconds.
    pub fn new(ball: &'a Ball, dt: f64) -> Self {
        Self {
            ball,
            dt,
            steps: 0,
            inside: false,
            started: false,
        }
    }

    /// Feeds the next position; returns the detection time if the target was detected on the
    /// segment from the previous position (or at the first position, at t = 0).
    pub fn feed(&mut self, prev: Option<&[f64]>, x: &[f64], sensor: &mut Sensor) -> Option<f64> {
        let found = match (self.started, prev) {
            (true, Some(a)) => {
                let t = if self.inside {
                    None
                } else {
                    self.ball
                        .entry(a, x)
                        .map(|s| (self.steps as f64 + s) * self.dt)
                };
                self.steps += 1;
                t
            }
            _ => self.ball.contains(x).then_some(0.0),
        };
        self.started = true;
        self.inside = self.ball.contains(x);
        found.filter(|_| sensor.detects())
    }
}

/// Detection time on a recorded path (positions `dt` apart), or `None` if the path never
/// detects the target within `horizon` seconds.
#[cfg(test)]
pub fn detect_on_path(
    path: &[Vec<f64>],
    ball: &Ball,
    dt: f64,
    horizon: f64,
    sensor: &mut Sensor,
) -> Option<f64> {
    let mut det = Detector::new(ball, dt);
    let mut prev: Option<&[f64]> = None;
    for x in path {
        if let Some(t) = det.feed(prev, x, sensor) {
            return (t <= horizon).then_some(t);
        }
        prev = Some(x);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ball_volumes_and_radii() {
        let pi = std::f64::consts::PI;
        assert!((unit_ball_volume(2) - pi).abs() < 1e-12);
        assert!((unit_ball_volume(3) - 4.0 / 3.0 * pi).abs() < 1e-12);
        assert!((unit_ball_volume(6) - pi.powi(3) / 6.0).abs() < 1e-12);
        assert!((unit_ball_volume(10) - pi.powi(5) / 120.0).abs() < 1e-12);
        // 0.5 % of the unit square: pi r^2 = 0.005
        assert!((ball_radius(2, 0.005) - (0.005 / pi).sqrt()).abs() < 1e-12);
        for d in [2, 3, 6, 10] {
            let r = ball_radius(d, 0.005);
            assert!((unit_ball_volume(d) * r.powi(d as i32) - 0.005).abs() < 1e-12);
        }
    }

    /// A straight line x(t) = x0 + v t (unit direction v, speed u) at perpendicular distance
    /// h from the centre c enters the ball at t = (s_c - sqrt(r^2 - h^2)) / u, s_c the arc
    /// length to the foot of the perpendicular: the closed form the detector must hit, to
    /// rounding (1e-12), wherever the entry falls between two samples.
    #[test]
    fn detection_time_on_a_straight_line_is_exact() {
        let (u, dt, r) = (0.1, 0.1, 0.04);
        for (h, cx) in [(0.0, 0.5), (0.03, 0.5), (0.0399, 0.7), (0.01, 0.123_456)] {
            let ball = Ball {
                centre: vec![cx, 0.2 + h],
                radius: r,
            };
            let path: Vec<Vec<f64>> = (0..2000)
                .map(|k| vec![0.05 + u * dt * k as f64, 0.2])
                .collect();
            let want = (cx - 0.05 - (r * r - h * h).sqrt()) / u;
            let got = detect_on_path(&path, &ball, dt, 1000.0, &mut Sensor::perfect()).unwrap();
            assert!((got - want).abs() < 1e-12, "h {h}: {got} vs {want}");
            // past the horizon it is a miss
            assert_eq!(
                detect_on_path(&path, &ball, dt, want - 0.01, &mut Sensor::perfect()),
                None
            );
        }
        // a line that passes at h > r never detects; a start inside detects at t = 0
        let far = Ball {
            centre: vec![0.5, 0.25],
            radius: r,
        };
        let path: Vec<Vec<f64>> = (0..100).map(|k| vec![0.01 * k as f64, 0.2]).collect();
        assert_eq!(
            detect_on_path(&path, &far, dt, 1e9, &mut Sensor::perfect()),
            None
        );
        let at = Ball {
            centre: vec![0.0, 0.2],
            radius: r,
        };
        assert_eq!(
            detect_on_path(&path, &at, dt, 1e9, &mut Sensor::perfect()),
            Some(0.0)
        );
    }

    /// A step longer than the ball's diameter that jumps right across it still detects.
    #[test]
    fn a_fast_pass_through_the_ball_counts() {
        let ball = Ball {
            centre: vec![0.5, 0.5],
            radius: 0.01,
        };
        let path = vec![vec![0.4, 0.5], vec![0.6, 0.5]];
        let t = detect_on_path(&path, &ball, 1.0, 10.0, &mut Sensor::perfect()).unwrap();
        assert!((t - 0.45).abs() < 1e-12, "{t}");
    }

    /// With p < 1 only some entries detect; staying inside is one entry, not one per step.
    #[test]
    fn each_entry_is_one_coin() {
        let ball = Ball {
            centre: vec![0.5],
            radius: 0.1,
        };
        // back and forth through the ball, 50 entries, staying inside for 20 steps each
        let mut path = Vec::new();
        for _ in 0..50 {
            path.extend((0..=100).map(|k| vec![k as f64 / 100.0]));
            path.extend((1..100).rev().map(|k| vec![k as f64 / 100.0]));
        }
        let entries = |p: f64, seed: u64| {
            let mut s = Sensor::new(p, seed);
            let mut det = Detector::new(&ball, 1.0);
            let mut prev: Option<&[f64]> = None;
            let mut n = 0;
            for x in &path {
                if det.feed(prev, x, &mut s).is_some() {
                    n += 1;
                }
                prev = Some(x);
            }
            n
        };
        // the walk enters the ball twice per sweep (from each side): 100 entries
        assert_eq!(entries(1.0, 0), 100);
        let half = entries(0.5, 3);
        assert!((30..=70).contains(&half), "{half}");
        assert_eq!(half, entries(0.5, 3));
    }
}
