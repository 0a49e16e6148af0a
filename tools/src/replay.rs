//! `ergodic replay RECORDING --verify`: re-runs a session recorded by `ergodicd` through the
//! engine and checks that every command is reproduced exactly (bit for bit; `compute_us` is a
//! measurement and is not compared).

use std::io::{BufRead, BufReader};
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use ergodic_engine::control::Controller;
use ergodic_engine::manifold::r6_to_pose;
use ergodic_engine::preprocess::{preprocess, tt_controller};
use ergodic_protocol::recording::RecordLine;
use ergodic_protocol::{Command, Limits, check_create};

/// What a replay found.
#[derive(Debug, PartialEq)]
pub struct Verified {
    /// Steps compared.
    pub steps: u64,
    /// Resets applied.
    pub resets: u64,
}

/// Reads a recording and verifies it; prints the outcome.
pub fn run(path: &Path, verify: bool) -> Result<()> {
    if !verify {
        bail!("nothing to do: pass --verify (Rerun output comes with the viewer work)");
    }
    let v = verify_file(path)?;
    println!(
        "{}: {} steps and {} resets replayed, every command reproduced exactly",
        path.display(),
        v.steps,
        v.resets
    );
    Ok(())
}

fn same(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Re-runs the recording; the first command that differs is the error.
pub fn verify_file(path: &Path) -> Result<Verified> {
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
    let generous = Limits {
        max_dim: usize::MAX,
        max_k: usize::MAX,
        max_nodes: usize::MAX,
        max_rank: usize::MAX,
        max_components: usize::MAX,
        max_samples: usize::MAX,
    };
    let checked = check_create(&create.request, &generous)
        .map_err(|e| anyhow!("{}: line 1: {}", path.display(), e.message))?;
    let pre = preprocess(&checked.spec)?;
    let mut ctrl = tt_controller(&checked.spec, pre.what)?;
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
                if !(same(step.velocity, &c.velocity)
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
            }
            RecordLine::Reset(_) => {
                ctrl.reset();
                out.resets += 1;
            }
            RecordLine::Create(_) => bail!("{}: a second create record", at()),
        }
    }
    Ok(out)
}
