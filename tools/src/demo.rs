//! `ergodic demo`: the whole system at once. Starts `ergodicd` and `sim-bridge` on loopback,
//! runs closed-loop insertions through the daemon (the paper's protocol by default: the
//! demonstrations are made with two grasps and the trials use them in turn), saves one Rerun recording of both
//! processes (and streams it to a viewer if one is named), stops both and says how it went.
//! The exit status is non-zero when an insertion fails or a process dies.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};

use crate::procs::{Proc, free_port, sibling};

/// Flags of `ergodic demo`.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Insertion trials (each with a new grasp error).
    #[arg(long, default_value_t = 1)]
    trials: usize,
    /// Seed of the demonstrations, the reference fit and the grasp errors.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The recording of both processes.
    #[arg(long, default_value = "demo.rrd")]
    out: PathBuf,
    /// Also stream to a Rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy (start one with
    /// `rerun`).
    #[arg(long)]
    connect: Option<String>,
    /// Longest trial, simulated seconds.
    #[arg(long, default_value_t = 40.0)]
    max_time: f64,
    /// Pace the simulation by the wall clock (default: lockstep, as fast as it goes).
    #[arg(long)]
    realtime: bool,
    /// How many grasps the 204 demonstrations are made with (the paper's protocol: 2).
    #[arg(long, default_value_t = 2)]
    grasps: usize,
    /// Draw a new grasp error for each trial instead of using the demonstrated grasps in
    /// turn (the paper's protocol): harder, see docs/PEG_IN_HOLE.md.
    #[arg(long)]
    new_grasps: bool,
}

/// The session id the demo's blueprint and views use.
const SESSION: &str = "demo";
/// The key prefix of the demo's daemon.
const PREFIX: &str = "demo";

