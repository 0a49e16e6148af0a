//! The four search strategies of the paper's section VI-A, as point masses that move at the
//! constant speed u_max and report their position every time step dt.
//!
//! - [`Ergodic`]: the TT ergodic controller, its commanded point fed back as the next state.
//! - [`Walker`] along a [`Path`]: sampling (head for one sample of the reference after
//!   another), the Archimedean / cylindrical spiral that sweeps the whole box from the start,
//!   and the tour of ellipsoidal spirals that sweeps each mixture component in turn.
//!
//! Every position stays in [0, 1]^d. A walker covers exactly u_max dt of its path per step;
//! the straight chord between two positions is shorter only where the path turns inside a
//! step (at a waypoint), never longer.

use anyhow::{Result, bail};
use ergodic_engine::control::{Controller, TtController};
use ergodic_engine::density::Gmm;
use ergodic_engine::rng::Rng;

use std::f64::consts::{PI, TAU};

/// Largest chord between waypoints of a spiral: a curve of radius rho is cut by c^2 / (8 rho),
/// under 1e-4 for every radius the sweeps use.
const CHORD: f64 = 0.005;

/// A point mass that moves one time step at a time.
pub trait Mover {
    /// The current position.
    fn position(&self) -> &[f64];
    /// Moves one time step.
    fn advance(&mut self) -> Result<()>;
    /// Back at `start` after a detection (Fig. 6): what the strategy has learned stays (the
    /// ergodic W(t)), a fixed pattern starts over, the sampler heads for a fresh sample.
    fn restart(&mut self, start: &[f64]);
}

/// Strategy 1: the TT ergodic controller.
pub struct Ergodic<'a> {
    ctrl: &'a mut TtController,
    x: Vec<f64>,
}

impl<'a> Ergodic<'a> {
    /// A fresh trial: W(t) = 0, at `start`.
    pub fn new(ctrl: &'a mut TtController, start: &[f64]) -> Self {
        ctrl.reset();
        Self {
            ctrl,
            x: start.to_vec(),
        }
    }
}

impl Mover for Ergodic<'_> {
    fn position(&self) -> &[f64] {
        &self.x
    }

    fn advance(&mut self) -> Result<()> {
        let s = self.ctrl.step(&self.x)?;
        self.x.copy_from_slice(s.next);
        Ok(())
    }

    fn restart(&mut self, start: &[f64]) {
        self.x.copy_from_slice(start);
    }
}

/// Where a walker heads next.
#[derive(Debug, Clone)]
pub enum Path {
    /// Waypoints swept out and back again, forever (the spiral).
    PingPong(Vec<Vec<f64>>),
    /// Waypoints swept in a loop, forever (the tour of ellipsoidal spirals).
    Loop(Vec<Vec<f64>>),
    /// Samples of the reference, drawn one by one (kept to the box by rejection).
    Samples(Box<Gmm>, Rng),
}

/// A point that walks along a [`Path`] at constant speed.
#[derive(Debug, Clone)]
pub struct Walker {
    x: Vec<f64>,
    step: f64,
    path: Path,
    /// Index of the next waypoint and the direction (PingPong, Loop).
    i: usize,
    forward: bool,
    target: Option<Vec<f64>>,
}

impl Walker {
    /// A walker at `start` covering `step` = u_max dt of its path per step.
    pub fn new(start: &[f64], step: f64, path: Path) -> Result<Self> {
        if let Path::PingPong(p) | Path::Loop(p) = &path
            && p.is_empty()
        {
            bail!("a swept path needs at least one waypoint");
        }
        let mut w = Self {
            x: start.to_vec(),
            step,
            path,
            i: 0,
            forward: true,
            target: None,
        };
        w.target = w.next_waypoint();
        Ok(w)
    }

