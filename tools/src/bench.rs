//! `ergodic bench`: the paper's Table II and Fig. 4, and the project's speed targets, measured
//! here with the TT controller and the dense one in the same run (`peers`, beside the
//! authors' library, is in bench_peers.rs).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Subcommand;
use ergodic_engine::control::{
    Controller, DenseController, Motion, TtController, TtControllerOptions, WUpdate,
};
use ergodic_engine::density::{Density, Gmm};
use ergodic_engine::rng::Rng;
use ergodic_engine::spectral::{CosineBasis, Domain, lambda_tt};

use crate::bench_kit::{
    StepTimes, fmt_s, fmt_times, paper_options, preprocess, seeds_for, time_steps, write_csv,
};
use crate::progress;

/// Mean and median seconds per step after a warm-up of up to 50 steps (Table II, Fig. 4).
fn mean_median(c: &mut dyn Controller, x0: &[f64], steps: usize) -> Result<(f64, f64)> {
    let t = time_steps(c, x0, steps.min(50), steps)?;
    Ok((t.mean, t.median))
}

/// Which benchmark.
#[derive(Subcommand)]
pub enum Which {
    /// Table II: d = 5, 6, 7, K = 10, GMMs of 2/4/6 spherical components (variance 0.005)
    /// and uniform; parameters, time per loop with and without TT, preprocessing time.
    Table2 {
        /// CSV output.
        #[arg(long, default_value = "bench-table2.csv")]
        out: PathBuf,
        /// TT control steps timed per case.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
    },
    /// Fig. 4: K = 5, N = 10, a centred Gaussian of variance 0.015; d = 2..20 with TT,
    /// 2..7 dense.
    Scaling {
        /// CSV output.
        #[arg(long, default_value = "bench-scaling.csv")]
        out: PathBuf,
        /// Largest d.
        #[arg(long, default_value_t = 20)]
        max_dim: usize,
        /// TT control steps timed per d.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
    },
    /// The control step of Table II's 6D cases and Fig. 4's 15D case with the TT controller
    /// (fast, reference, splitting and batched W(t) updates) and the dense one, beside the authors'
    /// library (ttpy) when given its CSV (`scripts/ttpy_peer.py`).
    Peers(crate::bench_peers::Peers),
    /// ergodicd's round trip against a bare Zenoh echo, 16 sessions at 100 Hz, memory.
    Roundtrip(crate::bench_net::RoundTrip),
    /// Request/response steps to two daemons through an `ergodic router` on loopback beside
    /// the same steps straight to each daemon, in one run: the router's share.
    Router(crate::bench_router::RouterBench),
    /// What a standby costs a step (sync and async, beside an owner alone) and how long a
    /// takeover takes after the owner is killed, on loopback.
    Standby(crate::bench_standby::StandbyBench),
    /// The echo process of `roundtrip` (started by it).
    #[command(hide = true)]
    Echo(crate::bench_net::Echo),
    /// The project's targets: the 6D insertion spec (8 full-covariance components, K = 10)
    /// and 15D with K = 5.
    Targets {
        /// The 6D spec (the default is relative: run from the repository's root, or name it).
        #[arg(long, default_value = "examples/insertion-6d.toml")]
        spec: PathBuf,
        /// TT control steps timed.
        #[arg(long, default_value_t = 5000)]
        steps: usize,
    },
}

/// Runs one benchmark.
pub fn run(which: Which) -> Result<()> {
    match which {
        Which::Roundtrip(args) => crate::bench_net::roundtrip(&args),
        Which::Router(args) => crate::bench_router::run(&args),
        Which::Standby(args) => crate::bench_standby::run(&args),
        Which::Peers(args) => crate::bench_peers::run(&args),
        Which::Echo(args) => crate::bench_net::echo(&args),
        Which::Table2 { out, steps } => table2(&out, steps),
        Which::Scaling {
            out,
            max_dim,
            steps,
        } => scaling(&out, max_dim, steps),
        Which::Targets { spec, steps } => targets(&spec, steps),
    }
}

