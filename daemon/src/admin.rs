//! The admin requests (`<prefix>/admin/<op>`): create, info, list, reset, snapshot, delete,
//! stats, and the reference changes (update_reference, observe_absence: `changes.rs`). Each
//! runs as a tracked task ([`crate::context::InFlight`]), so the shutdown waits for it; a
//! create's checks (a samples fit) and preprocessing run on the blocking pool, so they never
//! stall a session, within its time budget, and are cancelled by the shutdown past its
//! timeout.

use std::sync::Arc;

use ergodic_engine::cancel::Cancel;
use ergodic_protocol::{
    AdminOp, CheckedCreate, CreateSession, ErrorCode, ErrorReply, Message, SessionInfo, SessionRef,
    check_create_with, check_session,
};
use ergodic_session::{Session, compute_what};
use tokio::sync::oneshot;
use zenoh::query::Query;

use crate::change_queue::Ask;
use crate::changes;
use crate::config::DaemonLimits;
use crate::context::{Context, owner_down};
use crate::job::{Handle, Job};
use crate::registry::{in_transition, read, unknown, write};
use crate::store::{SessionDir, TrainData, WhatFile};
use crate::wire::{decode_payload, reply};
use crate::writer::Files;

/// Answers one admin query, on the unaddressed keys (`<prefix>/admin/<op>`) or on this
/// daemon's own (`<prefix>/node/<node>/admin/<op>`); a refusal is counted and logged here,
/// once. A request on an unaddressed key that another daemon answers (see
/// [`crate::cluster`]) is dropped without a reply.
pub(crate) async fn on_admin(ctx: Arc<Context>, query: Query, addressed: bool) {
    let (encoding, msg) = decode_payload(query.payload(), query.encoding());
    let key = query.key_expr().as_str();
    let op = match addressed {
        false => ctx.keys.admin_op_of(key),
        true => ctx.keys.node_admin_op_of(ctx.cluster.node(), key),
    };
    if !addressed && !answers(&ctx, op, &msg) {
        return;
    }
    // Unaddressed, a session whose owner is down is that owner's: not to be made again
    // here, and `unavailable` rather than `unknown_session` for the rest.
    let down = match (addressed, msg.as_ref().ok().and_then(session_of)) {
        (false, Some(s)) => ctx.cluster.gone_owner(s).map(|node| (s.to_string(), node)),
        _ => None,
    };
    let answer = match (ctx.unready(), op) {
        (Some(e), _) => Err(e),
        (None, None) => Err(ErrorReply::new(
            ErrorCode::WrongKey,
            format!(
                "{key} is not an admin request: the admin keys are {}/admin/<op> and \
                 {}/node/<node>/admin/<op>, op one of {}",
                ctx.keys.prefix(),
                ctx.keys.prefix(),
                AdminOp::ALL.map(AdminOp::name).join(", ")
            ),
        )),
        (None, Some(AdminOp::Create)) if let Some((id, node)) = &down => Err(exists_on(id, node)),
        (None, Some(op)) => match msg {
            Ok(m) => admin(ctx.clone(), op, m).await,
            Err(e) => Err(e),
        },
    };
    let answer =
        answer.map_err(|e| owner_down(e, down.as_ref().map(|(s, n)| (s.as_str(), n.as_str()))));
    let message = match answer {
        Ok(m) => m,
        Err(e) => {
            ctx.count_refusal(&e);
            let op = op.map_or("?", AdminOp::name);
            // A refusal is the client's business; an internal failure (a snapshot that could
            // not be written, say) is the operator's as well.
            if e.code == ErrorCode::Internal {
                tracing::error!(op, "failed: {}", e.message);
            } else {
                tracing::info!(op, code = ?e.code, "refused: {}", e.message);
            }
            Message::Error(e)
        }
    };
    reply(&query, message, encoding);
}

