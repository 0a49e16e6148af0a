//! `ergodic explore` and `ergodic preprocess`; explore applies the spec file's `[[events]]`
//! (a new reference, a look that saw nothing) before their steps, to either controller.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use ergodic_engine::control::{Controller, DenseController, TtController};
use ergodic_engine::events::Event;
use ergodic_engine::preprocess::{dense_controller, preprocess as compute_what, tt_controller};
use ergodic_engine::spec::{Method, ValidSpec};
use ergodic_engine::spectral::unnormalised_cores;

use crate::{npz, progress, specfile};

/// Steps between two moves of the progress bar (cheap beside them, and untimed).
const PROGRESS_EVERY: usize = 1024;

/// Runs `steps` control steps from the spec's x0 and writes the trajectory.
pub fn run(
    spec_path: &Path,
    steps: usize,
    out: &Path,
    dense: bool,
    limit_mib: u64,
    plot: bool,
) -> Result<()> {
    let (spec, events) = specfile::load_with_events(spec_path)?;
    if let Some(e) = events.iter().find(|e| e.step >= steps as u64) {
        anyhow::bail!(
            "{}: events[{}].step = {}: beyond the run (--steps {steps}: the last step is {})",
            spec_path.display(),
            e.index,
            e.step,
            steps as i64 - 1
        );
    }
    let d = spec.basis.dim();
    let limit_bytes = limit_mib as u128 * 1024 * 1024;
    let output = Output::open(out)?;
    let mut ctrl = output.unmade(build(&spec, dense, limit_bytes))?;
    let digits = csv_decimals(&spec);
    let mut pending = events.iter().peekable();
    let mut w = BufWriter::new(output.begin()?);
    let mut header = String::from("step,t");
    for i in 0..d {
        header.push_str(&format!(",x{i}"));
    }
    header.push_str(",metric\n");
    w.write_all(header.as_bytes())?;
    let mut x = spec.x0.clone();
    // The agent's velocity, read by second-order dynamics (it follows the commands exactly).
    let mut v = vec![0.0; d];
    // Grown as the steps run rather than all at once (up to 800 MB at the steps' limit).
    let room = steps.min(1 << 16);
    let mut times = Vec::with_capacity(room);
    let mut path2 = Vec::with_capacity(if plot { room } else { 0 });
    let mut metrics = Vec::with_capacity(if plot { room } else { 0 });
    let mut line = String::new();
    let bar = progress::bar(steps as u64, "steps");
    for s in 0..steps {
        while let Some(e) = pending.next_if(|e| e.step == s as u64) {
            let t0 = Instant::now();
            ctrl.apply(e, &spec, limit_bytes)
                .with_context(|| format!("{}", spec_path.display()))?;
            bar.suspend(|| {
                println!(
                    "{}: {:.3} s{}",
                    e.describe(),
                    t0.elapsed().as_secs_f64(),
                    ctrl.what_ranks()
                        .map_or(String::new(), |r| format!(", W-hat ranks {r:?}"))
                )
            });
        }
        let ctrl = ctrl.as_dyn();
        let t0 = Instant::now();
        let step = ctrl.step_moving(&x, Some(&v))?;
        times.push(t0.elapsed().as_secs_f64());
        line.clear();
        line.push_str(&format!("{s},{:.*}", digits.0, s as f64 * spec.dt));
        for (v, &p) in x.iter().zip(&digits.1) {
            line.push_str(&format!(",{v:.p$}"));
        }
        line.push_str(&format!(",{:.9e}\n", step.metric));
        if plot {
            path2.push((x[0], x.get(1).copied().unwrap_or(0.0)));
            metrics.push((s as f64 * spec.dt, step.metric));
        }
        x.copy_from_slice(step.next);
        v.copy_from_slice(step.velocity);
        w.write_all(line.as_bytes())?;
        if s % PROGRESS_EVERY == PROGRESS_EVERY - 1 {
            bar.inc(PROGRESS_EVERY as u64);
        }
    }
    bar.finish_and_clear();
    w.flush()?;
    if !times.is_empty() {
        let mean = times.iter().sum::<f64>() / times.len() as f64;
        let mut sorted = times.clone();
        sorted.sort_by(f64::total_cmp);
        println!(
            "{} steps: mean step {:.1} us, median {:.1} us; final metric {:.3e}; W(t) ranks {:?}",
            steps,
            mean * 1e6,
            sorted[sorted.len() / 2] * 1e6,
            ctrl.as_dyn().metric(),
            ctrl.as_dyn().w_ranks()
        );
    }
    println!("trajectory written to {}", out.display());
    if plot {
        let stem = out.with_extension("");
        let path_png = stem.with_file_name(format!("{}-path.png", file_stem(&stem)));
        let metric_png = stem.with_file_name(format!("{}-metric.png", file_stem(&stem)));
        let dom = &spec.domain;
        let b = |i: usize| (dom.lower()[i.min(d - 1)], dom.upper()[i.min(d - 1)]);
        crate::plot::path2d(
            &path_png,
            &format!("{} steps, axes x0 and x1", steps),
            ("x0", "x1"),
            [b(0), b(1)],
            &path2,
        )?;
        let series = [crate::plot::Series {
            label: "ergodic metric".into(),
            points: metrics,
        }];
        crate::plot::lines(
            &metric_png,
            "Ergodic metric",
            "t (s)",
            "metric",
            &series,
            true,
        )?;
        println!(
            "plots written to {} and {}",
            path_png.display(),
            metric_png.display()
        );
    }
    Ok(())
}

