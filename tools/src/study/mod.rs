//! `ergodic study`: the paper's simulated studies, run here. `detection` is section VI-A:
//! Table III (four search strategies, time to find a target), Fig. 5 (example paths) and
//! Fig. 6 (cumulative average time over resets), and the same past 3D and with a sensor
//! that misses.
//!
//! The simulation is in [`sim`] (references, trials, tables), [`strategies`] (the four
//! point masses) and [`detection`] (balls, segment entry, the sensor); this file is the
//! command line around them.

pub mod agents;
pub mod belief;
pub mod detection;
pub mod dynamics;
pub mod hedac;
pub mod plots;
pub mod sim;
pub mod strategies;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Subcommand;

use crate::progress;
use sim::{Config, Row, Strategy};

/// Which study.
#[derive(Subcommand)]
pub enum Which {
    /// Section VI-A: Table III (ergodic, sampling, spiral, ellipsoidal spirals), and with
    /// --plots Fig. 5 (example paths, 2D) and Fig. 6 (resets, 3D).
    Detection(DetectionArgs),
    /// Teams: N agents sharing one session (one W(t)) on the detection study's settings,
    /// time to detection and the metric against N.
    Agents(AgentsArgs),
    /// First- against second-order agents at the same speed limit (the metric against
    /// time, the paths), and the damping sweep behind `damping`'s default.
    Dynamics(dynamics::DynamicsArgs),
}

/// Options of `ergodic study detection`.
#[derive(clap::Args)]
pub struct DetectionArgs {
    /// Dimensions to run (spirals only in 2 and 3; above, ergodic against sampling).
    #[arg(long, value_delimiter = ',', default_value = "2,3")]
    dims: Vec<usize>,
    /// Reference mixtures per dimension.
    #[arg(long, default_value_t = 10)]
    gmms: usize,
    /// Targets per mixture.
    #[arg(long, default_value_t = 10)]
    targets: usize,
    /// Seed of every draw (mixtures, targets, samples, sensor).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write Table III as CSV: dims,strategy,trials,successes,mean_time_s.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Time step of every strategy, s.
    #[arg(long, default_value_t = 0.1)]
    dt: f64,
    /// Longest trial, s.
    #[arg(long, default_value_t = 1000.0)]
    horizon: f64,
    /// Probability that entering the target detects it (each entry independently).
    #[arg(long, default_value_t = 1.0)]
    detect_p: f64,
    /// Spacing of the spirals' passes; default: the widest that leaves no point of the
    /// swept region farther than the target's radius from the path (2 r in 2D, r sqrt 2 in 3D).
    #[arg(long)]
    pitch: Option<f64>,
    /// Extent of each ellipsoidal spiral, in standard deviations of its component.
    #[arg(long, default_value_t = 2.0)]
    sweep_sd: f64,
    /// Cosines per axis of the ergodic controller; default 10 up to 3D, 6 up to 6D, 4 above.
    #[arg(long)]
    k: Option<usize>,
    /// Rank cap of the ergodic controller's W(t); default K up to 3D (exact), the engine's
    /// d + 2 above.
    #[arg(long)]
    w_rank: Option<usize>,
    /// Also draw Fig. 5 (fig5-paths-2d.png) and Fig. 6 (fig6-resets-3d.png) into this folder.
    #[arg(long)]
    plots: Option<PathBuf>,
    /// Attempts per curve in Fig. 6.
    #[arg(long, default_value_t = 30)]
    resets: usize,
    /// Also run ergodic_belief: the ergodic controller on a belief that folds in each
    /// stretch of path the sensor swept without a detection (negative information).
    #[arg(long)]
    belief: bool,
    /// ergodic_belief's footprint width as a multiple of the default (the tube one entry
    /// rules out); to measure what the footprint costs.
    #[arg(long, default_value_t = 1.0)]
    look_sigma: f64,
    /// ergodic_belief's steps per look instead of the default (a stretch the width of the
    /// tube); each look's probability keeps a stretch's 1 - p.
    #[arg(long)]
    look_every: Option<usize>,
    /// Run only these strategies (by their CSV names, e.g. ergodic,ergodic_belief); the rows
    /// are those the full table prints.
    #[arg(long, value_delimiter = ',')]
    strategies: Option<Vec<String>>,
}

