//! HEDAC, heat-equation driven area coverage (Ivić, Crnković and Mezić, "Ergodicity-based
//! cooperative multiagent area coverage via a potential field", IEEE Transactions on
//! Cybernetics 47(8), 2017; the same method is in Calinon's Robotics Codes From Scratch):
//! the study's fifth strategy, the feedback coverage method a user would pick instead of ours.
//!
//! On a grid of cells over the box, each control step
//! 1. adds the agent's footprint, a Gaussian of width sigma around its position, to the
//!    coverage, and normalises the coverage to a density c;
//! 2. builds the heat source s = max(mu - c, 0)^2 from the reference mu (the study's mixture
//!    on the cell centres, normalised on the grid), scaled to a mean of 1 per cell;
//! 3. advances the potential u by the heat equation with cooling,
//!    du/dt = alpha Laplacian(u) - beta u + s, zero flux through the walls (Neumann), with
//!    explicit Euler sub-steps short enough to keep u positive (the scheme's stability bound);
//! 4. moves the point at u_max up the gradient of u: x' = x + u_max dt grad u / |grad u|, kept
//!    in the box, first order like the study's other strategies (the paper's kinematic agent;
//!    RCFS drives a second-order agent with the gradient as the acceleration, docs/STUDY.md says
//!    why we did not).
//!
//! The source scaling does not appear: u is linear in s and starts at 0, so a factor on s
//! scales u and leaves the direction of its gradient, the only thing the point uses, unchanged.
//!
//! Where it stops: the grid has N^d cells in five fields (40 bytes a cell), and each control
//! step sweeps them n_sub + 1 times, where the explicit scheme's bound makes n_sub grow as
//! 2 d alpha dt / h^2. Resolving the references (component sd 0.1) needs h <= 0.05, N = 20:
//! 6.4e7 cells (2.6 GB, about a second a step) in 6D, 1e13 in 10D. So 2D and 3D only;
//! docs/STUDY.md has the numbers.

use anyhow::{Result, bail};
use ergodic_engine::density::{Density, Gmm};

use super::strategies::Mover;

mod heat;
#[cfg(test)]
mod tuning;

pub use heat::{Grid, Heat};

/// The footprint is cut off where it falls under exp(-8) = 3e-4 of its peak (4 sigma).
const CUTOFF_SD: f64 = 4.0;

/// HEDAC's parameters (docs/STUDY.md says how each was chosen, on seeds 100-104).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Cells per axis of the grid over the unit box.
    pub cells: usize,
    /// Diffusion alpha, box sides^2 per second: how far the potential carries the pull of
    /// uncovered mass (over the cooling time 1 / beta, sqrt(alpha / beta)).
    pub alpha: f64,
    /// Cooling beta, per second: how fast old heat is forgotten.
    pub beta: f64,
    /// Width of the footprint (standard deviation of its Gaussian), box sides.
    pub sigma: f64,
}

impl Params {
    /// The study's parameters in dimension `d`: 2D and 3D only. Each was the fastest, within
    /// 1 %, of the values measured beside it on seeds 100-104 (the ignored tests in
    /// `tuning.rs` re-check the last round).
    pub fn for_dim(d: usize) -> Option<Self> {
        match d {
            2 => Some(Self {
                // one cell per step of travel (u_max dt = 0.01), RCFS's grid
                cells: 100,
                alpha: 1e-3,
                // without cooling, old heat traps the point in corners (166 s against 54 s at 10)
                beta: 10.0,
                // 0.6 of the target's radius 0.040
                sigma: 0.025,
            }),
            3 => Some(Self {
                // 3.4 cells per target radius (0.106); finer grids were no faster
                cells: 32,
                // a longer reach than in 2D paid (sqrt(alpha / beta) = 0.06, two cells)
                alpha: 1e-2,
                beta: 3.0,
                // half the target's radius
                sigma: 0.05,
            }),
            _ => None,
        }
    }

    /// Explicit Euler sub-steps per control step `dt`: the fewest that keep
    /// tau (2 d alpha / h^2 + beta) <= 1, the bound under which every update is a convex
    /// combination of the old values, so u stays positive and cannot oscillate.
    pub fn substeps(&self, d: usize, dt: f64) -> usize {
        let h = 1.0 / self.cells as f64;
        let rate = 2.0 * d as f64 * self.alpha / (h * h) + self.beta;
        ((dt * rate).ceil() as usize).max(1)
    }
}
/// HEDAC's state for one reference: the reference on the grid (built once), and the coverage,
/// source and potential of the current trial.
#[derive(Debug, Clone)]
pub struct Field {
    grid: Grid,
    params: Params,
    substeps: usize,
    tau: f64,
    goal: Vec<f64>,
    coverage: Vec<f64>,
    deposited: f64,
    source: Vec<f64>,
    heat: Heat,
    weights: [Vec<f64>; 3],
}

