//! `ergodic bench peers`: the control step of the paper's Table II 6D cases (K = 10, N = 10:
//! GMMs of 2, 4, 6 spherical components of variance 0.005, and uniform) and Fig. 4's 15D case
//! (K = 5, N = 10, one centred Gaussian of variance 0.015), in one run, with the TT controller
//! (the fast W(t) update, the reference one, the splitting one and the batched one) and,
//! for d <= 7, the
//! dense controller; with
//! `--ttpy FILE`, beside the authors' library's step on the same cases as measured by
//! `scripts/ttpy_peer.py`, and the speed-up over it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ergodic_engine::control::{
    DenseController, Motion, TtController, TtControllerOptions, WUpdate,
};
use ergodic_engine::density::{Density, Gmm};
use ergodic_engine::rng::Rng;
use ergodic_engine::spectral::{CosineBasis, Domain};

use crate::bench_kit::{StepTimes, fmt_s, fmt_times, paper_options, preprocess, seeds_for};
use crate::bench_kit::{time_steps, write_csv};
use crate::progress;

/// Arguments of `ergodic bench peers`.
#[derive(clap::Args)]
pub struct Peers {
    /// Timed closed-loop steps per case for the TT controller.
    #[arg(long, default_value_t = 3000)]
    pub steps: usize,
    /// Timed steps per case for the dense controller (about 5 ms each in 6D).
    #[arg(long, default_value_t = 300)]
    pub dense_steps: usize,
    /// Untimed steps before the timed ones, every controller.
    #[arg(long, default_value_t = 100)]
    pub warmup: usize,
    /// CSV output: one row per case and controller.
    #[arg(long, default_value = "bench-peers.csv")]
    pub out: PathBuf,
    /// The authors' library's step times, as written by `scripts/ttpy_peer.py`.
    #[arg(long)]
    pub ttpy: Option<PathBuf>,
}

/// One benchmark case; `scripts/ttpy_peer.py` builds the same ones by the same names.
struct Case {
    name: &'static str,
    d: usize,
    k: usize,
    /// Mixture components (0: uniform).
    comps: usize,
    variance: f64,
}

/// Gauss-Legendre nodes per axis for W-hat, every case.
const NODES: usize = 10;

const CASES: [Case; 5] = [
    Case {
        name: "6d-gmm2",
        d: 6,
        k: 10,
        comps: 2,
        variance: 0.005,
    },
    Case {
        name: "6d-gmm4",
        d: 6,
        k: 10,
        comps: 4,
        variance: 0.005,
    },
    Case {
        name: "6d-gmm6",
        d: 6,
        k: 10,
        comps: 6,
        variance: 0.005,
    },
    Case {
        name: "6d-uniform",
        d: 6,
        k: 10,
        comps: 0,
        variance: 0.0,
    },
    Case {
        name: "15d-gauss",
        d: 15,
        k: 5,
        comps: 1,
        variance: 0.015,
    },
];

impl Case {
    /// The mixture means: Table II's seeded draws in [0.2, 0.8]^d (as `bench table2`), and
    /// the centre for Fig. 4's single Gaussian.
    fn means(&self) -> Vec<Vec<f64>> {
        if self.d == 15 {
            return vec![vec![0.5; self.d]];
        }
        let mut rng = Rng::new(1000 + self.d as u64 * 10 + self.comps as u64);
        (0..self.comps)
            .map(|_| (0..self.d).map(|_| rng.uniform_in(0.2, 0.8)).collect())
            .collect()
    }

    /// The start: the centre in 6D (as `bench table2`), alternating 0.3 / 0.7 in 15D (as
    /// `bench scaling`).
    fn x0(&self) -> Vec<f64> {
        if self.d == 15 {
            (0..self.d).map(|i| 0.3 + 0.4 * (i % 2) as f64).collect()
        } else {
            vec![0.5; self.d]
        }
    }
}

/// The authors' library's step on one case, seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerStep {
    /// NaN when the file has no `mean_s` column.
    pub mean: f64,
    pub median: f64,
    pub p99: f64,
    pub max: f64,
}

impl From<&StepTimes> for PeerStep {
    fn from(t: &StepTimes) -> Self {
        Self {
            mean: t.mean,
            median: t.median,
            p99: t.p99,
            max: t.max,
        }
    }
}

/// Reads the CSV of `scripts/ttpy_peer.py`: a header naming at least `case`, `median_s`,
/// `p99_s` and `max_s` (and perhaps `mean_s`; other columns are ignored), then one row per case; `#` lines and
/// blank lines are skipped. Every error names the file and the line.
pub fn read_peer_csv(path: &Path) -> Result<BTreeMap<String, PeerStep>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the ttpy CSV {}", path.display()))?;
    parse_peer_csv(&text)
        .map_err(|(line, msg)| anyhow::anyhow!("{}: line {line}: {msg}", path.display()))
}

