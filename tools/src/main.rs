//! `ergodic`: the command line for tensor-train ergodic control.
//!
//! `demo` runs the whole system once (daemon, simulated arm, Rerun recording); `explore` runs a controller offline and writes its trajectory; `preprocess` writes W-hat as
//! NumPy arrays; `bench` prints the paper's tables next to ours; `study` runs the paper's
//! simulated target-detection study; `session`, `drive` and `replay` talk to (and check the
//! recordings of) a running `ergodicd`.

mod bench;
mod bench_kit;
mod bench_net;
mod bench_peers;
mod bench_router;
mod bench_standby;
mod demo;
mod explore;
mod mcap_export;
mod npz;
mod plot;
mod procs;
mod progress;
mod remote;
mod replay;
mod router;
mod specfile;
mod study;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Tensor-train ergodic control: explore, preprocess, benchmark.
#[derive(Parser)]
#[command(name = "ergodic", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The whole system at once: ergodicd and sim-bridge on loopback, a closed-loop
    /// peg-in-hole insertion, one Rerun recording of both.
    Demo(demo::DemoArgs),
    /// Run the controller offline from a spec and write the trajectory as CSV.
    Explore {
        /// The exploration spec (TOML).
        spec: PathBuf,
        /// Number of control steps (at most 100,000,000: each step's time is kept for the
        /// summary, and with --plot its point).
        #[arg(long, default_value_t = 10_000, value_parser = parse_steps)]
        steps: usize,
        /// Output CSV: step,t,x0,...,x{d-1},metric. Opened before preprocessing; a run that
        /// fails before its first step leaves an earlier file there as it was.
        #[arg(long, default_value = "traj.csv")]
        out: PathBuf,
        /// Run the dense Algorithm 1 instead of the TT controller (d <= 7).
        #[arg(long)]
        dense: bool,
        /// Memory limit for the dense controller, in MiB.
        #[arg(long, default_value_t = 4096)]
        dense_limit_mib: u64,
        /// Also draw the path (first two axes) and the metric curve as PNGs beside the CSV.
        #[arg(long)]
        plot: bool,
    },
    /// Compute W-hat and write its TT cores (unnormalised cosine transform) as .npz.
    Preprocess {
        /// The exploration spec (TOML).
        spec: PathBuf,
        /// Output .npz with arrays core_0 .. core_{d-1}, each (r_{i-1}, K_i, r_i).
        #[arg(long, default_value = "coeffs.npz")]
        out: PathBuf,
    },
    /// Benchmarks that reproduce the paper's tables.
    Bench {
        #[command(subcommand)]
        which: bench::Which,
    },
    /// Manage the sessions of a running ergodicd.
    Session {
        #[command(subcommand)]
        cmd: remote::SessionCmd,
        #[command(flatten)]
        connect: remote::Connect,
    },
    /// A Zenoh router, for daemons and robots on several hosts (they connect to it as its
    /// clients); runs until SIGINT or SIGTERM.
    Router(router::RouterArgs),
    /// Drive a session with a simulated point-mass robot over Zenoh. A step with no reply, or
    /// answered `unavailable` (a daemon restoring its sessions, or down while its standby
    /// takes over), is sent again with the same seq until --timeout; the daemon applies it at
    /// most once.
    Drive {
        #[command(flatten)]
        args: remote::DriveArgs,
        #[command(flatten)]
        connect: remote::Connect,
    },
    /// Re-run a session recorded by ergodicd: check every command, show it in Rerun, write it
    /// as MCAP.
    Replay {
        /// The recording (`<state_dir>/recordings/<session>-<ms>.jsonl`, or any of its parts:
        /// every part of the series, plain or gzipped, is read in order).
        recording: PathBuf,
        /// Check every state and every command: each point against its observation, each
        /// command against its state and, bit for bit, the engine's; indices and retries.
        #[arg(long)]
        verify: bool,
        /// Write the Rerun views to this .rrd file.
        #[arg(long, conflicts_with = "connect")]
        rrd: Option<PathBuf>,
        /// Stream the Rerun views to a viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
        #[arg(long)]
        connect: Option<String>,
        /// Pace at this many times the recorded speed (0: as fast as possible).
        #[arg(long, default_value_t = 0.0)]
        speed: f64,
        /// Also write the session as an MCAP file (`ros2 bag`, Foxglove) on the ROS 2 face's
        /// topics /<ns>/<session>/{pose,desired_pose,twist,metric}, in CDR (PoseStamped or,
        /// for a 3D point session, PointStamped; TwistStamped; Float64); a point session of
        /// another dimension has its states and commands as JSON on `state` and `command`,
        /// resets are JSON on `reset`. Log time: the daemon's receive time; publish time and
        /// header stamp: the robot's. Written only if the whole replay succeeds.
        #[arg(long, value_name = "FILE")]
        mcap: Option<PathBuf>,
        /// The namespace of the MCAP file's topics (the daemon's `[ros2] namespace`, which
        /// defaults to its key prefix).
        #[arg(long, value_name = "NS", default_value = "ergodic", requires = "mcap")]
        ros_namespace: String,
        /// The frame_id of every header in the MCAP file (a recording holds no frame).
        #[arg(long, value_name = "ID", default_value = "world", requires = "mcap")]
        frame_id: String,
    },
    /// The paper's simulated studies (section VI-A: target detection).
    Study {
        #[command(subcommand)]
        which: study::Which,
    },
}

