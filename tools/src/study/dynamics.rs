//! `ergodic study dynamics`: first- against second-order agents on the same references at the
//! same speed limit (the metric against time, the paths), and the sweep of the damping
//! constant that chose its default (`control::default_damping`).
//!
//! Every agent follows its commands exactly (its next position and velocity are the
//! command's), from rest at the centre of the unit box, u_max = 0.2, dt = 0.01. The
//! references are seeded mixtures of three isotropic components (variance 0.01, means drawn
//! in [0.2, 0.8]^d); the damping sweep draws its mixtures from seeds 100 and up, which no
//! reported comparison uses.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ergodic_engine::control::{
    Controller, Dynamics, Motion, TtController, TtControllerOptions, WUpdate, default_damping,
};
use ergodic_engine::density::{Density, Gmm};
use ergodic_engine::rng::Rng;
use ergodic_engine::spectral::{CosineBasis, Domain, method2_quadrature};
use ergodic_engine::tt::{CrossOptions, TensorTrain};

use crate::plot::{Series, lines, path2d};
use crate::progress;

/// Speed limit of every agent, units per second.
const U_MAX: f64 = 0.2;
/// Time step, s.
const DT: f64 = 0.01;
/// The damping sweep, in multiples of the stopping time u_max / a_max.
const SWEEP: [f64; 6] = [0.0, 1.0, 3.0, 10.0, 30.0, 100.0];

/// Options of `ergodic study dynamics`.
#[derive(clap::Args)]
pub struct DynamicsArgs {
    /// Dimensions.
    #[arg(long, value_delimiter = ',', default_value = "2,3")]
    dims: Vec<usize>,
    /// Acceleration bounds of the second-order agents, units per second squared.
    #[arg(long, value_delimiter = ',', default_value = "0.5,2,8")]
    a_max: Vec<f64>,
    /// Simulated seconds per run.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// References per setting (seeds `seed`, `seed` + 1, ...; the sweep uses 100 + these).
    #[arg(long, default_value_t = 5)]
    references: u64,
    /// Seed of the first compared reference.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write both tables as CSV: `table,dims,dynamics,a_max,damping,metric` rows.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Draw the metric curves (dynamics-metric-<d>d.png) and the 2D paths
    /// (dynamics-paths-2d-first.png, dynamics-paths-2d-second.png) into this folder.
    #[arg(long)]
    plots: Option<PathBuf>,
}

/// One reference: its W-hat and basis.
struct Reference {
    basis: CosineBasis,
    what: TensorTrain,
}

fn reference(d: usize, seed: u64) -> Result<Reference> {
    let mut rng = Rng::new(seed.wrapping_mul(0x9e37_79b9).wrapping_add(d as u64));
    let means = (0..3)
        .map(|_| (0..d).map(|_| rng.uniform_in(0.2, 0.8)).collect())
        .collect();
    let g = Gmm::isotropic(vec![1.0 / 3.0; 3], means, 0.01)?;
    let k = if d <= 3 { 10 } else { 6 };
    let basis = CosineBasis::new(vec![k; d])?;
    let opts = CrossOptions {
        tolerance: 1e-3,
        ..Default::default()
    };
    let pdf = |y: &[f64]| g.pdf(y);
    let (what, _) = method2_quadrature(&pdf, &basis, 2 * k, &opts)?;
    Ok(Reference { basis, what })
}

/// A run's metric every step and its positions.
struct Run {
    metric: Vec<f64>,
    path: Vec<Vec<f64>>,
}

fn run(r: &Reference, dynamics: Dynamics, seconds: f64) -> Result<Run> {
    let d = r.basis.dim();
    let motion = Motion::new(Domain::unit(d), U_MAX, DT)?.with_dynamics(dynamics);
    // The update docs/STUDY.md's runs were measured with, so that they reproduce (the
    // default is the batched update since 2026-12-25).
    let opts = TtControllerOptions {
        update: WUpdate::Fast,
        ..TtControllerOptions::default()
    };
    let mut c = TtController::new(motion, &r.basis, r.what.clone(), &opts)?;
    let steps = (seconds / DT).round() as usize;
    let (mut x, mut v) = (vec![0.5; d], vec![0.0; d]);
    let mut out = Run {
        metric: Vec::with_capacity(steps),
        path: Vec::with_capacity(steps),
    };
    for _ in 0..steps {
        let s = c.step_moving(&x, Some(&v))?;
        out.metric.push(s.metric);
        x.copy_from_slice(s.next);
        v.copy_from_slice(s.velocity);
        out.path.push(x.clone());
    }
    Ok(out)
}

