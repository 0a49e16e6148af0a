//! `ergodic bench roundtrip`: ergodicd's round trip (state out -> command in) against a bare
//! Zenoh echo in another process, same payload size, same pattern, same run; the in-process
//! step beside it; 16 and 64 sessions at 100 Hz; memory per session; with `--stages` the
//! daemon's own per-stage timers (`stages.rs`).

mod load;
mod stages;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use ergodic_client::{Client, CommandSubscriber, decode_sample, mime, peer_config};
use ergodic_engine::control::Controller;
use ergodic_engine::preprocess::{preprocess, tt_controller};
use ergodic_protocol::{CreateSession, Encoding, Envelope, Message, Stats, encode};
use zenoh::Wait;

use crate::procs::{Proc, free_port};
use crate::remote::runtime;
use load::{agents, load, state};
use zenoh::qos::CongestionControl;

/// Options of the benchmark.
#[derive(clap::Args, Debug)]
pub struct RoundTrip {
    /// The 6D session's spec (the default is relative: run from the repository's root, or
    /// name it).
    #[arg(long, default_value = "examples/insertion-6d.toml")]
    pub spec: PathBuf,
    /// Round trips per pattern and target.
    #[arg(long, default_value_t = 2000)]
    pub rounds: usize,
    /// Sessions in the load test.
    #[arg(long, default_value_t = 16)]
    pub sessions: usize,
    /// Sessions in the second, heavier load test (each at 100 Hz as well); 0 skips it.
    #[arg(long, default_value_t = 64)]
    pub many: usize,
    /// Print the daemon's own per-stage timers (its `stats`) for each part of the run.
    #[arg(long)]
    pub stages: bool,
    /// Seconds of the load test.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Output CSV of the summary.
    #[arg(long, default_value = "bench-roundtrip.csv")]
    pub out: PathBuf,
    /// The daemon's Rerun sink: `off`, or `on` (an .rrd file in a temporary directory).
    #[arg(long, default_value = "off", value_parser = ["off", "on"])]
    pub daemon_rerun: String,
    /// The daemon's `durability`: `process` (the log written to the kernel before a command
    /// is sent) or `power` (fdatasync'd first).
    #[arg(long, default_value = "process", value_parser = ["process", "power"])]
    pub durability: String,
    /// The daemon's `step_in_callback`: `on` (an idle session's state is stepped on the Zenoh
    /// thread that received it) or `off` (every state goes to the session's own thread).
    #[arg(long, default_value = "on", value_parser = ["on", "off"])]
    pub step_in_callback: String,
    /// Where the daemon's state directory goes (default: a new one under the temporary
    /// directory); the disk under it is what `--durability power` waits for.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
    /// Agents stepping one session at once, each a closed loop as fast as it is answered
    /// (with `power`, the states that arrive during an fsync share the next one); 0 skips it.
    #[arg(long, default_value_t = 8)]
    pub agents: usize,
}

/// Options of the echo process (started by the benchmark).
#[derive(clap::Args, Debug)]
pub struct Echo {
    /// Endpoint to listen on.
    #[arg(long)]
    pub listen: String,
    /// Key prefix.
    #[arg(long)]
    pub prefix: String,
}

/// Echoes every sample on `<prefix>/echo/state` to `<prefix>/echo/command`, and answers
/// queries on `<prefix>/echo/step` with their payload: the transport and nothing else.
pub fn echo(args: &Echo) -> Result<()> {
    runtime()?.block_on(async {
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, k: &str, v: &str| {
            c.insert_json5(k, v)
                .map_err(|e| anyhow!("zenoh config {k}: {e}"))
        };
        set(&mut c, "mode", "\"peer\"")?;
        set(&mut c, "listen/endpoints", &format!("[{:?}]", args.listen))?;
        set(&mut c, "scouting/multicast/enabled", "false")?;
        let z = zenoh::open(c).await.map_err(|e| anyhow!("{e}"))?;
        let publisher = z
            .declare_publisher(format!("{}/echo/command", args.prefix))
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .await
            .map_err(|e| anyhow!("{e}"))?;
        let _sub = z
            .declare_subscriber(format!("{}/echo/state", args.prefix))
            .callback(move |s| {
                let _ = publisher
                    .put(s.payload().clone())
                    .encoding(s.encoding().clone())
                    .wait();
            })
            .await
            .map_err(|e| anyhow!("{e}"))?;
        let _q = z
            .declare_queryable(format!("{}/echo/step", args.prefix))
            .callback(|q| {
                let payload = q.payload().cloned().unwrap_or_default();
                let enc = q.encoding().cloned().unwrap_or_default();
                let _ = q.reply(q.key_expr().clone(), payload).encoding(enc).wait();
            })
            .await
            .map_err(|e| anyhow!("{e}"))?;
        let _token = z
            .liveliness()
            .declare_token(format!("{}/daemon/alive", args.prefix))
            .await
            .map_err(|e| anyhow!("{e}"))?;
        std::future::pending::<()>().await;
        Ok(())
    })
}

