//! The simulated target-detection study of the paper's section VI-A: the references, the
//! targets, the trials and the tables, as pure functions of a seed (no I/O).
//! Long file: the study's settings, its five strategies' dispatch and its tables share one
//! seeded state; split them and every draw's order would be spread over files.
//!
//! Setting (the paper's): the unit box [0, 1]^d; a reference of 6 equally weighted spherical
//! Gaussians of variance 0.01, centres uniform in the box; a point mass at u_max = 0.1 per
//! second; a target ball of 0.5 % of the box's volume centred on a sample of the reference
//! (restricted to the box); start (0.5, 0.5) in 2D, (0.5, 0.5, 0) in 3D, the centre of the box
//! otherwise; success = entering the ball within the horizon (1000 s).

use anyhow::{Result, bail};
use ergodic_engine::control::{TtController, WUpdate};
use ergodic_engine::density::Gmm;
use ergodic_engine::preprocess::{preprocess, tt_controller};
use ergodic_engine::rng::Rng;
use ergodic_engine::spec::{
    BasisSpec, ControllerSpec, DomainSpec, Method, PerAxis, ReferenceSpec, Spec, ValidSpec,
};

use super::belief::{Belief, LookPlan};
use super::detection::{Ball, Detector, Sensor, ball_radius};
use super::hedac::{self, Hedac};
use super::strategies::{
    Ergodic, Mover, Path, Walker, archimedean, covering_pitch, cylindrical, ellipsoidal_tour,
    sample_in_box,
};

/// Speed of the point mass, units of the box per second (the paper's).
pub const U_MAX: f64 = 0.1;
/// Components of each reference mixture.
pub const COMPONENTS: usize = 6;
/// Variance of each (spherical) component.
pub const VARIANCE: f64 = 0.01;
/// Target volume of Table III, as a fraction of the box.
pub const TABLE_VOLUME: f64 = 0.005;
/// Target volume of Fig. 6.
pub const RESET_VOLUME: f64 = 0.01;

/// A search strategy of the study.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    /// Strategy 1: TT ergodic control.
    Ergodic,
    /// Not in the paper (`--belief`): the same controller on a belief that folds in every
    /// stretch the sensor swept without a detection ([`super::belief`]).
    ErgodicBelief,
    /// Strategy 2: track samples of the reference one after another.
    Sampling,
    /// Strategy 3: Archimedean spiral (2D) / cylindrical spiral (3D) over the whole box.
    Spiral,
    /// Strategy 4: a tour of ellipsoidal spirals, one per mixture component.
    Ellipsoidal,
    /// Strategy 5 (not in the paper): HEDAC, the point climbs a heat-equation potential on a
    /// grid (Ivić, Crnković and Mezić 2017; [`hedac`]).
    Hedac,
}

impl Strategy {
    /// All five: the paper's four in its order, then HEDAC.
    pub const ALL: [Strategy; 5] = [
        Strategy::Ergodic,
        Strategy::Sampling,
        Strategy::Spiral,
        Strategy::Ellipsoidal,
        Strategy::Hedac,
    ];

    /// The strategy a CSV name stands for.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .chain([Strategy::ErgodicBelief])
            .find(|s| s.name() == name)
    }

    /// The name used in the CSV.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Ergodic => "ergodic",
            Strategy::ErgodicBelief => "ergodic_belief",
            Strategy::Sampling => "sampling",
            Strategy::Spiral => "spiral",
            Strategy::Ellipsoidal => "ellipsoidal",
            Strategy::Hedac => "hedac",
        }
    }

    /// The spirals are defined in 2D and 3D only, and so is HEDAC: its grid has N^d cells.
    pub fn defined_in(self, d: usize) -> bool {
        matches!(
            self,
            Strategy::Ergodic | Strategy::ErgodicBelief | Strategy::Sampling
        ) || d == 2
            || d == 3
    }
}

/// A set of strategies (`--strategies`), a copyable bit set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Strategies(u8);

impl Strategies {
    /// The set of `list`.
    pub fn of(list: &[Strategy]) -> Self {
        Self(list.iter().fold(0, |m, &s| m | 1 << s as u8))
    }

    /// Whether `s` is in the set.
    pub fn contains(self, s: Strategy) -> bool {
        self.0 & 1 << s as u8 != 0
    }
}