impl Field {
    /// The reference `gmm` on the grid of `params`, for control steps of `dt` seconds.
    pub fn new(gmm: &Gmm, params: Params, dt: f64) -> Result<Self> {
        let d = gmm.dim();
        let grid = Grid::new(d, params.cells)?;
        if !(params.alpha >= 0.0 && params.beta >= 0.0 && params.sigma > 0.0) {
            bail!("HEDAC: alpha and beta must be >= 0 and sigma > 0 ({params:?})");
        }
        let mut goal: Vec<f64> = grid.centres().map(|p| gmm.pdf(&p)).collect();
        let sum: f64 = goal.iter().sum();
        if !(sum > 0.0 && sum.is_finite()) {
            bail!("HEDAC: the reference vanishes on the grid");
        }
        goal.iter_mut().for_each(|g| *g /= sum);
        let substeps = params.substeps(d, dt);
        Ok(Self {
            grid,
            params,
            substeps,
            tau: dt / substeps as f64,
            goal,
            coverage: vec![0.0; grid.len()],
            deposited: 0.0,
            source: vec![0.0; grid.len()],
            heat: Heat::new(grid),
            weights: [Vec::new(), Vec::new(), Vec::new()],
        })
    }

    /// A fresh trial: no coverage, u = 0.
    pub fn reset(&mut self) {
        self.coverage.iter_mut().for_each(|c| *c = 0.0);
        self.deposited = 0.0;
        self.heat.u.iter_mut().for_each(|u| *u = 0.0);
    }

    /// The potential.
    #[cfg(test)]
    pub fn heat(&self) -> &Heat {
        &self.heat
    }

    /// Adds the footprint exp(-|p - x|^2 / (2 sigma^2)) at `x` to the coverage (cut off at
    /// [`CUTOFF_SD`] sigma; the part outside the box is lost, as a sensor at a wall sees
    /// nothing beyond it).
    fn deposit(&mut self, x: &[f64]) {
        let [nx, ny, _] = self.grid.shape();
        let sigma = self.params.sigma;
        let h = self.grid.h();
        let reach = CUTOFF_SD * sigma;
        let mut lo = [0usize; 3];
        let mut sums = [1.0f64; 3];
        for a in 0..3 {
            let w = &mut self.weights[a];
            w.clear();
            if a >= self.grid.dim() {
                w.push(1.0);
                continue;
            }
            let first = ((x[a] - reach) / h - 0.5).ceil().max(0.0) as usize;
            let last =
                (((x[a] + reach) / h - 0.5).floor().max(0.0) as usize).min(self.grid.cells() - 1);
            lo[a] = first;
            for i in first..=last.max(first) {
                let r = (self.grid.centre(i) - x[a]) / sigma;
                w.push((-0.5 * r * r).exp());
            }
            sums[a] = w.iter().sum();
        }
        let [wx, wy, wz] = &self.weights;
        for (dk, &fz) in wz.iter().enumerate() {
            for (dj, &fy) in wy.iter().enumerate() {
                let row = (lo[2] + dk) * nx * ny + (lo[1] + dj) * nx + lo[0];
                let fzy = fz * fy;
                for (di, &fx) in wx.iter().enumerate() {
                    self.coverage[row + di] += fzy * fx;
                }
            }
        }
        self.deposited += sums.iter().product::<f64>();
    }

    /// s = max(mu - c, 0)^2 with c the normalised coverage, scaled to a mean of 1 per cell.
    fn update_source(&mut self) {
        let inv = if self.deposited > 0.0 {
            1.0 / self.deposited
        } else {
            0.0
        };
        let mut sum = 0.0;
        for ((s, &g), &c) in self.source.iter_mut().zip(&self.goal).zip(&self.coverage) {
            let e = g - c * inv;
            *s = if e > 0.0 { e * e } else { 0.0 };
            sum += *s;
        }
        let scale = if sum > 0.0 {
            self.grid.len() as f64 / sum
        } else {
            0.0
        };
        self.source.iter_mut().for_each(|s| *s *= scale);
    }

    /// One control step of the field with the agent at `x`: footprint, source, and the heat
    /// equation over dt in [`Params::substeps`] explicit sub-steps.
    pub fn advance(&mut self, x: &[f64]) {
        self.deposit(x);
        self.update_source();
        let Params { alpha, beta, .. } = self.params;
        for _ in 0..self.substeps {
            self.heat.step(alpha, beta, self.tau, Some(&self.source));
        }
    }
}

/// Strategy 5: a point that climbs HEDAC's potential at the speed u_max.
pub struct Hedac<'a> {
    field: &'a mut Field,
    x: Vec<f64>,
    step: f64,
    dir: Vec<f64>,
    grad: Vec<f64>,
}

impl<'a> Hedac<'a> {
    /// A fresh trial at `start` (no coverage, u = 0), moving `step` = u_max dt per step.
    pub fn new(field: &'a mut Field, start: &[f64], step: f64) -> Self {
        field.reset();
        let d = start.len();
        Self {
            field,
            x: start.to_vec(),
            step,
            dir: vec![0.0; d],
            grad: vec![0.0; d],
        }
    }
}

