//! `ergodic replay RECORDING [--verify] [--rrd FILE | --connect URL]`: re-runs a session
//! recorded by `ergodicd` through the engine, and shows it in Rerun with the same views as a
//! live daemon. A recording is read as the whole series its file belongs to (every part,
//! plain or gzipped, in order). With `--verify` every field the daemon's decisions depended
//! on is checked: each point against the observation it came from, each command against the
//! state it answers, the record indices for continuity, the retry rule against agent, seq
//! and observation, and every command against the engine's, bit for bit (`compute_us`, a
//! measurement, and the timestamps the daemon only echoes or writes are not decisions).
//!
//! The session is rebuilt with the daemon's own session model (`ergodic-session`): the retry
//! rule, the command and its pose are computed by the same code that computed them live, and
//! compared with what was recorded.
//!
//! `--mcap FILE` also writes the session as MCAP channels ([`crate::mcap_export`]), only if
//! the whole replay succeeds.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use ergodic_engine::control::Controller;
use ergodic_engine::preprocess::preprocess;
use ergodic_protocol::recording::{RecordLine, parse_part_name, part_name, series_parts};
use ergodic_protocol::{Command, Limits, State, check_create};
use ergodic_session::{Seen, Session, same_decisions, same_floats};
use ergodic_viz::{Frame, Sink, Target};

use crate::mcap_export::{McapExport, McapOptions, Written};

/// What a replay found.
#[derive(Debug, PartialEq)]
pub struct Verified {
    /// Steps compared.
    pub steps: u64,
    /// Resets applied.
    pub resets: u64,
    /// Reference changes applied.
    pub changes: u64,
    /// Files read.
    pub parts: u64,
    /// The MCAP file's contents, with `--mcap`.
    pub mcap: Option<Written>,
}

/// Where a replay goes and how fast.
pub struct Output {
    /// Compare every command.
    pub verify: bool,
    /// Rerun target.
    pub rerun: Target,
    /// Pace at this many times the recorded speed (0: as fast as possible).
    pub speed: f64,
    /// Also write an MCAP file.
    pub mcap: Option<McapOptions>,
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
    if !out.verify && out.rerun == Target::Off && out.mcap.is_none() {
        bail!("nothing to do: pass --verify, --rrd FILE, --connect URL or --mcap FILE");
    }
    if !(out.speed.is_finite() && out.speed >= 0.0) {
        bail!(
            "--speed = {}: must be >= 0 (0 replays as fast as possible)",
            out.speed
        );
    }
    let sink = Sink::start(&out.rerun, ergodic_viz::StreamOptions::default())?;
    let v =
        replay_file(path, out.verify, &sink, out.speed, out.mcap.as_ref()).map_err(
            |e| match &out.mcap {
                Some(m) => e.context(format!("{} not written", m.path().display())),
                None => e,
            },
        )?;
    let dropped = sink.dropped();
    sink.close();
    let mut parts = if v.parts == 1 {
        String::new()
    } else {
        format!(" from {} parts", v.parts)
    };
    if v.changes > 0 {
        parts = format!(" ({} reference changes){parts}", v.changes);
    }
    if out.verify {
        println!(
            "{}: {} steps and {} resets replayed{parts}, every state checked and every command \
             reproduced exactly",
            path.display(),
            v.steps,
            v.resets
        );
    } else {
        println!(
            "{}: {} steps and {} resets replayed{parts}",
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
    if let (Some(m), Some(w)) = (&out.mcap, &v.mcap) {
        println!(
            "mcap: {} ({} messages on {} channels)",
            m.path().display(),
            w.messages,
            w.channels
        );
    }
    Ok(())
}

/// One file of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// Its number in the series (0 holds the create request).
    pub number: u64,
    /// The file.
    pub path: PathBuf,
    /// Gzipped.
    pub compressed: bool,
}

/// The parts of the series `path` belongs to, in order, from part 0 on; an error if a part
/// is missing, saying which, and if the retention deleted the start, saying exactly that.
pub fn series(path: &Path) -> Result<Vec<Part>> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let Some(name) = path
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(parse_part_name)
    else {
        // A file named by hand: a series of one.
        if !path.is_file() {
            bail!("cannot read {}: no such file", path.display());
        }
        return Ok(vec![Part {
            number: 0,
            path: path.to_path_buf(),
            compressed: path.extension().is_some_and(|e| e == "gz"),
        }]);
    };
    let found =
        series_parts(dir, &name.base).with_context(|| format!("cannot list {}", dir.display()))?;
    let mut parts = Vec::new();
    for (&number, files) in &found {
        if let Some((p, compressed)) = files.read_from() {
            parts.push(Part {
                number,
                path: p.to_path_buf(),
                compressed,
            });
        }
    }
    let here = |n: u64| {
        dir.join(part_name(&name.base, n, false))
            .display()
            .to_string()
    };
    for w in parts.windows(2) {
        if w[1].number != w[0].number + 1 {
            bail!(
                "{}: part {} of this recording is missing (the series goes from {} to {})",
                here(w[0].number + 1),
                w[0].number + 1,
                w[0].path.display(),
                w[1].path.display()
            );
        }
    }
    match parts.first() {
        Some(p) if p.number > 0 => {
            let first = match read_lines(p)?.next() {
                Some(Ok(l)) => match serde_json::from_str::<RecordLine>(&l) {
                    Ok(RecordLine::Part(h)) => format!("record {}", h.first_index),
                    _ => "an unreadable first line".to_string(),
                },
                _ => "an unreadable first line".to_string(),
            };
            let gone = if p.number == 1 {
                "part 0 was".to_string()
            } else {
                format!("parts 0 to {} were", p.number - 1)
            };
            bail!(
                "{}: the start of this recording was deleted by the retention ([recording] \
                 retain_bytes / retain_files): {gone} deleted, with the create request; the \
                 oldest part kept, {}, starts at {first}. A replay rebuilds the session from \
                 its create request and every record since, so this recording can no longer \
                 be replayed or verified.",
                here(0),
                p.path.display()
            );
        }
        Some(_) => Ok(parts),
        // Part 0 named as the daemon names it, `.jsonl`, is found gzipped once closed.
        None => bail!(
            "cannot read {}: no such file, nor any other part of its recording",
            path.display()
        ),
    }
}