/// The strategies a table runs in dimension `d`: [`Strategy::ALL`] where defined, with
/// `ergodic_belief` beside plain `ergodic` when `cfg.belief`, and only those in `cfg.only`
/// when it is set.
pub fn strategies(d: usize, cfg: &Config) -> Vec<Strategy> {
    let mut out = Vec::new();
    for s in Strategy::ALL.into_iter().filter(|s| s.defined_in(d)) {
        out.push(s);
        let asked = cfg
            .only
            .is_some_and(|o| o.contains(Strategy::ErgodicBelief));
        if s == Strategy::Ergodic && (cfg.belief || asked) {
            out.push(Strategy::ErgodicBelief);
        }
    }
    out.retain(|&s| cfg.only.is_none_or(|o| o.contains(s)));
    out
}

/// Settings of a study run.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// Reference mixtures per dimension.
    pub gmms: usize,
    /// Targets per mixture.
    pub targets: usize,
    /// Seed of every draw.
    pub seed: u64,
    /// Time step of every strategy, s.
    pub dt: f64,
    /// Longest trial, s.
    pub horizon: f64,
    /// Probability that one entry into the target ball detects it.
    pub p_detect: f64,
    /// Spacing of the spirals' passes; `None`: [`covering_pitch`] of the target's radius.
    pub pitch: Option<f64>,
    /// Extent of each ellipsoidal spiral, in standard deviations.
    pub sweep_sd: f64,
    /// Cosines per axis of the ergodic controller; `None`: [`default_k`].
    pub k: Option<usize>,
    /// Rank cap of the controller's W(t); `None`: [`default_w_rank`].
    pub w_rank: Option<usize>,
    /// Also run `ergodic_belief` beside `ergodic`.
    pub belief: bool,
    /// `ergodic_belief`'s footprint width, as a multiple of [`LookPlan::new`]'s (1: the
    /// tube's cross-section); for measuring what the footprint costs.
    pub look_sigma: f64,
    /// `ergodic_belief`'s steps per look instead of [`LookPlan::new`]'s (the same mass a
    /// stretch: the detection probability of each look scaled to keep (1 - p) per stretch).
    pub look_every: Option<usize>,
    /// Run only these strategies (the others' rows would be the same without them: each
    /// trial's draws are its own).
    pub only: Option<Strategies>,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            gmms: 10,
            targets: 10,
            seed: 0,
            dt: 0.1,
            horizon: 1000.0,
            p_detect: 1.0,
            pitch: None,
            sweep_sd: 2.0,
            k: None,
            w_rank: None,
            belief: false,
            look_sigma: 1.0,
            look_every: None,
            only: None,
        }
    }
}

impl Config {
    /// Checks the ranges the study needs.
    pub fn check(&self) -> Result<()> {
        if self.gmms == 0 || self.targets == 0 {
            bail!("--gmms and --targets must be at least 1");
        }
        for (name, v) in [
            ("--dt", self.dt),
            ("--horizon", self.horizon),
            ("--sweep-sd", self.sweep_sd),
        ] {
            if !(v.is_finite() && v > 0.0) {
                bail!("{name} = {v}: must be finite and > 0");
            }
        }
        if !(self.look_sigma.is_finite() && self.look_sigma > 0.0) {
            bail!("--look-sigma = {}: must be finite and > 0", self.look_sigma);
        }
        if self.look_every == Some(0) {
            bail!("--look-every = 0: must be at least 1");
        }
        if !(self.p_detect > 0.0 && self.p_detect <= 1.0) {
            bail!("--detect-p = {}: must be in (0, 1]", self.p_detect);
        }
        if let Some(p) = self.pitch
            && !(p.is_finite() && p > 1e-3)
        {
            bail!("--pitch = {p}: must be finite and > 1e-3");
        }
        Ok(())
    }
}

/// Cosines per axis of the ergodic controller by dimension: 10 as in the paper up to 3D,
/// fewer above, where a 0.5 % ball is wide (r = 0.31 in 6D, 0.54 in 10D) and the
/// low frequencies carry the search.
pub fn default_k(d: usize) -> usize {
    match d {
        0..=3 => 10,
        4..=6 => 6,
        _ => 4,
    }
}

