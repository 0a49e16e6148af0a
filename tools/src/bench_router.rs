//! `ergodic bench router`: request/response steps to two daemons through an `ergodic router`
//! on loopback, as a client of the router, beside the same steps straight to each daemon as
//! its peer, interleaved in one run: the router's share of a round trip.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use ergodic_client::{Client, peer_config, router_client_config};
use ergodic_protocol::{CreateSession, Observation, State};

use crate::bench_net::pct;
use crate::procs::{Proc, daemon, free_port};
use crate::remote::runtime;

/// Options of `ergodic bench router`.
#[derive(clap::Args, Debug)]
pub struct RouterBench {
    /// The sessions' spec, one session on each daemon (the default is relative: run from the
    /// repository's root, or name it).
    #[arg(long, default_value = "examples/insertion-6d.toml")]
    pub spec: PathBuf,
    /// Round trips per path and daemon.
    #[arg(long, default_value_t = 2000)]
    pub rounds: usize,
    /// Output CSV of the summary.
    #[arg(long, default_value = "bench-router.csv")]
    pub out: PathBuf,
}

/// Waits until something listens on loopback `port`.
fn wait_listening(port: u16, what: &str) -> Result<()> {
    let t = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        if t.elapsed() > Duration::from_secs(20) {
            bail!("{what} did not listen on port {port} within 20 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

/// Runs the benchmark and prints its table.
pub fn run(args: &RouterBench) -> Result<()> {
    if args.rounds == 0 {
        bail!("--rounds = 0: must be at least 1");
    }
    let spec = crate::specfile::load_inline(&args.spec)?;
    let x0 = spec.controller.x0.clone();
    let dir = std::env::temp_dir().join(format!("ergodic-bench-router-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let (rport, aport, bport) = (free_port()?, free_port()?, free_port()?);
    let router_ep = format!("tcp/127.0.0.1:{rport}");
    let _router = Proc(
        Command::new(std::env::current_exe()?)
            .args(["router", "--listen", &router_ep])
            .stdout(Stdio::null())
            .spawn()
            .context("cannot start the router")?,
    );
    wait_listening(rport, "the router")?;
    let prefix = format!("benchrouter{rport}");
    let mut daemons = Vec::new();
    for (node, port) in [("bench-a", aport), ("bench-b", bport)] {
        let config = dir.join(format!("{node}.toml"));
        std::fs::write(
            &config,
            format!(
                "prefix = \"{prefix}\"\nnode = \"{node}\"\nstate_dir = {:?}\nlog_level = \"warn\"\n\
                 [zenoh]\nlisten = [\"tcp/127.0.0.1:{port}\"]\nconnect = [{router_ep:?}]\n",
                dir.join(node)
            ),
        )?;
        daemons.push(daemon(&config)?);
    }
    let rows = runtime()?.block_on(async {
        let via = Client::open(
            router_client_config(std::slice::from_ref(&router_ep))?,
            &prefix,
        )
        .await?;
        via.wait_for_nodes(Duration::from_secs(2)).await?;
        let mut direct = Vec::new();
        for (node, port) in [("bench-a", aport), ("bench-b", bport)] {
            let ep = format!("tcp/127.0.0.1:{port}");
            // Admin requests to this daemon; steps go wherever their session is.
            let c = Client::open(peer_config(&[ep])?, &prefix)
                .await?
                .with_node(node)?;
            c.wait_for_daemon(Duration::from_secs(20)).await?;
            let id = format!("rt-{node}");
            c.create(CreateSession {
                session: id.clone(),
                spec: spec.clone(),
                orientation: None,
            })
            .await?;
            direct.push((id, c));
        }
        // Blocks alternate path and daemon so that drift on this machine hits every column
        // alike; both paths step one session, so it goes on as one closed loop.
        let per = 250.min(args.rounds);
        let blocks = args.rounds.div_ceil(per);
        let bar = crate::progress::bar((blocks * 4) as u64, "round trips");
        let mut samples: [Vec<f64>; 4] = Default::default();
        let mut loops: Vec<(Vec<f64>, u64)> = vec![(x0.clone(), 0); 2];
        for _ in 0..blocks {
            for col in 0..4 {
                let (d, through_router) = (col / 2, col % 2 == 0);
                let (id, peer) = &direct[d];
                let client = if through_router { &via } else { peer };
                let (x, seq) = &mut loops[d];
                for _ in 0..per {
                    let state = State {
                        session: id.clone(),
                        agent: 0,
                        seq: *seq,
                        stamp_ns: *seq,
                        observation: Observation::Point(x.clone()),
                        velocity: None,
                    };
                    let t = Instant::now();
                    let cmd = client.step(state).await?;
                    samples[col].push(t.elapsed().as_secs_f64() * 1e6);
                    x.clone_from(&cmd.next);
                    *seq += 1;
                    // 1 kHz pacing, as `bench roundtrip`.
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                bar.inc(1);
            }
        }
        bar.finish_and_clear();
        anyhow::Ok(samples)
    })?;
    drop(daemons);
    let _ = std::fs::remove_dir_all(&dir);

    let rounds = rows[0].len();
    let [via_a, direct_a, via_b, direct_b] =
        rows.map(|mut v| (pct(&mut v, 0.5), pct(&mut v, 0.99)));
    println!(
        "Sessions of {} on two daemons, {rounds} request/response steps per column, 1 kHz pacing, loopback TCP:\n",
        args.spec.display(),
    );
    println!(
        "| daemon | through the router p50 / p99 (us) | straight to the daemon p50 / p99 (us) | router's share of the p50 |"
    );
    println!("|---|---|---|---|");
    let mut csv = String::from("daemon,path,rounds,p50_us,p99_us\n");
    for (node, (v50, v99), (d50, d99)) in
        [("bench-a", via_a, direct_a), ("bench-b", via_b, direct_b)]
    {
        println!(
            "| {node} | {v50:.0} / {v99:.0} | {d50:.0} / {d99:.0} | {:.0} us ({:.0} %) |",
            v50 - d50,
            100.0 * (v50 - d50) / v50
        );
        csv += &format!("{node},router,{rounds},{v50:.1},{v99:.1}\n");
        csv += &format!("{node},direct,{rounds},{d50:.1},{d99:.1}\n");
    }
    std::fs::write(&args.out, csv)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    println!("\nwritten {}", args.out.display());
    Ok(())
}
