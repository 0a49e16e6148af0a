//! What a `sim-bridge trials` run reports: a diagnosis of each trial on stderr, its trace as
//! CSV (`--trace`), the paper's Table IV on stdout, and one CSV row per trial (`--out`).

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use ergodic_engine::rng::Rng;
use nalgebra::Isometry3;

use crate::failure::{self, MAX_TILT_DEG};
use crate::geometry::{Geometry, insertable, tip_relative_to_hole};
use crate::grasp::Reference;
use crate::trial::TrialOutcome;

/// A report file that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The file could not be created.
    #[error("creating {}", path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// Writing to it (or making its folder) failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

fn create(path: &Path) -> Result<File, WriteError> {
    File::create(path).map_err(|source| WriteError::Create {
        path: path.to_path_buf(),
        source,
    })
}

/// Prints, for one trial: the reference's mass that is insertable for this grasp and inside
/// the bore, the share of the time the desired pose was insertable, the closest the actual
/// tip came to the axis near the mouth, the deepest it went, and the mean command gap.
pub fn diagnose(g: &Geometry, r: &Reference, e: &Isometry3<f64>, o: &TrialOutcome, seed: u64) {
    let mut rng = Rng::new(seed);
    let ins = r.mass_where(&mut rng, 20_000, |p| insertable(g, &(p * e), MAX_TILT_DEG));
    let inside = r.mass_where(&mut rng, 20_000, |p| {
        let tip = p * e;
        insertable(g, &tip, MAX_TILT_DEG) && tip_relative_to_hole(g, &tip).1 > 0.0
    });
    if o.trace.is_empty() {
        eprintln!(
            "  reference: {:.4} insertable, {:.4} inside for this grasp",
            ins, inside
        );
        return;
    }
    let n = o.trace.len() as f64;
    let capture = failure::capture(g);
    let des_ins = o
        .trace
        .iter()
        .filter(|t| t.desired_lateral <= capture && t.desired_tilt_deg <= MAX_TILT_DEG)
        .count() as f64
        / n;
    let act_ins = o
        .trace
        .iter()
        .filter(|t| t.lateral <= capture && t.tilt_deg <= MAX_TILT_DEG)
        .count() as f64
        / n;
    let near = o
        .trace
        .iter()
        .filter(|t| t.depth > -failure::MOUTH_BAND)
        .map(|t| t.lateral)
        .fold(f64::INFINITY, f64::min);
    let deepest = o
        .trace
        .iter()
        .map(|t| t.depth)
        .fold(f64::NEG_INFINITY, f64::max);
    let min_tilt = o
        .trace
        .iter()
        .map(|t| t.tilt_deg)
        .fold(f64::INFINITY, f64::min);
    let gap = o.trace.iter().map(|t| t.gap).sum::<f64>() / n;
    let gap_z = o.trace.iter().map(|t| t.gap_z).sum::<f64>() / n;
    eprintln!(
        "  reference: {ins:.4} insertable, {inside:.4} inside for this grasp; desired insertable \
         {des_ins:.3} of the time, actual {act_ins:.3}; closest to the axis within 3 mm of the \
         mouth {:.1} mm; deepest {:.1} mm; least tilt {min_tilt:.1} deg; mean gap {:.2} mm \
         (vertical {:.2} mm)",
        near * 1e3,
        deepest * 1e3,
        gap * 1e3,
        gap_z * 1e3
    );
}

/// Writes one trial's trace (`--trace`), a row per [`TraceRow`](crate::trial::TraceRow).
pub fn write_trace(path: &Path, o: &TrialOutcome) -> Result<(), WriteError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut f = create(path)?;
    writeln!(
        f,
        "t,lateral,depth,tilt_deg,gap,gap_z,gap_deg,desired_lateral,desired_depth,desired_tilt_deg,penetration"
    )?;
    for t in &o.trace {
        writeln!(
            f,
            "{:.3},{:.6},{:.6},{:.3},{:.6},{:.6},{:.3},{:.6},{:.6},{:.3},{:.6}",
            t.t,
            t.lateral,
            t.depth,
            t.tilt_deg,
            t.gap,
            t.gap_z,
            t.gap_deg,
            t.desired_lateral,
            t.desired_depth,
            t.desired_tilt_deg,
            t.penetration
        )?;
    }
    Ok(())
}

/// Mean and sample standard deviation (NaN of nothing, 0 spread of one value).
pub fn mean_sd(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64
    } else {
        0.0
    };
    (m, var.sqrt())
}