impl Mover for Hedac<'_> {
    fn position(&self) -> &[f64] {
        &self.x
    }

    /// Field first (the footprint where the point is), then the move up the new gradient. On a
    /// face of the box, a gradient component out of the box is dropped, so the point slides
    /// along the face at full speed (the walls pass no heat, so the field has no pull through
    /// them); where nothing is left, the point keeps its heading.
    fn advance(&mut self) -> Result<()> {
        self.field.advance(&self.x);
        self.field.heat.gradient(&self.x, &mut self.grad);
        for (g, &x) in self.grad.iter_mut().zip(&self.x) {
            if x <= 0.0 && *g < 0.0 || x >= 1.0 && *g > 0.0 {
                *g = 0.0;
            }
        }
        let norm = self.grad.iter().map(|g| g * g).sum::<f64>().sqrt();
        if norm > 0.0 && norm.is_finite() {
            for (d, g) in self.dir.iter_mut().zip(&self.grad) {
                *d = g / norm;
            }
        }
        for (x, d) in self.x.iter_mut().zip(&self.dir) {
            *x = (*x + self.step * d).clamp(0.0, 1.0);
        }
        Ok(())
    }

    /// Back at `start`: the coverage and the potential stay (what HEDAC has learned).
    fn restart(&mut self, start: &[f64]) {
        self.x.copy_from_slice(start);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(d: usize, means: Vec<Vec<f64>>) -> Field {
        let w = vec![1.0 / means.len() as f64; means.len()];
        let gmm = Gmm::isotropic(w, means, 0.01).unwrap();
        Field::new(&gmm, Params::for_dim(d).unwrap(), 0.1).unwrap()
    }

    /// Each move is u_max dt along the normalised gradient of the potential after the field's
    /// update at the old position (until the heat reaches the point, it stays); from afar,
    /// the point heads for the reference's mass and gets there.
    #[test]
    fn the_point_moves_up_the_gradient_towards_the_mass() {
        for d in [2, 3] {
            let mass = vec![0.8; d];
            let mut f = field(d, vec![mass.clone()]);
            let start = vec![0.2; d];
            let step = 0.01;
            let mut shadow = f.clone();
            shadow.reset();
            let mut m = Hedac::new(&mut f, &start, step);
            let mut g = vec![0.0; d];
            let mut heading = vec![0.0; d];
            let dist = |y: &[f64]| -> f64 {
                y.iter()
                    .zip(&mass)
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f64>()
                    .sqrt()
            };
            let mut moved = 0;
            for k in 0..80 {
                let x = m.position().to_vec();
                shadow.advance(&x);
                shadow.heat().gradient(&x, &mut g);
                let norm = g.iter().map(|v| v * v).sum::<f64>().sqrt();
                if norm > 0.0 {
                    heading.iter_mut().zip(&g).for_each(|(h, g)| *h = g / norm);
                    moved += 1;
                }
                m.advance().unwrap();
                let y = m.position();
                for a in 0..d {
                    let want = x[a] + step * heading[a];
                    assert!((y[a] - want).abs() < 1e-12, "{d}D step {k}: {y:?}");
                }
            }
            assert!(moved > 70, "{d}D: moved on {moved} of 80 steps");
            let (from, to) = (dist(&start), dist(m.position()));
            assert!(
                to < from - 0.9 * 0.01 * moved as f64,
                "{d}D: {from} -> {to}"
            );
        }
    }

    /// Positions stay in the box; no step is longer than u_max dt, and few are shorter (only
    /// where a wall clips the step).
    #[test]
    fn the_point_stays_in_the_box_at_the_set_speed() {
        for d in [2, 3] {
            let means = vec![vec![0.05; d], vec![0.95; d], vec![0.5; d]];
            let mut f = field(d, means);
            let start: Vec<f64> = if d == 3 {
                vec![0.5, 0.5, 0.0]
            } else {
                vec![0.5; 2]
            };
            let step = 0.01;
            let mut m = Hedac::new(&mut f, &start, step);
            let mut prev = start.clone();
            let mut short = 0;
            let n = if d == 2 { 3000 } else { 1500 };
            for k in 0..n {
                m.advance().unwrap();
                let x = m.position();
                assert!(
                    x.iter().all(|v| (0.0..=1.0).contains(v)),
                    "{d}D step {k}: {x:?}"
                );
                let len = x
                    .iter()
                    .zip(&prev)
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f64>()
                    .sqrt();
                assert!(len <= step + 1e-12, "{d}D step {k}: {len}");
                if len < step * (1.0 - 1e-9) {
                    short += 1;
                }
                prev.copy_from_slice(x);
            }
            assert!(short < n / 10, "{d}D: {short} clipped steps of {n}");
        }
    }

    #[test]
    fn the_sub_steps_keep_the_scheme_stable() {
        for d in [2, 3] {
            let p = Params::for_dim(d).unwrap();
            for dt in [0.01, 0.1, 1.0] {
                let n = p.substeps(d, dt);
                let h = 1.0 / p.cells as f64;
                let tau = dt / n as f64;
                assert!(tau * (2.0 * d as f64 * p.alpha / (h * h) + p.beta) <= 1.0 + 1e-12);
            }
        }
        assert!(Params::for_dim(6).is_none());
        assert!(Grid::new(6, 10).is_err());
    }
}