/// Runs one study.
pub fn run(which: Which) -> Result<()> {
    match which {
        Which::Detection(a) => detection(a),
        Which::Agents(a) => agents(a),
        Which::Dynamics(a) => dynamics::study(a),
    }
}

/// The paper's Table III: (dims, strategy, successes of 100, mean time s).
const PAPER: [(usize, Strategy, usize, f64); 8] = [
    (2, Strategy::Ergodic, 100, 66.9),
    (2, Strategy::Sampling, 96, 106.8),
    (2, Strategy::Spiral, 100, 122.9),
    (2, Strategy::Ellipsoidal, 98, 155.4),
    (3, Strategy::Ergodic, 100, 84.7),
    (3, Strategy::Sampling, 92, 141.4),
    (3, Strategy::Spiral, 98, 292.3),
    (3, Strategy::Ellipsoidal, 95, 247.5),
];

/// Table III as markdown, the paper's values beside ours where it has them. The mean over
/// successes (the paper's column) favours a strategy that gives up on the hard targets, so
/// a second mean counts each miss as the whole horizon.
pub fn markdown(rows: &[Row], horizon: f64) -> String {
    let mut s = String::from(
        "| d | strategy | trials | successes | mean time (s) | mean, a miss = horizon (s) | paper: successes | paper: mean time (s) |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let paper = PAPER
            .iter()
            .find(|p| p.0 == r.dims && p.1 == r.strategy)
            .map_or(("-".into(), "-".into()), |p| {
                (format!("{}/100", p.2), format!("{:.1}", p.3))
            });
        let found = if r.successes > 0 {
            r.mean_time_s * r.successes as f64
        } else {
            0.0
        };
        let censored = (found + (r.trials - r.successes) as f64 * horizon) / r.trials as f64;
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.1} | {} | {} |\n",
            r.dims,
            r.strategy.name(),
            r.trials,
            r.successes,
            fmt_time(r.mean_time_s),
            censored,
            paper.0,
            paper.1
        ));
    }
    s
}

fn fmt_time(t: f64) -> String {
    if t.is_finite() {
        format!("{t:.1}")
    } else {
        "-".into()
    }
}

/// Table III as CSV (mean_time_s is NaN when no trial succeeded).
pub fn csv(rows: &[Row]) -> String {
    let mut s = String::from("dims,strategy,trials,successes,mean_time_s\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{:.3}\n",
            r.dims,
            r.strategy.name(),
            r.trials,
            r.successes,
            r.mean_time_s
        ));
    }
    s
}

