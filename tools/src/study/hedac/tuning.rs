//! How HEDAC's parameters were chosen: on seeds 100-104, never on the reported seed 0, each
//! parameter of [`Params::for_dim`] against the values beside it, by the mean time to
//! detection with a miss counted as the horizon (Table III's second mean). Minutes of CPU, so
//! ignored by default: `cargo test --workspace --bin ergodic -- --ignored hedac_parameters
//! --nocapture --test-threads 1`.

use super::{Field, Params};
use crate::study::sim::{Config, Setting, Strategy, TABLE_VOLUME, run_trial};

/// Seeds the parameters were chosen on.
const SEEDS: [u64; 5] = [100, 101, 102, 103, 104];

/// Mean detection time of HEDAC with `p` in dimension `d` over [`SEEDS`] x 10 mixtures x
/// 10 targets, a miss counted as the horizon; and the misses.
fn score(d: usize, p: Params) -> (f64, usize) {
    let (mut total, mut trials, mut misses) = (0.0, 0, 0);
    for seed in SEEDS {
        let cfg = Config {
            seed,
            ..Config::default()
        };
        for g in 0..cfg.gmms {
            let mut s = Setting::new(d, g, &cfg, TABLE_VOLUME, cfg.targets).unwrap();
            s.hedac = Some(Field::new(&s.gmm, p, cfg.dt).unwrap());
            for t in 0..cfg.targets {
                let ball = s.targets[t].clone();
                let mut sensor = s.sensor(t, &cfg);
                let mut m = s.mover(Strategy::Hedac, t, &cfg).unwrap();
                let hit = run_trial(
                    &mut *m,
                    &ball,
                    cfg.dt,
                    cfg.horizon,
                    &mut sensor,
                    &mut |_| {},
                )
                .unwrap();
                total += hit.unwrap_or(cfg.horizon);
                misses += usize::from(hit.is_none());
                trials += 1;
            }
        }
    }
    (total / trials as f64, misses)
}

/// Each parameter halved and doubled (the grid: the sizes beside it), the others held.
fn neighbours(p: Params, d: usize) -> Vec<(String, Params)> {
    let cells: &[usize] = if d == 2 { &[64, 150] } else { &[24, 40] };
    let mut out = Vec::new();
    for &c in cells {
        out.push((format!("cells {c}"), Params { cells: c, ..p }));
    }
    for f in [0.5, 2.0] {
        out.push((
            format!("alpha x{f}"),
            Params {
                alpha: p.alpha * f,
                ..p
            },
        ));
        out.push((
            format!("sigma x{f}"),
            Params {
                sigma: p.sigma * f,
                ..p
            },
        ));
        let beta = if p.beta > 0.0 { p.beta * f } else { 0.1 * f };
        out.push((format!("beta {beta}"), Params { beta, ..p }));
    }
    out
}

/// Scores the chosen parameters and each neighbour (two at a time, on two threads) and checks
/// that no neighbour is faster by more than [`NOISE`].
fn check(d: usize) {
    let chosen = Params::for_dim(d).unwrap();
    let mut all = vec![("chosen".to_string(), chosen)];
    all.extend(neighbours(chosen, d));
    let mut scores = Vec::new();
    for pair in all.chunks(2) {
        std::thread::scope(|s| {
            let runs: Vec<_> = pair
                .iter()
                .map(|(_, p)| s.spawn(move || score(d, *p)))
                .collect();
            scores.extend(runs.into_iter().map(|r| r.join().unwrap()));
        });
    }
    for ((name, p), (s, m)) in all.iter().zip(&scores) {
        println!("{d}D {name} {p:?}: {s:.1} s, {m} misses of 500");
    }
    let best = scores[0].0;
    for ((name, p), (s, _)) in all.iter().zip(&scores).skip(1) {
        assert!(
            *s >= best * (1.0 - NOISE),
            "{d}D: {name} ({p:?}) does better, {s:.1} s"
        );
    }
}

/// A neighbour faster by less than this fraction does not count: the 150-cell grid in 2D was
/// 0.6 % faster (49.9 s against 50.2 s, one miss against none) at 4.5 times the cost, and we
/// kept 100 cells (docs/STUDY.md). The tolerance was set after that measurement.
const NOISE: f64 = 0.01;

#[test]
#[ignore = "minutes of CPU; run by hand, see the module's doc"]
fn hedac_parameters_2d_beat_their_neighbours_on_seeds_100_to_104() {
    check(2);
}

#[test]
#[ignore = "minutes of CPU; run by hand, see the module's doc"]
fn hedac_parameters_3d_beat_their_neighbours_on_seeds_100_to_104() {
    check(3);
}