/// The body of [`read_peer_csv`]; errors are (1-based line, message).
fn parse_peer_csv(text: &str) -> Result<BTreeMap<String, PeerStep>, (usize, String)> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (hline, header) = lines
        .next()
        .ok_or((1, "empty file: no header".to_string()))?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |name: &str| {
        cols.iter().position(|c| *c == name).ok_or((
            hline,
            format!("the header has no column '{name}' (it has: {header})"),
        ))
    };
    let (ic, im, ip, ix) = (col("case")?, col("median_s")?, col("p99_s")?, col("max_s")?);
    let imean = col("mean_s").ok();
    let mut out = BTreeMap::new();
    for (n, line) in lines {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != cols.len() {
            return Err((
                n,
                format!("{} fields where the header has {}", f.len(), cols.len()),
            ));
        }
        let case = f[ic];
        if !CASES.iter().any(|c| c.name == case) {
            let known: Vec<&str> = CASES.iter().map(|c| c.name).collect();
            return Err((
                n,
                format!("unknown case '{case}' (known: {})", known.join(", ")),
            ));
        }
        let num = |i: usize, name: &str| -> Result<f64, (usize, String)> {
            match f[i].parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
                _ => Err((
                    n,
                    format!("{name} = '{}' is not a positive number of seconds", f[i]),
                )),
            }
        };
        let step = PeerStep {
            mean: imean.map_or(Ok(f64::NAN), |i| num(i, "mean_s"))?,
            median: num(im, "median_s")?,
            p99: num(ip, "p99_s")?,
            max: num(ix, "max_s")?,
        };
        if out.insert(case.to_string(), step).is_some() {
            return Err((n, format!("case '{case}' appears twice")));
        }
    }
    Ok(out)
}

/// One case's measurements.
struct Row {
    what_ranks: Vec<usize>,
    w_cap: usize,
    fast: StepTimes,
    reference: StepTimes,
    splitting: StepTimes,
    batched: StepTimes,
    dense: Option<StepTimes>,
}

/// Runs `ergodic bench peers`.
pub fn run(args: &Peers) -> Result<()> {
    // Read the peer's file first: a bad file fails before minutes of measuring.
    let peer = args.ttpy.as_deref().map(read_peer_csv).transpose()?;
    let per_case = |c: &Case| 4 + u64::from(c.d <= 7);
    let pb = progress::bar(CASES.iter().map(per_case).sum(), "bench peers");
    let mut rows = Vec::new();
    for case in &CASES {
        pb.set_message(case.name);
        rows.push(measure(case, args, &|| pb.inc(1))?);
    }
    pb.finish_and_clear();
    print_table(&rows, peer.as_ref());
    let mut csv = String::from(
        "case,dims,k,nodes,what_max_rank,w_cap,controller,steps,mean_s,median_s,p99_s,max_s\n",
    );
    for (case, row) in CASES.iter().zip(&rows) {
        let what_max = row.what_ranks.iter().copied().max().unwrap_or(1);
        let head = format!(
            "{},{},{},{NODES},{what_max},{}",
            case.name, case.d, case.k, row.w_cap
        );
        let mut line = |who: &str, steps: usize, t: &PeerStep| {
            let (a, m, p, x) = (t.mean, t.median, t.p99, t.max);
            csv.push_str(&format!("{head},{who},{steps},{a:e},{m:e},{p:e},{x:e}\n"));
        };
        for (who, t) in [
            ("tt-fast", &row.fast),
            ("tt-reference", &row.reference),
            ("tt-splitting", &row.splitting),
            ("tt-batched", &row.batched),
        ] {
            line(who, args.steps, &PeerStep::from(t));
        }
        if let Some(t) = &row.dense {
            line("dense", args.dense_steps, &PeerStep::from(t));
        }
        if let Some(p) = peer.as_ref().and_then(|p| p.get(case.name)) {
            line("ttpy", 0, p);
        }
    }
    write_csv(&args.out, &csv)
}

/// Preprocesses one case and times its controllers, calling `done` after each.
fn measure(case: &Case, args: &Peers, done: &dyn Fn()) -> Result<Row> {
    let basis = CosineBasis::new(vec![case.k; case.d])?;
    let means = case.means();
    let (what, _) = if case.comps == 0 {
        preprocess(&|_: &[f64]| 1.0, &basis, NODES, vec![])?
    } else {
        let w = vec![1.0 / case.comps as f64; case.comps];
        let g = Gmm::isotropic(w, means.clone(), case.variance)?;
        preprocess(
            &|y: &[f64]| g.pdf(y),
            &basis,
            NODES,
            seeds_for(&means, NODES),
        )?
    };
    let motion = Motion::new(Domain::unit(case.d), 0.1, 0.01)?;
    let x0 = case.x0();
    let fast_opts = TtControllerOptions {
        update: WUpdate::Fast,
        ..paper_options()
    };
    let mut fast = TtController::new(motion.clone(), &basis, what.clone(), &fast_opts)?;
    let fast_t = time_steps(&mut fast, &x0, args.warmup, args.steps)?;
    done();
    let other = |update: WUpdate| -> Result<StepTimes> {
        let opts = TtControllerOptions {
            update,
            ..paper_options()
        };
        let mut c = TtController::new(motion.clone(), &basis, what.clone(), &opts)?;
        let t = time_steps(&mut c, &x0, args.warmup, args.steps)?;
        done();
        Ok(t)
    };
    let ref_t = other(WUpdate::Reference)?;
    let split_t = other(WUpdate::Splitting)?;
    let batched_t = other(WUpdate::Batched)?;
    let dense = if case.d <= 7 {
        let mut dense = DenseController::new(motion, &basis, what.to_full(), 8 << 30)?;
        let t = time_steps(&mut dense, &x0, args.warmup.min(20), args.dense_steps)?;
        done();
        Some(t)
    } else {
        None
    };
    Ok(Row {
        what_ranks: what.ranks(),
        w_cap: fast.w_max_rank(),
        fast: fast_t,
        reference: ref_t,
        splitting: split_t,
        batched: batched_t,
        dense,
    })
}

