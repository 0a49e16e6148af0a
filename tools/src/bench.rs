//! `ergodic bench`: the paper's Table II and Fig. 4, measured here.

use anyhow::Result;
use clap::Subcommand;

/// Which benchmark.
#[derive(Subcommand)]
pub enum Which {
    /// Table II: d = 5, 6, 7, K = 10, GMMs of 2/4/6 components and uniform.
    Table2,
    /// Fig. 4: K = 5, N = 10, a centred Gaussian of variance 0.015, d = 2..20.
    Scaling,
}

/// Runs one benchmark.
pub fn run(_which: Which) -> Result<()> {
    anyhow::bail!("not yet")
}
