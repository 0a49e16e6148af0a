//! `ergodic bench standby`: what a standby costs a step and how long a takeover takes, on
//! loopback. Three owners, each stepping one session: one alone, one followed by a `sync`
//! standby, one by an `async` one, in interleaved blocks of request/response steps. Then each
//! followed owner is killed (-9) and its session stepped through its standby: the time
//! without an answer, and the states the standby's copy missed.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use ergodic_client::{Client, ClientError, peer_config};
use ergodic_engine::spec::Spec;
use ergodic_protocol::{CreateSession, ErrorCode, Observation, State};

use crate::bench_net::pct;
use crate::procs::{Proc, daemon, free_port};
use crate::remote::runtime;

/// Options of `ergodic bench standby`.
#[derive(clap::Args, Debug)]
pub struct StandbyBench {
    /// The sessions' spec (the default is relative: run from the repository's root, or name
    /// it).
    #[arg(long, default_value = "examples/insertion-6d.toml")]
    pub spec: PathBuf,
    /// Round trips per owner.
    #[arg(long, default_value_t = 2000)]
    pub rounds: usize,
    /// The standbys' `grace_s`.
    #[arg(long, default_value_t = 0.5)]
    pub grace: f64,
    /// Output CSV of the summary.
    #[arg(long, default_value = "bench-standby.csv")]
    pub out: PathBuf,
}

/// One owner (and its standby, if any) under a prefix of its own.
struct Setup {
    name: &'static str,
    prefix: String,
    owner_ep: String,
    standby_ep: Option<String>,
    owner: Proc,
    standby: Option<Proc>,
}

/// Writes a daemon's config in `dir` and starts it.
fn start(dir: &Path, prefix: &str, node: &str, port: u16, extra: &str) -> Result<Proc> {
    let config = dir.join(format!("{node}.toml"));
    std::fs::write(
        &config,
        format!(
            "prefix = \"{prefix}\"\nnode = \"{node}\"\nstate_dir = {:?}\nlog_level = \"warn\"\n\
             [zenoh]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n{extra}",
            dir.join(node)
        ),
    )?;
    daemon(&config)
}

fn setups(dir: &Path, grace: f64) -> Result<Vec<Setup>> {
    let mut out = Vec::new();
    for (name, mode) in [
        ("alone", None),
        ("sync", Some("sync")),
        ("async", Some("async")),
    ] {
        let (pa, pb) = (free_port()?, free_port()?);
        let prefix = format!("benchstandby{pa}");
        let owner = start(dir, &prefix, &format!("{name}-owner"), pa, "")?;
        let owner_ep = format!("tcp/127.0.0.1:{pa}");
        let (standby, standby_ep) = match mode {
            Some(mode) => {
                let extra = format!(
                    "connect = [{owner_ep:?}]\n[standby]\nfollow = \"{name}-owner\"\n\
                     mode = \"{mode}\"\ngrace_s = {grace}\n"
                );
                let p = start(dir, &prefix, &format!("{name}-standby"), pb, &extra)?;
                (Some(p), Some(format!("tcp/127.0.0.1:{pb}")))
            }
            None => (None, None),
        };
        out.push(Setup {
            name,
            prefix,
            owner_ep,
            standby_ep,
            owner,
            standby,
        });
    }
    Ok(out)
}

async fn client(ep: &str, prefix: &str, node: &str) -> Result<Client> {
    let c = Client::open(peer_config(&[ep.to_string()])?, prefix)
        .await?
        .with_timeout(Duration::from_secs(2))
        .with_node(node)?;
    c.wait_for_daemon(Duration::from_secs(20)).await?;
    Ok(c)
}

/// The state `seq` at `x`.
fn state(seq: u64, x: &[f64]) -> State {
    State {
        session: "rt".into(),
        agent: 0,
        seq,
        stamp_ns: seq,
        observation: Observation::Point(x.to_vec()),
        velocity: None,
    }
}

/// What the run measured.
struct Measured {
    samples: Vec<Vec<f64>>,
    /// Per followed owner: time from the kill to the standby's first command, and the states
    /// its copy missed.
    takeovers: Vec<(Duration, u64)>,
}