/// The geometric mean (metrics span decades).
fn geo_mean(v: &[f64]) -> f64 {
    (v.iter().map(|m| m.ln()).sum::<f64>() / v.len() as f64).exp()
}

/// `first_order` or `second_order`, and the a_max and damping as printed.
fn describe(dy: Dynamics) -> (&'static str, String, String) {
    match dy {
        Dynamics::FirstOrder => ("first_order", "-".into(), "-".into()),
        Dynamics::SecondOrder { a_max, damping } => {
            ("second_order", format!("{a_max}"), format!("{damping:.4}"))
        }
    }
}

/// Runs the study.
pub fn study(a: DynamicsArgs) -> Result<()> {
    if a.dims.iter().any(|&d| !(1..=6).contains(&d)) {
        bail!("--dims: each in 1..=6 (got {:?})", a.dims);
    }
    if a.a_max.iter().any(|&x| !(x.is_finite() && x > 0.0)) {
        bail!("--a-max: each finite and > 0 (got {:?})", a.a_max);
    }
    if !(a.seconds.is_finite() && a.seconds >= 1.0 && a.seconds <= 3600.0) {
        bail!("--seconds {}: need 1..=3600", a.seconds);
    }
    if a.references == 0 || a.references > 100 {
        bail!("--references {}: need 1..=100", a.references);
    }
    let mut csv = String::from("table,dims,dynamics,a_max,damping,metric\n");
    let mut settings = vec![Dynamics::FirstOrder];
    for &am in &a.a_max {
        settings.push(Dynamics::second_order(am, default_damping(U_MAX, am))?);
    }
    let n = a.dims.len() as u64
        * a.references
        * (settings.len() as u64 + (SWEEP.len() * a.a_max.len()) as u64);
    let bar = progress::bar(n, "dynamics runs");
    let marks = [0.1, 0.5, 1.0];
    println!(
        "\n| d | dynamics | a_max | damping c | metric at {:.0} s | at {:.0} s | at {:.0} s |\n|---|---|---|---|---|---|---|",
        marks[0] * a.seconds,
        marks[1] * a.seconds,
        a.seconds
    );
    for &d in &a.dims {
        let refs: Vec<Reference> = (0..a.references)
            .map(|i| reference(d, a.seed + i))
            .collect::<Result<_>>()?;
        let mut curves = Vec::new();
        for &dy in &settings {
            let mut runs: Vec<Run> = refs
                .iter()
                .map(|r| {
                    let out = run(r, dy, a.seconds);
                    bar.inc(1);
                    out
                })
                .collect::<Result<_>>()?;
            let at = |f: f64| {
                let i =
                    ((f * runs[0].metric.len() as f64) as usize).clamp(1, runs[0].metric.len()) - 1;
                geo_mean(&runs.iter().map(|r| r.metric[i]).collect::<Vec<_>>())
            };
            let (name, am, c) = describe(dy);
            println!(
                "| {d} | {name} | {am} | {c} | {:.3e} | {:.3e} | {:.3e} |",
                at(marks[0]),
                at(marks[1]),
                at(marks[2])
            );
            csv.push_str(&format!("compare,{d},{name},{am},{c},{:e}\n", at(1.0)));
            let label = match dy {
                Dynamics::FirstOrder => "first order".to_string(),
                Dynamics::SecondOrder { a_max, .. } => format!("second order, a_max {a_max}"),
            };
            let len = runs[0].metric.len();
            let points = (0..len)
                .step_by(10)
                .map(|i| {
                    let m = geo_mean(&runs.iter().map(|r| r.metric[i]).collect::<Vec<_>>());
                    ((i + 1) as f64 * DT, m)
                })
                .collect();
            curves.push((Series { label, points }, dy, runs.swap_remove(0).path));
        }
        if let Some(dir) = &a.plots {
            plots(dir, d, &curves)?;
        }
    }
    println!(
        "\nDamping sweep: geometric mean of the metric after {} s over {} references (seeds {}..), c in stopping times u_max / a_max:\n",
        a.seconds, a.references, 100
    );
    let mut head = String::from("| d | a_max |");
    let mut rule = String::from("|---|---|");
    for m in SWEEP {
        head.push_str(&format!(" c = {m} |"));
        rule.push_str("---|");
    }
    println!("{head}\n{rule}");
    for &d in &a.dims {
        let refs: Vec<Reference> = (0..a.references)
            .map(|i| reference(d, 100 + i))
            .collect::<Result<_>>()?;
        for &am in &a.a_max {
            let mut row = format!("| {d} | {am} |");
            for m in SWEEP {
                let c = m * U_MAX / am;
                let finals: Vec<f64> = refs
                    .iter()
                    .map(|r| {
                        let out = run(r, Dynamics::second_order(am, c)?, a.seconds);
                        bar.inc(1);
                        out.map(|o| o.metric[o.metric.len() - 1])
                    })
                    .collect::<Result<_>>()?;
                let g = geo_mean(&finals);
                row.push_str(&format!(" {g:.3e} |"));
                csv.push_str(&format!("sweep,{d},second_order,{am},{c:.6},{g:e}\n"));
            }
            println!("{row}");
        }
    }
    bar.finish_and_clear();
    if let Some(out) = &a.out {
        let mut f = std::fs::File::create(out)
            .with_context(|| format!("cannot create {}", out.display()))?;
        f.write_all(csv.as_bytes())?;
        println!("\nwritten to {}", out.display());
    }
    Ok(())
}

