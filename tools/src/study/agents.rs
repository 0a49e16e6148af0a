//! `ergodic study agents`: a team of N point masses sharing one session, on the detection
//! study's settings, run in-process with the session model (`ergodic-session`) the daemon
//! steps: no daemon, no Zenoh, the same bits.
//!
//! Sharing is the session model's: one controller, one W(t). Every applied state, whichever
//! agent sent it, is one step of that controller, W <- (1 - 1/n) W + (1/n) phi(x) with n the
//! states applied since the reset, so W(t) is the plain mean of all the team's visits, each
//! weighing the same; an agent's command is the gradient at its own point of the metric of
//! that mean, taken right after its own point was added. Agents step in turn, 0 .. N-1, once
//! per time step dt (a round), each moving u_max dt towards its command's `next`.
//!
//! Starts: agent 0 at the detection study's start ([`sim::start`]), agents 1 .. N-1 at points
//! drawn uniformly in the box, their own stream per (dimension, mixture, trial, agent). A
//! trial ends at the end of the round in which ANY agent detects the target (its time is the
//! earliest entry in that round); each agent has its own sensor (agent 0's is the detection
//! study's, so one agent is the detection study's ergodic strategy, bit for bit).

pub mod plot;

use anyhow::{Result, anyhow};
use ergodic_engine::control::WUpdate;
use ergodic_engine::rng::Rng;
use ergodic_engine::spec::{BasisSpec, ControllerSpec, DomainSpec, Method, PerAxis};
use ergodic_engine::spec::{ReferenceSpec, Spec};
use ergodic_protocol::{CreateSession, ErrorReply, Limits, Observation, check_create};
use ergodic_session::Session;

use super::detection::{Ball, Detector, Sensor};
use super::sim::{self, COMPONENTS, Config, Setting, TABLE_VOLUME, U_MAX, VARIANCE, seed_for};

/// Tag of the agents' start positions in [`seed_for`] (the detection study uses 0-3).
const START_TAG: u64 = 100;
/// Tag of the sensors of agents 1 .. N-1 (agent 0 has the detection study's).
const SENSOR_TAG: u64 = 101;

fn reply(e: ErrorReply) -> anyhow::Error {
    anyhow!("{:?}: {}", e.code, e.message)
}

/// The create request of the detection study's ergodic controller for `setting`: the same
/// spec as [`Setting::new`] builds (a test checks that one agent steps the same bits).
pub fn request(setting: &Setting, cfg: &Config) -> CreateSession {
    let d = setting.d;
    let k = cfg.k.unwrap_or_else(|| sim::default_k(d));
    let cov: Vec<Vec<f64>> = (0..d)
        .map(|i| {
            (0..d)
                .map(|j| if i == j { VARIANCE } else { 0.0 })
                .collect()
        })
        .collect();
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
            weights: vec![1.0 / COMPONENTS as f64; COMPONENTS],
            means: setting.gmm.means().to_vec(),
            covariances: vec![cov; COMPONENTS],
        },
        controller: ControllerSpec {
            u_max: U_MAX,
            dt: cfg.dt,
            x0: sim::start(d),
            max_rank: cfg.w_rank.or_else(|| sim::default_w_rank(d, k)),
            speed_units: None,
            metric_every: None,
            // The update docs/STUDY.md's runs were measured with, so that they reproduce
            // (the default is the batched update since 2026-12-25).
            update: Some(WUpdate::Fast),
            dynamics: None,
            a_max: None,
            damping: None,
            product_tolerance: None,
        },
    };
    CreateSession {
        session: "team".into(),
        spec,
        orientation: None,
    }
}

/// The session for `setting`, on the W-hat its controller was built with (preprocessed once).
pub fn session(setting: &Setting, cfg: &Config) -> Result<Session> {
    let req = request(setting, cfg);
    let checked = check_create(&req, &Limits::default()).map_err(reply)?;
    let what = setting.ctrl.what().clone();
    let us = (setting.preprocess_s * 1e6) as u64;
    Session::new(checked, req, what, us).map_err(reply)
}