/// Whether this daemon answers a request on an unaddressed admin key: `list` and `stats`
/// every daemon does (the client gathers them); a create the daemon the rule picks; a
/// request about a session its owner; while restoring, a daemon about the sessions it
/// restores, or about anything when it is alone on the network.
fn answers(ctx: &Context, op: Option<AdminOp>, msg: &Result<Message, ErrorReply>) -> bool {
    let session = msg.as_ref().ok().and_then(session_of);
    match (op, msg) {
        _ if ctx.restoring() => ctx.answers_for(session),
        (Some(AdminOp::List | AdminOp::Stats), _) => true,
        (Some(AdminOp::Create), Ok(Message::CreateSession(c))) => {
            let reg = read(&ctx.registry);
            reg.holds(&c.session)
                || ctx.cluster.takes_create(&c.session, reg.held())
                // Refused `session_exists` by the first live node.
                || (ctx.cluster.gone_owner(&c.session).is_some()
                    && ctx.cluster.answers_unowned(Some(&c.session)))
        }
        _ => ctx.answers_for(session),
    }
}

/// The session a request is about, if it names one.
fn session_of(m: &Message) -> Option<&str> {
    match m {
        Message::CreateSession(c) => Some(&c.session),
        Message::Info(r) | Message::Reset(r) | Message::Snapshot(r) | Message::Delete(r) => {
            Some(&r.session)
        }
        Message::UpdateReference(u) => Some(&u.session),
        Message::ObserveAbsence(a) => Some(&a.session),
        _ => None,
    }
}

/// The answer to admin request `msg` on `op`'s key.
async fn admin(ctx: Arc<Context>, op: AdminOp, msg: Message) -> Result<Message, ErrorReply> {
    let wrong = |m: &Message| {
        ErrorReply::new(
            ErrorCode::WrongKey,
            format!("{} is not a request on {}", m.name(), ctx.keys.admin(op)),
        )
    };
    match (op, msg) {
        (AdminOp::Create, Message::CreateSession(req)) => create(ctx, req).await,
        (AdminOp::Info, Message::Info(r)) => {
            let (tx, rx) = oneshot::channel();
            ctx.enqueue_admin(&r.session, Job::Info(tx))?;
            rx.await
                .map(Message::SessionInfo)
                .map_err(|_| gone(&r.session))
        }
        (AdminOp::List, Message::List) => Ok(Message::Sessions(
            read(&ctx.registry).list(ctx.cluster.node()),
        )),
        (AdminOp::Reset, Message::Reset(r)) => {
            let (tx, rx) = oneshot::channel();
            ctx.enqueue_admin(&r.session, Job::Reset(tx))?;
            done(rx, r).await
        }
        (AdminOp::Snapshot, Message::Snapshot(r)) => {
            let (tx, rx) = oneshot::channel();
            ctx.enqueue_admin(&r.session, Job::Snapshot(tx))?;
            done(rx, r).await
        }
        (AdminOp::Delete, Message::Delete(r)) => delete(&ctx, r).await,
        (AdminOp::Stats, Message::GetStats) => Ok(Message::Stats(ctx.stats())),
        (AdminOp::UpdateReference, Message::UpdateReference(u)) => {
            let r = SessionRef {
                session: u.session.clone(),
            };
            change(&ctx, &r.session, Ask::Update(u)).await?;
            Ok(Message::Done(r))
        }
        (AdminOp::ObserveAbsence, Message::ObserveAbsence(a)) => {
            let r = SessionRef {
                session: a.session.clone(),
            };
            change(&ctx, &r.session, Ask::Absence(a)).await?;
            Ok(Message::Done(r))
        }
        (_, m) => Err(wrong(&m)),
    }
}

/// Hands a reference change to its session's queue and waits until it is in the log.
async fn change(ctx: &Context, session: &str, ask: Ask) -> Result<(), ErrorReply> {
    let changes = read(&ctx.registry)
        .sessions
        .get(session)
        .map(|h| h.changes.clone())
        .ok_or_else(|| unknown(session))?;
    changes.ask(session, ask).await
}

/// Stops a session behind the states already queued and deletes its files. Until its
/// files are gone its id is held: a create of the same id is refused until then.
async fn delete(ctx: &Context, r: SessionRef) -> Result<Message, ErrorReply> {
    let h = {
        let mut registry = write(&ctx.registry);
        let h = registry.sessions.remove(&r.session);
        // Under the lock, so that a change in preparation can no longer be handed over.
        if let Some(h) = &h {
            h.changes.stop();
            registry.deleting.insert(r.session.clone());
        }
        h
    };
    let Some(h) = h else {
        return Err(unknown(&r.session));
    };
    let res = stop_deleting(ctx, h, &r).await;
    // The network learns it is gone once its files are.
    let mut registry = write(&ctx.registry);
    registry.tokens.remove(&r.session);
    registry.deleting.remove(&r.session);
    drop(registry);
    tracing::info!(session = r.session, "deleted");
    res
}