/// The controller explore runs: events rebuild it on a new W-hat, so its type is kept.
enum Ctrl {
    Tt(Box<TtController>),
    Dense(Box<DenseController>),
}

impl Ctrl {
    fn as_dyn(&mut self) -> &mut dyn Controller {
        match self {
            Ctrl::Tt(c) => &mut **c,
            Ctrl::Dense(c) => &mut **c,
        }
    }

    fn apply(&mut self, e: &Event, spec: &ValidSpec, limit_bytes: u128) -> Result<()> {
        match self {
            Ctrl::Tt(c) => e.apply_tt(spec, c)?,
            Ctrl::Dense(c) => e.apply_dense(spec, c, limit_bytes)?,
        }
        Ok(())
    }

    /// W-hat's ranks (TT only), to show what an event did to them.
    fn what_ranks(&self) -> Option<Vec<usize>> {
        match self {
            Ctrl::Tt(c) => Some(c.what().ranks()),
            Ctrl::Dense(_) => None,
        }
    }
}

fn file_stem(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "traj".into())
}

/// An output file opened before the wait without truncating it, so that an unwritable path
/// is said first and a run that fails before writing leaves an earlier output as it was.
struct Output<'a> {
    path: &'a Path,
    file: File,
    /// Whether this run created it (then a failure before writing removes it).
    created: bool,
}

impl<'a> Output<'a> {
    fn open(path: &'a Path) -> Result<Self> {
        let existed = path.symlink_metadata().is_ok();
        let file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        Ok(Self {
            path,
            file,
            created: !existed,
        })
    }

    /// `r`, or its error after removing the file if this run created it: nothing is in it,
    /// and an empty file would read as a run of no steps.
    fn unmade<T>(&self, r: Result<T>) -> Result<T> {
        if r.is_err() && self.created {
            let _ = std::fs::remove_file(self.path);
        }
        r
    }

    /// The file, emptied (a regular one; a pipe or a device is written as it is), for the
    /// run's output.
    fn begin(&self) -> Result<&File> {
        let emptied = match self.file.metadata() {
            Ok(m) if m.is_file() => self.file.set_len(0),
            _ => Ok(()),
        };
        emptied.with_context(|| format!("cannot write {}", self.path.display()))?;
        Ok(&self.file)
    }
}

