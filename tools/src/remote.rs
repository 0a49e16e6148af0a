//! Talking to a running `ergodicd`: `ergodic session ...` and `ergodic drive`.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Subcommand};
use ergodic_client::{
    Client, ClientError, check_endpoint, config_from_file, decode_sample, peer_config,
};
use ergodic_protocol::{
    CreateSession, Encoding, ErrorCode, Message, Observation, ObserveAbsence, Orientation, State,
    UpdateReference,
};

/// Where the daemon is.
#[derive(Args, Debug, Clone)]
pub struct Connect {
    /// Zenoh endpoint of the daemon (or of the router, for a client of one).
    #[arg(long, default_value = "tcp/127.0.0.1:7447", global = true)]
    pub connect: String,
    /// The daemon's key prefix.
    #[arg(long, default_value = "ergodic", global = true)]
    pub prefix: String,
    /// Speak JSON instead of bincode (what a non-Rust client would).
    #[arg(long, global = true)]
    pub json: bool,
    /// A Zenoh JSON5 configuration to start from (credentials, TLS; its relative paths are
    /// resolved beside it). --connect is applied over it, and it runs as a local peer unless
    /// the file says `mode: "client"`: then it is a client of the router --connect names.
    #[arg(long, global = true)]
    pub zenoh_config: Option<PathBuf>,
    /// Seconds to wait for a reply (creating a large session can take a while).
    #[arg(long, default_value_t = 30.0, global = true)]
    pub timeout: f64,
    /// With several daemons on the network: send admin requests to the one with this node
    /// name only (a create then makes the session there). Without it a create goes to the
    /// daemon with the fewest sessions, and a request about a session to its owner.
    #[arg(long, global = true)]
    pub node: Option<String>,
}

impl Connect {
    async fn client(&self) -> Result<Client> {
        if !(self.timeout.is_finite() && self.timeout > 0.0) {
            bail!(
                "--timeout = {}: must be a positive number of seconds",
                self.timeout
            );
        }
        check_endpoint(&self.connect)
            .map_err(|why| anyhow!("--connect {}: {why}", self.connect))?;
        let endpoints = std::slice::from_ref(&self.connect);
        let config = match &self.zenoh_config {
            Some(p) => config_from_file(p, endpoints)?,
            None => peer_config(endpoints)?,
        };
        let enc = if self.json {
            Encoding::Json
        } else {
            Encoding::Bincode
        };
        let timeout = Duration::from_secs_f64(self.timeout);
        let mut client = Client::open(config, &self.prefix)
            .await?
            .with_encoding(enc)
            .with_timeout(timeout);
        if let Some(node) = &self.node {
            client = client.with_node(node).context("--node")?;
        }
        client.wait_for_daemon(timeout).await?;
        Ok(client)
    }
}

/// `ergodic session ...`.
#[derive(Subcommand, Debug)]
pub enum SessionCmd {
    /// Create a session from a spec file (samples files are read here and sent inline).
    Create {
        /// The session id.
        id: String,
        /// The exploration spec (TOML).
        spec: PathBuf,
        /// Dimensions 3-5 are an orientation (tangent at this base quaternion w,x,y,z).
        #[arg(long, value_delimiter = ',', num_args = 4)]
        orientation_base: Option<Vec<f64>>,
    },
    /// Describe a session.
    Info {
        /// The session id.
        id: String,
    },
    /// List the sessions of every daemon on the network, with the node that owns each.
    List,
    /// Forget a session's trajectory.
    Reset {
        /// The session id.
        id: String,
    },
    /// Write a session's snapshot now.
    Snapshot {
        /// The session id.
        id: String,
    },
    /// Delete a session and its state files (its recordings stay, for `ergodic replay`).
    Delete {
        /// The session id.
        id: String,
    },
    /// Replace a session's reference with SPEC's `[reference]` table (its other tables are
    /// not sent, and its domain must be the session's; a samples file is read here and sent
    /// inline). W(t) and the time are kept unless --fresh.
    UpdateReference {
        /// The session id.
        id: String,
        /// A spec file whose `[reference]` is the new reference.
        spec: PathBuf,
        /// Start afresh on the new reference, as a new session would (W(t), the time and
        /// the agents' last commands are forgotten).
        #[arg(long)]
        fresh: bool,
    },
    /// Report a look that saw nothing: the reference is lowered around CENTER by a Gaussian
    /// footprint of widths SIGMA (domain units) times P_DETECT.
    ObserveAbsence {
        /// The session id.
        id: String,
        /// Where the sensor looked, one value per dimension (comma-separated).
        #[arg(
            long,
            value_delimiter = ',',
            required = true,
            allow_hyphen_values = true
        )]
        center: Vec<f64>,
        /// The footprint's standard deviation per axis, domain units (comma-separated).
        #[arg(long, value_delimiter = ',', required = true)]
        sigma: Vec<f64>,
        /// Probability that the sensor would have seen a target at the centre, in [0, 1].
        #[arg(long)]
        p_detect: f64,
    },
    /// The daemons' counters: one daemon's as a JSON object, several daemons' as a list.
    Stats,
}

