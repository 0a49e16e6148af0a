//! What the benchmarks share: timing closed-loop steps (mean, median, p99, max), W-hat by
//! method 2 at the paper's tolerance, the paper's controller options, formatting and CSV
//! output. Its own file so that `bench` and `bench_peers` both use it without using each
//! other.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use ergodic_engine::control::{Controller, TtControllerOptions};
use ergodic_engine::spectral::{CosineBasis, method2_quadrature};
use ergodic_engine::tt::{CrossOptions, TensorTrain};

/// Seconds per step over the timed steps of one closed loop.
#[derive(Debug, Clone, Copy)]
pub struct StepTimes {
    pub mean: f64,
    pub median: f64,
    /// The 99th percentile (nearest rank).
    pub p99: f64,
    pub max: f64,
}

impl StepTimes {
    /// Summary of the per-step times `t` (seconds), which it sorts.
    pub fn of(t: &mut [f64]) -> Self {
        if t.is_empty() {
            return Self {
                mean: f64::NAN,
                median: f64::NAN,
                p99: f64::NAN,
                max: f64::NAN,
            };
        }
        let mean = t.iter().sum::<f64>() / t.len() as f64;
        t.sort_by(f64::total_cmp);
        let rank = ((t.len() as f64 * 0.99).ceil() as usize).clamp(1, t.len());
        Self {
            mean,
            median: t[t.len() / 2],
            p99: t[rank - 1],
            max: t[t.len() - 1],
        }
    }
}

/// Times `steps` closed-loop steps (each commanded point fed back as the next state) after
/// `warmup` untimed ones.
pub fn time_steps(
    c: &mut dyn Controller,
    x0: &[f64],
    warmup: usize,
    steps: usize,
) -> Result<StepTimes> {
    let mut x = x0.to_vec();
    for _ in 0..warmup {
        let s = c.step(&x)?;
        x.copy_from_slice(s.next);
    }
    let mut t = Vec::with_capacity(steps);
    for _ in 0..steps {
        let t0 = Instant::now();
        let s = c.step(&x)?;
        t.push(t0.elapsed().as_secs_f64());
        x.copy_from_slice(s.next);
    }
    Ok(StepTimes::of(&mut t))
}

/// W-hat by method 2 (cross at 1e-2, as in the paper) and the time it took.
pub fn preprocess(
    pdf: &(dyn Fn(&[f64]) -> f64 + Sync),
    basis: &CosineBasis,
    nodes: usize,
    seeds: Vec<Vec<usize>>,
) -> Result<(TensorTrain, f64)> {
    let opts = CrossOptions {
        tolerance: 1e-2,
        seeds,
        ..CrossOptions::default()
    };
    let t0 = Instant::now();
    let (what, _) = method2_quadrature(pdf, basis, nodes, &opts)?;
    Ok((what, t0.elapsed().as_secs_f64()))
}

/// Cross seeds: the quadrature node nearest each mixture mean, per axis.
pub fn seeds_for(means: &[Vec<f64>], nodes: usize) -> Vec<Vec<usize>> {
    let (x, _) = ergodic_engine::spectral::gauss_legendre_unit(nodes);
    means
        .iter()
        .map(|m| {
            m.iter()
                .map(|&v| {
                    (0..nodes)
                        .min_by(|&a, &b| (x[a] - v).abs().total_cmp(&(x[b] - v).abs()))
                        .unwrap_or(0)
                })
                .collect()
        })
        .collect()
}

/// Controller options of the paper's benchmarks: every TT approximation at 1e-2.
pub fn paper_options() -> TtControllerOptions {
    TtControllerOptions {
        lambda_tolerance: 1e-2,
        ..TtControllerOptions::default()
    }
}

/// Seconds in the unit that reads best (s, ms, us).
pub fn fmt_s(v: f64) -> String {
    if v.is_nan() {
        "-".to_string()
    } else if v >= 1.0 {
        format!("{v:.2} s")
    } else if v >= 1e-3 {
        format!("{:.2} ms", v * 1e3)
    } else {
        format!("{:.1} us", v * 1e6)
    }
}

/// "median / p99 / max" of a step.
pub fn fmt_times(t: &StepTimes) -> String {
    format!("{} / {} / {}", fmt_s(t.median), fmt_s(t.p99), fmt_s(t.max))
}

/// Writes `csv` to `out` and says so.
pub fn write_csv(out: &Path, csv: &str) -> Result<()> {
    let mut f =
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    f.write_all(csv.as_bytes())?;
    println!("\nwritten to {}", out.display());
    Ok(())
}