/// Runs `steps` closed-loop steps; returns the states observed and the controller's metrics.
fn closed_loop(
    c: &mut dyn Controller,
    x0: &[f64],
    steps: usize,
) -> Result<(Vec<Vec<f64>>, Vec<f64>)> {
    let mut x = x0.to_vec();
    let (mut path, mut metric) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
    for _ in 0..steps {
        path.push(x.clone());
        let s = c.step(&x)?;
        metric.push(s.metric);
        x.copy_from_slice(s.next);
    }
    Ok((path, metric))
}

/// The paper's Table II (with TT): time per loop and preprocessing, seconds.
const PAPER_TABLE2: [(usize, &str, f64, f64); 12] = [
    (5, "gmm2", 2e-3, 0.2),
    (5, "gmm4", 3e-3, 0.87),
    (5, "gmm6", 3.6e-3, 2.4),
    (5, "uniform", 2e-3, 33e-3),
    (6, "gmm2", 3.2e-3, 30e-3),
    (6, "gmm4", 4.6e-3, 1.26),
    (6, "gmm6", 5.4e-3, 3.6),
    (6, "uniform", 3e-3, 40e-3),
    (7, "gmm2", 4.8e-3, 35e-3),
    (7, "gmm4", 6.8e-3, 1.53),
    (7, "gmm6", 7.5e-3, 4.9),
    (7, "uniform", 3.6e-3, 43e-3),
];