/// How long the daemons a new peer sees must stay the same before `list` and `stats` ask
/// them all (the others are met through Zenoh's gossip a moment after the first).
const SETTLE: Duration = Duration::from_millis(600);

/// The async runtime the network commands share (two workers: this machine's cores).
pub(crate) fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

/// Runs a session command.
pub fn session(cmd: SessionCmd, connect: &Connect) -> Result<()> {
    runtime()?.block_on(async {
        let client = connect.client().await?;
        match cmd {
            SessionCmd::Create {
                id,
                spec,
                orientation_base,
            } => {
                let spec_value = crate::specfile::load_inline(&spec)?;
                let orientation = orientation_base.map(|b| Orientation {
                    first_dim: 3,
                    base: [b[0], b[1], b[2], b[3]],
                });
                let info = client
                    .create(CreateSession {
                        session: id,
                        spec: spec_value,
                        orientation,
                    })
                    .await?;
                println!("{}", serde_json::to_string_pretty(&info)?);
            }
            SessionCmd::Info { id } => {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&client.info(&id).await?)?
                )
            }
            SessionCmd::List => {
                client.wait_for_nodes(SETTLE).await?;
                let list = client.list().await?;
                println!("{:<24} {:>4} {:>10}  node", "session", "dims", "steps");
                for s in list {
                    println!(
                        "{:<24} {:>4} {:>10}  {}",
                        s.session, s.dims, s.steps, s.node
                    );
                }
            }
            SessionCmd::Reset { id } => {
                client.reset(&id).await?;
                println!("reset {id}");
            }
            SessionCmd::Snapshot { id } => {
                client.snapshot(&id).await?;
                println!("snapshot of {id} written");
            }
            SessionCmd::Delete { id } => {
                client.delete(&id).await?;
                println!("deleted {id}");
            }
            SessionCmd::UpdateReference { id, spec, fresh } => {
                let new = crate::specfile::load_inline(&spec)?;
                // Only [reference] is sent, and read in the session's domain: a spec written
                // for another box would be explored in the wrong place.
                let info = client.info(&id).await?;
                if (&new.domain.lower, &new.domain.upper) != (&info.lower, &info.upper) {
                    anyhow::bail!(
                        "{}: its domain {:?} to {:?} is not session {id}'s, {:?} to {:?}: \
                         update-reference sends only [reference], which the session reads in \
                         its own domain; write the new reference for that domain",
                        spec.display(),
                        new.domain.lower,
                        new.domain.upper,
                        info.lower,
                        info.upper
                    );
                }
                let reference = new.reference;
                client
                    .update_reference(UpdateReference {
                        session: id.clone(),
                        reference,
                        keep_history: !fresh,
                    })
                    .await?;
                println!("reference of {id} updated");
            }
            SessionCmd::ObserveAbsence {
                id,
                center,
                sigma,
                p_detect,
            } => {
                client
                    .observe_absence(ObserveAbsence {
                        session: id.clone(),
                        center,
                        sigma,
                        p_detect,
                    })
                    .await?;
                println!("absence observed in {id}");
            }
            SessionCmd::Stats => {
                // One daemon's counters as an object; several daemons' as a list, by node.
                client.wait_for_nodes(SETTLE).await?;
                let all = client.stats_all().await?;
                match all.as_slice() {
                    [one] => println!("{}", serde_json::to_string_pretty(one)?),
                    _ => println!("{}", serde_json::to_string_pretty(&all)?),
                }
            }
        }
        client.close().await?;
        Ok(())
    })
}

/// How `drive` talks to the daemon.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveMode {
    /// Request/response on `<prefix>/<session>/step`.
    Step,
    /// Publish on `state`, wait for the answer on `command`.
    Pubsub,
}

