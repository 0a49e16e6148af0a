//! The `sim-bridge trials` flags: their defaults, where each lands in the [`Config`], and
//! the refusals that name the flag.
#![allow(clippy::unwrap_used)]
use super::*;
use crate::disturbances::Disturbances;

fn config(args: &[&str]) -> Result<Config, ConfigError> {
    let argv = ["sim-bridge", "trials"].iter().chain(args);
    Config::from_cli(Cli::try_parse_from(argv).unwrap())
}

#[test]
fn second_order_takes_an_acceleration_bound_and_first_order_refuses_one() {
    assert_eq!(config(&[]).unwrap().a_max, None);
    let c = config(&["--dynamics", "second-order"]).unwrap();
    assert_eq!(c.a_max, Some(30.0), "10 u_max per second by default");
    let c = config(&["--dynamics", "second-order", "--a-max", "4"]).unwrap();
    assert_eq!(c.a_max, Some(4.0));
    assert!(matches!(
        config(&["--a-max", "4"]),
        Err(ConfigError::AMaxFirstOrder)
    ));
    assert!(matches!(
        config(&["--dynamics", "second-order", "--a-max=-1"]),
        Err(ConfigError::NotPositive { flag: "a-max", .. })
    ));
}

/// The bridge's sessions round W(t) with the fast update unless told (the update its
/// documented trials ran with); `--update batched` asks for the daemon's default.
#[test]
fn the_update_is_fast_unless_named() {
    assert_eq!(config(&[]).unwrap().update, WUpdate::Fast);
    let c = config(&["--update", "batched"]).unwrap();
    assert_eq!(c.update, WUpdate::Batched);
    assert!(Cli::try_parse_from(["sim-bridge", "trials", "--update", "quick"]).is_err());
}

#[test]
fn the_defaults_are_the_papers_closed_loop() {
    let c = config(&[]).unwrap();
    assert_eq!(c.strategy, Strategy::ClosedLoop);
    assert_eq!((c.trials, c.seed, c.grasps), (10, 0, 12));
    assert_eq!(c.connect, "tcp/127.0.0.1:7447");
    assert_eq!(
        (c.prefix.as_str(), c.session.as_str()),
        ("ergodic", "sim-bridge")
    );
    // 3 box sides per second unless --speed-units domain, whose default is 0.05.
    assert_eq!((c.u_max, c.speed_units), (3.0, SpeedUnits::UnitBox));
    let d = config(&["--speed-units", "domain"]).unwrap();
    assert_eq!((d.u_max, d.speed_units), (0.05, SpeedUnits::Domain));
    assert_eq!(c.trial.pacing, Pacing::Lockstep);
    assert_eq!(c.trial.trace_every, 0);
    assert_eq!(c.trial.scene.grasp, GraspModel::default());
    let cl = &c.closed_loop;
    assert_eq!((cl.lead, cl.transport), (Lead::Desired, Transport::Pubsub));
    assert_eq!(cl.leash, Leash::default());
    assert_eq!(cl.leash.lateral, Some(Leash::LATERAL));
    assert_eq!(cl.plunge_orientation, PlungeOrientation::Wiggle);
    let p = cl.plunge.unwrap();
    let mut wiggling = Plunge::new(&c.trial.geometry, &c.trial.grasp);
    wiggling.patience = Plunge::WIGGLE_PATIENCE;
    assert_eq!(p, wiggling);
    assert_eq!(c.approach, grasp::Approach::default());
    assert_eq!(c.rerun, ergodic_viz::Target::Off);
    // The robustness flags are off: the arm as simulated before them.
    assert_eq!(c.trial.disturbances, Disturbances::default());
    assert_eq!(c.trial.scene.peg_mass_scale, 1.0);
}

#[test]
fn the_robustness_flags_reach_the_trial() {
    let c = config(&[
        "--encoder-noise",
        "1e-4",
        "--torque-noise",
        "0.01",
        "--command-delay-ms",
        "5",
        "--peg-mass-scale",
        "1.1",
    ])
    .unwrap();
    let d = c.trial.disturbances;
    assert_eq!((d.encoder_noise, d.torque_noise), (1e-4, 0.01));
    assert_eq!(d.command_delay_ns, 5_000_000);
    assert_eq!(c.trial.scene.peg_mass_scale, 1.1);
    // The ends of the ranges are allowed; a fraction of a millisecond is kept to the ns.
    let c = config(&[
        "--encoder-noise",
        "0.01",
        "--torque-noise",
        "1",
        "--command-delay-ms",
        "0.25",
        "--peg-mass-scale",
        "10",
    ])
    .unwrap();
    assert_eq!(c.trial.disturbances.command_delay_ns, 250_000);
}

#[test]
fn a_robustness_flag_out_of_its_range_is_refused_naming_it_and_its_value() {
    for (flag, value) in [
        ("--encoder-noise", "-1e-4"),
        ("--encoder-noise", "0.02"),
        ("--encoder-noise", "NaN"),
        ("--torque-noise", "-0.01"),
        ("--torque-noise", "1.5"),
        ("--torque-noise", "inf"),
        ("--command-delay-ms", "-1"),
        ("--command-delay-ms", "101"),
        ("--command-delay-ms", "NaN"),
        ("--peg-mass-scale", "0"),
        ("--peg-mass-scale", "-1"),
        ("--peg-mass-scale", "11"),
        ("--peg-mass-scale", "inf"),
    ] {
        let arg = format!("{flag}={value}");
        let e = config(&[arg.as_str()]).unwrap_err().to_string();
        let shown = value.parse::<f64>().unwrap().to_string();
        assert!(e.starts_with(flag) && e.ends_with(&shown), "{arg}: {e}");
    }
}