/// The lines of one part.
fn read_lines(part: &Part) -> Result<std::io::Lines<Box<dyn BufRead>>> {
    let f = std::fs::File::open(&part.path)
        .with_context(|| format!("cannot read {}", part.path.display()))?;
    let r: Box<dyn BufRead> = if part.compressed {
        Box::new(BufReader::new(flate2::read::MultiGzDecoder::new(f)))
    } else {
        Box::new(BufReader::new(f))
    };
    Ok(r.lines())
}

/// Checks a recorded step against the state it answers and the daemon's rules: the point is
/// what the daemon derives from the observation, the command echoes the state, and the state
/// was neither a retry nor a reused seq (by the rule of `model`, the session as rebuilt so far).
fn check_step(
    s: &ergodic_protocol::recording::RecordStep,
    session: &str,
    model: &Session,
) -> std::result::Result<(), String> {
    let i = s.index;
    let st: &State = &s.state;
    let c: &Command = &s.command;
    if st.session != session {
        return Err(format!(
            "record {i}: state.session = {:?}, but this is a recording of {session:?}",
            st.session
        ));
    }
    let point = model.check(st).map_err(|e| {
        format!(
            "record {i}: state.observation: the daemon refuses this observation ({}), so a \
             recording cannot hold it",
            e.message
        )
    })?;
    if !same_floats(&point, &s.point) {
        return Err(format!(
            "record {i}: point {:?} is not what state.observation gives ({point:?}): the \
             observation or the point was changed",
            s.point
        ));
    }
    let echo: [(&str, String, String); 4] = [
        (
            "session",
            format!("{:?}", c.session),
            format!("{:?}", st.session),
        ),
        ("agent", c.agent.to_string(), st.agent.to_string()),
        ("seq", c.seq.to_string(), st.seq.to_string()),
        ("stamp_ns", c.stamp_ns.to_string(), st.stamp_ns.to_string()),
    ];
    for (field, got, want) in echo {
        if got != want {
            return Err(format!(
                "record {i}: command.{field} = {got} but state.{field} = {want}: a command \
                 answers its own state"
            ));
        }
    }
    let what = match model.seen(st) {
        Seen::New => return Ok(()),
        Seen::Retry(_) => {
            "and observation, so the daemon would have answered it as a retry and applied \
             nothing"
        }
        Seen::SeqReused => {
            "with another observation, so the daemon would have refused it (seq_reused)"
        }
    };
    Err(format!(
        "record {i}: state.seq = {}: agent {}'s last applied state had this seq {what}: a \
         recording cannot hold it",
        st.seq, st.agent
    ))
}