/// Options of `ergodic drive`.
#[derive(Args, Debug)]
pub struct DriveArgs {
    /// The session to drive.
    #[arg(long)]
    pub session: String,
    /// Number of steps.
    #[arg(long, default_value_t = 1000)]
    pub steps: u64,
    /// This robot's agent number (several may share a session).
    #[arg(long, default_value_t = 0)]
    pub agent: u32,
    /// First sequence number (continue a run with the next one).
    #[arg(long, default_value_t = 0)]
    pub first_seq: u64,
    /// Start point (default: the session's x0; comma-separated, negative values too).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub start: Option<Vec<f64>>,
    /// Request/response or publish/subscribe.
    #[arg(long, value_enum, default_value_t = DriveMode::Step)]
    pub mode: DriveMode,
    /// Write every command as CSV: seq,x0..,next0..,metric,compute_us,round_trip_us.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write every command as received, one JSON line each (the protocol's command: every
    /// float bit for bit, velocity and pose included), to compare with a recording.
    #[arg(long)]
    pub commands: Option<PathBuf>,
    /// With --mode pubsub: publish the same state again (same seq and observation) whenever
    /// no command came within this many seconds, until --timeout. Publishing drops messages
    /// under congestion; the daemon answers a retry with the logged command, applying nothing.
    #[arg(long)]
    pub retry_after: Option<f64>,
    /// Step at most this many times a second, as a robot's control loop does; the summary
    /// then counts the late steps (a round trip over one period) and the periods that passed
    /// with no command (an outage's missed steps). A late step is not made up for.
    #[arg(long)]
    pub rate: Option<f64>,
}

