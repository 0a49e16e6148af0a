//! `ergodic replay RECORDING [--verify] [--rrd FILE | --connect URL]`: re-runs a session
//! recorded by `ergodicd` through the engine, checks that every command is reproduced exactly
//! (bit for bit; `compute_us` is a measurement and is not compared), and shows it in Rerun
//! with the same views as a live daemon.

use std::io::{BufRead, BufReader};
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use ergodic_engine::control::Controller;
use ergodic_engine::manifold::r6_to_pose;
use ergodic_engine::preprocess::{preprocess, tt_controller};
use ergodic_protocol::recording::RecordLine;
use ergodic_protocol::{Command, Limits, check_create};
use ergodic_viz::{Frame, Sink, Target};

/// What a replay found.
#[derive(Debug, PartialEq)]
pub struct Verified {
    /// Steps compared.
    pub steps: u64,
    /// Resets applied.
    pub resets: u64,
}

/// Where a replay goes and how fast.
pub struct Output {
    /// Compare every command.
    pub verify: bool,
    /// Rerun target.
    pub rerun: Target,
    /// Pace at this many times the recorded speed (0: as fast as possible).
    pub speed: f64,
}

/// The Rerun target of `--rrd FILE` or `--connect URL`.
pub fn target(rrd: Option<std::path::PathBuf>, connect: Option<String>) -> Result<Target> {
    match (rrd, connect) {
        (Some(p), _) => Ok(Target::Save(p)),
        (None, Some(url)) => match url.parse::<Target>() {
            Ok(t @ Target::Connect(_)) => Ok(t),
            _ => {
                bail!("--connect {url:?}: need a viewer URL like rerun+http://127.0.0.1:9876/proxy")
            }
        },
        (None, None) => Ok(Target::Off),
    }
}

/// Coverage images are refreshed every this many steps.
const COVERAGE_EVERY: u64 = 50;

/// Replays a recording; prints the outcome.
pub fn run(path: &Path, out: &Output) -> Result<()> {
    if !out.verify && out.rerun == Target::Off {
        bail!("nothing to do: pass --verify, --rrd FILE or --connect URL");
    }
    if !(out.speed.is_finite() && out.speed >= 0.0) {
        bail!(
            "--speed = {}: must be >= 0 (0 replays as fast as possible)",
            out.speed
        );
    }
    let sink = Sink::start(&out.rerun, ergodic_viz::StreamOptions::default())?;
    let v = replay_file(path, out.verify, &sink, out.speed)?;
    let dropped = sink.dropped();
    sink.close();
    if out.verify {
        println!(
            "{}: {} steps and {} resets replayed, every command reproduced exactly",
            path.display(),
            v.steps,
            v.resets
        );
    } else {
        println!(
            "{}: {} steps and {} resets replayed",
            path.display(),
            v.steps,
            v.resets
        );
    }
    match &out.rerun {
        Target::Off => {}
        Target::Save(p) => println!(
            "rerun recording: {} ({dropped} frames dropped)",
            p.display()
        ),
        Target::Connect(u) => println!("streamed to {u} ({dropped} frames dropped)"),
        Target::Both(p, u) => println!(
            "wrote {} and streamed to {u} ({dropped} frames dropped)",
            p.display()
        ),
    }
    Ok(())
}