/// Preprocesses the spec (a spinner on stderr meanwhile) into either controller, printing
/// what it built.
fn build(spec: &ValidSpec, dense: bool, limit_bytes: u128) -> Result<Ctrl> {
    let k = spec.basis.sizes();
    let spin = progress::spinner("preprocessing");
    let ctrl = if dense {
        let t = Instant::now();
        let c = dense_controller(spec, limit_bytes)?;
        spin.finish_and_clear();
        let n: usize = k.iter().product();
        println!("dense controller: {n} coefficients per tensor (W-hat, Lambda, W(t), grad Phi)");
        println!(
            "preprocessing (dense quadrature, {} nodes per axis): {:.3} s",
            spec.nodes,
            t.elapsed().as_secs_f64()
        );
        Ctrl::Dense(Box::new(c))
    } else {
        let pre = compute_what(spec)?;
        let c = tt_controller(spec, pre.what.clone())?;
        spin.finish_and_clear();
        let (lambda, lrep) = c.lambda_half();
        let cr = &pre.report.cross;
        println!(
            "W-hat{}: ranks {:?}, {} parameters (cross: {} evaluations, {} half sweeps, estimated error {:.1e}, {})",
            how_what(spec),
            pre.what.ranks(),
            pre.what.num_params(),
            cr.evaluations,
            cr.half_sweeps,
            cr.estimated_error,
            cross_verdict(spec, cr)
        );
        println!(
            "Lambda^(1/2): ranks {:?}, {} parameters (estimated error {:.1e})",
            lambda.ranks(),
            lambda.num_params(),
            lrep.estimated_error
        );
        let (rl, ry, rg) = c.reference_ranks();
        println!("max ranks: Lambda^(1/2) {rl}, Lambda^(1/2) W-hat {ry}, Lambda W-hat {rg}");
        println!(
            "grad Phi: rank 1, {} parameters; W(t) rank cap {}",
            k.iter().sum::<usize>(),
            c.w_max_rank()
        );
        let dense = k.iter().map(|&v| v as f64).product::<f64>();
        // Exact while it fits a double's integers; beyond, three digits (10^19.3 printed as
        // 18446744073709552000 read as exact).
        let dense = if dense < 2f64.powi(53) {
            format!("{dense}")
        } else {
            format!("{dense:.2e}")
        };
        println!("dense equivalent: {dense} coefficients per tensor");
        println!("preprocessing: {:.3} s", pre.elapsed.as_secs_f64());
        Ctrl::Tt(Box::new(c))
    };
    Ok(ctrl)
}

/// How W-hat was computed, for the lines that report it: " by quadrature, N nodes per axis"
/// or " in closed form".
fn how_what(spec: &ValidSpec) -> String {
    match spec.method {
        Method::Quadrature => format!(" by quadrature, {} nodes per axis", spec.nodes),
        Method::ClosedForm => " in closed form".to_string(),
    }
}

/// Decimals of the CSV's t column and of each x column: 6 and 9, or more for a time step
/// under 1e-4 or a box side under 0.1, so that t keeps three digits of dt and x nine of its
/// side.
fn csv_decimals(spec: &ValidSpec) -> (usize, Vec<usize>) {
    let past = |v: f64, keep: i32| (keep - v.log10().floor() as i32 - 1).max(0) as usize;
    let t = past(spec.dt, 3).max(6);
    let x = (0..spec.domain.dim())
        .map(|i| past(spec.domain.length(i), 9).max(9))
        .collect();
    (t, x)
}

/// Writes W-hat's cores as `core_i` arrays of shape (r_{i-1}, K_i, r_i).
pub fn preprocess(spec_path: &Path, out: &Path) -> Result<()> {
    let spec = specfile::load(spec_path)?;
    let output = Output::open(out)?;
    let spin = progress::spinner("preprocessing");
    let pre = output.unmade(compute_what(&spec).map_err(Into::into))?;
    drop(spin);
    let un = output.unmade(unnormalised_cores(&pre.what).map_err(Into::into))?;
    let arrays: Vec<(String, Vec<usize>, Vec<f64>)> = un
        .cores()
        .iter()
        .enumerate()
        .map(|(i, c)| {
            (
                format!("core_{i}"),
                vec![c.r0(), c.n(), c.r1()],
                c.data().to_vec(),
            )
        })
        .collect();
    let written = output.begin().and_then(|f| {
        npz::write(f, &arrays).with_context(|| format!("cannot write {}", out.display()))
    });
    output.unmade(written)?;
    let cr = &pre.report.cross;
    println!(
        "W-hat{}: ranks {:?}, {} parameters, {:.3} s (cross: estimated error {:.1e}, {}); written to {}",
        how_what(&spec),
        pre.what.ranks(),
        pre.what.num_params(),
        pre.elapsed.as_secs_f64(),
        cr.estimated_error,
        cross_verdict(&spec, cr),
        out.display()
    );
    Ok(())
}

/// Whether the cross reached `basis.tolerance`, and if not what to change: the rank cap only
/// when a bond reached it (else the sweeps ran out first, and only a looser tolerance helps).
fn cross_verdict(spec: &ValidSpec, cr: &ergodic_engine::tt::CrossReport) -> String {
    if cr.converged {
        return "converged".into();
    }
    let at_cap = cr.ranks.iter().any(|&r| r >= spec.max_rank);
    let fix = if at_cap {
        format!(
            "a rank reached basis.max_rank = {}: raise it",
            spec.max_rank
        )
    } else {
        format!(
            "the ranks are under basis.max_rank = {}: loosen basis.tolerance",
            spec.max_rank
        )
    };
    format!(
        "NOT converged to basis.tolerance = {:e} ({fix})",
        spec.tolerance
    )
}