fn detection(a: DetectionArgs) -> Result<()> {
    let cfg = Config {
        gmms: a.gmms,
        targets: a.targets,
        seed: a.seed,
        dt: a.dt,
        horizon: a.horizon,
        p_detect: a.detect_p,
        pitch: a.pitch,
        sweep_sd: a.sweep_sd,
        k: a.k,
        w_rank: a.w_rank,
        belief: a.belief,
        look_sigma: a.look_sigma,
        look_every: a.look_every,
        only: a
            .strategies
            .as_ref()
            .map(|names| {
                names
                    .iter()
                    .map(|n| {
                        Strategy::from_name(n).ok_or_else(|| {
                            anyhow::anyhow!(
                                "--strategies: {n:?} is not a strategy (ergodic, ergodic_belief, \
                                 sampling, spiral, ellipsoidal, hedac)"
                            )
                        })
                    })
                    .collect::<Result<Vec<_>>>()
                    .map(|list| sim::Strategies::of(&list))
            })
            .transpose()?,
    };
    cfg.check()?;
    for &d in &a.dims {
        if !(2..=ergodic_engine::spec::limits::MAX_DIM).contains(&d) {
            anyhow::bail!(
                "--dims: {d} is out of range 2..={}",
                ergodic_engine::spec::limits::MAX_DIM
            );
        }
    }
    println!(
        "detection study: {} mixtures x {} targets per strategy and dimension, seed {}, dt {} s, horizon {} s, u_max {}, detection probability {}",
        cfg.gmms,
        cfg.targets,
        cfg.seed,
        cfg.dt,
        cfg.horizon,
        sim::U_MAX,
        cfg.p_detect
    );
    let total: usize = a
        .dims
        .iter()
        .map(|&d| sim::strategies(d, &cfg).len() * cfg.gmms * cfg.targets)
        .sum();
    let pb = progress::bar(total as u64, "Table III trials");
    let t0 = Instant::now();
    let mut prep: Vec<(usize, f64)> = Vec::new();
    let rows = sim::table(&a.dims, &cfg, &mut || pb.inc(1), &mut |d, s| {
        prep.push((d, s))
    })?;
    pb.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    println!();
    print!("{}", markdown(&rows, cfg.horizon));
    println!();
    for &d in &a.dims {
        let p: Vec<f64> = prep.iter().filter(|x| x.0 == d).map(|x| x.1).collect();
        println!(
            "{d}D: K = {} per axis, preprocessing {:.1} ms per mixture on average",
            cfg.k.unwrap_or_else(|| sim::default_k(d)),
            1e3 * p.iter().sum::<f64>() / p.len().max(1) as f64
        );
    }
    println!("Table III wall time: {wall:.1} s");
    if let Some(out) = &a.out {
        std::fs::write(out, csv(&rows))
            .with_context(|| format!("cannot write {}", out.display()))?;
        println!("written to {}", out.display());
    }
    if let Some(dir) = &a.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let (setting, paths) = sim::examples(&cfg)?;
        let fig5 = dir.join("fig5-paths-2d.png");
        plots::examples(
            &fig5,
            &setting.gmm,
            &setting.targets[0],
            &sim::start(2),
            &paths,
        )?;
        println!("Fig. 5 written to {}", fig5.display());
        let strategies = [Strategy::Ergodic, Strategy::Sampling, Strategy::Spiral];
        let pb = progress::bar((cfg.gmms * strategies.len()) as u64, "Fig. 6 resets");
        let t1 = Instant::now();
        let (curves, direct) = sim::resets(3, &strategies, &cfg, a.resets, &mut || pb.inc(1))?;
        pb.finish_and_clear();
        let fig6 = dir.join("fig6-resets-3d.png");
        plots::resets(
            &fig6,
            &format!(
                "Cumulative average time to a target of 1 % of the box, 3D ({} mixtures, {} attempts)",
                cfg.gmms, a.resets
            ),
            &curves,
        )?;
        println!(
            "\n| strategy | T_c / c after 1 attempt | after {} | after {} (mean of {} mixtures, s) |",
            a.resets / 2,
            a.resets,
            cfg.gmms
        );
        println!("|---|---|---|---|");
        for (s, cs) in &curves {
            let at = |k: usize| {
                cs.iter().filter_map(|c| c.get(k).copied()).sum::<f64>() / cs.len().max(1) as f64
            };
            println!(
                "| {} | {:.1} | {:.1} | {:.1} |",
                s.name(),
                at(0),
                at(a.resets / 2 - 1),
                at(a.resets - 1)
            );
        }
        println!(
            "| straight flight from the start | {:.1} | | |",
            direct.iter().sum::<f64>() / direct.len().max(1) as f64
        );
        println!(
            "Fig. 6 written to {} ({:.1} s)",
            fig6.display(),
            t1.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// Options of `ergodic study agents`.
#[derive(clap::Args)]
pub struct AgentsArgs {
    /// Team sizes to run.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8")]
    agents: Vec<usize>,
    /// Dimensions to run.
    #[arg(long, value_delimiter = ',', default_value = "3,6")]
    dims: Vec<usize>,
    /// Reference mixtures per dimension.
    #[arg(long, default_value_t = 10)]
    gmms: usize,
    /// Targets per mixture.
    #[arg(long, default_value_t = 10)]
    targets: usize,
    /// Seed of every draw (mixtures, targets, starts, sensors).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the table as CSV: dims,agents,trials,successes,mean_time_s.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Draw time to detection and the metric against N into this PNG.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Time step, s (each agent steps once per dt).
    #[arg(long, default_value_t = 0.1)]
    dt: f64,
    /// Longest trial, s.
    #[arg(long, default_value_t = 1000.0)]
    horizon: f64,
    /// Probability that an agent entering the target detects it (each entry independently).
    #[arg(long, default_value_t = 1.0)]
    detect_p: f64,
    /// The metric column: the team's metric after this many seconds, without a target.
    #[arg(long, default_value_t = 100.0)]
    metric_time: f64,
    /// Cosines per axis; default as the detection study (10 up to 3D, 6 up to 6D, 4 above).
    #[arg(long)]
    k: Option<usize>,
    /// Rank cap of the team's W(t); default as the detection study (K up to 3D, d + 2 above).
    #[arg(long)]
    w_rank: Option<usize>,
    /// No team: each agent on a session of its own (same starts and sensors), to compare.
    #[arg(long)]
    independent: bool,
}

fn agents(a: AgentsArgs) -> Result<()> {
    let cfg = Config {
        gmms: a.gmms,
        targets: a.targets,
        seed: a.seed,
        dt: a.dt,
        horizon: a.horizon,
        p_detect: a.detect_p,
        k: a.k,
        w_rank: a.w_rank,
        ..Config::default()
    };
    cfg.check()?;
    if !(a.metric_time.is_finite() && a.metric_time > 0.0) {
        anyhow::bail!("--metric-time = {}: must be finite and > 0", a.metric_time);
    }
    for &d in &a.dims {
        if !(2..=ergodic_engine::spec::limits::MAX_DIM).contains(&d) {
            anyhow::bail!(
                "--dims: {d} is out of range 2..={}",
                ergodic_engine::spec::limits::MAX_DIM
            );
        }
    }
    let sharing = if a.independent {
        "each agent on its own session"
    } else {
        "one session per mixture shared by the team"
    };
    println!(
        "team study: {} mixtures x {} targets per team size and dimension, seed {}, dt {} s, horizon {} s, u_max {}, detection probability {}; in-process on the session model ({sharing}, reset per trial)",
        cfg.gmms,
        cfg.targets,
        cfg.seed,
        cfg.dt,
        cfg.horizon,
        sim::U_MAX,
        cfg.p_detect
    );
    let total = a.dims.len() * a.agents.len() * cfg.gmms * cfg.targets;
    let pb = progress::bar(total as u64, "team trials");
    let t0 = Instant::now();
    let rows = agents::table(
        &a.dims,
        &a.agents,
        &cfg,
        a.metric_time,
        a.independent,
        &mut || pb.inc(1),
    )?;
    pb.finish_and_clear();
    println!();
    print!("{}", agents::markdown(&rows, cfg.horizon, a.metric_time));
    println!("\nwall time: {:.1} s", t0.elapsed().as_secs_f64());
    if let Some(out) = &a.out {
        std::fs::write(out, agents::csv(&rows))
            .with_context(|| format!("cannot write {}", out.display()))?;
        println!("written to {}", out.display());
    }
    if let Some(png) = &a.plot {
        agents::plot::plot(png, &rows, cfg.horizon, a.metric_time)?;
        println!("plot written to {}", png.display());
    }
    Ok(())
}