/// Hands the worker its stop (waiting behind the states already queued), waits for the
/// files to go and the threads to end. A worker already gone cannot remove them: they are
/// removed here, so that the deleted session does not come back at the next start.
async fn stop_deleting(ctx: &Context, h: Handle, r: &SessionRef) -> Result<Message, ErrorReply> {
    let (tx, rx) = oneshot::channel();
    let (tx2, cell) = (h.tx.clone(), h.cell.clone());
    let job = Job::Stop {
        delete: true,
        done: tx,
    };
    let sent = tokio::task::spawn_blocking(move || Handle::send_waiting(&tx2, cell.as_ref(), job))
        .await
        .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))?;
    if !sent {
        let dir = SessionDir::new(&ctx.state_dir, &r.session);
        let removed = tokio::task::spawn_blocking(move || dir.remove()).await;
        if let Ok(Err(e)) = removed {
            tracing::error!(
                session = r.session,
                "deleting a stopped session's files: {e}"
            );
        }
        return Err(gone(&r.session));
    }
    let res = done(rx, r.clone()).await;
    tokio::task::spawn_blocking(move || h.join()).await.ok();
    res
}

/// Creates a session: takes its id here (so that its limit counts it from the start), checks
/// the request, claims the id on the network, preprocesses, writes its files and starts its
/// threads.
async fn create(ctx: Arc<Context>, req: CreateSession) -> Result<Message, ErrorReply> {
    let id = req.session.clone();
    check_session(&id).map_err(|e| {
        ErrorReply::new(ErrorCode::InvalidSpec, e.to_string()).with_field("session")
    })?;
    ctx.check_ros_id(&id)?;
    if let Some(owner) = ctx.cluster.owners(&id).first() {
        return Err(exists_on(&id, owner));
    }
    let limits = read(&ctx.limits).clone();
    write(&ctx.registry).reserve(&id, limits.max_sessions)?;
    let _reserved = Reserved { ctx: &ctx, id: &id };
    let (checked, req, cancel) = check_and_claim(&ctx, req, &limits).await?;
    let result = build(ctx.clone(), checked, req, limits.queue_depth, cancel).await;
    let mut reg = write(&ctx.registry);
    let (handle, info) = result.inspect_err(|_| {
        // The claim's token (reserve refused an id with one, and claim one it found).
        reg.tokens.remove(&id);
    })?;
    reg.sessions.insert(id.clone(), handle);
    drop(reg);
    tracing::info!(
        session = id,
        dims = info.dims,
        what_ranks = ?info.what_ranks,
        preprocess_ms = info.preprocess_us / 1000,
        "created"
    );
    Ok(Message::SessionInfo(info))
}

/// A create's hold on its id while it runs: released when the create ends however it ends
/// (an error, a panic, or once the session is in the registry).
struct Reserved<'a> {
    ctx: &'a Context,
    id: &'a str,
}

impl Drop for Reserved<'_> {
    fn drop(&mut self) {
        write(&self.ctx.registry).pending.remove(self.id);
    }
}

/// A reserved create's checks (the samples' fit on the blocking pool) and claim: the checked
/// request, the request as stored, and the token its preprocessing runs under.
async fn check_and_claim(
    ctx: &Context,
    req: CreateSession,
    limits: &DaemonLimits,
) -> Result<(CheckedCreate, CreateSession, Cancel), ErrorReply> {
    // Stored with its update method named, so a restore steps it the same way.
    let req = ergodic_session::pin_new(req);
    // The shutdown's flag, with this create's own time budget: for the samples' fit (51 s for
    // 100,000 samples in 6D, so on the blocking pool) and the cross together.
    let cancel = ctx.cancel.with_timeout(limits.max_preprocess);
    let (request, c) = (limits.request.clone(), cancel.clone());
    let (req, checked) = tokio::task::spawn_blocking(move || {
        let checked = check_create_with(&req, &request, &c);
        (req, checked)
    })
    .await
    .map_err(|e| ErrorReply::new(ErrorCode::Internal, e.to_string()))?;
    let checked = checked?;
    // Stored with its quadrature nodes named too, as validation chose them.
    let req = ergodic_session::pin_nodes(req, &checked.spec);
    let samples = req.spec.reference.samples_warning(&checked.spec.domain);
    for w in checked.spec.quadrature_warning().into_iter().chain(samples) {
        tracing::warn!(session = checked.session, "{w}");
    }
    claim(ctx, &checked.session).await?;
    Ok((checked, req, cancel))
}