/// Where the `n` agents of trial `trial` start (see the module's docs).
pub fn starts(setting: &Setting, trial: usize, n: usize, cfg: &Config) -> Vec<Vec<f64>> {
    let d = setting.d;
    (0..n)
        .map(|i| {
            if i == 0 {
                return sim::start(d);
            }
            let tags = [
                d as u64,
                setting.index as u64,
                START_TAG,
                trial as u64,
                i as u64,
            ];
            let mut rng = Rng::new(seed_for(cfg.seed, &tags));
            (0..d).map(|_| rng.uniform()).collect()
        })
        .collect()
}

/// The `n` agents' sensors in trial `trial`: agent 0's is the detection study's.
pub fn sensors(setting: &Setting, trial: usize, n: usize, cfg: &Config) -> Vec<Sensor> {
    (0..n)
        .map(|i| {
            if i == 0 {
                return setting.sensor(trial, cfg);
            }
            let tags = [
                setting.d as u64,
                setting.index as u64,
                SENSOR_TAG,
                trial as u64,
                i as u64,
            ];
            Sensor::new(cfg.p_detect, seed_for(cfg.seed, &tags))
        })
        .collect()
}

/// A team on one session (or, to compare, each agent on its own): each agent's position, the
/// observation it sends (a point session's state is its point, as the daemon's check of a
/// point state returns it).
pub struct Team<'a> {
    sessions: &'a mut [Session],
    points: Vec<Observation>,
    rounds: u64,
    metric: f64,
}

impl<'a> Team<'a> {
    /// One agent at each of `starts` on `sessions`, reset (W(t) = 0): one session that all
    /// share, or one per agent.
    pub fn new(sessions: &'a mut [Session], starts: &[Vec<f64>]) -> Result<Self> {
        if !(sessions.len() == 1 || sessions.len() == starts.len()) {
            anyhow::bail!("{} sessions for {} agents", sessions.len(), starts.len());
        }
        sessions.iter_mut().for_each(Session::reset);
        Ok(Self {
            sessions,
            points: starts
                .iter()
                .map(|x| Observation::Point(x.clone()))
                .collect(),
            rounds: 0,
            metric: f64::NAN,
        })
    }

    /// Agent `i`'s position.
    pub fn position(&self, i: usize) -> &[f64] {
        match &self.points[i] {
            Observation::Point(x) => x,
            Observation::Pose(_) => &[],
        }
    }

    /// One round: each agent in turn (agent i, seq = the round) sends its position and
    /// moves to its command's `next`.
    pub fn round(&mut self) -> Result<()> {
        let mut point = Vec::new();
        for (i, obs) in self.points.iter_mut().enumerate() {
            let Observation::Point(x) = obs else {
                anyhow::bail!("a team of point masses sends points");
            };
            point.clone_from(x);
            let one = self.sessions.len() == 1;
            let cmd = self.sessions[if one { 0 } else { i }]
                .apply(i as u32, self.rounds, 0, Some(&*obs), &point)
                .map_err(reply)?;
            self.metric = cmd.metric;
            if let Observation::Point(x) = obs {
                x.copy_from_slice(&cmd.next);
            }
        }
        self.rounds += 1;
        Ok(())
    }

    /// The metric of the team's W(t) after the last step (NaN before any, and when each
    /// agent has its own W(t)).
    pub fn metric(&self) -> f64 {
        if self.sessions.len() == 1 {
            self.metric
        } else {
            f64::NAN
        }
    }
}