/// The paper's Table IV for one strategy: successes among `trials` and the time to insert
/// of the successful ones, mean +- sample standard deviation (Markdown).
pub fn table(strategy: &str, trials: usize, rows: &[TrialOutcome]) -> String {
    let times: Vec<f64> = rows.iter().filter_map(|r| r.time_s).collect();
    let (m, sd) = mean_sd(&times);
    format!(
        "| strategy | trials | successes | time to insert (s) |\n|---|---|---|---|\n| {} | {} | {} | {:.1} +- {:.1} |",
        strategy,
        trials,
        times.len(),
        m,
        sd
    )
}

/// How the failures among `rows` went, by kind ("failures: N never reached the mouth, ...").
pub fn failures(rows: &[TrialOutcome]) -> String {
    let kinds: Vec<failure::Failure> = rows.iter().filter_map(|r| r.failure).collect();
    format!("failures: {}", failure::summary(&kinds))
}

/// Writes one CSV row per trial (`--out`): its outcome, why it failed, where the actual tip
/// went, and its grasp error.
pub fn write_rows(path: &Path, strategy: &str, rows: &[TrialOutcome]) -> Result<(), WriteError> {
    let mut f = create(path)?;
    write_rows_to(&mut f, strategy, rows)?;
    Ok(())
}

/// The CSV's header (`--out`).
pub const ROWS_HEADER: &str = "trial,strategy,success,time_s,failure,deepest_mm,closest_mm,\
                               least_tilt_deg,grasp_dx,grasp_dy,grasp_dz,grasp_rx,grasp_ry,grasp_rz";

/// A finite value with `digits` decimals, scaled; empty when it is not finite (never there).
fn finite(v: f64, scale: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{:.*}", digits, v * scale)
    } else {
        String::new()
    }
}

fn write_rows_to(f: &mut impl Write, strategy: &str, rows: &[TrialOutcome]) -> std::io::Result<()> {
    writeln!(f, "{ROWS_HEADER}")?;
    for (i, r) in rows.iter().enumerate() {
        let g = r.grasp;
        writeln!(
            f,
            "{i},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            strategy,
            r.time_s.is_some(),
            r.time_s.map_or(String::new(), |t| format!("{t:.3}")),
            r.failure.map_or("", |k| k.name()),
            finite(r.reach.deepest, 1e3, 2),
            finite(r.reach.closest, 1e3, 2),
            finite(r.reach.least_tilt, 1.0, 2),
            g[0],
            g[1],
            g[2],
            g[3],
            g[4],
            g[5]
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::safety::SafetyCounters;

    fn outcome(time_s: Option<f64>) -> TrialOutcome {
        TrialOutcome {
            grasp: [0.001, -0.002, 0.0, 0.5, 0.0, -0.25],
            time_s,
            safety: SafetyCounters::default(),
            torque_saturated_steps: 0,
            joint_limit_steps: 0,
            sim_s: 1.0,
            wall_s: 0.5,
            trace: Vec::new(),
            reach: crate::failure::Reach {
                deepest: 0.0081,
                closest: 0.0002,
                least_tilt: f64::INFINITY,
            },
            failure: time_s.is_none().then_some(crate::failure::Failure::Entered),
        }
    }

    #[test]
    fn the_mean_and_sample_deviation_of_the_times() {
        let (m, sd) = mean_sd(&[1.0, 2.0, 3.0]);
        assert!((m - 2.0).abs() < 1e-15 && (sd - 1.0).abs() < 1e-15);
        assert_eq!(mean_sd(&[4.0]), (4.0, 0.0));
        let (m, sd) = mean_sd(&[]);
        assert!(m.is_nan() && sd.is_nan());
    }

    #[test]
    fn the_table_counts_successes_and_times_only_them() {
        let rows = [outcome(Some(2.0)), outcome(None), outcome(Some(4.0))];
        assert_eq!(
            table("closed-loop", 3, &rows),
            "| strategy | trials | successes | time to insert (s) |\n|---|---|---|---|\n\
             | closed-loop | 3 | 2 | 3.0 +- 1.4 |"
        );
    }

    #[test]
    fn a_row_per_trial_with_an_empty_time_on_failure() {
        let mut out = Vec::new();
        write_rows_to(
            &mut out,
            "sampling",
            &[outcome(Some(1.23456)), outcome(None)],
        )
        .unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "trial,strategy,success,time_s,failure,deepest_mm,closest_mm,least_tilt_deg,\
             grasp_dx,grasp_dy,grasp_dz,grasp_rx,grasp_ry,grasp_rz\n\
             0,sampling,true,1.235,,8.10,0.20,,0.001,-0.002,0,0.5,0,-0.25\n\
             1,sampling,false,,entered,8.10,0.20,,0.001,-0.002,0,0.5,0,-0.25\n"
        );
        assert_eq!(
            failures(&[outcome(None), outcome(Some(1.0)), outcome(None)]),
            "failures: 2 went in and stopped short"
        );
    }
}
