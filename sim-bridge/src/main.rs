//! `sim-bridge`: a simulated Franka Panda doing sensorless peg-in-hole through `ergodicd`.
//! The flags are validated into a [`Config`] before anything starts; the run is
//! [`ergodic_sim_bridge::run`].

use anyhow::Result;
use clap::Parser;
use ergodic_sim_bridge::cli::{Cli, Config};

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let config = Config::from_cli(Cli::parse())?;
    ergodic_sim_bridge::run::run(&config)?;
    Ok(())
}