/// Runs the demo.
pub fn run(args: &DemoArgs) -> Result<()> {
    if args.trials == 0 {
        bail!("--trials must be at least 1");
    }
    if !(1..=204).contains(&args.grasps) {
        bail!(
            "--grasps must be 1..=204 (there are 204 demonstrations), got {}",
            args.grasps
        );
    }
    if !(args.max_time.is_finite() && args.max_time > 0.0) {
        bail!(
            "--max-time must be a positive number of seconds, got {}",
            args.max_time
        );
    }
    if args.out.extension().and_then(|e| e.to_str()) != Some("rrd") {
        bail!(
            "--out {}: the recording's name must end in .rrd",
            args.out.display()
        );
    }
    if let Some(url) = &args.connect
        && !matches!(url.parse(), Ok(ergodic_viz::Target::Connect(_)))
    {
        bail!("--connect {url}: expected a URL like rerun+http://127.0.0.1:9876/proxy");
    }
    let (ergodicd, bridge) = (sibling("ergodicd")?, sibling("sim-bridge")?);
    let dir = std::env::temp_dir().join(format!("ergodic-demo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let target = |name: &str| {
        let file = dir.join(name);
        match &args.connect {
            Some(url) => format!("{},{url}", file.display()),
            None => file.display().to_string(),
        }
    };
    let port = free_port()?;
    let recording_id = format!("demo-{}-{port}", std::process::id());
    let config = dir.join("ergodicd.toml");
    std::fs::write(
        &config,
        format!(
            "prefix = \"{PREFIX}\"\nstate_dir = \"state\"\nlog_level = \"warn\"\nrecord = true\n\
             rerun = \"{}\"\nrerun_recording_id = \"{recording_id}\"\n\
             [zenoh]\nmode = \"peer\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\nmulticast_scouting = false\n",
            target("daemon.rrd")
        ),
    )?;
    let started = Instant::now();
    let daemon_log = dir.join("ergodicd.log");
    let mut daemon = Proc(
        Command::new(&ergodicd)
            .arg("--config")
            .arg(&config)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&daemon_log)?)
            .spawn()
            .with_context(|| format!("cannot start {}", ergodicd.display()))?,
    );
    wait_listening(&mut daemon, port, &daemon_log)?;
    eprintln!(
        "ergodicd (pid {}) listening on tcp/127.0.0.1:{port}; the bridge fits the reference \
         from demonstrations, then runs {} closed-loop trial(s)",
        daemon.0.id(),
        args.trials
    );

    let trials_csv = dir.join("trials.csv");
    let mut cmd = Command::new(&bridge);
    cmd.arg("trials")
        .args(["--strategy", "closed-loop"])
        .args(["--trials", &args.trials.to_string()])
        .args(["--seed", &args.seed.to_string()])
        .args(["--max-time", &args.max_time.to_string()])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--prefix", PREFIX, "--session", SESSION])
        .arg("--out")
        .arg(&trials_csv)
        .args(["--rerun", &target("sim.rrd")])
        .args(["--rerun-recording-id", &recording_id])
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    cmd.args(["--grasps", &args.grasps.to_string()]);
    if !args.new_grasps {
        cmd.arg("--demonstrated-grasps");
    }
    if args.realtime {
        cmd.arg("--realtime");
    }
    let mut sim = Proc(
        cmd.spawn()
            .with_context(|| format!("cannot start {}", bridge.display()))?,
    );
    let progress = indicatif::ProgressBar::new_spinner().with_message("sim-bridge starting");
    progress.enable_steady_tick(Duration::from_millis(200));
    let echo = sim.0.stderr.take().map(|err| {
        let pb = progress.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if line.starts_with("trial ") || line.starts_with("session ") {
                    pb.set_message(line.clone());
                }
                if pb.is_hidden() {
                    eprintln!("  sim-bridge: {line}");
                } else {
                    pb.println(format!("  sim-bridge: {line}"));
                }
            }
        })
    });
    // Wait for the bridge; a daemon that dies meanwhile ends the demo.
    let sim_status = loop {
        if let Some(st) = sim.0.try_wait()? {
            break st;
        }
        if let Some(st) = daemon.0.try_wait()? {
            progress.finish_and_clear();
            let _ = sim.0.kill();
            bail!(
                "ergodicd died ({}) while the bridge was running; its log: {}",
                describe(st),
                tail(&daemon_log)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    if let Some(t) = echo {
        let _ = t.join();
    }
    progress.finish_and_clear();
    let daemon_status = stop(&mut daemon, Duration::from_secs(15))?;
    let merged = merge(&[dir.join("sim.rrd"), dir.join("daemon.rrd")], &args.out);
    let elapsed = started.elapsed().as_secs_f64();
    if !sim_status.success() {
        bail!(
            "sim-bridge failed ({}); its messages are above, the scratch directory is {}",
            describe(sim_status),
            dir.display()
        );
    }
    if !daemon_status.success() {
        bail!(
            "ergodicd did not stop cleanly ({}); its log: {}",
            describe(daemon_status),
            tail(&daemon_log)
        );
    }
    merged?;
    let session_log = args.out.with_extension("jsonl");
    keep_recording(&dir.join("state").join("recordings"), &session_log)?;
    let outcomes = read_outcomes(&trials_csv)?;
    let inserted: Vec<f64> = outcomes.iter().filter_map(|t| *t).collect();
    for (i, t) in outcomes.iter().enumerate() {
        match t {
            Some(t) => println!("trial {i}: inserted after {t:.2} s (simulated)"),
            None => println!(
                "trial {i}: not inserted within {} s (simulated)",
                args.max_time
            ),
        }
    }
    println!(
        "{} of {} inserted; recording: {} (open it with `rerun {}`); the daemon's session \
         recording: {} (`ergodic replay {} --verify`); {elapsed:.0} s in all",
        inserted.len(),
        outcomes.len(),
        args.out.display(),
        args.out.display(),
        session_log.display(),
        session_log.display()
    );
    let _ = std::fs::remove_dir_all(&dir);
    if inserted.len() < outcomes.len() {
        bail!(
            "{} of {} insertions failed",
            outcomes.len() - inserted.len(),
            outcomes.len()
        );
    }
    Ok(())
}

/// Waits until the daemon accepts TCP connections on `port`, or fails when it exits first.
fn wait_listening(daemon: &mut Proc, port: u16, log: &Path) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(st) = daemon.0.try_wait()? {
            bail!("ergodicd exited at start ({}): {}", describe(st), tail(log));
        }
        if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
            return Ok(());
        }
        if Instant::now() > deadline {
            bail!(
                "ergodicd is not listening on port {port} after 30 s: {}",
                tail(log)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// SIGTERM, then the exit status (SIGKILL after `timeout`, an error).
fn stop(p: &mut Proc, timeout: Duration) -> Result<ExitStatus> {
    let pid = p.0.id().to_string();
    let _ = Command::new("kill").args(["-TERM", &pid]).status();
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(st) = p.0.try_wait()? {
            return Ok(st);
        }
        if Instant::now() > deadline {
            let _ = p.0.kill();
            bail!("ergodicd did not stop within {timeout:?} of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Merges `.rrd` streams into one: both processes log under one recording id, so their
/// messages become one recording (and one footer manifest, which the `rerun` CLI checks).
fn merge(parts: &[PathBuf], out: &Path) -> Result<()> {
    use rerun::external::re_log_encoding::{Decoder, Encoder};
    use rerun::external::re_log_types::LogMsg;
    let mut enc = Encoder::local().map_err(|e| anyhow!("rrd encoder: {e}"))?;
    for p in parts {
        let file = std::fs::File::open(p).with_context(|| format!("reading {}", p.display()))?;
        for msg in Decoder::<LogMsg>::decode_lazy(BufReader::new(file)) {
            let msg = msg.map_err(|e| anyhow!("{}: {e}", p.display()))?;
            enc.append(&msg)
                .map_err(|e| anyhow!("{}: re-encoding: {e}", p.display()))?;
        }
    }
    enc.finish().map_err(|e| anyhow!("rrd encoder: {e}"))?;
    let bytes = enc.into_inner().map_err(|e| anyhow!("rrd encoder: {e}"))?;
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    std::fs::write(out, bytes).with_context(|| format!("writing {}", out.display()))
}

/// Copies the daemon's recording of the demo's session (the newest) to `to`.
fn keep_recording(dir: &Path, to: &Path) -> Result<()> {
    let newest = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == "jsonl")
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with(&format!("{SESSION}-")))
        })
        .max()
        .ok_or_else(|| anyhow!("{}: the daemon recorded no session", dir.display()))?;
    std::fs::copy(&newest, to)
        .with_context(|| format!("copying {} to {}", newest.display(), to.display()))?;
    Ok(())
}

/// Per trial, the simulated seconds to insertion (`None`: not inserted), from the bridge's CSV.
fn read_outcomes(csv: &Path) -> Result<Vec<Option<f64>>> {
    let text =
        std::fs::read_to_string(csv).with_context(|| format!("reading {}", csv.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| anyhow!("{}: no {name} column", csv.display()))
    };
    let (success, time) = (col("success")?, col("time_s")?);
    lines
        .enumerate()
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            let get = |c: usize| f.get(c).copied().unwrap_or_default();
            if get(success) == "true" {
                get(time)
                    .parse()
                    .map(Some)
                    .with_context(|| format!("{} line {}: time_s", csv.display(), i + 2))
            } else {
                Ok(None)
            }
        })
        .collect()
}

fn describe(st: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => st.to_string(),
    }
}

/// The last lines of a log, for an error message.
fn tail(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    let start = lines.len().saturating_sub(10);
    if lines.is_empty() {
        format!("{} is empty", log.display())
    } else {
        format!("{}:\n{}", log.display(), lines[start..].join("\n"))
    }
}
