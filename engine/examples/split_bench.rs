//! The measurements of docs/BENCHMARKS.md's splitting and batched sections: the reference,
//! fast, splitting and batched W(t) updates timed in the same process (the 6D insertion spec
//! and the 15D case of `bench targets`), and the paths' true metric (6D, and 3D on the
//! controller tests' references; in Fig. 4's 15D case, judged by a TT controller of tight
//! tolerance and a generous cap).
//! `cargo run --release -p ergodic-engine --example split_bench [-- MODE]`, MODE one of
//! timing (the default), timing-caps, timing-cold, quality, quality-caps, quality-starts,
//! quality-3d, quality-many, quality-15d, profile [batched|splitting|fast] (40,000 steps of
//! one update, or `STEPS`, for `perf record`), trace (a hash of every state and metric of
//! 3000 batched steps, to compare builds' bits), zrank (the ranks of Lambda (.) W(t) and of
//! Lambda (.) (W(t) - W-hat) along a batched path), floor (a 3D reference's long runs: the
//! level the rounding of G = Lambda (.) W-hat sets for the TT path's true metric).
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::time::Instant;

use ergodic_engine::control::{
    Controller, DenseController, Motion, TtController, TtControllerOptions, WUpdate, default_w_rank,
};
use ergodic_engine::density::{Density, Gmm};
use ergodic_engine::preprocess::{dense_controller, preprocess, tt_controller};
use ergodic_engine::rng::Rng;
use ergodic_engine::spec::{
    BasisSpec, ControllerSpec, DomainSpec, Method, PerAxis, ReferenceSpec, Spec, ValidSpec,
};
use ergodic_engine::spectral::{
    CosineBasis, Domain, dense_quadrature, gauss_legendre_unit, method2_quadrature,
};
use ergodic_engine::tt::{CrossOptions, Truncation};

fn spec6() -> ValidSpec {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../examples/insertion-6d-demos.csv"
    ))
    .unwrap();
    let samples: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split(',').map(|x| x.trim().parse().unwrap()).collect())
        .collect();
    Spec {
        domain: DomainSpec {
            lower: vec![0.0; 6],
            upper: vec![1.0; 6],
        },
        basis: BasisSpec {
            k: PerAxis::One(10),
            quadrature: Some(10),
            tolerance: Some(1e-2),
            max_rank: None,
            method: Method::Quadrature,
        },
        reference: ReferenceSpec::Samples {
            file: None,
            samples: Some(samples),
            components: Some(8),
            regularization: Some(5e-3),
            seed: Some(0),
        },
        controller: ControllerSpec::new(0.5, 0.01, vec![0.5, 0.5, 0.9, 0.5, 0.5, 0.5]),
    }
    .validate()
    .unwrap()
}

struct Times {
    mean: f64,
    median: f64,
    p99: f64,
    max: f64,
}

fn time(c: &mut dyn Controller, x0: &[f64], warm: usize, steps: usize) -> Times {
    let mut x = x0.to_vec();
    for _ in 0..warm {
        let s = c.step(&x).unwrap();
        x.copy_from_slice(s.next);
    }
    let mut t = Vec::with_capacity(steps);
    for _ in 0..steps {
        let t0 = Instant::now();
        let s = c.step(&x).unwrap();
        t.push(t0.elapsed().as_secs_f64() * 1e6);
        x.copy_from_slice(s.next);
    }
    summary(&mut t)
}

fn summary(t: &mut [f64]) -> Times {
    t.sort_by(f64::total_cmp);
    let rank = ((t.len() as f64 * 0.99).ceil() as usize).clamp(1, t.len());
    Times {
        mean: t.iter().sum::<f64>() / t.len() as f64,
        median: t[t.len() / 2],
        p99: t[rank - 1],
        max: t[t.len() - 1],
    }
}

