//! `ergodic_belief`: the TT ergodic controller on a belief that learns from the sensor's
//! silence. Every trial starts on the reference (the prior of where the target is); while
//! the target is not detected, each stretch of path the sensor swept without a detection is
//! folded into W-hat as a look that saw nothing (`observe_absence`, negative information),
//! and the controller continues its W(t) on the new W-hat (`take_history`).
//!
//! The sensor detects a target when the path enters the ball of radius r around it, with
//! probability p per entry. For a target centre c, a pass of the path is one entry if c is
//! within r of the path: a tube of cross-section V_(d-1) r^(d-1) around it. The looks
//! imitate that tube with Gaussian footprints of width sigma, one per stretch of length s:
//! s = sqrt(2 pi) sigma puts them at unit line density (on the path's axis the footprints
//! sum to 1, as one entry's indicator), and (2 pi)^((d-1)/2) sigma^(d-1) = V_(d-1) r^(d-1)
//! gives the tube's cross-section, so the footprints take from the belief the mass one pass
//! rules out (for a belief flat across the tube). Hence s = r V_(d-1)^(1/(d-1)) and
//! sigma = s / sqrt(2 pi): in 2D s = 2r (sigma = 0.80 r), in 3D s = 1.77 r (0.71 r), in 6D
//! s = 1.39 r (0.56 r). Each look is centred on the middle of its stretch.
//!
//! What it ignores: the path's turns inside a stretch (a tight turn re-looks where one entry
//! would not count twice), and the truncation of the belief to K cosines per axis, where a
//! footprint narrower than 1/K is blurred (docs/STUDY.md measures what that costs).

use anyhow::{Context, Result};
use ergodic_engine::control::{Controller, TtController};
use ergodic_engine::preprocess::{absence, observe_absence};
use ergodic_engine::spec::ValidSpec;
use ergodic_engine::tt::TensorTrain;

use super::detection::unit_ball_volume;
use super::strategies::Mover;

/// When and how the belief strategy looks: every `every` steps, a footprint of width `sigma`
/// (the same on every axis, unit box), detecting with probability `p`.
#[derive(Debug, Clone, PartialEq)]
pub struct LookPlan {
    /// Steps per look (the stretch one look accounts for).
    pub every: usize,
    /// Footprint width, box units.
    pub sigma: f64,
    /// The sensor's detection probability per entry.
    pub p: f64,
}

impl LookPlan {
    /// The plan for a sensor of detection radius `radius` in dimension `d` (>= 2), on a path
    /// that covers `step` per time step (module documentation: the stretch is
    /// r V_(d-1)^(1/(d-1)), the width that over sqrt(2 pi)).
    pub fn new(d: usize, radius: f64, step: f64, p: f64) -> Self {
        let k = (d.max(2) - 1) as f64;
        let stretch = radius * unit_ball_volume(d.max(2) - 1).powf(1.0 / k);
        Self {
            every: ((stretch / step).round() as usize).max(1),
            sigma: stretch / (2.0 * std::f64::consts::PI).sqrt(),
            p,
        }
    }
}

impl LookPlan {
    /// The plan with its width scaled by `sigma_scale` and, if given, a look every `every`
    /// steps: a stretch of `self.every` steps then holds `self.every / every` looks, each with
    /// the detection probability that leaves the stretch's (1 - p), 1 - (1 - p)^(every /
    /// self.every). For measuring what the footprint and the update rate cost.
    pub fn tuned(self, sigma_scale: f64, every: Option<usize>) -> Self {
        let sigma = self.sigma * sigma_scale;
        match every {
            Some(e) if e != self.every => Self {
                p: 1.0 - (1.0 - self.p).powf(e as f64 / self.every as f64),
                every: e,
                sigma,
            },
            _ => Self { sigma, ..self },
        }
    }
}

/// The `ergodic_belief` point mass: its own controller, rebuilt on each new W-hat with the
/// study's controller's options and Lambda^(1/2) (`TtController::with_reference`).
pub struct Belief<'a> {
    spec: &'a ValidSpec,
    prior: &'a TensorTrain,
    ctrl: TtController,
    plan: LookPlan,
    x: Vec<f64>,
    /// Positions since the last look, the last look's end first.
    trail: Vec<Vec<f64>>,
    looks: usize,
    /// Back to the prior at the next step (after a restart).
    forget: bool,
}

impl<'a> Belief<'a> {
    /// A fresh trial at `start`: W(t) = 0 and the belief is `base`'s W-hat (the prior).
    pub fn new(
        spec: &'a ValidSpec,
        base: &'a TtController,
        plan: LookPlan,
        start: &[f64],
    ) -> Result<Self> {
        Ok(Self {
            spec,
            prior: base.what(),
            ctrl: base.with_reference(base.what().clone())?,
            plan,
            x: start.to_vec(),
            trail: vec![start.to_vec()],
            looks: 0,
            forget: false,
        })
    }

    /// Looks folded in since the start of the trial.
    #[cfg(test)]
    pub fn looks(&self) -> usize {
        self.looks
    }

    /// The current belief's coefficients.
    #[cfg(test)]
    pub fn what(&self) -> &TensorTrain {
        self.ctrl.what()
    }

    /// The controller continues on `what`, its W(t) and time kept.
    fn switch(&mut self, what: TensorTrain) -> Result<()> {
        let mut next = self.ctrl.with_reference(what)?;
        next.take_history(&mut self.ctrl)?;
        self.ctrl = next;
        Ok(())
    }

    /// The stretch since the last look was swept without a detection: one look at its middle.
    fn look(&mut self) -> Result<()> {
        // the trail holds `every` + 1 positions: the middle one, the later of two middles
        let centre = self.trail[self.trail.len() / 2].clone();
        let d = centre.len();
        let seen = absence(self.spec, centre, vec![self.plan.sigma; d], self.plan.p)?;
        let what = observe_absence(self.spec, self.ctrl.what(), &seen)
            .with_context(|| format!("look {} of ergodic_belief", self.looks))?;
        self.switch(what)?;
        self.looks += 1;
        let last = self.trail.pop().unwrap_or_else(|| self.x.clone());
        self.trail.clear();
        self.trail.push(last);
        Ok(())
    }
}

impl Mover for Belief<'_> {
    fn position(&self) -> &[f64] {
        &self.x
    }

    /// Called only while the target is undetected (a trial stops at a detection), so every
    /// position so far saw nothing.
    fn advance(&mut self) -> Result<()> {
        if self.forget {
            self.switch(self.prior.clone())?;
            self.looks = 0;
            self.forget = false;
        }
        if self.trail.len() > self.plan.every {
            self.look()?;
        }
        let s = self.ctrl.step(&self.x)?;
        self.x.copy_from_slice(s.next);
        self.trail.push(self.x.clone());
        Ok(())
    }

    /// After a detection the looks no longer hold (the target was there after all): the
    /// belief goes back to the prior, W(t) stays, as the plain ergodic strategy keeps it.
    fn restart(&mut self, start: &[f64]) {
        self.x.copy_from_slice(start);
        self.trail.clear();
        self.trail.push(start.to_vec());
        self.forget = true;
    }
}

#[cfg(test)]
mod tests;