/// Runs `team` until any agent detects `ball` (each with its own sensor) or `horizon`
/// seconds pass; `record(i, x)` sees each agent's every position. The detection time.
pub fn run_trial(
    team: &mut Team,
    ball: &Ball,
    dt: f64,
    horizon: f64,
    sensors: &mut [Sensor],
    record: &mut dyn FnMut(usize, &[f64]),
) -> Result<Option<f64>> {
    let n = team.points.len();
    let mut dets: Vec<Detector> = (0..n).map(|_| Detector::new(ball, dt)).collect();
    let mut prev: Vec<Vec<f64>> = (0..n).map(|i| team.position(i).to_vec()).collect();
    let earliest = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, y) => x.or(y),
    };
    let mut hit = None;
    for i in 0..n {
        record(i, &prev[i]);
        hit = earliest(hit, dets[i].feed(None, &prev[i], &mut sensors[i]));
    }
    if hit.is_some() {
        return Ok(Some(0.0));
    }
    let steps = (horizon / dt).ceil() as u64;
    for _ in 0..steps {
        team.round()?;
        for i in 0..n {
            let x = team.position(i);
            record(i, x);
            hit = earliest(hit, dets[i].feed(Some(&prev[i]), x, &mut sensors[i]));
            prev[i].copy_from_slice(x);
        }
        if let Some(t) = hit {
            return Ok((t <= horizon).then_some(t));
        }
    }
    Ok(None)
}

/// One row of the table: a dimension and a team size.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Dimension.
    pub dims: usize,
    /// Agents in the team.
    pub agents: usize,
    /// Trials run.
    pub trials: usize,
    /// Trials in which some agent detected the target within the horizon.
    pub successes: usize,
    /// Mean detection time over the successful trials, s (NaN if none).
    pub mean_time_s: f64,
    /// Mean over the mixtures of the team's metric after `metric_time` seconds without a
    /// target (from trial 0's starts).
    pub metric: f64,
    /// Mean over the trials of the straight flight from the nearest start to the target at
    /// u_max: the time no team with those starts can beat.
    pub flight_s: f64,
}

impl Row {
    /// The mean time with each miss counted as the whole horizon.
    pub fn censored(&self, horizon: f64) -> f64 {
        let found = if self.successes > 0 {
            self.mean_time_s * self.successes as f64
        } else {
            0.0
        };
        (found + (self.trials - self.successes) as f64 * horizon) / self.trials as f64
    }
}

/// The table for each dimension and team size: `gmms x targets` trials each, and per
/// mixture one run of `metric_time` seconds for the metric. `independent`: each agent on a
/// session of its own instead (the same starts and sensors; no metric). `tick` after each
/// trial.
pub fn table(
    dims: &[usize],
    agents: &[usize],
    cfg: &Config,
    metric_time: f64,
    independent: bool,
    tick: &mut dyn FnMut(),
) -> Result<Vec<Row>> {
    cfg.check()?;
    if agents.contains(&0) {
        anyhow::bail!("--agents: a team has at least 1 agent");
    }
    let mut rows = Vec::new();
    for &d in dims {
        let mut acc = vec![(0usize, 0usize, 0.0f64, 0.0f64, 0.0f64); agents.len()];
        for g in 0..cfg.gmms {
            let setting = Setting::new(d, g, cfg, TABLE_VOLUME, cfg.targets)?;
            let many = if independent {
                agents.iter().max().copied().unwrap_or(1)
            } else {
                1
            };
            let mut all = (0..many)
                .map(|_| session(&setting, cfg))
                .collect::<Result<Vec<_>>>()?;
            for (a, &n) in agents.iter().enumerate() {
                let sess = &mut all[..if independent { n } else { 1 }];
                for t in 0..cfg.targets {
                    let mut sensors = sensors(&setting, t, n, cfg);
                    let starts = starts(&setting, t, n, cfg);
                    let ball = &setting.targets[t];
                    acc[a].4 += flight(&starts, ball);
                    let mut team = Team::new(sess, &starts)?;
                    let hit = run_trial(
                        &mut team,
                        ball,
                        cfg.dt,
                        cfg.horizon,
                        &mut sensors,
                        &mut |_, _| {},
                    )?;
                    acc[a].0 += 1;
                    if let Some(time) = hit {
                        acc[a].1 += 1;
                        acc[a].2 += time;
                    }
                    tick();
                }
                let mut team = Team::new(sess, &starts(&setting, 0, n, cfg))?;
                for _ in 0..(metric_time / cfg.dt).round() as u64 {
                    team.round()?;
                }
                acc[a].3 += team.metric() / cfg.gmms as f64;
            }
        }
        for (&n, (trials, successes, sum, metric, flights)) in agents.iter().zip(acc) {
            rows.push(Row {
                dims: d,
                agents: n,
                trials,
                successes,
                mean_time_s: if successes > 0 {
                    sum / successes as f64
                } else {
                    f64::NAN
                },
                metric,
                flight_s: flights / trials as f64,
            });
        }
    }
    Ok(rows)
}