/// The metric curves of one dimension, and in 2D the paths of the first reference.
fn plots(dir: &Path, d: usize, curves: &[(Series, Dynamics, Vec<Vec<f64>>)]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let series: Vec<Series> = curves
        .iter()
        .map(|c| Series {
            label: c.0.label.clone(),
            points: c.0.points.clone(),
        })
        .collect();
    let png = dir.join(format!("dynamics-metric-{d}d.png"));
    lines(
        &png,
        &format!("{d}D: ergodic metric, same references, u_max {U_MAX}"),
        "time (s)",
        "metric (geometric mean)",
        &series,
        true,
    )?;
    println!("plot: {}", png.display());
    if d != 2 {
        return Ok(());
    }
    // First order, and the second-order agent with a_max = 2 (or the first one run).
    let second = curves
        .iter()
        .position(|c| matches!(c.1, Dynamics::SecondOrder { a_max, .. } if a_max == 2.0))
        .unwrap_or(1)
        .min(curves.len() - 1);
    for (which, pick) in [("first", 0), ("second", second)] {
        let (s, _, path) = &curves[pick];
        let png = dir.join(format!("dynamics-paths-2d-{which}.png"));
        let pts: Vec<(f64, f64)> = path.iter().map(|x| (x[0], x[1])).collect();
        path2d(&png, &s.label, ("x0", "x1"), [(0.0, 1.0), (0.0, 1.0)], &pts)?;
        println!("plot: {}", png.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn runs_are_seeded_and_a_second_order_agent_starts_at_rest() {
        let r = reference(2, 7).unwrap();
        let dy = Dynamics::second_order(2.0, default_damping(U_MAX, 2.0)).unwrap();
        let a = run(&r, dy, 1.0).unwrap();
        let b = run(&reference(2, 7).unwrap(), dy, 1.0).unwrap();
        assert_eq!(a.metric, b.metric);
        // From rest at the centre, the first step moves a_max dt^2 at most.
        let first: f64 = a.path[0]
            .iter()
            .map(|x| (x - 0.5).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(first <= 2.0 * DT * DT * (1.0 + 1e-12), "{first}");
        let f = run(&r, Dynamics::FirstOrder, 1.0).unwrap();
        let moved: f64 = f.path[0]
            .iter()
            .map(|x| (x - 0.5).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!((moved - U_MAX * DT).abs() < 1e-12, "{moved}");
    }
}