/// Rank cap of W(t) by dimension: K up to 3D, where no bond of a K x K (x K) train has a
/// larger rank, so the cap costs nothing in accuracy (the controller follows the dense
/// Algorithm 1 up to the rounding tolerance) and little in time; the engine's default
/// (d + 2) above, the trade-off the engine is built on. Over seeds 0-9 (1000 trials per
/// strategy), the exact W(t) missed 1 target in 2D against 9 with the engine's cap of 4
/// (docs/STUDY.md).
pub fn default_w_rank(d: usize, k: usize) -> Option<usize> {
    (d <= 3).then_some(k)
}

/// Start of every trial: (0.5, 0.5) in 2D, on the floor (0.5, 0.5, 0) in 3D, the centre of
/// the box in any other dimension.
pub fn start(d: usize) -> Vec<f64> {
    let mut x = vec![0.5; d];
    if d == 3 {
        x[2] = 0.0;
    }
    x
}

/// A seed derived from the study's seed and a path of tags (dimension, mixture, ...), so
/// each draw has its own stream and adding a strategy or a dimension changes no other draw.
pub fn seed_for(seed: u64, tags: &[u64]) -> u64 {
    let mut s = seed;
    for &t in tags {
        s = Rng::new(s ^ t.wrapping_mul(0x9E37_79B9_7F4A_7C15)).next_u64();
    }
    s
}

/// One reference of the study and what is built from it once: its targets, the ergodic
/// controller (preprocessed once, reset between trials) and, in 2D and 3D, HEDAC's grid.
pub struct Setting {
    /// Dimension.
    pub d: usize,
    /// Index of the mixture within the study.
    pub index: usize,
    /// The reference.
    pub gmm: Gmm,
    /// The targets (centres sampled from the reference in the box).
    pub targets: Vec<Ball>,
    /// The validated spec the controller was built from (the belief strategy's looks
    /// use its domain, basis and W-hat tolerance).
    pub spec: ValidSpec,
    /// The TT ergodic controller for the reference.
    pub ctrl: TtController,
    /// Preprocessing time, s.
    pub preprocess_s: f64,
    /// HEDAC's reference on its grid and its state (2D and 3D; reset between trials).
    pub hedac: Option<hedac::Field>,
}

impl Setting {
    /// Mixture `index` in dimension `d`, `n_targets` balls of `fraction` of the box.
    pub fn new(
        d: usize,
        index: usize,
        cfg: &Config,
        fraction: f64,
        n_targets: usize,
    ) -> Result<Self> {
        let tags = [d as u64, index as u64];
        let mut rng = Rng::new(seed_for(cfg.seed, &[tags[0], tags[1], 0]));
        let means: Vec<Vec<f64>> = (0..COMPONENTS)
            .map(|_| (0..d).map(|_| rng.uniform()).collect())
            .collect();
        let weights = vec![1.0 / COMPONENTS as f64; COMPONENTS];
        let gmm = Gmm::isotropic(weights.clone(), means.clone(), VARIANCE)?;
        let mut trng = Rng::new(seed_for(cfg.seed, &[tags[0], tags[1], 1]));
        let radius = ball_radius(d, fraction);
        let targets = (0..n_targets)
            .map(|_| Ball {
                centre: sample_in_box(&gmm, &mut trng),
                radius,
            })
            .collect();
        let cov: Vec<Vec<f64>> = (0..d)
            .map(|i| {
                (0..d)
                    .map(|j| if i == j { VARIANCE } else { 0.0 })
                    .collect()
            })
            .collect();
        let k = cfg.k.unwrap_or_else(|| default_k(d));
        let spec = Spec {
            domain: DomainSpec {
                lower: vec![0.0; d],
                upper: vec![1.0; d],
            },
            basis: BasisSpec {
                k: PerAxis::One(k),
                quadrature: None,
                tolerance: None,
                max_rank: None,
                method: Method::Quadrature,
            },
            reference: ReferenceSpec::Gmm {
                weights,
                means,
                covariances: vec![cov; COMPONENTS],
            },
            controller: ControllerSpec {
                u_max: U_MAX,
                dt: cfg.dt,
                x0: start(d),
                max_rank: cfg.w_rank.or_else(|| default_w_rank(d, k)),
                speed_units: None,
                metric_every: None,
                // The update docs/STUDY.md's runs were measured with, so that they
                // reproduce (the default is the batched update since 2026-12-25).
                update: Some(WUpdate::Fast),
                dynamics: None,
                a_max: None,
                damping: None,
                product_tolerance: None,
            },
        }
        .validate()?;
        let pre = preprocess(&spec)?;
        let ctrl = tt_controller(&spec, pre.what)?;
        let hedac = hedac::Params::for_dim(d)
            .map(|p| hedac::Field::new(&gmm, p, cfg.dt))
            .transpose()?;
        Ok(Self {
            d,
            index,
            gmm,
            targets,
            spec,
            ctrl,
            preprocess_s: pre.elapsed.as_secs_f64(),
            hedac,
        })
    }