/// `ttpy / ours` of the medians, as "123x".
fn speedup(theirs: f64, ours: f64) -> String {
    format!("{:.0}x", theirs / ours)
}

fn print_table(rows: &[Row], peer: Option<&BTreeMap<String, PeerStep>>) {
    let mut head = "| case | d, K, N | W-hat ranks | W(t) cap | TT, fast update (median / p99 / max) | TT, reference update (median / p99 / max) | TT, splitting update (median / p99 / max) | TT, batched update (median / p99 / max) | dense (median / p99 / max) |".to_string();
    let mut rule = "|---|---|---|---|---|---|---|---|---|".to_string();
    if peer.is_some() {
        head.push_str(
            " ttpy (median / p99 / max) | ttpy / TT fast (median) | ttpy / TT reference (median) | ttpy / TT splitting (median) | ttpy / TT batched (median) |",
        );
        rule.push_str("---|---|---|---|---|");
    }
    println!("{head}\n{rule}");
    for (case, row) in CASES.iter().zip(rows) {
        let dense = row.dense.as_ref().map_or("-".to_string(), fmt_times);
        let mut line = format!(
            "| {} | {}, {}, {NODES} | {:?} | {} | {} | {} | {} | {} | {dense} |",
            case.name,
            case.d,
            case.k,
            row.what_ranks,
            row.w_cap,
            fmt_times(&row.fast),
            fmt_times(&row.reference),
            fmt_times(&row.splitting),
            fmt_times(&row.batched),
        );
        if let Some(peer) = peer {
            match peer.get(case.name) {
                Some(p) => line.push_str(&format!(
                    " {} / {} / {} | {} | {} | {} | {} |",
                    fmt_s(p.median),
                    fmt_s(p.p99),
                    fmt_s(p.max),
                    speedup(p.median, row.fast.median),
                    speedup(p.median, row.reference.median),
                    speedup(p.median, row.splitting.median),
                    speedup(p.median, row.batched.median)
                )),
                None => line.push_str(" - | - | - | - | - |"),
            }
        }
        println!("{line}");
    }
    if let Some(peer) = peer {
        // The targets: the smallest speed-up over the 6D cases, and the 15D one, for the
        // fast update, the splitting one and the batched one (the default); of the medians,
        // as the targets read, and of the means beside them, since the batched update's
        // folds, one step in ten, are in its mean but not its median.
        let worst =
            |dims: usize, ours: fn(&Row) -> &StepTimes, ratio: fn(&PeerStep, &StepTimes) -> f64| {
                CASES
                    .iter()
                    .zip(rows)
                    .filter(|(c, _)| c.d == dims)
                    .filter_map(|(c, r)| peer.get(c.name).map(|p| ratio(p, ours(r))))
                    .reduce(f64::min)
            };
        let fast: fn(&Row) -> &StepTimes = |r| &r.fast;
        let splitting: fn(&Row) -> &StepTimes = |r| &r.splitting;
        let batched: fn(&Row) -> &StepTimes = |r| &r.batched;
        let updates = [
            ("fast", fast),
            ("splitting", splitting),
            ("batched", batched),
        ];
        println!();
        for (dims, target) in [(6, 100.0), (15, 50.0)] {
            for (name, ours) in updates {
                // Floored, as "at least" says: 49.6x printed 50x beside "missed".
                if let Some(s) = worst(dims, ours, |p, t| p.median / t.median) {
                    let met = if s >= target { "met" } else { "missed" };
                    let mean = worst(dims, ours, |p, t| p.mean / t.mean)
                        .filter(|m| m.is_finite())
                        .map_or(String::new(), |m| {
                            format!(" (of the means: {:.0}x)", m.floor())
                        });
                    println!(
                        "{dims}D: the {name} TT step is at least {:.0}x faster than ttpy's (median){mean}; target >= {target:.0}x: {met}",
                        s.floor()
                    );
                }
            }
        }
    }
}