async fn measure(setups: &mut [Setup], spec: &Spec, rounds: usize) -> Result<Measured> {
    let mut owners = Vec::new();
    for s in setups.iter() {
        let c = client(&s.owner_ep, &s.prefix, &format!("{}-owner", s.name)).await?;
        c.create(CreateSession {
            session: "rt".into(),
            spec: spec.clone(),
            orientation: None,
        })
        .await?;
        if s.standby.is_some() {
            let t = Instant::now();
            while c.stats().await?.standby.in_step != 1 {
                if t.elapsed() > Duration::from_secs(20) {
                    bail!("{}: the standby's copy was not in step within 20 s", s.name);
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
        owners.push(c);
    }
    let per = 250.min(rounds);
    let blocks = rounds.div_ceil(per);
    let bar = crate::progress::bar((blocks * owners.len()) as u64, "round trips");
    let mut samples = vec![Vec::new(); owners.len()];
    let mut loops = vec![(spec.controller.x0.clone(), 0u64); owners.len()];
    for _ in 0..blocks {
        for (col, c) in owners.iter().enumerate() {
            let (x, seq) = &mut loops[col];
            for _ in 0..per {
                let t = Instant::now();
                let cmd = c.step(state(*seq, x.as_slice())).await?;
                samples[col].push(t.elapsed().as_secs_f64() * 1e6);
                x.clone_from(&cmd.next);
                *seq += 1;
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    let mut takeovers = Vec::new();
    for (col, s) in setups.iter_mut().enumerate() {
        let Some(ep) = s.standby_ep.clone() else {
            continue;
        };
        let standby = client(&ep, &s.prefix, &format!("{}-standby", s.name)).await?;
        let (x, seq) = loops[col].clone();
        let _ = s.owner.0.kill();
        let _ = s.owner.0.wait();
        let killed = Instant::now();
        loop {
            match standby.step(state(seq, &x)).await {
                Ok(_) => break,
                Err(ClientError::Refused {
                    code: ErrorCode::Unavailable,
                    ..
                })
                | Err(ClientError::NoReply { .. }) => {}
                Err(e) => return Err(e).context(format!("{}: the standby's step", s.name)),
            }
            if killed.elapsed() > Duration::from_secs(60) {
                bail!("{}: no answer from the standby within 60 s", s.name);
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let outage = killed.elapsed();
        let lost = standby.stats().await?.standby.states_lost;
        takeovers.push((outage, lost));
    }
    Ok(Measured { samples, takeovers })
}

/// Runs the benchmark and prints its table.
pub fn run(args: &StandbyBench) -> Result<()> {
    if args.rounds == 0 {
        bail!("--rounds = 0: must be at least 1");
    }
    if !(args.grace.is_finite() && args.grace > 0.0 && args.grace <= 3600.0) {
        bail!(
            "--grace = {}: must be a number of seconds in (0, 3600]",
            args.grace
        );
    }
    let spec = crate::specfile::load_inline(&args.spec)?;
    let dir = std::env::temp_dir().join(format!("ergodic-bench-standby-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let mut setups = setups(&dir, args.grace)?;
    let m = runtime()?.block_on(measure(&mut setups, &spec, args.rounds));
    drop(setups);
    let _ = std::fs::remove_dir_all(&dir);
    let m = m?;
    let rows: Vec<(f64, f64)> = m
        .samples
        .into_iter()
        .map(|mut v| (pct(&mut v, 0.5), pct(&mut v, 0.99)))
        .collect();
    println!(
        "A session of {} per owner, {} request/response steps each, 1 kHz pacing, loopback TCP, interleaved blocks:\n",
        args.spec.display(),
        args.rounds
    );
    println!(
        "| owner | p50 / p99 (us) | the standby's cost at the p50 | takeover: kill -9 to the standby's first command | states lost |"
    );
    println!("|---|---|---|---|---|");
    let mut csv = String::from("owner,rounds,p50_us,p99_us,takeover_ms,states_lost\n");
    let alone = rows[0].0;
    for (i, (name, (p50, p99))) in ["alone", "sync", "async"].iter().zip(&rows).enumerate() {
        let (take, lost) = match i {
            0 => ("-".to_string(), "-".to_string()),
            _ => {
                let (d, l) = m.takeovers[i - 1];
                (format!("{:.0} ms", d.as_secs_f64() * 1e3), l.to_string())
            }
        };
        let cost = match i {
            0 => "-".to_string(),
            _ => format!("{:+.0} us", p50 - alone),
        };
        println!("| {name} | {p50:.0} / {p99:.0} | {cost} | {take} | {lost} |");
        csv += &format!(
            "{name},{},{p50:.1},{p99:.1},{},{}\n",
            args.rounds,
            take.trim_end_matches(" ms"),
            lost
        );
    }
    println!(
        "\n(grace_s = {}: the takeover waits that long after the owner's name goes, which on \
         loopback is at once, its links closing with it)",
        args.grace
    );
    std::fs::write(&args.out, csv)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    println!("\nwritten {}", args.out.display());
    Ok(())
}