fn table2(out: &Path, steps: usize) -> Result<()> {
    let k = 10;
    let nodes = 16;
    let mut csv = String::from(
        "dims,reference,what_params,lambda_params,grad_params,dense_params,tt_step_mean_s,tt_step_median_s,dense_step_mean_s,speedup,preprocess_s,paper_tt_step_s,paper_preprocess_s\n",
    );
    println!(
        "| d | reference | W-hat params (TT) | Lambda params (TT) | grad Phi params | params without TT | step with TT (mean / median) | step without TT | speed-up | preprocessing | paper: step with TT | paper: preprocessing |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let pb = progress::bar(12, "Table II");
    for d in [5, 6, 7] {
        let basis = CosineBasis::new(vec![k; d])?;
        let (lambda, _) = lambda_tt(basis.sizes(), 1e-2, 32)?;
        let motion = Motion::new(Domain::unit(d), 0.1, 0.01)?;
        let x0 = vec![0.5; d];
        for (name, comps) in [("gmm2", 2usize), ("gmm4", 4), ("gmm6", 6), ("uniform", 0)] {
            let mut rng = Rng::new(1000 + d as u64 * 10 + comps as u64);
            let means: Vec<Vec<f64>> = (0..comps)
                .map(|_| (0..d).map(|_| rng.uniform_in(0.2, 0.8)).collect())
                .collect();
            let (what, pre) = if comps == 0 {
                preprocess(&|_: &[f64]| 1.0, &basis, nodes, vec![])?
            } else {
                let g = Gmm::isotropic(vec![1.0 / comps as f64; comps], means.clone(), 0.005)?;
                preprocess(
                    &|y: &[f64]| g.pdf(y),
                    &basis,
                    nodes,
                    seeds_for(&means, nodes),
                )?
            };
            let mut tt = TtController::new(motion.clone(), &basis, what.clone(), &paper_options())?;
            let (tt_mean, tt_med) = mean_median(&mut tt, &x0, steps)?;
            let mut dense = DenseController::new(motion.clone(), &basis, what.to_full(), 8 << 30)?;
            let dense_steps = if d == 7 { 10 } else { 50 };
            let (dense_mean, _) = mean_median(&mut dense, &x0, dense_steps)?;
            let paper = PAPER_TABLE2
                .iter()
                .find(|p| p.0 == d && p.1 == name)
                .map(|p| (p.2, p.3))
                .unwrap_or((f64::NAN, f64::NAN));
            let dense_params = (k as f64).powi(d as i32);
            println!(
                "| {d} | {name} | {} | {} | {} | {dense_params:.0e} | {} / {} | {} | {:.0}x | {} | {} | {} |",
                what.num_params(),
                lambda.num_params(),
                k * d,
                fmt_s(tt_mean),
                fmt_s(tt_med),
                fmt_s(dense_mean),
                dense_mean / tt_mean,
                fmt_s(pre),
                fmt_s(paper.0),
                fmt_s(paper.1)
            );
            csv.push_str(&format!(
                "{d},{name},{},{},{},{dense_params},{tt_mean:e},{tt_med:e},{dense_mean:e},{:.2},{pre:e},{:e},{:e}\n",
                what.num_params(),
                lambda.num_params(),
                k * d,
                dense_mean / tt_mean,
                paper.0,
                paper.1
            ));
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    write_csv(out, &csv)
}

fn scaling(out: &Path, max_dim: usize, steps: usize) -> Result<()> {
    let k = 5;
    let nodes = 10;
    let mut csv = String::from(
        "dims,what_params,what_max_rank,w_max_rank,preprocess_s,tt_step_mean_s,tt_step_median_s,dense_step_mean_s\n",
    );
    println!(
        "| d | W-hat params | W-hat max rank | W(t) max rank (cap) | preprocessing | step with TT (mean / median) | step without TT |"
    );
    println!("|---|---|---|---|---|---|---|");
    let pb = progress::bar((max_dim.max(2) - 1) as u64, "Fig. 4 scaling");
    // (d, preprocessing, TT median step, dense mean step) for the plots
    let mut rows: Vec<[f64; 4]> = Vec::new();
    for d in 2..=max_dim.max(2) {
        let basis = CosineBasis::new(vec![k; d])?;
        let g = Gmm::isotropic(vec![1.0], vec![vec![0.5; d]], 0.015)?;
        let (what, pre) = preprocess(
            &|y: &[f64]| g.pdf(y),
            &basis,
            nodes,
            seeds_for(&[vec![0.5; d]], nodes),
        )?;
        let motion = Motion::new(Domain::unit(d), 0.1, 0.01)?;
        let x0: Vec<f64> = (0..d).map(|i| 0.3 + 0.4 * (i % 2) as f64).collect();
        let mut tt = TtController::new(motion.clone(), &basis, what.clone(), &paper_options())?;
        let (tt_mean, tt_med) = mean_median(&mut tt, &x0, steps)?;
        let w_rank = tt.w_ranks().into_iter().max().unwrap_or(1);
        let dense_mean = if d <= 7 {
            let mut dense = DenseController::new(motion, &basis, what.to_full(), 8 << 30)?;
            mean_median(&mut dense, &x0, if d == 7 { 50 } else { 200 })?.0
        } else {
            f64::NAN
        };
        let dense_txt = if dense_mean.is_nan() {
            "-".to_string()
        } else {
            fmt_s(dense_mean)
        };
        println!(
            "| {d} | {} | {} | {} ({}) | {} | {} / {} | {dense_txt} |",
            what.num_params(),
            what.max_rank(),
            w_rank,
            tt.w_max_rank(),
            fmt_s(pre),
            fmt_s(tt_mean),
            fmt_s(tt_med)
        );
        csv.push_str(&format!(
            "{d},{},{},{w_rank},{pre:e},{tt_mean:e},{tt_med:e},{dense_mean:e}\n",
            what.num_params(),
            what.max_rank()
        ));
        rows.push([d as f64, pre, tt_med, dense_mean]);
        pb.inc(1);
    }
    pb.finish_and_clear();
    write_csv(out, &csv)?;
    let png = |suffix: &str| {
        out.with_file_name(format!(
            "{}-{suffix}.png",
            out.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        ))
    };
    use crate::plot::{Series, lines};
    let col = |c: usize| -> Vec<(f64, f64)> { rows.iter().map(|r| (r[0], r[c])).collect() };
    lines(
        &png("step"),
        "Time per control step (K = 5)",
        "d",
        "seconds",
        &[
            Series {
                label: "with TT (median)".into(),
                points: col(2),
            },
            Series {
                label: "without TT (dense)".into(),
                points: col(3),
            },
        ],
        true,
    )?;
    lines(
        &png("preprocess"),
        "Computing W-hat (K = 5, N = 10)",
        "d",
        "seconds",
        &[Series {
            label: "TT cross, method 2".into(),
            points: col(1),
        }],
        false,
    )?;
    println!(
        "plots written to {} and {}",
        png("step").display(),
        png("preprocess").display()
    );
    Ok(())
}

fn targets(spec_path: &Path, steps: usize) -> Result<()> {
    use ergodic_engine::preprocess::{
        dense_controller, preprocess as spec_preprocess, tt_controller,
    };
    let spec = crate::specfile::load(spec_path)?;
    let mut best = f64::INFINITY;
    let mut pre = None;
    for _ in 0..5 {
        let p = spec_preprocess(&spec)?;
        best = best.min(p.elapsed.as_secs_f64());
        pre = Some(p);
    }
    let pre = pre.context("no preprocessing run")?;
    let mut tt = tt_controller(&spec, pre.what.clone())?;
    let tt_t = time_steps(&mut tt, &spec.x0, steps.min(50), steps)?;
    let mut dense = dense_controller(&spec, 8 << 30)?;
    let dense_t = time_steps(&mut dense, &spec.x0, 50, 200)?;
    println!(
        "| case | preprocessing (best of 5) | step with TT (mean / median / p99 / max) | dense step (mean / median / p99 / max) | speed-up (median) | W-hat ranks | W(t) cap |"
    );
    println!("|---|---|---|---|---|---|---|");
    println!(
        "| {} (d = {}, K = {:?}) | {} | {} / {} | {} / {} | {:.0}x | {:?} | {} |",
        spec_path.display(),
        spec.basis.dim(),
        spec.basis.sizes()[0],
        fmt_s(best),
        fmt_s(tt_t.mean),
        fmt_times(&tt_t),
        fmt_s(dense_t.mean),
        fmt_times(&dense_t),
        dense_t.median / tt_t.median,
        pre.what.ranks(),
        tt.w_max_rank()
    );
    // 15D, K = 5: no dense reference exists (5^15 coefficients); an 8-component mixture.
    let d = 15;
    let basis = CosineBasis::new(vec![5; d])?;
    let mut rng = Rng::new(15);
    let means: Vec<Vec<f64>> = (0..8)
        .map(|_| (0..d).map(|_| rng.uniform_in(0.3, 0.7)).collect())
        .collect();
    let g = Gmm::isotropic(vec![1.0 / 8.0; 8], means.clone(), 0.01)?;
    let (what, pre15) = preprocess(&|y: &[f64]| g.pdf(y), &basis, 10, seeds_for(&means, 10))?;
    let mut tt15 = TtController::new(
        Motion::new(Domain::unit(d), 0.1, 0.01)?,
        &basis,
        what.clone(),
        &TtControllerOptions::default(),
    )?;
    let t15 = time_steps(&mut tt15, &vec![0.5; d], steps.min(50), steps)?;
    println!(
        "| 15D, K = 5, 8 spherical components | {} | {} / {} | - | - | {:?} | {} |",
        fmt_s(pre15),
        fmt_s(t15.mean),
        fmt_times(&t15),
        what.ranks(),
        tt15.w_max_rank()
    );
    // The W(t) update and the metric's schedule, on the 6D spec and on the 15D case.
    println!(
        "\n| case | update | metric_every | step (mean / median / p99 / max) | median against the reference update's |"
    );
    println!("|---|---|---|---|---|");
    schedule_rows(
        &spec_path.display().to_string(),
        &spec.x0,
        steps,
        |update, every| {
            let mut s2 = spec.clone();
            s2.update = update;
            s2.metric_every = every;
            Ok(tt_controller(&s2, pre.what.clone())?)
        },
    )?;
    schedule_rows(
        "15D, K = 5, 8 spherical components",
        &vec![0.5; d],
        steps,
        |update, metric_every| {
            let opts = TtControllerOptions {
                update,
                metric_every,
                ..TtControllerOptions::default()
            };
            let motion = Motion::new(Domain::unit(d), 0.1, 0.01)?;
            Ok(TtController::new(motion, &basis, what.clone(), &opts)?)
        },
    )?;
    // Quality: the true metric (full tensors, exact Lambda) of TT paths at several caps against
    // the dense controller's own path, each run `steps` steps from x0.
    let mut dense_run = dense_controller(&spec, 8 << 30)?;
    let dense_curve = closed_loop(&mut dense_run, &spec.x0, steps)?.1;
    let tail =
        |v: &[f64]| v[v.len() - v.len() / 10..].iter().sum::<f64>() / (v.len() / 10).max(1) as f64;
    let dense_tail = tail(&dense_curve);
    println!(
        "\n| W(t) cap | update | step (median / p99 / max) | TT path's true metric, last 10 % of {steps} steps | dense controller's | ratio | TT's own (rounded) metric |"
    );
    println!("|---|---|---|---|---|---|---|");
    let default_cap = tt.w_max_rank();
    let rows = [4, default_cap, 16].into_iter().flat_map(|cap| {
        [WUpdate::Fast, WUpdate::Splitting, WUpdate::Batched].map(|update| (cap, update))
    });
    for (cap, update) in rows {
        let mut s2 = spec.clone();
        s2.w_max_rank = Some(cap);
        s2.update = update;
        let t_cap: StepTimes = time_steps(
            &mut tt_controller(&s2, pre.what.clone())?,
            &spec.x0,
            steps.min(50),
            steps,
        )?;
        let mut t = tt_controller(&s2, pre.what.clone())?;
        let (path, own) = closed_loop(&mut t, &spec.x0, steps)?;
        let mut judge = dense_controller(&spec, 8 << 30)?;
        let mut truth = Vec::with_capacity(path.len());
        for x in &path {
            truth.push(judge.step(x)?.metric);
        }
        let tt_tail = tail(&truth);
        println!(
            "| {cap} | {update:?} | {} | {tt_tail:.3e} | {dense_tail:.3e} | {:.2} | {:.3e} |",
            fmt_times(&t_cap),
            tt_tail / dense_tail,
            tail(&own)
        );
    }
    println!();
    Ok(())
}

/// One row per update and metric schedule compared (the reference update, then the fast,
/// splitting and batched ones, each also with the metric every 10 steps): the step of the
/// controller `make` builds for it, and its median against the first row's.
fn schedule_rows(
    case: &str,
    x0: &[f64],
    steps: usize,
    make: impl Fn(WUpdate, u32) -> Result<TtController>,
) -> Result<()> {
    let mut base = None;
    for (update, every) in [
        (WUpdate::Reference, 1),
        (WUpdate::Fast, 1),
        (WUpdate::Fast, 10),
        (WUpdate::Splitting, 1),
        (WUpdate::Splitting, 10),
        (WUpdate::Batched, 1),
        (WUpdate::Batched, 10),
    ] {
        let t = time_steps(&mut make(update, every)?, x0, steps.min(50), steps)?;
        let base = *base.get_or_insert(t.median);
        println!(
            "| {case} | {update:?} | {every} | {} / {} | {:.2}x faster |",
            fmt_s(t.mean),
            fmt_times(&t),
            base / t.median
        );
    }
    Ok(())
}