    /// Strategy `s` at the start of trial `trial` (the sampler's draws depend on the trial).
    pub fn mover(
        &mut self,
        s: Strategy,
        trial: usize,
        cfg: &Config,
    ) -> Result<Box<dyn Mover + '_>> {
        let d = self.d;
        let x0 = start(d);
        let step = U_MAX * cfg.dt;
        let radius = self.targets.first().map_or(0.0, |b| b.radius);
        let pitch = cfg.pitch.unwrap_or_else(|| covering_pitch(d, radius));
        let corner = 0.5f64.sqrt();
        Ok(match s {
            Strategy::Ergodic => Box::new(Ergodic::new(&mut self.ctrl, &x0)),
            Strategy::ErgodicBelief => {
                let plan = LookPlan::new(d, radius, step, cfg.p_detect)
                    .tuned(cfg.look_sigma, cfg.look_every);
                Box::new(Belief::new(&self.spec, &self.ctrl, plan, &x0)?)
            }
            Strategy::Sampling => {
                let seed = seed_for(cfg.seed, &[d as u64, self.index as u64, 2, trial as u64]);
                Box::new(Walker::new(
                    &x0,
                    step,
                    Path::Samples(Box::new(self.gmm.clone()), Rng::new(seed)),
                )?)
            }
            Strategy::Spiral => {
                let sweep = match d {
                    2 => archimedean([0.5, 0.5], pitch, corner),
                    3 => cylindrical([0.5, 0.5], pitch, corner),
                    _ => bail!("the spiral is defined in 2D and 3D only (d = {d})"),
                };
                Box::new(Walker::new(&x0, step, Path::PingPong(sweep))?)
            }
            Strategy::Ellipsoidal => {
                if !(d == 2 || d == 3) {
                    bail!("the ellipsoidal spirals are defined in 2D and 3D only (d = {d})");
                }
                let tour = ellipsoidal_tour(&self.gmm, &x0, pitch, cfg.sweep_sd);
                Box::new(Walker::new(&x0, step, Path::Loop(tour))?)
            }
            Strategy::Hedac => match self.hedac.as_mut() {
                Some(f) => Box::new(Hedac::new(f, &x0, step)),
                None => bail!("HEDAC is defined in 2D and 3D only (d = {d})"),
            },
        })
    }

    /// The sensor of trial `trial`: the same coins for every strategy (common random numbers).
    pub fn sensor(&self, trial: usize, cfg: &Config) -> Sensor {
        let seed = seed_for(
            cfg.seed,
            &[self.d as u64, self.index as u64, 3, trial as u64],
        );
        Sensor::new(cfg.p_detect, seed)
    }
}

/// Runs `m` from where it is until it detects `ball` or `horizon` seconds pass; calls
/// `record` with every position. Returns the detection time.
pub fn run_trial(
    m: &mut dyn Mover,
    ball: &Ball,
    dt: f64,
    horizon: f64,
    sensor: &mut Sensor,
    record: &mut dyn FnMut(&[f64]),
) -> Result<Option<f64>> {
    let mut det = Detector::new(ball, dt);
    let mut prev = m.position().to_vec();
    record(&prev);
    if det.feed(None, &prev, sensor).is_some() {
        return Ok(Some(0.0));
    }
    let steps = (horizon / dt).ceil() as u64;
    for _ in 0..steps {
        m.advance()?;
        let x = m.position();
        record(x);
        if let Some(t) = det.feed(Some(&prev), x, sensor) {
            return Ok((t <= horizon).then_some(t));
        }
        prev.copy_from_slice(x);
    }
    Ok(None)
}