    fn next_waypoint(&mut self) -> Option<Vec<f64>> {
        match &mut self.path {
            Path::PingPong(p) => {
                let n = p.len();
                let q = p[self.i].clone();
                if n > 1 {
                    if self.forward && self.i + 1 == n || !self.forward && self.i == 0 {
                        self.forward = !self.forward;
                    }
                    self.i = if self.forward { self.i + 1 } else { self.i - 1 };
                }
                Some(q)
            }
            Path::Loop(p) => {
                let q = p[self.i].clone();
                self.i = (self.i + 1) % p.len();
                Some(q)
            }
            Path::Samples(g, rng) => Some(sample_in_box(g, rng)),
        }
    }
}

/// One sample of `g` inside [0, 1]^d: rejection (the reference restricted to the box, as
/// the ergodic controller sees it), clamped after 1000 misses.
pub fn sample_in_box(g: &Gmm, rng: &mut Rng) -> Vec<f64> {
    let mut last = Vec::new();
    for _ in 0..1000 {
        let mut s = g.sample(rng, 1);
        last = s.pop().unwrap_or_default();
        if last.iter().all(|v| (0.0..=1.0).contains(v)) {
            return last;
        }
    }
    last.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
    last
}

impl Mover for Walker {
    fn position(&self) -> &[f64] {
        &self.x
    }

    fn advance(&mut self) -> Result<()> {
        let mut left = self.step;
        // A swept path always makes progress; the guard only stops a path of one point.
        let mut guard = 0usize;
        while left > 0.0 && guard < 1_000_000 {
            guard += 1;
            let Some(t) = &self.target else { break };
            let dist = super::detection::dist2(&self.x, t).sqrt();
            if dist <= left {
                self.x.copy_from_slice(t);
                left -= dist;
                self.target = self.next_waypoint();
            } else {
                let f = left / dist;
                for (xi, ti) in self.x.iter_mut().zip(t) {
                    *xi += (ti - *xi) * f;
                }
                left = 0.0;
            }
        }
        Ok(())
    }

    fn restart(&mut self, start: &[f64]) {
        self.x.copy_from_slice(start);
        self.i = 0;
        self.forward = true;
        self.target = self.next_waypoint();
    }
}

fn clamp_box(p: &mut [f64]) {
    p.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
}

/// An Archimedean spiral rho = pitch theta / 2 pi around `centre`, from the centre out to
/// radius `rho_max`, as waypoints at most [`CHORD`] apart, clamped to the box (beyond the
/// box, the spiral runs along its faces).
pub fn archimedean(centre: [f64; 2], pitch: f64, rho_max: f64) -> Vec<Vec<f64>> {
    let b = pitch / TAU;
    let mut pts = Vec::new();
    let mut th = 0.0f64;
    loop {
        let rho = (b * th).min(rho_max);
        let mut p = vec![centre[0] + rho * th.cos(), centre[1] + rho * th.sin()];
        clamp_box(&mut p);
        pts.push(p);
        if rho >= rho_max {
            break;
        }
        th += CHORD / (rho * rho + b * b).sqrt();
    }
    pts
}

/// The cylindrical spiral: nested cylinders around the vertical axis through `axis`, radii
/// 0, pitch, 2 pitch, ... up to `rho_max`, each swept by a helix that rises (or, on every
/// other cylinder, falls) through z in [0, 1] by `pitch` per turn; the helices join by short
/// radial moves. Starts at (axis, 0).
pub fn cylindrical(axis: [f64; 2], pitch: f64, rho_max: f64) -> Vec<Vec<f64>> {
    let b = pitch / TAU;
    let n = (rho_max / pitch).ceil() as usize;
    let turns_end = TAU / pitch; // theta span of one helix: 1 / pitch turns
    let mut pts = Vec::new();
    let mut th0 = 0.0f64;
    for j in 0..=n {
        let rho = (j as f64 * pitch).min(rho_max);
        let mut s = 0.0f64;
        loop {
            let s_c = s.min(turns_end);
            let th = th0 + s_c;
            let z = (s_c * b).min(1.0);
            let z = if j % 2 == 0 { z } else { 1.0 - z };
            let mut p = vec![axis[0] + rho * th.cos(), axis[1] + rho * th.sin(), z];
            clamp_box(&mut p);
            pts.push(p);
            if s_c >= turns_end {
                break;
            }
            s += CHORD / (rho * rho + b * b).sqrt();
        }
        th0 += turns_end;
    }
    pts
}