/// The straight flight at u_max from the nearest of `starts` into `ball`, s.
fn flight(starts: &[Vec<f64>], ball: &Ball) -> f64 {
    let gap = |x: &Vec<f64>| super::detection::dist2(x, &ball.centre).sqrt() - ball.radius;
    starts
        .iter()
        .map(gap)
        .fold(f64::INFINITY, f64::min)
        .max(0.0)
        / U_MAX
}

/// The table as CSV: dims,agents,trials,successes,mean_time_s (NaN when none succeeded).
pub fn csv(rows: &[Row]) -> String {
    let mut s = String::from("dims,agents,trials,successes,mean_time_s\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{:.3}\n",
            r.dims, r.agents, r.trials, r.successes, r.mean_time_s
        ));
    }
    s
}

/// The one-agent row of `r`'s dimension, if the table has one.
fn solo<'a>(rows: &'a [Row], r: &Row) -> Option<&'a Row> {
    rows.iter().find(|s| s.dims == r.dims && s.agents == 1)
}

/// The table as markdown, with the speed-up over one agent (on the mean that counts a miss
/// as the horizon) and that speed-up per agent (1 is a perfect 1/N).
pub fn markdown(rows: &[Row], horizon: f64, metric_time: f64) -> String {
    let mut s = format!(
        "| d | agents | trials | successes | mean time (s) | mean, a miss = horizon (s) | speed-up over 1 agent | per agent | metric after {metric_time} s | straight flight from the nearest start (s) |\n|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        let (up, per) = solo(rows, r).map_or(("-".into(), "-".into()), |one| {
            let x = one.censored(horizon) / r.censored(horizon);
            (format!("{x:.2}"), format!("{:.2}", x / r.agents as f64))
        });
        let mean = if r.mean_time_s.is_finite() {
            format!("{:.1}", r.mean_time_s)
        } else {
            "-".into()
        };
        let metric = if r.metric.is_finite() {
            format!("{:.3e}", r.metric)
        } else {
            "-".into()
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {mean} | {:.1} | {up} | {per} | {metric} | {:.1} |\n",
            r.dims,
            r.agents,
            r.trials,
            r.successes,
            r.censored(horizon),
            r.flight_s,
        ));
    }
    s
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
    fn a_seeded_team_study_gives_the_same_table_twice() {
        let cfg = tiny();
        let a = table(&[2, 3], &[1, 2, 4], &cfg, 20.0, false, &mut || {}).unwrap();
        let b = table(&[2, 3], &[1, 2, 4], &cfg, 20.0, false, &mut || {}).unwrap();
        assert_eq!(a.len(), 6);
        // bitwise: NaN != NaN, so compare the printed rows
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        assert!(a.iter().all(|r| r.trials == 6 && r.successes <= 6));
        assert!(a.iter().all(|r| r.metric.is_finite() && r.metric > 0.0));
        let other = table(
            &[2],
            &[2],
            &Config { seed: 43, ..cfg },
            20.0,
            false,
            &mut || {},
        )
        .unwrap();
        assert_ne!(format!("{:?}", a[1]), format!("{:?}", other[0]));
        // Each agent on its own session: one agent is the same, two are not a team.
        let alone = table(&[2], &[1, 2], &cfg, 20.0, true, &mut || {}).unwrap();
        assert_eq!(format!("{:?}", alone[0]), format!("{:?}", a[0]));
        assert!(alone[1].metric.is_nan() && alone[1].trials == 6);
        assert!(csv(&a).starts_with("dims,agents,trials,successes,mean_time_s\n2,1,6,"));
    }

    /// One agent on the session model is the detection study's ergodic strategy: the same
    /// detection time, trial by trial, bit for bit (same spec, W-hat, start and sensor).
    #[test]
    fn one_agent_is_the_detection_studys_ergodic_strategy() {
        let cfg = Config {
            p_detect: 0.5,
            ..tiny()
        };
        for d in [2, 3] {
            for g in 0..cfg.gmms {
                let mut setting = Setting::new(d, g, &cfg, TABLE_VOLUME, cfg.targets).unwrap();
                let mut sess = session(&setting, &cfg).unwrap();
                let mut hits = Vec::new();
                for t in 0..cfg.targets {
                    let ball = setting.targets[t].clone();
                    let mut s = sensors(&setting, t, 1, &cfg);
                    let mut team = Team::new(
                        std::slice::from_mut(&mut sess),
                        &starts(&setting, t, 1, &cfg),
                    )
                    .unwrap();
                    let mine = run_trial(
                        &mut team,
                        &ball,
                        cfg.dt,
                        cfg.horizon,
                        &mut s,
                        &mut |_, _| {},
                    )
                    .unwrap();
                    let mut sensor = setting.sensor(t, &cfg);
                    let mut m = setting.mover(sim::Strategy::Ergodic, t, &cfg).unwrap();
                    let theirs = sim::run_trial(
                        &mut *m,
                        &ball,
                        cfg.dt,
                        cfg.horizon,
                        &mut sensor,
                        &mut |_| {},
                    )
                    .unwrap();
                    assert_eq!(
                        mine.map(f64::to_bits),
                        theirs.map(f64::to_bits),
                        "{d}D {g} {t}"
                    );
                    hits.push(mine);
                }
                assert!(
                    hits.iter().any(Option::is_some),
                    "{d}D mixture {g}: no detection"
                );
            }
        }
    }

    /// The trial ends with the round of the first detection by any agent: its time is the
    /// earliest entry on any agent's path, and that entry lies on the last segment.
    #[test]
    fn a_team_trial_stops_at_the_first_detection_of_any_agent() {
        let cfg = tiny();
        let mut checked = 0;
        for g in 0..cfg.gmms {
            let setting = Setting::new(3, g, &cfg, TABLE_VOLUME, cfg.targets).unwrap();
            let mut sess = session(&setting, &cfg).unwrap();
            for t in 0..cfg.targets {
                let n = 4;
                let ball = &setting.targets[t];
                let starts = starts(&setting, t, n, &cfg);
                for (i, a) in starts.iter().enumerate() {
                    assert!(
                        i == 0 || starts[..i].iter().all(|b| b != a),
                        "starts repeat"
                    );
                }
                let mut paths = vec![Vec::new(); n];
                let mut team = Team::new(std::slice::from_mut(&mut sess), &starts).unwrap();
                let mut s = sensors(&setting, t, n, &cfg);
                let hit = run_trial(&mut team, ball, cfg.dt, cfg.horizon, &mut s, &mut |i, x| {
                    paths[i].push(x.to_vec())
                })
                .unwrap();
                let len = paths[0].len();
                assert!(paths.iter().all(|p| p.len() == len), "agents out of step");
                assert_eq!(paths[0][0], sim::start(3));
                let first: Vec<Option<f64>> = paths
                    .iter()
                    .map(|p| {
                        super::super::detection::detect_on_path(
                            p,
                            ball,
                            cfg.dt,
                            f64::INFINITY,
                            &mut Sensor::new(1.0, 0),
                        )
                    })
                    .collect();
                let earliest = first
                    .iter()
                    .flatten()
                    .copied()
                    .fold(f64::INFINITY, f64::min);
                match hit {
                    Some(time) => {
                        assert_eq!(time.to_bits(), earliest.to_bits(), "{first:?}");
                        // ... found in the last round: no agent entered before it
                        let round = (len - 1) as f64 * cfg.dt;
                        assert!(time == 0.0 || (time > round - cfg.dt && time <= round));
                        checked += 1;
                    }
                    None => {
                        assert!(first.iter().all(Option::is_none), "{first:?}");
                        assert_eq!(len as f64 - 1.0, (cfg.horizon / cfg.dt).ceil());
                    }
                }
            }
        }
        assert!(checked > 0, "no trial detected its target");
    }
}