/// One row of Table III.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Dimension.
    pub dims: usize,
    /// Strategy.
    pub strategy: Strategy,
    /// Trials run.
    pub trials: usize,
    /// Trials that detected the target within the horizon.
    pub successes: usize,
    /// Mean detection time over the successful trials, s (NaN if none).
    pub mean_time_s: f64,
}

/// Table III for each dimension in `dims`: every strategy defined there, `gmms x targets`
/// trials each. `tick` is called after each trial (progress); `prep` with each setting's
/// preprocessing time.
pub fn table(
    dims: &[usize],
    cfg: &Config,
    tick: &mut dyn FnMut(),
    prep: &mut dyn FnMut(usize, f64),
) -> Result<Vec<Row>> {
    cfg.check()?;
    let mut rows = Vec::new();
    for &d in dims {
        let strategies = strategies(d, cfg);
        let mut acc = vec![(0usize, 0usize, 0.0f64); strategies.len()];
        for g in 0..cfg.gmms {
            let mut setting = Setting::new(d, g, cfg, TABLE_VOLUME, cfg.targets)?;
            prep(d, setting.preprocess_s);
            for (si, &s) in strategies.iter().enumerate() {
                for t in 0..cfg.targets {
                    let ball = setting.targets[t].clone();
                    let mut sensor = setting.sensor(t, cfg);
                    let mut m = setting.mover(s, t, cfg)?;
                    let hit = run_trial(
                        &mut *m,
                        &ball,
                        cfg.dt,
                        cfg.horizon,
                        &mut sensor,
                        &mut |_| {},
                    )?;
                    acc[si].0 += 1;
                    if let Some(time) = hit {
                        acc[si].1 += 1;
                        acc[si].2 += time;
                    }
                    tick();
                }
            }
        }
        for (s, (trials, successes, sum)) in strategies.into_iter().zip(acc) {
            rows.push(Row {
                dims: d,
                strategy: s,
                trials,
                successes,
                mean_time_s: if successes > 0 {
                    sum / successes as f64
                } else {
                    f64::NAN
                },
            });
        }
    }
    Ok(rows)
}

/// A strategy's curves in Fig. 6, one T_c / c series per mixture.
pub type Curves = (Strategy, Vec<Vec<f64>>);

/// Fig. 6: for each strategy, curves of the cumulative average time to detection T_c / c
/// over `attempts` attempts, one curve per mixture (its first target, a ball of 1 % of the
/// box), in dimension `d`. After each detection the point goes back to the start; a missed
/// attempt counts as the horizon and also restarts. Also returns, per mixture, the time of
/// the straight flight from the start to the ball, the floor every curve stays above.
pub fn resets(
    d: usize,
    strategies: &[Strategy],
    cfg: &Config,
    attempts: usize,
    tick: &mut dyn FnMut(),
) -> Result<(Vec<Curves>, Vec<f64>)> {
    cfg.check()?;
    let x0 = start(d);
    let mut out: Vec<Curves> = strategies.iter().map(|&s| (s, Vec::new())).collect();
    let mut direct = Vec::with_capacity(cfg.gmms);
    for g in 0..cfg.gmms {
        let mut setting = Setting::new(d, g, cfg, RESET_VOLUME, 1)?;
        let ball = setting.targets[0].clone();
        let gap = super::detection::dist2(&x0, &ball.centre).sqrt() - ball.radius;
        direct.push(gap.max(0.0) / U_MAX);
        for (s, curves) in out.iter_mut() {
            let mut sensor = setting.sensor(0, cfg);
            let mut m = setting.mover(*s, 0, cfg)?;
            let (mut total, mut curve) = (0.0, Vec::with_capacity(attempts));
            for c in 1..=attempts {
                if c > 1 {
                    m.restart(&x0);
                }
                let hit = run_trial(
                    &mut *m,
                    &ball,
                    cfg.dt,
                    cfg.horizon,
                    &mut sensor,
                    &mut |_| {},
                )?;
                total += hit.unwrap_or(cfg.horizon);
                curve.push(total / c as f64);
            }
            curves.push(curve);
            tick();
        }
    }
    Ok((out, direct))
}