/// A simulated point-mass robot: it reports its position, receives the command and moves
/// exactly to the commanded next point (a perfect tracker). For a second-order session
/// (its commands carry an acceleration) it is a double integrator that also reports its
/// velocity: the one the command left it with, the velocity plus the acceleration times dt
/// within the speed limit.
pub fn drive(args: DriveArgs, connect: &Connect) -> Result<()> {
    runtime()?.block_on(async {
        let client = connect.client().await?;
        // `unavailable` (its daemon restoring, or down with a standby about to take over):
        // asked again until --timeout, as a step is.
        let asked = Instant::now();
        let info = loop {
            match client.info(&args.session).await {
                Err(ClientError::Refused {
                    code: ErrorCode::Unavailable,
                    ..
                }) if asked.elapsed().as_secs_f64() < connect.timeout => {
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                r => break r?,
            }
        };
        let d = info.dims as usize;
        let mut x = args.start.clone().unwrap_or(info.x0.clone());
        if x.len() != d {
            bail!(
                "--start has {} coordinates, session {} has {d}",
                x.len(),
                args.session
            );
        }
        if let Some(r) = args.retry_after
            && !(r.is_finite() && r > 0.0)
        {
            bail!("--retry-after = {r}: must be a positive number of seconds");
        }
        if let Some(r) = args.rate
            && !(r.is_finite() && r > 0.0 && r <= 1e6)
        {
            bail!("--rate = {r}: must be a positive number of steps a second, at most 1e6");
        }
        let period = args.rate.map(|r| Duration::from_secs_f64(1.0 / r));
        let timeout = Duration::from_secs_f64(connect.timeout);
        let (mut late, mut missed) = (0u64, 0u64);
        let mut tick = Instant::now();
        let (mut published_again, mut sent_again) = (0u64, 0u64);
        let subscriber = match args.mode {
            DriveMode::Pubsub => Some(client.subscribe_commands(&args.session).await?),
            DriveMode::Step => None,
        };
        let mut out = match &args.out {
            Some(p) => Some(csv(p, d)?),
            None => None,
        };
        let mut commands = match &args.commands {
            Some(p) => Some(BufWriter::new(
                std::fs::File::create(p)
                    .with_context(|| format!("cannot write {}", p.display()))?,
            )),
            None => None,
        };
        let bar = crate::progress::bar(args.steps, "driving");
        let mut rtts = Vec::with_capacity(args.steps as usize);
        let mut metric = f64::NAN;
        // Known once the first command shows the session is second order.
        let mut v: Option<Vec<f64>> = None;
        let started = Instant::now();
        for i in 0..args.steps {
            if let Some(p) = period {
                // The next tick, or now if the last step overran it.
                tokio::time::sleep_until((tick + p).into()).await;
                tick = (tick + p).max(Instant::now());
            }
            let seq = args.first_seq + i;
            let state = State {
                session: args.session.clone(),
                agent: args.agent,
                seq,
                stamp_ns: started.elapsed().as_nanos() as u64,
                observation: Observation::Point(x.clone()),
                velocity: v.clone(),
            };
            let t = Instant::now();
            let cmd = match &subscriber {
                // Refused `unavailable` (a daemon restoring its sessions after a restart,
                // say): the same state again until --timeout, applied at most once.
                None => loop {
                    match client.step(state.clone()).await {
                        Err(ClientError::Refused {
                            code: ErrorCode::Unavailable,
                            ..
                        }) if t.elapsed() < timeout => {
                            sent_again += 1;
                            tokio::time::sleep(Duration::from_millis(50)).await;
                        }
                        r => break r?,
                    }
                },
                Some(sub) => {
                    let every = args
                        .retry_after
                        .map_or(timeout, |r| Duration::from_secs_f64(r).min(timeout));
                    loop {
                        client.publish_state(state.clone())?;
                        if let Some(c) = wait_command(sub, seq, args.agent, every).await? {
                            break c;
                        }
                        if t.elapsed() + every > timeout {
                            bail!("no command for seq {seq} within {timeout:?}");
                        }
                        published_again += 1;
                    }
                }
            };
            let elapsed = t.elapsed();
            if let Some(p) = period {
                late += u64::from(elapsed > p);
                missed += (elapsed.as_nanos() / p.as_nanos()) as u64;
            }
            let rtt = elapsed.as_micros() as u64;
            rtts.push(rtt);
            if let Some(w) = out.as_mut() {
                let row: Vec<String> = std::iter::once(seq.to_string())
                    .chain(x.iter().map(|v| v.to_string()))
                    .chain(cmd.next.iter().map(|v| v.to_string()))
                    .chain([
                        cmd.metric.to_string(),
                        cmd.compute_us.to_string(),
                        rtt.to_string(),
                    ])
                    .collect();
                writeln!(w, "{}", row.join(","))?;
            }
            if let Some(w) = commands.as_mut() {
                writeln!(w, "{}", serde_json::to_string(&cmd)?)?;
            }
            x.clone_from(&cmd.next);
            v = cmd.acceleration.as_ref().map(|_| cmd.velocity.clone());
            metric = cmd.metric;
            bar.inc(1);
        }
        bar.finish_and_clear();
        if let Some(mut w) = out {
            w.flush()?;
        }
        if let Some(mut w) = commands {
            w.flush()?;
        }
        rtts.sort_unstable();
        let pct = |p: f64| {
            rtts.get(((rtts.len() as f64 - 1.0) * p) as usize)
                .copied()
                .unwrap_or(0)
        };
        let again = match args.retry_after {
            Some(_) => format!("; {published_again} states published again"),
            None if sent_again > 0 => format!("; {sent_again} states sent again (unavailable)"),
            None => String::new(),
        };
        let paced = match args.rate {
            Some(r) => format!("; at {r} Hz: {late} late, {missed} periods without a command"),
            None => String::new(),
        };
        println!(
            "{} steps in {:.2} s; metric {metric:.4e}; round trip p50 {} us, p99 {} us, max {} us{again}{paced}",
            args.steps,
            started.elapsed().as_secs_f64(),
            pct(0.5),
            pct(0.99),
            pct(1.0)
        );
        client.close().await?;
        Ok(())
    })
}

fn csv(path: &Path, d: usize) -> Result<BufWriter<std::fs::File>> {
    let f =
        std::fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
    let mut w = BufWriter::new(f);
    let head: Vec<String> = std::iter::once("seq".to_string())
        .chain((0..d).map(|i| format!("x{i}")))
        .chain((0..d).map(|i| format!("next{i}")))
        .chain(["metric".into(), "compute_us".into(), "round_trip_us".into()])
        .collect();
    writeln!(w, "{}", head.join(","))?;
    Ok(w)
}

/// The command answering `agent`'s state `seq`, or `None` if none came within `timeout`.
async fn wait_command(
    sub: &ergodic_client::CommandSubscriber,
    seq: u64,
    agent: u32,
    timeout: Duration,
) -> Result<Option<ergodic_protocol::Command>> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let Ok(sample) = tokio::time::timeout_at(deadline, sub.recv_async()).await else {
            return Ok(None);
        };
        let sample = sample.map_err(|e| anyhow!("subscription closed: {e}"))?;
        match decode_sample(&sample)? {
            Message::Command(c) if c.seq == seq && c.agent == agent => return Ok(Some(c)),
            Message::Error(e) if e.seq == Some(seq) => bail!("state {seq} refused: {}", e.message),
            _ => continue,
        }
    }
}