/// A spherical spiral sweep of the ball of radius `radius` around `centre`: shells at equal
/// radial steps of at most `pitch`, each swept pole to pole by a spiral whose turns are at
/// most `pitch` apart along the meridians, alternating poles so consecutive shells join by a
/// radial move. In 2D, an Archimedean spiral out to `radius`.
pub fn ellipsoidal(centre: &[f64], pitch: f64, radius: f64) -> Vec<Vec<f64>> {
    match centre.len() {
        2 => archimedean([centre[0], centre[1]], pitch, radius),
        _ => {
            let n = (radius / pitch).ceil().max(1.0) as usize;
            let mut pts = vec![centre.to_vec()];
            for j in 1..=n {
                let rho = radius * j as f64 / n as f64;
                let turns = (PI * rho / pitch).ceil();
                let mut psi = 0.0f64;
                loop {
                    let ps = psi.min(PI);
                    let polar = if j % 2 == 1 { ps } else { PI - ps };
                    let phi = 2.0 * turns * ps;
                    let mut p = vec![
                        centre[0] + rho * polar.sin() * phi.cos(),
                        centre[1] + rho * polar.sin() * phi.sin(),
                        centre[2] + rho * polar.cos(),
                    ];
                    clamp_box(&mut p);
                    pts.push(p);
                    if ps >= PI {
                        break;
                    }
                    let speed = rho * (1.0 + (2.0 * turns * ps.sin()).powi(2)).sqrt();
                    psi += CHORD / speed;
                }
            }
            pts
        }
    }
}

/// The tour of ellipsoidal spirals: the components visited nearest-first from `start`, each
/// swept from its centre out to `n_sd` standard deviations (the components are spherical, so
/// the ellipsoids are balls).
pub fn ellipsoidal_tour(g: &Gmm, start: &[f64], pitch: f64, n_sd: f64) -> Vec<Vec<f64>> {
    let mut left: Vec<usize> = (0..g.n_components()).collect();
    let mut here = start.to_vec();
    let mut pts = Vec::new();
    while !left.is_empty() {
        let (pos, _) = left
            .iter()
            .enumerate()
            .fold((0, f64::INFINITY), |best, (p, &c)| {
                let d = super::detection::dist2(&here, &g.means()[c]);
                if d < best.1 { (p, d) } else { best }
            });
        let c = left.swap_remove(pos);
        let sd = g.covariance(c)[0][0].sqrt();
        let mut centre = g.means()[c].clone();
        clamp_box(&mut centre);
        pts.extend(ellipsoidal(&centre, pitch, n_sd * sd));
        here = g.means()[c].clone();
    }
    pts
}