/// The most steps `explore` runs: 800 MB of step times (1.6 GB more with --plot), and
/// half an hour or more of stepping at the 6D step's speed.
const MAX_STEPS: usize = 100_000_000;

/// `--steps`, refused above [`MAX_STEPS`] before anything is allocated for them.
fn parse_steps(s: &str) -> Result<usize, String> {
    let n: usize = s.parse().map_err(|e| format!("{e}"))?;
    if n > MAX_STEPS {
        return Err(format!("{n} is over the limit of {MAX_STEPS} steps"));
    }
    Ok(n)
}

fn main() -> ExitCode {
    // Output piped into a reader that stops (`| head`) ends the run quietly, as SIGPIPE ends
    // other tools (status 141), instead of a panic.
    let panicked = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info.payload_as_str().unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        panicked(info);
    }));
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => demo::run(&args),
        Command::Explore {
            spec,
            steps,
            out,
            dense,
            dense_limit_mib,
            plot,
        } => explore::run(&spec, steps, &out, dense, dense_limit_mib, plot),
        Command::Preprocess { spec, out } => explore::preprocess(&spec, &out),
        Command::Bench { which } => bench::run(which),
        Command::Session { cmd, connect } => remote::session(cmd, &connect),
        Command::Drive { args, connect } => remote::drive(args, &connect),
        Command::Router(args) => router::run(&args),
        Command::Replay {
            recording,
            verify,
            rrd,
            connect,
            speed,
            mcap,
            ros_namespace,
            frame_id,
        } => replay::target(rrd, connect).and_then(|rerun| {
            let mcap = mcap
                .map(|p| mcap_export::McapOptions::new(p, &ros_namespace, &frame_id))
                .transpose()?;
            replay::run(
                &recording,
                &replay::Output {
                    verify,
                    rerun,
                    speed,
                    mcap,
                },
            )
        }),
        Command::Study { which } => study::run(which),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A start point with negative coordinates parses as numbers, not as flags (it failed
    /// with "unexpected argument '-0'").
    #[test]
    fn drive_takes_a_negative_start() {
        let cli =
            Cli::try_parse_from(["ergodic", "drive", "--session", "s", "--start", "-0.5,0.2"])
                .unwrap_or_else(|e| panic!("{e}"));
        let Command::Drive { args, .. } = cli.command else {
            panic!("not drive");
        };
        assert_eq!(args.start, Some(vec![-0.5, 0.2]));
    }

    /// `explore --steps` over the limit is refused when parsed (it aborted allocating 80 TB of
    /// step times for 10^13 steps); the limit itself is accepted.
    #[test]
    fn explore_refuses_steps_over_the_limit() {
        let parse = |n: &str| Cli::try_parse_from(["ergodic", "explore", "s.toml", "--steps", n]);
        let e = parse("10000000000000").err().unwrap().to_string();
        assert!(e.contains("over the limit of 100000000 steps"), "{e}");
        assert!(parse("100000000").is_ok());
    }
}
