//! `ergodicd --config FILE`: runs the daemon until SIGTERM or SIGINT; SIGHUP reloads the
//! log level and the limits. Under systemd (`Type=notify`) it sends READY=1 once listening,
//! WATCHDOG=1 while its sessions make progress, and STOPPING=1 on the way out.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use ergodic_daemon::{Config, SystemClock};
use sd_notify::NotifyState;
use tokio::signal::unix::{SignalKind, signal};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, reload};

/// The ergodic control daemon.
#[derive(Parser)]
#[command(name = "ergodicd", version, about)]
struct Args {
    /// The configuration (TOML); without it the embedded defaults are used.
    #[arg(long)]
    config: Option<PathBuf>,
}

fn load(path: Option<&PathBuf>) -> Result<Config> {
    Ok(match path {
        Some(p) => Config::load(p)?,
        None => Config::defaults(),
    })
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ergodicd: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    let args = Args::parse();
    let config = load(args.config.as_ref())?;
    let (filter, reload_handle) = reload::Layer::new(EnvFilter::try_new(&config.log_level)?);
    tracing_subscriber::registry()
        .with(filter)
        .with(
            tracing_subscriber::fmt::layer()
                .with_target(false)
                .with_ansi(std::io::stderr().is_terminal())
                .with_writer(std::io::stderr),
        )
        .init();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let result = rt.block_on(async {
        let mut term = signal(SignalKind::terminate())?;
        let mut int = signal(SignalKind::interrupt())?;
        let mut hup = signal(SignalKind::hangup())?;
        let config = &config;
        let args = &args;
        ergodic_daemon::run(config, Arc::new(SystemClock), |daemon| async move {
            let _ = sd_notify::notify(&[NotifyState::Ready]);
            let watchdog = sd_notify::watchdog_enabled();
            let period = watchdog.map_or(Duration::from_secs(3600), |w| w / 2);
            let mut tick = tokio::time::interval(period);
            loop {
                tokio::select! {
                    _ = term.recv() => break,
                    _ = int.recv() => break,
                    _ = hup.recv() => match load(args.config.as_ref()) {
                        Ok(new) => {
                            match EnvFilter::try_new(&new.log_level) {
                                Ok(f) => { let _ = reload_handle.reload(f); }
                                Err(e) => tracing::warn!("log_level not reloaded: {e}"),
                            }
                            daemon.set_limits(new.limits.clone());
                            let restart = config.needs_restart(&new);
                            if !restart.is_empty() {
                                tracing::warn!(
                                    "not reloaded, a restart applies them: {}",
                                    restart.join(", ")
                                );
                            }
                            tracing::info!(log_level = new.log_level, "reloaded");
                        }
                        Err(e) => tracing::error!("reload refused, nothing changed: {e:#}"),
                    },
                    _ = tick.tick() => {
                        // Only while every session makes progress: a step stuck for half the
                        // watchdog period means systemd should restart us.
                        if watchdog.is_some() && daemon.healthy(period) {
                            let _ = sd_notify::notify(&[NotifyState::Watchdog]);
                        }
                    }
                }
            }
            let _ = sd_notify::notify(&[NotifyState::Stopping]);
            tracing::info!("stopping");
        })
        .await?;
        tracing::info!("stopped");
        Ok(())
    });
    // The shutdown has cancelled every computation it waited for; a blocking task that still
    // runs must not keep the process alive (dropping the runtime would wait for it).
    rt.shutdown_timeout(Duration::from_secs(1));
    result
}