#[test]
fn the_flags_reach_the_trial_and_the_closed_loop() {
    let c = config(&[
        "--realtime",
        "--trace",
        "/tmp/t",
        "--lead",
        "observed",
        "--transport",
        "query",
        "--leash-position",
        "0.02",
        "--leash-ball",
        "--plunge-margin=-0.004",
        "--plunge-patience",
        "2",
        "--no-plunge-align",
        "--grasp-stiffness",
        "1,2,3",
        "--max-time",
        "7",
        "--approach-lift",
        "0.03",
    ])
    .unwrap();
    assert_eq!(c.trial.pacing, Pacing::RealTime);
    assert_eq!(c.trial.trace_every, 10);
    assert_eq!(c.trial.max_time, 7.0);
    assert_eq!(
        c.trial.scene.grasp,
        GraspModel::with_stiffness([1.0, 2.0, 3.0])
    );
    let cl = &c.closed_loop;
    assert_eq!((cl.lead, cl.transport), (Lead::Observed, Transport::Query));
    assert_eq!(cl.leash.position, 0.02);
    assert_eq!(cl.leash.lateral, None);
    let lateral = |args: &[&str]| config(args).unwrap().closed_loop.leash.lateral;
    assert_eq!(lateral(&["--leash-lateral", "0.002"]), Some(0.002));
    assert_eq!(cl.plunge_orientation, PlungeOrientation::Hold);
    let p = cl.plunge.unwrap();
    assert_eq!((p.margin, p.patience), (-0.004, 2.0));
    assert_eq!(c.approach.lift, 0.03);
    assert!(
        config(&["--no-plunge"])
            .unwrap()
            .closed_loop
            .plunge
            .is_none()
    );
    assert_eq!(
        config(&["--grasp", "rigid", "--grasp-stiffness", "1,2,3"])
            .unwrap()
            .trial
            .scene
            .grasp,
        GraspModel::Rigid
    );
}

#[test]
fn a_bad_value_is_refused_naming_its_flag() {
    for (args, flag) in [
        (&["--trials", "0"][..], "--trials"),
        (&["--grasps", "205"], "--grasps"),
        (&["--max-time", "NaN"], "--max-time"),
        (&["--u-max", "0"], "--u-max"),
        (&["--leash-orientation=-1"], "--leash-orientation"),
        (&["--leash-lateral", "0"], "--leash-lateral"),
        (&["--wiggle-max", "0"], "--wiggle-max"),
        (&["--wiggle-max", "46"], "--wiggle-max"),
        (&["--prior", "inf"], "--prior"),
        (&["--plunge-margin", "NaN"], "--plunge-margin"),
        (&["--rerun-recording-id", "a b"], "--rerun-recording-id"),
        (&["--grasp-stiffness", "1,2"], "--grasp-stiffness"),
        (&["--grasp-stiffness", "1,0,2"], "--grasp-stiffness"),
        (&["--success-depth", "0.05"], "--success-depth"),
    ] {
        let e = config(args).unwrap_err().to_string();
        assert!(e.starts_with(flag), "{args:?}: {e}");
    }
    // The first bad flag in the order of the checks is the one named.
    let e = config(&["--prior", "0", "--trials", "0"]).unwrap_err();
    assert!(matches!(e, ConfigError::NoTrials), "{e}");
}

#[test]
fn the_plunge_orientation_is_named_once() {
    let turn = |args: &[&str]| config(args).unwrap().closed_loop.plunge_orientation;
    assert_eq!(
        turn(&["--plunge-orientation", "yield"]),
        PlungeOrientation::Yield
    );
    assert_eq!(
        turn(&["--plunge-orientation", "hold"]),
        PlungeOrientation::Hold
    );
    assert_eq!(turn(&["--no-plunge-align"]), PlungeOrientation::Hold);
    // The patience follows the orientation unless it is given.
    let patience = |args: &[&str]| config(args).unwrap().closed_loop.plunge.unwrap().patience;
    assert_eq!(patience(&[]), Plunge::WIGGLE_PATIENCE);
    assert_eq!(
        patience(&["--plunge-orientation", "demonstrations"]),
        Plunge::PATIENCE
    );
    assert_eq!(patience(&["--no-plunge-align"]), Plunge::PATIENCE);
    assert_eq!(patience(&["--plunge-patience", "0.5"]), 0.5);
    let cone = |args: &[&str]| config(args).unwrap().closed_loop.plunge.unwrap().wiggle.max;
    assert_eq!(cone(&[]), Plunge::WIGGLE_MAX_DEG.to_radians());
    assert_eq!(cone(&["--wiggle-max", "8"]), 8f64.to_radians());
    let e = config(&["--plunge-patience=0"]).unwrap_err().to_string();
    assert!(e.contains("plunge-patience"), "{e}");
    // The old flag and the new one together are refused, not silently merged.
    let argv = [
        "sim-bridge",
        "trials",
        "--no-plunge-align",
        "--plunge-orientation",
        "yield",
    ];
    let Err(e) = Cli::try_parse_from(argv) else {
        panic!("--no-plunge-align with --plunge-orientation was accepted")
    };
    assert!(e.to_string().contains("--plunge-orientation"), "{e}");
}

#[test]
fn the_ball_leash_refuses_a_lateral_bound() {
    let argv = [
        "sim-bridge",
        "trials",
        "--leash-ball",
        "--leash-lateral",
        "0.003",
    ];
    let Err(e) = Cli::try_parse_from(argv) else {
        panic!("--leash-ball with --leash-lateral was accepted")
    };
    assert!(e.to_string().contains("--leash-lateral"), "{e}");
}
