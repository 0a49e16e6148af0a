//! `ergodic router`: a Zenoh router (Zenoh's own, built with this workspace's transports) for
//! daemons and robots on several hosts, which then run as its clients.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use ergodic_client::{check_endpoint, endpoint_list, read_zenoh_file};

/// Options of `ergodic router`.
#[derive(Args, Debug)]
pub struct RouterArgs {
    /// An endpoint to listen on (repeat for several), e.g. `quic/10.0.0.1:7447`. Give a
    /// host's address to be reached from other hosts.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub listen: Vec<String>,
    /// Another router to connect to (repeat for several).
    #[arg(long)]
    pub connect: Vec<String>,
    /// A Zenoh JSON5 configuration to start from: TLS (`transport.link.tls`, with
    /// `enable_mtls` for mutual authentication), credentials, access control. Its relative
    /// paths are resolved beside it; the mode and the endpoints above are applied over it.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
}

/// Runs the router until SIGINT or SIGTERM (it holds no state: restarting it is safe).
pub fn run(args: &RouterArgs) -> Result<()> {
    for (flag, list) in [("--listen", &args.listen), ("--connect", &args.connect)] {
        for e in list {
            check_endpoint(e).map_err(|why| anyhow::anyhow!("{flag} {e}: {why}"))?;
        }
    }
    // Zenoh's own log on stderr: warnings and errors, or what RUST_LOG asks for.
    zenoh::init_log_from_env_or("warn");
    let mut c = match &args.zenoh_config {
        Some(p) => read_zenoh_file(p).context("--zenoh-config")?,
        None => zenoh::Config::default(),
    };
    for (key, value, flag) in [
        ("mode", "\"router\"".to_string(), "mode"),
        ("listen/endpoints", endpoint_list(&args.listen), "--listen"),
        (
            "connect/endpoints",
            endpoint_list(&args.connect),
            "--connect",
        ),
        // Nothing is announced on the LAN: hosts name the router's endpoint.
        (
            "scouting/multicast/enabled",
            "false".to_string(),
            "scouting",
        ),
    ] {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("{flag} = {value}: {e}"))?;
    }
    crate::remote::runtime()?.block_on(async {
        let session = zenoh::open(c)
            .await
            .map_err(|e| anyhow::anyhow!("cannot start the router on {:?}: {e}", args.listen))?;
        println!(
            "router {} listening on {}",
            session.zid(),
            args.listen.join(", ")
        );
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .context("cannot wait for SIGTERM")?;
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing: {e}"))
    })
}