/// One strategy's path in Fig. 5.
#[derive(Debug, Clone)]
pub struct Example {
    /// The strategy.
    pub strategy: Strategy,
    /// Its positions, one per time step, until detection.
    pub path: Vec<[f64; 2]>,
    /// Detection time, if within the horizon.
    pub hit: Option<f64>,
}

/// Fig. 5: one example in 2D (mixture 0, target 0): each strategy's path until it detects
/// the target (or the horizon), and the detection time.
pub fn examples(cfg: &Config) -> Result<(Setting, Vec<Example>)> {
    cfg.check()?;
    let mut setting = Setting::new(2, 0, cfg, TABLE_VOLUME, 1)?;
    let ball = setting.targets[0].clone();
    let mut out = Vec::new();
    for s in Strategy::ALL {
        let mut sensor = setting.sensor(0, cfg);
        let mut m = setting.mover(s, 0, cfg)?;
        let mut path = Vec::new();
        let hit = run_trial(&mut *m, &ball, cfg.dt, cfg.horizon, &mut sensor, &mut |x| {
            path.push([x[0], x[1]])
        })?;
        drop(m);
        out.push(Example {
            strategy: s,
            path,
            hit,
        });
    }
    Ok((setting, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Config {
        Config {
            gmms: 2,
            targets: 3,
            seed: 42,
            horizon: 300.0,
            ..Config::default()
        }
    }

    #[test]
    fn a_seeded_study_gives_the_same_table_twice() {
        let cfg = tiny();
        let a = table(&[2, 3], &cfg, &mut || {}, &mut |_, _| {}).unwrap();
        let b = table(&[2, 3], &cfg, &mut || {}, &mut |_, _| {}).unwrap();
        assert_eq!(a.len(), 10);
        // bitwise: NaN != NaN, so compare the printed rows
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        assert!(a.iter().all(|r| r.trials == 6 && r.successes <= 6));
        let other = table(
            &[2],
            &Config { seed: 43, ..cfg },
            &mut || {},
            &mut |_, _| {},
        )
        .unwrap();
        assert_ne!(format!("{:?}", &a[..5]), format!("{other:?}"));
    }

    /// The ergodic strategy stays in the box and moves u_max dt per step. The controller
    /// keeps the state 1e-3 of a side off the faces, so from the 3D start on the floor
    /// (z = 0) its first step is up to that margin longer.
    #[test]
    fn the_ergodic_strategy_stays_in_the_box_at_the_set_speed() {
        let cfg = tiny();
        for d in [2, 3] {
            let mut s = Setting::new(d, 0, &cfg, TABLE_VOLUME, 1).unwrap();
            let mut m = s.mover(Strategy::Ergodic, 0, &cfg).unwrap();
            let step = U_MAX * cfg.dt;
            let mut prev = m.position().to_vec();
            let mut short = 0;
            for k in 0..3000 {
                m.advance().unwrap();
                let x = m.position();
                assert!(x.iter().all(|v| (0.0..=1.0).contains(v)), "{x:?}");
                let len = super::super::detection::dist2(&prev, x).sqrt();
                let slack = if k == 0 { 1e-3 } else { 1e-12 };
                assert!(len <= step + slack, "{d}D step {k}: {len}");
                // shorter only where the box's margin clips the step at a face
                if len < step * (1.0 - 1e-9) {
                    short += 1;
                }
                prev.copy_from_slice(x);
            }
            assert!(short < 300, "{d}D: {short} clipped steps");
        }
    }

    #[test]
    fn every_strategy_finds_a_target_at_the_start() {
        let cfg = tiny();
        let mut s = Setting::new(2, 0, &cfg, TABLE_VOLUME, 1).unwrap();
        let ball = Ball {
            centre: start(2),
            radius: 0.04,
        };
        for st in Strategy::ALL {
            let mut sensor = Sensor::perfect();
            let mut m = s.mover(st, 0, &cfg).unwrap();
            let t = run_trial(&mut *m, &ball, 0.1, 10.0, &mut sensor, &mut |_| {}).unwrap();
            assert_eq!(t, Some(0.0), "{st:?}");
        }
    }
}
