//! Scratch harness: the reference, fast and splitting W(t) updates timed in the same process
//! (6D insertion spec and the 15D case of `bench targets`), and the 6D paths' true metric.
//! `cargo run --release -p ergodic-engine --example split_bench [-- timing|quality|profile]`
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::time::Instant;

use ergodic_engine::control::{Controller, Motion, TtController, TtControllerOptions, WUpdate};
use ergodic_engine::density::{Density, Gmm};
use ergodic_engine::preprocess::{dense_controller, preprocess, tt_controller};
use ergodic_engine::rng::Rng;
use ergodic_engine::spec::{
    BasisSpec, ControllerSpec, DomainSpec, Method, PerAxis, ReferenceSpec, Spec, ValidSpec,
};
use ergodic_engine::spectral::{CosineBasis, Domain, gauss_legendre_unit, method2_quadrature};
use ergodic_engine::tt::CrossOptions;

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
        controller: ControllerSpec {
            u_max: 0.5,
            dt: 0.01,
            x0: vec![0.5, 0.5, 0.9, 0.5, 0.5, 0.5],
            max_rank: None,
            speed_units: None,
            metric_every: None,
            update: None,
            dynamics: None,
            a_max: None,
            damping: None,
        },
    }
    .validate()
    .unwrap()
}

struct Times {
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
        median: t[t.len() / 2],
        p99: t[rank - 1],
        max: t[t.len() - 1],
    }
}

const UPDATES: [(WUpdate, u32); 5] = [
    (WUpdate::Reference, 1),
    (WUpdate::Fast, 1),
    (WUpdate::Splitting, 1),
    (WUpdate::Fast, 10),
    (WUpdate::Splitting, 10),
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

fn quality(spec: &ValidSpec, what: &ergodic_engine::tt::TensorTrain, caps: &[usize]) {
    let steps = 5000;
    let tail = |v: &[f64]| v[v.len() - v.len() / 10..].iter().sum::<f64>() / (v.len() / 10) as f64;
    let mut dense = dense_controller(spec, 8 << 30).unwrap();
    let dense_tail = tail(&closed_loop(&mut dense, &spec.x0, steps).1);
    println!(
        "| update | cap | TT path's true metric, last 10 % of {steps} | dense's | ratio | TT's own |"
    );
    println!("|---|---|---|---|---|---|");
    for &cap in caps {
        for u in [WUpdate::Fast, WUpdate::Splitting] {
            let mut s = spec.clone();
            s.update = u;
            s.w_max_rank = Some(cap);
            let mut t = tt_controller(&s, what.clone()).unwrap();
            let (path, own) = closed_loop(&mut t, &spec.x0, steps);
            let mut judge = dense_controller(spec, 8 << 30).unwrap();
            let truth: Vec<f64> = path.iter().map(|x| judge.step(x).unwrap().metric).collect();
            let tt_tail = tail(&truth);
            println!(
                "| {u:?} | {cap} | {tt_tail:.3e} | {dense_tail:.3e} | {:.3} | {:.3e} |",
                tt_tail / dense_tail,
                tail(&own)
            );
        }
    }
}

fn main() {
    let arg = std::env::args().nth(1).unwrap_or_else(|| "timing".into());
    let spec = spec6();
    let pre = preprocess(&spec).unwrap();
    println!("6D W-hat ranks {:?}", pre.what.ranks());
    match arg.as_str() {
        "timing" => timing(&spec, &pre.what),
        "quality" => quality(&spec, &pre.what, &[8]),
        "quality-caps" => quality(&spec, &pre.what, &[4, 8, 16]),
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
            let mut s = spec.clone();
            s.update = WUpdate::Splitting;
            let mut c = tt_controller(&s, pre.what.clone()).unwrap();
            let t = time(&mut c, &spec.x0, 50, 40000);
            println!("splitting median {:.1} us", t.median);
        }
        other => panic!("unknown mode {other}"),
    }
}