/// Claims `id` on the network: declares this daemon's token for it and, when other daemons
/// are up, waits the claim window and gives the id up if another one claimed it too and comes
/// first by name (it keeps the id; the other create of a race is refused). Alone on the
/// network there is nobody to race: a daemon that starts later sees the token before it
/// serves.
async fn claim(ctx: &Context, id: &str) -> Result<(), ErrorReply> {
    let token = ctx
        .zenoh
        .liveliness()
        .declare_token(ctx.keys.session_token(id, ctx.cluster.node()))
        .await
        .map_err(|e| ErrorReply::new(ErrorCode::Internal, format!("claiming the id: {e}")))?;
    if !ctx.cluster.others().is_empty() {
        tokio::time::sleep(ctx.claim_window).await;
        let me = ctx.cluster.node();
        if let Some(first) = ctx.cluster.owners(id).iter().find(|n| n.as_str() < me) {
            return Err(exists_on(id, first));
        }
    }
    let mut registry = write(&ctx.registry);
    if registry.tokens.contains_key(id) {
        // A standby's takeover of the id began meanwhile: its token stays, this one goes.
        return Err(in_transition(id));
    }
    registry.tokens.insert(id.to_string(), token);
    Ok(())
}

/// The refusal of a create whose id another daemon holds or claims.
fn exists_on(id: &str, node: &str) -> ErrorReply {
    ErrorReply::new(
        ErrorCode::SessionExists,
        format!("session {id:?} exists on node {node:?}: delete it there first or pick another id"),
    )
    .with_field("session")
}

/// Preprocesses (on the blocking pool, until `cancel`: the create's time budget and the
/// shutdown), writes the session's files and starts it.
async fn build(
    ctx: Arc<Context>,
    checked: CheckedCreate,
    req: CreateSession,
    queue_depth: usize,
    cancel: Cancel,
) -> Result<(Handle, SessionInfo), ErrorReply> {
    let this = ctx.clone();
    let internal = |e: &dyn std::fmt::Display| ErrorReply::new(ErrorCode::Internal, e.to_string());
    let built = tokio::task::spawn_blocking(move || -> Result<_, ErrorReply> {
        let (what, preprocess_us) = compute_what(&checked, &cancel)?;
        let mut file = WhatFile {
            what: TrainData::of(&what),
            preprocess_us,
            recording: None,
        };
        let session = Session::new(checked, req.clone(), what, preprocess_us)?;
        let dir = SessionDir::new(&this.state_dir, session.id());
        let rec_file = match this.record {
            true => Some(this.recordings.create(&req).map_err(|e| internal(&e))?),
            false => None,
        };
        file.recording = rec_file.as_ref().map(|r| r.first_part());
        dir.create(&req, &file).map_err(|e| internal(&e))?;
        let wal = dir.open_wal(0).map_err(|e| internal(&e))?;
        Ok((
            session,
            Files {
                dir,
                wal,
                recording: rec_file,
            },
        ))
    })
    .await
    .map_err(|e| internal(&e))??;
    let (session, files) = built;
    let info = session.info();
    let changes = changes::start(ctx.clone(), session.id().to_string(), session.current());
    let handle = ctx
        .launch(session, files, queue_depth, changes, false)
        .await
        .map_err(|e| internal(&e))?;
    Ok((handle, info))
}

/// The refusal of a request whose session stopped before answering.
fn gone(session: &str) -> ErrorReply {
    ErrorReply::new(
        ErrorCode::Unavailable,
        format!("session {session:?} stopped while answering"),
    )
}

/// The answer to a reset, snapshot or delete, once its session has done it.
async fn done(
    rx: oneshot::Receiver<Result<(), ErrorReply>>,
    r: SessionRef,
) -> Result<Message, ErrorReply> {
    match rx.await {
        Ok(Ok(())) => Ok(Message::Done(r)),
        Ok(Err(e)) => Err(e),
        Err(_) => Err(gone(&r.session)),
    }
}