/// The default spacing of a sweep's passes: the widest for which every point of the swept
/// region is within `radius` of the path, so a target ball of that radius cannot be missed
/// (2 r between the arms in 2D; r sqrt 2 between both the shells and the turns in 3D). This is
/// the spiral tuned for the target it looks for, its best case.
pub fn covering_pitch(d: usize, radius: f64) -> f64 {
    if d == 2 {
        2.0 * radius
    } else {
        std::f64::consts::SQRT_2 * radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn in_box(x: &[f64]) -> bool {
        x.iter().all(|v| (0.0..=1.0).contains(v))
    }

    fn walk(m: &mut dyn Mover, steps: usize) -> Vec<Vec<f64>> {
        let mut out = vec![m.position().to_vec()];
        for _ in 0..steps {
            m.advance().unwrap();
            out.push(m.position().to_vec());
        }
        out
    }

    /// Positions in the box; steps never longer than u_max dt. A walker covers exactly u_max
    /// dt of its path per step, and the chord falls short only where the path turns inside
    /// the step (the tight centre of a spiral, a corner where the clamped spiral meets a
    /// face, a sample reached): returns the chords' total as a fraction of n u_max dt.
    fn check_walk(path: &[Vec<f64>], step: f64) -> f64 {
        let mut total = 0.0;
        for (k, w) in path.windows(2).enumerate() {
            assert!(in_box(&w[1]), "step {k}: {:?} left the box", w[1]);
            let s = super::super::detection::dist2(&w[0], &w[1]).sqrt();
            assert!(s <= step + 1e-12, "step {k}: {s} > {step}");
            total += s;
        }
        total / ((path.len() - 1) as f64 * step)
    }

    fn gmm(d: usize, seed: u64) -> Gmm {
        let mut rng = Rng::new(seed);
        let means = (0..6)
            .map(|_| (0..d).map(|_| rng.uniform()).collect())
            .collect();
        Gmm::isotropic(vec![1.0 / 6.0; 6], means, 0.01).unwrap()
    }

    #[test]
    fn spirals_stay_in_the_box_at_constant_speed() {
        let step = 0.01;
        for (d, start) in [(2, vec![0.5, 0.5]), (3, vec![0.5, 0.5, 0.0])] {
            let r = super::super::detection::ball_radius(d, 0.005);
            let pitch = covering_pitch(d, r);
            let sweep = if d == 2 {
                archimedean([0.5, 0.5], pitch, 0.5f64.sqrt())
            } else {
                cylindrical([0.5, 0.5], pitch, 0.5f64.sqrt())
            };
            assert_eq!(sweep[0], start);
            let n = 30_000;
            let mut w = Walker::new(&start, step, Path::PingPong(sweep)).unwrap();
            let path = walk(&mut w, n);
            // the corners cut lose under 0.5 % of the path
            let f = check_walk(&path, step);
            assert!(f > 0.995, "{d}D spiral: chords {f} of the path");
            let g = gmm(d, 7);
            let tour = ellipsoidal_tour(&g, &start, pitch, 2.0);
            let mut w = Walker::new(&start, step, Path::Loop(tour)).unwrap();
            let path = walk(&mut w, n);
            let f = check_walk(&path, step);
            assert!(f > 0.995, "{d}D tour: chords {f} of the path");
            let mut w = Walker::new(&start, step, Path::Samples(Box::new(g), Rng::new(3))).unwrap();
            let path = walk(&mut w, n);
            // the sampler turns at every sample it reaches, sometimes sharply
            let f = check_walk(&path, step);
            assert!(f > 0.97, "{d}D sampler: chords {f} of the path");
        }
    }

    /// The covering pitch leaves no point of the box farther than r from the spiral.
    #[test]
    fn the_spiral_sweep_covers_the_box() {
        for d in [2, 3] {
            let r = super::super::detection::ball_radius(d, 0.005);
            let pts = if d == 2 {
                archimedean([0.5, 0.5], covering_pitch(d, r), 0.5f64.sqrt())
            } else {
                cylindrical([0.5, 0.5], covering_pitch(d, r), 0.5f64.sqrt())
            };
            let mut rng = Rng::new(11);
            for _ in 0..300 {
                let q: Vec<f64> = (0..d).map(|_| rng.uniform()).collect();
                let near = pts
                    .iter()
                    .map(|p| super::super::detection::dist2(p, &q))
                    .fold(f64::INFINITY, f64::min)
                    .sqrt();
                // waypoints are CHORD apart, so the curve is within CHORD / 2 of them
                assert!(near <= r + CHORD, "{d}D: {q:?} is {near} from the sweep");
            }
        }
    }

    #[test]
    fn a_restarted_sweep_repeats_itself() {
        let start = [0.5, 0.5];
        let mut w =
            Walker::new(&start, 0.01, Path::PingPong(archimedean(start, 0.08, 0.7))).unwrap();
        let a = walk(&mut w, 500);
        w.restart(&start);
        let b = walk(&mut w, 500);
        assert_eq!(a, b);
    }
}