fn rss_kib(pid: u32) -> Result<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| anyhow!("no VmRSS for pid {pid}"))
}

/// Percentiles of microsecond samples.
pub(crate) fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(((v.len().max(1) - 1) as f64 * p).round() as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

async fn next_matching(
    sub: &CommandSubscriber,
    seq: u64,
    bytes_echo: bool,
) -> Result<Option<Vec<f64>>> {
    loop {
        let s = tokio::time::timeout(Duration::from_secs(5), sub.recv_async())
            .await
            .map_err(|_| anyhow!("no answer to seq {seq} within 5 s"))?
            .map_err(|e| anyhow!("{e}"))?;
        match decode_sample(&s)? {
            Message::State(st) if bytes_echo && st.seq == seq => return Ok(None),
            Message::Command(c) if c.seq == seq => return Ok(Some(c.next)),
            Message::Error(e) => bail!("refused: {}", e.message),
            _ => continue,
        }
    }
}

/// One block of round trips at 1 kHz pacing; returns microseconds per round trip.
async fn block(
    client: &Client,
    session: &str,
    sub: &CommandSubscriber,
    pubsub: bool,
    echo: bool,
    x: &mut Vec<f64>,
    seq: &mut u64,
    n: usize,
) -> Result<Vec<f64>> {
    let mut out = Vec::with_capacity(n);
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let keys = client.keys();
    let key_state = if echo {
        format!("{}/echo/state", keys.prefix())
    } else {
        keys.state(session)
    };
    let key_step = if echo {
        format!("{}/echo/step", keys.prefix())
    } else {
        keys.step(session)
    };
    for _ in 0..n {
        tick.tick().await;
        let st = state(session, *seq, x);
        let t = Instant::now();
        let next = if pubsub {
            let bytes = encode(&Envelope::new(Message::State(st)), Encoding::Bincode)?;
            client
                .zenoh()
                .put(&key_state, bytes)
                .encoding(mime(Encoding::Bincode))
                .congestion_control(CongestionControl::Drop)
                .express(true)
                .await
                .map_err(|e| anyhow!("{e}"))?;
            next_matching(sub, *seq, echo).await?
        } else {
            match client.query(&key_step, Message::State(st)).await? {
                Message::Command(c) => Some(c.next),
                Message::State(_) if echo => None,
                m => bail!("unexpected reply {m:?}"),
            }
        };
        out.push(t.elapsed().as_secs_f64() * 1e6);
        if let Some(n) = next {
            *x = n;
        }
        *seq += 1;
    }
    Ok(out)
}

/// Runs the benchmark and prints its tables.
pub fn roundtrip(args: &RoundTrip) -> Result<()> {
    let spec = crate::specfile::load_inline(&args.spec)?;
    let valid = spec.validate().map_err(|e| anyhow!("{e}"))?;
    // In process, same spec, same closed loop.
    let mut ctrl = tt_controller(&valid, preprocess(&valid)?.what)?;
    let mut x = valid.x0.clone();
    let mut local = Vec::with_capacity(args.rounds);
    // Interleaved with the plain step: the step as ergodicd's worker does it with the Rerun
    // sink off (the handle's check, and nothing built), to show that costs nothing measurable.
    let mut local_sink_off = Vec::with_capacity(args.rounds);
    let off = std::hint::black_box(ergodic_viz::SinkHandle::<ergodic_viz::Frame>::off());
    for i in 0..2 * (args.rounds + 100) {
        let with_sink = i % 2 == 1;
        let t = Instant::now();
        let s = ctrl.step(&x)?;
        if with_sink && off.enabled() {
            off.send(ergodic_viz::Frame::Step {
                session: String::new(),
                index: i as u64,
                steps: 0,
                point: x.clone(),
                next: s.next.to_vec(),
                metric: s.metric,
                compute_us: 0,
                w_rank: 0,
            });
        }
        let us = t.elapsed().as_secs_f64() * 1e6;
        x.copy_from_slice(s.next);
        if i >= 200 {
            if with_sink {
                local_sink_off.push(us);
            } else {
                local.push(us);
            }
        }
    }

    let dir = std::env::temp_dir().join(format!("ergodic-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let (dport, eport) = (free_port()?, free_port()?);
    let prefix = format!("bench{dport}");
    let config = dir.join("ergodicd.toml");
    let state_dir = match &args.state_dir {
        Some(p) => std::path::absolute(p)?.join(format!("ergodic-bench-{}", std::process::id())),
        None => dir.join("state"),
    };
    std::fs::write(
        &config,
        format!(
            "prefix = \"{prefix}\"\nstate_dir = {:?}\nlog_level = \"warn\"\nrerun = \"{}\"\ndurability = \"{}\"\nstep_in_callback = {}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:{dport}\"]\n[limits]\nmax_sessions = {}\n",
            state_dir,
            if args.daemon_rerun == "on" {
                "bench.rrd"
            } else {
                "off"
            },
            args.durability,
            args.step_in_callback == "on",
            args.sessions + args.many + 3
        ),
    )?;
    let daemon = crate::procs::daemon(&config)?;
    let echo_prefix = format!("echo{eport}");
    let _echo = Proc(
        Command::new(std::env::current_exe()?)
            .args(["bench", "echo", "--listen"])
            .arg(format!("tcp/127.0.0.1:{eport}"))
            .args(["--prefix", &echo_prefix])
            .spawn()
            .context("cannot start the echo process")?,
    );
    let d_ep = format!("tcp/127.0.0.1:{dport}");
    let e_ep = format!("tcp/127.0.0.1:{eport}");
    let summary = runtime()?.block_on(async {
        let dc = Client::open(peer_config(std::slice::from_ref(&d_ep))?, &prefix).await?;
        let ec = Client::open(peer_config(std::slice::from_ref(&e_ep))?, &echo_prefix).await?;
        dc.wait_for_daemon(Duration::from_secs(20)).await?;
        ec.wait_for_daemon(Duration::from_secs(20)).await?;
        let rss0 = rss_kib(daemon.0.id())?;
        dc.create(CreateSession {
            session: "rt".into(),
            spec: spec.clone(),
            orientation: None,
        })
        .await?;
        let dsub = dc.subscribe_commands("rt").await?;
        let esub = ec
            .zenoh()
            .declare_subscriber(format!("{echo_prefix}/echo/command"))
            .await
            .map_err(|e| anyhow!("{e}"))?;
        // Blocks alternate so that drift on this machine hits every column alike.
        let names = [
            "echo pub/sub",
            "ergodicd pub/sub",
            "echo query",
            "ergodicd query",
        ];
        let mut samples: [Vec<f64>; 4] = Default::default();
        let stats0 = dc.stats().await?;
        let per = 250.min(args.rounds.max(1));
        let blocks = args.rounds.div_ceil(per);
        let bar = crate::progress::bar((blocks * 4) as u64, "round trips");
        let (mut xd, mut xe) = (valid.x0.clone(), valid.x0.clone());
        let (mut sd, mut se) = (0u64, 0u64);
        for _ in 0..blocks {
            for (i, (pubsub, echo)) in [(true, true), (true, false), (false, true), (false, false)]
                .into_iter()
                .enumerate()
            {
                let v = if echo {
                    block(&ec, "rt", &esub, pubsub, true, &mut xe, &mut se, per).await?
                } else {
                    block(&dc, "rt", &dsub, pubsub, false, &mut xd, &mut sd, per).await?
                };
                samples[i].extend(v);
                bar.inc(1);
            }
        }
        bar.finish_and_clear();
        let stats1 = dc.stats().await?;

        // Load: 16 sessions, each its own robot at 100 Hz, then 64.
        let steps = (args.seconds * 100.0) as usize;
        let at = (d_ep.as_str(), prefix.as_str());
        let (late, all) = load(&dc, at, &spec, &valid.x0, ("load", args.sessions, steps)).await?;
        let rss1 = rss_kib(daemon.0.id())?;
        let stats2 = dc.stats().await?;
        let many = if args.many > 0 {
            Some(load(&dc, at, &spec, &valid.x0, ("many", args.many, steps)).await?)
        } else {
            None
        };
        let stats3 = dc.stats().await?;
        let per_session_kib = (rss1.saturating_sub(rss0)) as f64 / (args.sessions + 1) as f64;
        let agents = agents(&dc, &spec, &valid.x0, args.agents, args.seconds).await?;
        anyhow::Ok(Run {
            names,
            samples,
            loads: [Some((late, all)), many],
            rss0,
            per_session_kib,
            steps,
            agents,
            stats: [stats0, stats1, stats2, stats3],
        })
    })?;
    let Run {
        names,
        mut samples,
        loads,
        rss0,
        per_session_kib,
        steps,
        agents,
        stats,
    } = summary;
    // The daemon is killed before its files go: removed under it, its snapshotter logged
    // `snapshot failed: ... No such file or directory`.
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&state_dir);

    let mut csv = String::from("what,rounds,p50_us,p99_us\n");
    println!(
        "6D session ({}), durability = \"{}\", step_in_callback = {}, {} round trips per column, 1 kHz pacing:\n",
        args.spec.display(),
        args.durability,
        args.step_in_callback == "on",
        samples[0].len()
    );
    println!(
        "| pattern | bare Zenoh echo p50 / p99 (us) | ergodicd p50 / p99 (us) | ratio of p50 |"
    );
    println!("|---|---|---|---|");
    for (i, pattern) in ["pub/sub", "query"].iter().enumerate() {
        let (e, d) = (2 * i, 2 * i + 1);
        let (e50, e99) = (pct(&mut samples[e], 0.5), pct(&mut samples[e], 0.99));
        let (d50, d99) = (pct(&mut samples[d], 0.5), pct(&mut samples[d], 0.99));
        println!(
            "| {pattern} | {e50:.0} / {e99:.0} | {d50:.0} / {d99:.0} | {:.2} |",
            d50 / e50
        );
        csv += &format!("{},{},{e50:.1},{e99:.1}\n", names[e], samples[e].len());
        csv += &format!("{},{},{d50:.1},{d99:.1}\n", names[d], samples[d].len());
    }
    let (l50, l99) = (pct(&mut local, 0.5), pct(&mut local, 0.99));
    let (o50, o99) = (
        pct(&mut local_sink_off, 0.5),
        pct(&mut local_sink_off, 0.99),
    );
    println!("\nin-process step (same spec, same run): p50 {l50:.0} us, p99 {l99:.0} us");
    println!(
        "in-process step with the Rerun sink off, interleaved: p50 {o50:.0} us, p99 {o99:.0} us ({:.3}x the plain step's p50)",
        o50 / l50
    );
    csv += &format!("in-process step,{},{l50:.1},{l99:.1}\n", local.len());
    csv += &format!(
        "in-process step sink off,{},{o50:.1},{o99:.1}\n",
        local_sink_off.len()
    );
    let mut late_total = Vec::new();
    let ran = loads.into_iter().zip([args.sessions, args.many]);
    for ((late, mut all), n) in ran.filter_map(|(l, n)| l.map(|l| (l, n))) {
        let (a50, a99) = (pct(&mut all, 0.5), pct(&mut all, 0.99));
        println!(
            "{n} sessions at 100 Hz for {steps} steps each: {late} of {} steps late (> 10 ms), round trip p50 {a50:.0} us, p99 {a99:.0} us",
            all.len()
        );
        csv += &format!(
            "load {n} sessions at 100 Hz,{},{a50:.1},{a99:.1}\n",
            all.len()
        );
        late_total.push(format!("late steps {n} sessions,{late},,\n"));
    }
    println!(
        "memory: daemon RSS {rss0} KiB with no session, {per_session_kib:.0} KiB more per 6D session"
    );
    csv += &late_total.concat();
    csv += &format!("rss_per_session_kib,{per_session_kib:.0},,\n");
    if let Some((n, secs, mut rtts)) = agents {
        let (g50, g99) = (pct(&mut rtts, 0.5), pct(&mut rtts, 0.99));
        println!(
            "{} agents on one session, closed loops for {secs:.1} s: {n} states, {:.0} per second, round trip p50 {g50:.0} us, p99 {g99:.0} us",
            args.agents,
            n as f64 / secs
        );
        csv += &format!("{} agents one session,{n},{g50:.1},{g99:.1}\n", args.agents);
        csv += &format!(
            "{} agents states per second,{:.0},,\n",
            args.agents,
            n as f64 / secs
        );
    }
    if args.stages {
        let parts = [
            (
                "the round trips above (both patterns)".to_string(),
                "round trips".to_string(),
            ),
            (
                format!("{} sessions at 100 Hz", args.sessions),
                format!("load {}", args.sessions),
            ),
            (
                format!("{} sessions at 100 Hz", args.many),
                format!("load {}", args.many),
            ),
        ];
        for (i, (title, label)) in parts.iter().enumerate() {
            let (Some(a), Some(b)) = (stats.get(i), stats.get(i + 1)) else {
                continue;
            };
            let between = stages::between(a, b);
            if between.iter().all(|s| s.count == 0) {
                continue;
            }
            let title =
                format!("\nergodicd's own stages, {title} (max: since the daemon's start):");
            let (t, c) = stages::table(&title, label, &between);
            println!("{t}");
            csv += &c;
        }
    }
    write_csv(&args.out, &csv)
}

/// What the Zenoh part of the benchmark measured.
struct Run {
    names: [&'static str; 4],
    samples: [Vec<f64>; 4],
    /// The two load tests: late steps and round trips.
    loads: [Option<(usize, Vec<f64>)>; 2],
    rss0: u64,
    per_session_kib: f64,
    steps: usize,
    agents: Option<(usize, f64, Vec<f64>)>,
    /// The daemon's stats before the round trips, after them, after each load test.
    stats: [Stats; 4],
}

fn write_csv(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}