fn same(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Re-runs the recording, sending its frames to `sink`; with `verify`, the first command
/// that differs is the error.
pub fn replay_file(path: &Path, verify: bool, sink: &Sink, speed: f64) -> Result<Verified> {
    let f = std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = BufReader::new(f).lines().enumerate();
    let (_, first) = lines
        .next()
        .ok_or_else(|| anyhow!("{}: empty recording", path.display()))?;
    let RecordLine::Create(create) =
        serde_json::from_str(&first?).map_err(|e| anyhow!("{}: line 1: {e}", path.display()))?
    else {
        bail!("{}: line 1 is not the create record", path.display());
    };
    // The daemon checked the request against its limits; here only the spec matters.
    let generous = Limits::unlimited();
    let checked = check_create(&create.request, &generous)
        .map_err(|e| anyhow!("{}: line 1: {}", path.display(), e.message))?;
    let pre = preprocess(&checked.spec)?;
    let dt = checked.spec.dt;
    if sink.enabled() {
        sink.send_wait(Frame::Session {
            session: create.request.session.clone(),
            dt,
            what: pre.what.clone(),
        });
    }
    let mut ctrl = tt_controller(&checked.spec, pre.what)?;
    let session = create.request.session.clone();
    let mut paced: Option<(std::time::Instant, u64)> = None;
    let base = checked.orientation.map(|(_, q)| q);
    let mut out = Verified {
        steps: 0,
        resets: 0,
    };
    let mut expect = 0u64;
    for (n, line) in lines {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let at = || format!("{}: line {}", path.display(), n + 1);
        let rec: RecordLine = serde_json::from_str(&line).map_err(|e| anyhow!("{}: {e}", at()))?;
        if rec.index() != Some(expect) {
            bail!(
                "{}: record index {:?}, expected {expect}",
                at(),
                rec.index()
            );
        }
        expect += 1;
        match rec {
            RecordLine::Step(s) => {
                if speed > 0.0 {
                    // Wall-clock pacing on the daemon's own timestamps.
                    let (t0, ns0) = *paced.get_or_insert((std::time::Instant::now(), s.daemon_ns));
                    let due = s.daemon_ns.saturating_sub(ns0) as f64 / 1e9 / speed;
                    let wait = due - t0.elapsed().as_secs_f64();
                    if wait > 0.0 {
                        std::thread::sleep(std::time::Duration::from_secs_f64(wait));
                    }
                }
                let step = ctrl.step(&s.point).map_err(|e| anyhow!("{}: {e}", at()))?;
                let c: &Command = &s.command;
                let pose_ok = match (base, &c.pose) {
                    (Some(b), Some(p)) => {
                        let v: [f64; 6] = step
                            .next
                            .try_into()
                            .map_err(|_| anyhow!("{}: a pose session must be 6D", at()))?;
                        let r = r6_to_pose(&v, &b);
                        let q = r.orientation.into_inner();
                        same(&p.position, &[r.position.x, r.position.y, r.position.z])
                            && same(&p.orientation, &[q.w, q.i, q.j, q.k])
                    }
                    (None, None) => true,
                    _ => false,
                };
                if verify
                    && !(same(step.velocity, &c.velocity)
                        && same(step.next, &c.next)
                        && step.metric.to_bits() == c.metric.to_bits()
                        && pose_ok)
                {
                    bail!(
                        "{}: step {} (seq {}) differs: recorded next {:?} metric {:e}, replayed next {:?} metric {:e}",
                        at(),
                        s.index,
                        c.seq,
                        c.next,
                        c.metric,
                        step.next,
                        step.metric
                    );
                }
                out.steps += 1;
                if sink.enabled() {
                    let steps = ctrl.steps();
                    sink.send_wait(Frame::Step {
                        session: session.clone(),
                        index: s.index,
                        steps,
                        point: s.point,
                        next: c.next.clone(),
                        metric: c.metric,
                        compute_us: c.compute_us,
                        w_rank: ctrl.w_ranks().into_iter().max().unwrap_or(1),
                    });
                    if steps % COVERAGE_EVERY == 0 {
                        sink.send_wait(Frame::Coverage {
                            session: session.clone(),
                            index: s.index,
                            steps,
                            y: ctrl.y(),
                        });
                    }
                }
            }
            RecordLine::Reset(r) => {
                ctrl.reset();
                out.resets += 1;
                sink.send_wait(Frame::Reset {
                    session: session.clone(),
                    index: r.index,
                });
            }
            RecordLine::Create(_) => bail!("{}: a second create record", at()),
        }
    }
    Ok(out)
}
