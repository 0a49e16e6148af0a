//! The task that serves a session's reference changes (`update_reference`,
//! `observe_absence`; the queue it reads is `change_queue.rs`): one at a time, in the order
//! they arrive, each prepared on the blocking pool (so this session and the others
//! keep stepping on the old reference) and swapped in by the worker between two steps, which
//! logs it. Looks that arrive while a change is being prepared are batched into the next one.

use std::sync::Arc;

use ergodic_engine::cancel::Cancel;
use ergodic_protocol::recording::ReferenceChange;
use ergodic_protocol::{ErrorCode, ErrorReply, check_absence};
use ergodic_session::{Current, prepare};
use tokio::sync::{mpsc, oneshot};

use crate::change_queue::{Ask, Changes, MAX_WAITING, Request, stopped};
use crate::context::Context;
use crate::job::Job;
use crate::registry::read;

/// Starts the task that applies `session`'s changes, from its reference now.
pub(crate) fn start(ctx: Arc<Context>, session: String, current: Current) -> Changes {
    let (tx, rx) = mpsc::channel(MAX_WAITING);
    // Stopped by the session's delete, and with every session by the shutdown.
    let stop = ctx.cancel.child();
    tokio::spawn(run(ctx, session, current, rx, stop.clone()));
    Changes::new(tx, stop)
}

async fn run(
    ctx: Arc<Context>,
    session: String,
    mut current: Current,
    mut rx: mpsc::Receiver<Request>,
    stop: Cancel,
) {
    let mut held: Option<Request> = None;
    loop {
        let first = match held.take() {
            Some(r) => r,
            None => match rx.recv().await {
                Some(r) => r,
                None => return,
            },
        };
        if stop.is_cancelled() {
            let _ = first.reply.send(Err(stopped(&session)));
            continue;
        }
        let (change, replies) = match first.ask {
            Ask::Update(u) => (ReferenceChange::Update(u), vec![first.reply]),
            Ask::Absence(a) => {
                // This look and every look already waiting behind it, each checked alone so
                // that one bad look is refused by itself.
                let mut looks = Vec::new();
                let mut replies = Vec::new();
                let mut next = Some(Request {
                    ask: Ask::Absence(a),
                    reply: first.reply,
                });
                while let Some(r) = next.take() {
                    match r.ask {
                        Ask::Absence(a) => match check_absence(&a, &current.checked.spec.domain) {
                            Ok(_) => {
                                looks.push(a);
                                replies.push(r.reply);
                            }
                            Err(e) => {
                                let _ = r.reply.send(Err(e));
                            }
                        },
                        update => {
                            held = Some(Request {
                                ask: update,
                                reply: r.reply,
                            });
                            break;
                        }
                    }
                    next = rx.try_recv().ok();
                }
                if looks.is_empty() {
                    continue;
                }
                (ReferenceChange::Absences(looks), replies)
            }
        };
        let answer = apply(&ctx, &session, &current, change, &stop)
            .await
            .map(|next| current = next);
        for reply in replies {
            let _ = reply.send(answer.clone());
        }
    }
}

/// Prepares `change` from `current` on the blocking pool (within the create's time budget,
/// and until `stop`: the session's delete or the shutdown), has the worker swap it in, and
/// returns what the next change starts from once it is logged.
async fn apply(
    ctx: &Arc<Context>,
    session: &str,
    current: &Current,
    change: ReferenceChange,
    stop: &Cancel,
) -> Result<Current, ErrorReply> {
    let (limits, budget) = {
        let l = read(&ctx.limits);
        (l.request.clone(), l.max_preprocess)
    };
    let cancel = stop.with_timeout(budget);
    // Said once the update passed its checks, as a create's.
    let samples = match &change {
        ReferenceChange::Update(u) => u.reference.samples_warning(&current.checked.spec.domain),
        ReferenceChange::Absences(_) => None,
    };
    let (from, c) = (current.clone(), cancel.clone());
    let prepared = tokio::task::spawn_blocking(move || prepare(&from, change, &limits, &c))
        .await
        .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))?
        .map_err(
            |e| match stop.is_cancelled() && !ctx.cancel.is_cancelled() {
                true => stopped(session),
                false => e,
            },
        )?;
    let next = prepared.current().clone();
    for w in next
        .checked
        .spec
        .quadrature_warning()
        .into_iter()
        .chain(samples)
    {
        tracing::warn!(session, "the new reference: {w}");
    }
    let (ack, done) = oneshot::channel();
    ctx.enqueue_change(session, stop, &cancel, Job::Change(Box::new(prepared), ack))
        .await?;
    match done.await {
        Ok(Ok(())) => {
            tracing::info!(session, what_ranks = ?next.what.ranks(), "reference changed");
            Ok(next)
        }
        Ok(Err(e)) => Err(e),
        Err(_) => Err(stopped(session)),
    }
}
