//! A `sim-bridge trials` run: fit the reference to synthetic demonstrations, create the
//! session on `ergodicd`, run the trials with the chosen strategy (showing them in Rerun when
//! asked), and report them ([`crate::report`]).

use std::time::Duration;

use ergodic_client::{Client, ClientError, peer_config};
use ergodic_engine::rng::Rng;
use ergodic_protocol::{Observation, State};
use nalgebra::Isometry3;

use crate::cli::{Config, DEMONSTRATIONS, Strategy};
use crate::closed_loop::{ClosedLoop, Steering};
use crate::grasp::{self, Demonstrations, GraspError, Reference};
use crate::policies::{Sampling, Trajectory};
use crate::report::{self, WriteError};
use crate::trial::{self, Policy, TrialError, TrialOutcome, TrueGrasp};
use crate::views::{self, SimFrame};

/// Why a run stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The reference could not be fitted.
    #[error("fitting the reference to the demonstrations")]
    Reference(#[source] GraspError),
    /// The async runtime could not start.
    #[error(transparent)]
    Runtime(std::io::Error),
    /// The daemon could not be reached, or refused a request.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// A trial could not run.
    #[error(transparent)]
    Trial(#[from] TrialError),
    /// The Rerun sink could not start.
    #[error("--rerun")]
    Rerun(#[source] ergodic_viz::VizError),
    /// A report could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// Runs `config`'s trials and prints Table IV (stdout) and each trial's diagnosis (stderr).
pub fn run(config: &Config) -> Result<(), RunError> {
    let Config {
        strategy,
        trials,
        seed,
        ref session,
        ..
    } = *config;
    let trial_config = &config.trial;
    let g = trial_config.geometry.clone();
    let (demos, reference) = reference_side(config)?;
    let x0 = reference.clamp(&reference.to_r6(&trial::start_pose(&g, trial_config.start_height)));

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(RunError::Runtime)?;
    let client = rt.block_on(async {
        let c = Client::open(
            peer_config(std::slice::from_ref(&config.connect))?,
            &config.prefix,
        )
        .await?
        .with_timeout(Duration::from_secs(30));
        c.wait_for_daemon(Duration::from_secs(20)).await?;
        Ok::<_, ClientError>(c)
    })?;
    if strategy != Strategy::Sampling {
        let _ = rt.block_on(client.delete(session));
        let info = rt.block_on(client.create(reference.session(
            session,
            (config.u_max, config.a_max),
            (config.speed_units, config.update),
            &x0,
        )))?;
        eprintln!(
            "session {session}: W-hat ranks {:?}, preprocessed in {:.2} s",
            info.what_ranks,
            info.preprocess_us as f64 * 1e-6
        );
    }
    let steps = (trial_config.max_time / trial_config.policy_dt).round() as usize;
    let mut policy: Box<dyn Policy + '_> = match strategy {
        Strategy::ClosedLoop => Box::new(ClosedLoop::new(
            &rt,
            &client,
            session,
            trial_config.pacing,
            Steering::new(
                session,
                reference.clone(),
                trial_config.policy_dt,
                config.closed_loop.clone(),
            ),
        )?),
        Strategy::OpenLoop => {
            let traj = offline_trajectory(&rt, &client, session, x0, steps)?;
            Box::new(Trajectory::new(traj, reference.clone()))
        }
        Strategy::Sampling => Box::new(Sampling::new(
            reference.clone(),
            seed,
            config.u_max,
            config.speed_units,
            trial_config.policy_dt,
        )),
    };

    let sink = ergodic_viz::Sink::start_with(
        &config.rerun,
        ergodic_viz::StreamOptions {
            recording_id: config.rerun_recording_id.clone(),
            blueprint: Some(views::blueprint(session, &ergodic_viz::coverage_pairs(6))),
        },
        views::SimViews::new,
    )
    .map_err(RunError::Rerun)?;
    sink.send_wait(SimFrame::Setup {
        geometry: g.clone(),
        reference: Box::new(reference.clone()),
        inside: demos.demos.iter().map(|d| d.inside).collect(),
    });
    let mut step0 = 0u64;
    let mut rows: Vec<TrialOutcome> = Vec::with_capacity(trials);
    for (i, e) in trial_grasps(config, &demos).into_iter().enumerate() {
        sink.send_wait(SimFrame::Trial {
            n: i,
            step: step0,
            grasp: grasp::grasp_row(&e),
        });
        let handle = sink.handle();
        let watch = trial::Watch {
            sink: &handle,
            step0,
        };
        let truth = TrueGrasp::new(e);
        let o = trial::run_trial_watched(
            trial_config,
            &reference,
            &truth,
            seed.wrapping_add(i as u64),
            policy.as_mut(),
            Some(watch),
        )?;
        step0 += (o.sim_s / trial_config.policy_dt).ceil() as u64 + 1;
        sink.send_wait(SimFrame::Outcome {
            n: i,
            time_s: o.time_s,
        });
        let result = match (o.time_s, o.failure) {
            (Some(t), _) => format!("inserted at {t:.2} s"),
            (None, Some(k)) => format!("fail, {}", k.meaning()),
            (None, None) => "fail".to_string(),
        };
        eprintln!(
            "trial {i}: {result} ({:.1} s simulated in {:.1} s, {} refused, {} saturated steps)",
            o.sim_s,
            o.wall_s,
            o.safety.total(),
            o.torque_saturated_steps
        );
        report::diagnose(&g, &reference, &e, &o, seed.wrapping_add(i as u64));
        if let Some(dir) = &config.trace {
            report::write_trace(&dir.join(format!("trial-{i}.csv")), &o)?;
        }
        rows.push(o);
    }
    if strategy != Strategy::Sampling {
        let _ = rt.block_on(client.delete(session));
    }
    if sink.enabled() {
        let dropped = sink.dropped();
        sink.close();
        if dropped > 0 {
            eprintln!("rerun: {dropped} frames dropped (the sink's queue was full)");
        }
    }
    let (sim, wall): (f64, f64) = rows
        .iter()
        .fold((0.0, 0.0), |(s, w), r| (s + r.sim_s, w + r.wall_s));
    println!("{}", report::table(strategy.name(), trials, &rows));
    println!("{}", report::failures(&rows));
    eprintln!(
        "{:.1} s simulated in {:.1} s of wall time ({:.1}x real time)",
        sim,
        wall,
        sim / wall.max(1e-9)
    );
    if let Some(path) = &config.out {
        report::write_rows(path, strategy.name(), &rows)?;
    }
    Ok(())
}

/// What the controller side is built from, before any trial's grasp is drawn: the
/// demonstrations (drawn from the seed) and the reference fitted to what they recorded.
pub fn reference_side(config: &Config) -> Result<(Demonstrations, Reference), RunError> {
    let t = &config.trial;
    let demos = grasp::demonstrations_with(
        &t.geometry,
        &mut Rng::new(config.seed),
        DEMONSTRATIONS,
        config.grasps,
        &t.grasp,
        &config.approach,
    );
    let reference = Reference::fit_with(&demos.demos, config.seed, config.prior, config.box_pad)
        .map_err(RunError::Reference)?;
    Ok((demos, reference))
}

/// The trials' grasp errors in order: drawn from the seed's own stream, or with
/// `--demonstrated-grasps` the demonstrations' grasps in turn. Only the physics and the
/// record get them (each wrapped in a [`TrueGrasp`]).
pub fn trial_grasps(config: &Config, demos: &Demonstrations) -> Vec<Isometry3<f64>> {
    let mut rng = Rng::new(config.seed ^ 0x9e37_79b9_7f4a_7c15);
    (0..config.trials)
        .map(|i| {
            if config.demonstrated_grasps {
                demos.grasps[i % demos.grasps.len()]
            } else {
                grasp::sample_grasp(&mut rng, &config.trial.grasp)
            }
        })
        .collect()
}

/// The open-loop trajectory: the daemon's controller fed its own commands, offline.
fn offline_trajectory(
    rt: &tokio::runtime::Runtime,
    client: &Client,
    session: &str,
    x0: [f64; 6],
    steps: usize,
) -> Result<Vec<[f64; 6]>, ClientError> {
    rt.block_on(client.reset(session))?;
    let mut x = x0;
    let mut out = Vec::with_capacity(steps);
    for seq in 0..steps as u64 {
        let state = State {
            session: session.to_string(),
            agent: 0,
            seq: seq + 1,
            stamp_ns: seq * 10_000_000,
            observation: Observation::Point(x.to_vec()),
            velocity: None,
        };
        let cmd = rt.block_on(client.step(state))?;
        x = std::array::from_fn(|i| cmd.next.get(i).copied().unwrap_or(x[i]));
        out.push(x);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::cli::Cli;
    use clap::Parser;

    fn config(args: &[&str]) -> Config {
        let argv = ["sim-bridge", "trials"].iter().chain(args);
        Config::from_cli(Cli::try_parse_from(argv).unwrap()).unwrap()
    }

    #[test]
    fn the_reference_side_is_the_same_whichever_grasps_the_trials_get() {
        // New grasps or the demonstrated ones: the demonstrations and the reference fitted
        // to them are the same bit for bit (Debug prints each f64 so that it reads back
        // exactly), while the trials' grasps are not.
        let drawn = config(&["--trials", "3", "--seed", "2"]);
        let shown = config(&["--trials", "3", "--seed", "2", "--demonstrated-grasps"]);
        let (d1, r1) = reference_side(&drawn).unwrap();
        let (d2, r2) = reference_side(&shown).unwrap();
        assert_eq!(d1, d2);
        assert_eq!(format!("{r1:?}"), format!("{r2:?}"));
        let (g1, g2) = (trial_grasps(&drawn, &d1), trial_grasps(&shown, &d2));
        assert_eq!(g2, d2.grasps[..3]);
        assert!(g1.iter().zip(&g2).all(|(a, b)| a != b), "{g1:?}");
    }
}