/// Re-runs the recording (every part of the series `path` belongs to), sending its frames to
/// `sink`; with `verify`, the first record that fails a check is the error, naming its file,
/// line, record and field. With `mcap`, the session is written there as well (and only if
/// every record was read, and with `verify` checked).
pub fn replay_file(
    path: &Path,
    verify: bool,
    sink: &Sink,
    speed: f64,
    mcap: Option<&McapOptions>,
) -> Result<Verified> {
    let parts = series(path)?;
    let first = &parts[0];
    let mut lines = read_lines(first)?;
    let at0 = || format!("{}: line 1", first.path.display());
    let line = lines
        .next()
        .ok_or_else(|| anyhow!("{}: empty recording", first.path.display()))?
        .with_context(at0)?;
    let RecordLine::Create(mut create) =
        serde_json::from_str(&line).map_err(|e| anyhow!("{}: {e}", at0()))?
    else {
        bail!("{} is not the create record", at0());
    };
    // A recording made before `controller.update` existed was stepped with the reference one.
    create.request = ergodic_session::pin_stored(create.request);
    // The daemon checked the request against its limits; here only the spec matters.
    let generous = Limits::unlimited();
    let checked = check_create(&create.request, &generous)
        .map_err(|e| anyhow!("{}: {}", at0(), e.message))?;
    let mut mcap = mcap
        .map(|o| McapExport::start(o, &create.request, &checked))
        .transpose()?;
    let pre = preprocess(&checked.spec)?;
    let dt = checked.spec.dt;
    if sink.enabled() {
        sink.send_wait(Frame::Session {
            session: create.request.session.clone(),
            dt,
            what: pre.what.clone(),
        });
    }
    let session = create.request.session.clone();
    let preprocess_us = pre.elapsed.as_micros() as u64;
    let mut model = Session::new(checked, create.request, pre.what, preprocess_us)
        .map_err(|e| anyhow!("{}", e.message))?;
    let mut paced: Option<(std::time::Instant, u64)> = None;
    let mut out = Verified {
        steps: 0,
        resets: 0,
        changes: 0,
        parts: parts.len() as u64,
        mcap: None,
    };
    let mut lines = Some((first, lines, 1usize));
    let mut rest = parts[1..].iter();
    while let Some((part, ls, n0)) = lines.as_mut() {
        let Some(line) = ls.next() else {
            lines = match rest.next() {
                Some(p) => Some((p, read_lines(p)?, 0)),
                None => None,
            };
            continue;
        };
        *n0 += 1;
        let n = *n0;
        let file = part.path.display().to_string();
        let at = || format!("{file}: line {n}");
        let line = line.with_context(at)?;
        if line.trim().is_empty() {
            continue;
        }
        let rec: RecordLine = serde_json::from_str(&line).map_err(|e| anyhow!("{}: {e}", at()))?;
        // The session model counts records as the daemon did.
        let expect = model.next_index();
        if n == 1 {
            // A later part opens with its header, continuing the series where it stands.
            let RecordLine::Part(h) = &rec else {
                bail!(
                    "{}: a part after the first must start with its part record",
                    at()
                );
            };
            if h.part != part.number || h.session != session || h.first_index != expect {
                bail!(
                    "{}: part record says part {} of {:?} from record {}, expected part {} of \
                     {session:?} from record {expect}",
                    at(),
                    h.part,
                    h.session,
                    h.first_index,
                    part.number
                );
            }
            continue;
        }
        if rec.index() != Some(expect) {
            bail!(
                "{}: record {expect}: index = {}, expected {expect}: a record is missing, \
                 repeated or out of order",
                at(),
                rec.index().map_or("none".to_string(), |i| i.to_string())
            );
        }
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
                if verify {
                    check_step(&s, &session, &model).map_err(|e| anyhow!("{}: {e}", at()))?;
                }
                let st = &s.state;
                let step = model
                    .apply_moving(
                        st.agent,
                        st.seq,
                        st.stamp_ns,
                        Some(&st.observation),
                        st.velocity.as_deref(),
                        &s.point,
                    )
                    .map_err(|e| anyhow!("{}: {}", at(), e.message))?;
                let c: &Command = &s.command;
                if verify && !same_decisions(step, c) {
                    bail!(
                        "{}: record {} (seq {}): the command differs: recorded next {:?} metric \
                         {:e}, replayed next {:?} metric {:e}",
                        at(),
                        s.index,
                        c.seq,
                        c.next,
                        c.metric,
                        step.next,
                        step.metric
                    );
                }
                if let Some(m) = mcap.as_mut() {
                    m.step(&s).map_err(|e| anyhow!("{}: {e}", at()))?;
                }
                out.steps += 1;
                if sink.enabled() {
                    let ctrl = model.controller();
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
                        let y = ctrl.y().map_err(|e| anyhow!("{}: {e}", at()))?;
                        sink.send_wait(Frame::Coverage {
                            session: session.clone(),
                            index: s.index,
                            steps,
                            y,
                        });
                    }
                }
            }
            RecordLine::Reset(r) => {
                model.reset();
                if let Some(m) = mcap.as_mut() {
                    m.reset(&r).map_err(|e| anyhow!("{}: {e}", at()))?;
                }
                out.resets += 1;
                sink.send_wait(Frame::Reset {
                    session: session.clone(),
                    index: r.index,
                });
            }
            RecordLine::Reference(r) => {
                // The change is computed again from the recording: the same W-hat, so the
                // next commands verify bit for bit.
                model
                    .apply_logged_change(r.daemon_ns, r.change.clone())
                    .map_err(|e| anyhow!("{}: record {}: {}", at(), r.index, e.message))?;
                if let Some(m) = mcap.as_mut() {
                    m.reference(&r).map_err(|e| anyhow!("{}: {e}", at()))?;
                }
                out.changes += 1;
            }
            RecordLine::Create(_) => bail!("{}: a second create record", at()),
            RecordLine::Part(_) => bail!("{}: a part record inside a part", at()),
        }
    }
    out.mcap = mcap.map(McapExport::finish).transpose()?;
    Ok(out)
}