/// Each update alone on the 6D spec, its steps back to back ("warm"), each after a pass
/// that writes 16 MiB ("cold": the data caches emptied, as in a daemon that does other work
/// between a robot's states), or each after a 1 ms sleep ("paced", a 1 kHz robot); in turn,
/// twice.
fn timing_cold(spec: &ValidSpec, what: &ergodic_engine::tt::TensorTrain) {
    let mut junk = vec![0u8; 16 << 20];
    println!("| update | metric_every | between steps | step median / p99 / max |");
    println!("|---|---|---|---|");
    for (u, every) in [
        (WUpdate::Fast, 1),
        (WUpdate::Splitting, 1),
        (WUpdate::Splitting, 10),
    ] {
        for mode in ["warm", "cold", "paced", "warm", "cold", "paced"] {
            let mut s = spec.clone();
            s.update = u;
            s.metric_every = every;
            let mut c = tt_controller(&s, what.clone()).unwrap();
            let mut x = spec.x0.clone();
            let mut t = Vec::with_capacity(3000);
            for k in 0..3050 {
                if mode == "cold" {
                    for (i, b) in junk.iter_mut().step_by(64).enumerate() {
                        *b = b.wrapping_add(i as u8);
                    }
                    std::hint::black_box(&junk);
                } else if mode == "paced" {
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                let t0 = Instant::now();
                let st = c.step(&x).unwrap();
                let dt = t0.elapsed().as_secs_f64() * 1e6;
                x.copy_from_slice(st.next);
                if k >= 50 {
                    t.push(dt);
                }
            }
            let t = summary(&mut t);
            println!(
                "| {u:?} | {every} | {mode} | {:.1} / {:.1} / {:.1} us |",
                t.median, t.p99, t.max
            );
        }
    }
}

const UPDATES: [(WUpdate, u32); 7] = [
    (WUpdate::Reference, 1),
    (WUpdate::Fast, 1),
    (WUpdate::Splitting, 1),
    (WUpdate::Fast, 10),
    (WUpdate::Splitting, 10),
    (WUpdate::Batched, 1),
    (WUpdate::Batched, 10),
];

/// The controllers of `UPDATES` stepped in turn, one step each per round (so that the load
/// of a shared machine falls on all alike), each on its own closed loop; two runs.
fn rows(case: &str, x0: &[f64], make: &dyn Fn(WUpdate, u32) -> TtController) {
    let steps = 5000;
    for run in 1..=2 {
        let mut cs: Vec<TtController> = UPDATES.iter().map(|&(u, e)| make(u, e)).collect();
        let mut xs = vec![x0.to_vec(); cs.len()];
        let mut ts = vec![Vec::with_capacity(steps); cs.len()];
        for k in 0..50 + steps {
            for ((c, x), t) in cs.iter_mut().zip(&mut xs).zip(&mut ts) {
                let t0 = Instant::now();
                let st = c.step(x).unwrap();
                let dt = t0.elapsed().as_secs_f64() * 1e6;
                x.copy_from_slice(st.next);
                if k >= 50 {
                    t.push(dt);
                }
            }
        }
        let got: Vec<Times> = ts.iter_mut().map(|t| summary(t)).collect();
        let fast = got[1].median;
        for ((&(u, every), t), c) in UPDATES.iter().zip(&got).zip(&cs) {
            println!(
                "| {case} | {run} | {u:?} | {every} | {:.1} / {:.1} / {:.1} us | {:.2}x | {:?} |",
                t.median,
                t.p99,
                t.max,
                t.median / fast,
                c.w_ranks()
            );
        }
    }
}

fn timing(spec: &ValidSpec, what: &ergodic_engine::tt::TensorTrain) {
    println!(
        "| case | run | update | metric_every | step median / p99 / max | median / Fast's (metric every step) | final W(t) ranks |"
    );
    println!("|---|---|---|---|---|---|---|");
    rows("6D insertion, cap 8", &spec.x0, &|u, every| {
        let mut s = spec.clone();
        s.update = u;
        s.metric_every = every;
        tt_controller(&s, what.clone()).unwrap()
    });
    let d = 15;
    let basis = CosineBasis::new(vec![5; d]).unwrap();
    let mut rng = Rng::new(15);
    let means: Vec<Vec<f64>> = (0..8)
        .map(|_| (0..d).map(|_| rng.uniform_in(0.3, 0.7)).collect())
        .collect();
    let g = Gmm::isotropic(vec![1.0 / 8.0; 8], means.clone(), 0.01).unwrap();
    let (x, _) = gauss_legendre_unit(10);
    let seeds = means
        .iter()
        .map(|m| {
            m.iter()
                .map(|&v| {
                    (0..10)
                        .min_by(|&a, &b| (x[a] - v).abs().total_cmp(&(x[b] - v).abs()))
                        .unwrap()
                })
                .collect()
        })
        .collect();
    let opts = CrossOptions {
        tolerance: 1e-2,
        seeds,
        ..CrossOptions::default()
    };
    let (what15, _) = method2_quadrature(&|y: &[f64]| g.pdf(y), &basis, 10, &opts).unwrap();
    rows("15D, K = 5, cap 17", &vec![0.5; d], &|u, every| {
        let o = TtControllerOptions {
            update: u,
            metric_every: every,
            ..TtControllerOptions::default()
        };
        let motion = Motion::new(Domain::unit(d), 0.1, 0.01).unwrap();
        TtController::new(motion, &basis, what15.clone(), &o).unwrap()
    });
}

/// Fig. 4's 15D case (K = 5, N = 10, one centred Gaussian of variance 0.015; W-hat and
/// Lambda^(1/2) at 1e-2, as `bench peers`): the fast, splitting and batched paths of 5000
/// steps from three starts, each path's metric judged by a controller fed its states that
/// rounds W(t) at 1e-10 under a cap of `REF_CAP` with Lambda^(1/2) at 1e-4 (no dense
/// reference exists in 15D), over the last 10 % of the steps; with the step's median beside.
fn quality15() {
    const REF_CAP: [usize; 2] = [32, 48];
    let d = 15;
    let basis = CosineBasis::new(vec![5; d]).unwrap();
    let g = Gmm::isotropic(vec![1.0], vec![vec![0.5; d]], 0.015).unwrap();
    let opts = CrossOptions {
        tolerance: 1e-2,
        seeds: vec![vec![5; d]],
        ..CrossOptions::default()
    };
    let (what, _) = method2_quadrature(&|y: &[f64]| g.pdf(y), &basis, 10, &opts).unwrap();
    let motion = Motion::new(Domain::unit(d), 0.1, 0.01).unwrap();
    let make = |update, cap: Option<usize>, w_tol: f64, l_tol: f64| {
        let o = TtControllerOptions {
            w_max_rank: cap,
            w_tolerance: w_tol,
            lambda_tolerance: l_tol,
            update,
            ..TtControllerOptions::default()
        };
        TtController::new(motion.clone(), &basis, what.clone(), &o).unwrap()
    };
    let steps = 5000;
    let tail = steps - steps / 10..;
    println!(
        "| x0 | update | step median | own metric | judged, cap {} | judged, cap {} | final W(t) ranks |",
        REF_CAP[0], REF_CAP[1]
    );
    println!("|---|---|---|---|---|---|---|");
    let starts: [Vec<f64>; 3] = [
        (0..d).map(|i| 0.3 + 0.4 * (i % 2) as f64).collect(),
        vec![0.5; d],
        (0..d)
            .map(|i| 0.2 + 0.6 * ((i * 7) % 5) as f64 / 4.0)
            .collect(),
    ];
    for x0 in &starts {
        for update in [WUpdate::Fast, WUpdate::Splitting, WUpdate::Batched] {
            let mut c = make(update, None, 1e-6, 1e-2);
            let t0 = Instant::now();
            let (path, own) = closed_loop(&mut c, x0, steps);
            let wall = t0.elapsed().as_secs_f64() * 1e6 / steps as f64;
            let mut c2 = make(update, None, 1e-6, 1e-2);
            let med = time(&mut c2, x0, 100, 2000).median;
            let judged: Vec<f64> = REF_CAP
                .iter()
                .map(|&cap| {
                    let mut r = make(WUpdate::Fast, Some(cap), 1e-10, 1e-4);
                    let m: Vec<f64> = path.iter().map(|x| r.step(x).unwrap().metric).collect();
                    mean(&m[tail.clone()])
                })
                .collect();
            println!(
                "| {:.2?} | {update:?} | {med:.1} us (mean {wall:.1} us) | {:.3e} | {:.3e} | {:.3e} | {:?} |",
                &x0[..3],
                mean(&own[tail.clone()]),
                judged[0],
                judged[1],
                c.w_ranks()
            );
        }
    }
}

/// Long runs in 3D (4 unequal components, K = 10, N = 40, u_max 0.5, dt 0.01, from
/// (0.5, 0.5, 0)): the control law steers Y to G = Lambda^(1/2) (.) Y-hat, both rounded at
/// the product tolerance, so the W(t) it steers to is G / Lambda' (Lambda' = Lambda^(1/2)
/// squared), whose true metric is sum Lambda (G / Lambda' - W-hat)^2 (exact Lambda, dense
/// W-hat): about where a long path levels off. Prints that per product tolerance, then the
/// true metric (the path fed through a dense controller) at 10k, 40k and 160k steps for the
/// defaults and for cap 8 with the product tolerance 1e-4, beside the dense controller's own.
fn floor() {
    use ergodic_engine::spectral::{lambda_dense, lambda_power_tt};
    use ergodic_engine::tt::Truncation;
    let cov = |s: f64| -> Vec<Vec<f64>> {
        (0..3)
            .map(|i| (0..3).map(|j| if i == j { s * s } else { 0.0 }).collect())
            .collect()
    };
    let spec = Spec {
        domain: DomainSpec {
            lower: vec![0.0; 3],
            upper: vec![1.0; 3],
        },
        basis: BasisSpec {
            k: PerAxis::One(10),
            quadrature: Some(40),
            tolerance: Some(1e-3),
            max_rank: None,
            method: Method::Quadrature,
        },
        reference: ReferenceSpec::Gmm {
            weights: vec![0.4, 0.3, 0.2, 0.1],
            means: vec![
                vec![0.25, 0.3, 0.7],
                vec![0.7, 0.25, 0.4],
                vec![0.6, 0.75, 0.65],
                vec![0.3, 0.7, 0.25],
            ],
            covariances: [0.08, 0.06, 0.1, 0.05].iter().map(|&s| cov(s)).collect(),
        },
        controller: ControllerSpec::new(0.5, 0.01, vec![0.5, 0.5, 0.0]),
    }
    .validate()
    .unwrap();
    let sizes = spec.basis.sizes().to_vec();
    let what = preprocess(&spec).unwrap().what;
    let dense_what = ergodic_engine::preprocess::preprocess_dense(&spec, 1 << 30).unwrap();
    let lambda = lambda_dense(&sizes);
    let defaults = TtControllerOptions::default();
    let (half, _) = lambda_power_tt(&sizes, 0.5, defaults.lambda_tolerance, 32).unwrap();
    let h = half.to_full();
    println!("| product tolerance | G's ranks | true metric of the W(t) the law steers to |");
    println!("|---|---|---|");
    for prod in [1e-3, 1e-4, 1e-5, 1e-6] {
        let t = Truncation::tolerance(prod);
        let yhat = half.hadamard(&what).unwrap().round(t).unwrap();
        let g = half.hadamard(&yhat).unwrap().round(t).unwrap();
        let floor: f64 = (g.to_full().iter().zip(&h))
            .zip(lambda.iter().zip(&dense_what))
            .map(|((g, h), (l, w))| l * (g / (h * h) - w).powi(2))
            .sum();
        println!("| {prod:e} | {:?} | {floor:.2e} |", g.ranks());
    }
    let marks = [10_000, 40_000, 160_000];
    let at_marks = |c: &mut dyn Controller, judged: bool| -> Vec<f64> {
        let mut judge = dense_controller(&spec, 1 << 30).unwrap();
        let mut x = spec.x0.clone();
        let mut out = Vec::new();
        for step in 1..=marks[marks.len() - 1] {
            let s = c.step(&x).unwrap();
            let metric = if judged {
                judge.step(&x).unwrap().metric
            } else {
                s.metric
            };
            x.copy_from_slice(s.next);
            if marks.contains(&step) {
                out.push(metric);
            }
        }
        out
    };
    let dense = at_marks(&mut dense_controller(&spec, 1 << 30).unwrap(), false);
    println!(
        "| W(t) cap, product tolerance | true metric at 10k / 40k / 160k steps | / the dense controller's |"
    );
    println!("|---|---|---|");
    println!(
        "| dense controller | {:.2e} / {:.2e} / {:.2e} | 1 |",
        dense[0], dense[1], dense[2]
    );
    let motion = ergodic_engine::preprocess::motion(&spec).unwrap();
    for (cap, prod) in [(None, defaults.product_tolerance), (Some(8), 1e-4)] {
        let o = TtControllerOptions {
            w_max_rank: cap,
            product_tolerance: prod,
            ..TtControllerOptions::default()
        };
        let mut c = TtController::new(motion.clone(), &spec.basis, what.clone(), &o).unwrap();
        let got = at_marks(&mut c, true);
        println!(
            "| {}, {prod:e} | {:.2e} / {:.2e} / {:.2e} | {:.2} / {:.2} / {:.2} |",
            cap.map_or(format!("{} (the default)", default_w_rank(3)), |c| c
                .to_string()),
            got[0],
            got[1],
            got[2],
            got[0] / dense[0],
            got[1] / dense[1],
            got[2] / dense[2]
        );
    }
}

fn closed_loop(c: &mut dyn Controller, x0: &[f64], steps: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
    let mut x = x0.to_vec();
    let (mut path, mut metric) = (Vec::new(), Vec::new());
    for _ in 0..steps {
        path.push(x.clone());
        let s = c.step(&x).unwrap();
        metric.push(s.metric);
        x.copy_from_slice(s.next);
    }
    (path, metric)
}

/// The true metric of TT paths (each fed through a dense controller) over the last 10 % of
/// 5000 steps from each start, against the dense controller's own path from there.
fn quality(
    spec: &ValidSpec,
    what: &ergodic_engine::tt::TensorTrain,
    caps: &[usize],
    starts: &[Vec<f64>],
) {
    let steps = 5000;
    let tail = |v: &[f64]| v[v.len() - v.len() / 10..].iter().sum::<f64>() / (v.len() / 10) as f64;
    println!(
        "| x0 | update | cap | TT path's true metric, last 10 % of {steps} | dense's | ratio | TT's own |"
    );
    println!("|---|---|---|---|---|---|---|");
    for x0 in starts {
        let mut dense = dense_controller(spec, 8 << 30).unwrap();
        let dense_tail = tail(&closed_loop(&mut dense, x0, steps).1);
        for &cap in caps {
            for u in [WUpdate::Fast, WUpdate::Splitting, WUpdate::Batched] {
                let mut s = spec.clone();
                s.update = u;
                s.w_max_rank = Some(cap);
                let mut t = tt_controller(&s, what.clone()).unwrap();
                let (path, own) = closed_loop(&mut t, x0, steps);
                let mut judge = dense_controller(spec, 8 << 30).unwrap();
                let truth: Vec<f64> = path.iter().map(|x| judge.step(x).unwrap().metric).collect();
                let tt_tail = tail(&truth);
                println!(
                    "| {x0:.2?} | {u:?} | {cap} | {tt_tail:.3e} | {dense_tail:.3e} | {:.3} | {:.3e} |",
                    tt_tail / dense_tail,
                    tail(&own)
                );
            }
        }
    }
}

/// 3D, K = 10, the controller tests' references (`control/tests.rs`: the 3-component
/// mixture, a mixture fitted by EM to 400 of its samples, uniform), three starts each: the
/// true metric of each path over the last 2000 of 20,000 steps against the dense
/// controller's own, at caps 5 (the default in 3D) and 8, for the fast, splitting and batched
/// updates.
fn quality3() {
    let d = 3;
    let means = vec![
        (0..d).map(|i| 0.3 + 0.05 * i as f64).collect::<Vec<_>>(),
        (0..d).map(|i| 0.7 - 0.1 * i as f64).collect(),
        (0..d)
            .map(|i| if i % 2 == 0 { 0.25 } else { 0.75 })
            .collect(),
    ];
    let g = Gmm::isotropic(vec![0.4, 0.35, 0.25], means, 0.01).unwrap();
    let mut rng = Rng::new(3);
    let samples = g.sample(&mut rng, 400);
    let fit_opts = ergodic_engine::density::FitOptions {
        components: 3,
        regularization: 1e-3,
        ..Default::default()
    };
    let (fitted, _) = Gmm::fit(&samples, &fit_opts).unwrap();
    let gmm_pdf = |y: &[f64]| g.pdf(y);
    let fit_pdf = |y: &[f64]| fitted.pdf(y);
    let uniform = |_: &[f64]| 1.0;
    type Pdf<'a> = &'a (dyn Fn(&[f64]) -> f64 + Sync);
    let kinds: [(&str, Pdf); 3] = [
        ("gmm", &gmm_pdf),
        ("samples", &fit_pdf),
        ("uniform", &uniform),
    ];
    let basis = CosineBasis::new(vec![10; d]).unwrap();
    let motion = Motion::new(Domain::unit(d), 0.2, 0.01).unwrap();
    let steps = 20_000;
    let tail = |v: &[f64]| v[steps - 2000..].iter().sum::<f64>() / 2000.0;
    println!(
        "| reference | x0 | cap 5 Fast | cap 5 Splitting | cap 5 Batched | cap 8 Fast | cap 8 Splitting | cap 8 Batched |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (name, pdf) in kinds {
        let dense_what = dense_quadrature(pdf, &basis, 24, 1 << 30).unwrap();
        let opts = CrossOptions {
            tolerance: 1e-3,
            ..Default::default()
        };
        let (what, _) = method2_quadrature(pdf, &basis, 24, &opts).unwrap();
        let dense =
            || DenseController::new(motion.clone(), &basis, dense_what.clone(), 1 << 30).unwrap();
        for x0 in [[0.5, 0.5, 0.0], [0.2, 0.7, 0.4], [0.9, 0.1, 0.6]] {
            let dl = tail(&closed_loop(&mut dense(), &x0, steps).1);
            let mut line = format!("| {name} | {x0:?} |");
            for cap in [5, 8] {
                for update in [WUpdate::Fast, WUpdate::Splitting, WUpdate::Batched] {
                    let o = TtControllerOptions {
                        update,
                        w_max_rank: Some(cap),
                        ..TtControllerOptions::default()
                    };
                    let mut tt =
                        TtController::new(motion.clone(), &basis, what.clone(), &o).unwrap();
                    let (path, _) = closed_loop(&mut tt, &x0, steps);
                    let mut judge = dense();
                    let truth: Vec<f64> =
                        path.iter().map(|x| judge.step(x).unwrap().metric).collect();
                    line += &format!(" {:.2} |", tail(&truth) / dl);
                }
            }
            println!("{line}");
        }
    }
}

fn main() {
    match std::env::args().nth(1).as_deref() {
        Some("quality-3d") => return quality3(),
        Some("quality-15d") => return quality15(),
        Some("floor") => return floor(),
        _ => {}
    }
    let arg = std::env::args().nth(1).unwrap_or_else(|| "timing".into());
    let spec = spec6();
    let pre = preprocess(&spec).unwrap();
    println!("6D W-hat ranks {:?}", pre.what.ranks());
    match arg.as_str() {
        "timing" => timing(&spec, &pre.what),
        "timing-cold" => timing_cold(&spec, &pre.what),
        "quality" => quality(&spec, &pre.what, &[8], std::slice::from_ref(&spec.x0)),
        "quality-caps" => quality(
            &spec,
            &pre.what,
            &[4, 8, 16],
            std::slice::from_ref(&spec.x0),
        ),
        "quality-starts" => quality(
            &spec,
            &pre.what,
            &[8],
            &[
                vec![0.2, 0.7, 0.4, 0.6, 0.3, 0.5],
                vec![0.8, 0.3, 0.6, 0.4, 0.7, 0.2],
            ],
        ),
        "timing-caps" => {
            println!(
                "| case | run | update | metric_every | step median / p99 / max | median / Fast's | final W(t) ranks |"
            );
            println!("|---|---|---|---|---|---|---|");
            for cap in [4, 16] {
                rows(
                    &format!("6D insertion, cap {cap}"),
                    &spec.x0,
                    &|u, every| {
                        let mut s = spec.clone();
                        s.update = u;
                        s.metric_every = every;
                        s.w_max_rank = Some(cap);
                        tt_controller(&s, pre.what.clone()).unwrap()
                    },
                );
            }
        }
        "profile" => {
            let update = match std::env::args().nth(2).as_deref() {
                None | Some("batched") => WUpdate::Batched,
                Some("splitting") => WUpdate::Splitting,
                Some("fast") => WUpdate::Fast,
                Some(other) => panic!("unknown update {other}"),
            };
            let mut s = spec.clone();
            s.update = update;
            let mut c = tt_controller(&s, pre.what.clone()).unwrap();
            let n = std::env::var("STEPS").map_or(40000, |v| v.parse().unwrap());
            let t = time(&mut c, &spec.x0, 50, n);
            println!(
                "{update:?} median {:.1} us, mean {:.1}, p99 {:.0}, max {:.0}",
                t.median, t.mean, t.p99, t.max
            );
        }
        "trace" => {
            // Bits to compare builds by: every state of 3000 batched steps, hashed.
            let mut s = spec.clone();
            s.update = WUpdate::Batched;
            let mut c = tt_controller(&s, pre.what.clone()).unwrap();
            let mut x = spec.x0.clone();
            let mut h: u64 = 0xcbf2_9ce4_8422_2325;
            for _ in 0..3000 {
                let st = c.step(&x).unwrap();
                x.copy_from_slice(st.next);
                for v in x.iter().chain([&st.metric]) {
                    h = (h ^ v.to_bits()).wrapping_mul(0x0100_0000_01b3);
                }
            }
            println!("trace {h:016x}");
        }
        "zrank" => {
            // The ranks of Lambda (.) W(t) = Lambda^(1/2) (.) Y (the train the control law
            // contracts) along a batched path, rounded at 1e-2 and 1e-3, beside Y's.
            let mut s = spec.clone();
            s.update = WUpdate::Batched;
            let mut c = tt_controller(&s, pre.what.clone()).unwrap();
            let half = c.lambda_half().0.clone();
            let g = half.hadamard(&half).unwrap().hadamard(&pre.what).unwrap();
            let mut x = spec.x0.clone();
            for k in 1..=5000 {
                let st = c.step(&x).unwrap();
                x.copy_from_slice(st.next);
                if k % 1000 == 0 {
                    let y = c.y().unwrap();
                    let z = half.hadamard(&y).unwrap();
                    let r = |tol: f64| z.round(Truncation::tolerance(tol)).unwrap().ranks();
                    let dz = z.add(&g.scaled(-1.0)).unwrap();
                    let rd = |tol: f64| dz.round(Truncation::tolerance(tol)).unwrap().ranks();
                    println!(
                        "step {k}: Y {:?}, Lambda (.) W at 1e-2 {:?}, at 1e-3 {:?}; \
                         Lambda (.) (W - W-hat) at 1e-1 {:?}, 1e-2 {:?}",
                        y.ranks(),
                        r(1e-2),
                        r(1e-3),
                        rd(1e-1),
                        rd(1e-2)
                    );
                }
            }
        }
        "quality-many" => {
            let mut rng = Rng::new(6);
            let starts: Vec<Vec<f64>> = (0..8)
                .map(|_| (0..6).map(|_| rng.uniform_in(0.1, 0.9)).collect())
                .collect();
            quality(&spec, &pre.what, &[8], &starts);
        }
        other => panic!("unknown mode {other}"),
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}
