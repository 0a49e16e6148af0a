//! Bringing stored sessions into service: at start, announcing the sessions in the state
//! directory (their tokens) and then restoring them; at a standby's takeover, restoring the
//! copies it kept. A stored session another daemon owns now (a standby took it over while
//! this one was down) is not served: its files move to `<state_dir>/superseded/`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::changes;
use crate::context::Context;
use crate::error::DaemonError;
use crate::registry::{read, write};
use crate::restore::restore;
use crate::store::{SessionDir, sessions_dir};

/// The sessions stored in the state directory, each announced on the network as this
/// daemon's (its token), so that while it is restored (and before, while this daemon claims
/// its name) the other daemons know it is this one's and stay silent. A create that a crash
/// interrupted is removed; a session another daemon owns is moved aside ([`supersede`]).
pub(crate) async fn announce_stored(
    ctx: &Arc<Context>,
) -> Result<Vec<(String, PathBuf)>, DaemonError> {
    let dir = sessions_dir(&ctx.state_dir);
    let entries = std::fs::read_dir(&dir).map_err(|error| DaemonError::StateDir {
        path: dir.clone(),
        error,
    })?;
    let mut found = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && name.ends_with(".creating") {
            // A create that a crash interrupted: it was never answered, so it never was.
            let _ = std::fs::remove_dir_all(entry.path());
            tracing::info!(dir = name, "removed an unfinished create");
            continue;
        }
        if name.starts_with('.') || !entry.path().is_dir() {
            continue;
        }
        found.push((name, entry.path()));
    }
    let owners = if found.is_empty() {
        HashMap::new()
    } else {
        other_owners(ctx).await?
    };
    let mut stored = Vec::new();
    for (name, path) in found {
        if let Some(other) = owners.get(&name) {
            supersede(ctx, &name, &path, other);
            continue;
        }
        if ergodic_protocol::keys::check_session(&name).is_ok() {
            let token = session_token(ctx, &name).await?;
            write(&ctx.registry).tokens.insert(name.clone(), token);
        }
        stored.push((name, path));
    }
    Ok(stored)
}

/// Which other node owns each session, as the network's tokens say now (asked for, and
/// waited on up to the claim window).
async fn other_owners(ctx: &Context) -> Result<HashMap<String, String>, DaemonError> {
    let replies = ctx
        .zenoh
        .liveliness()
        .get(ctx.keys.all_session_tokens())
        .timeout(ctx.claim_window)
        .await
        .map_err(DaemonError::Zenoh)?;
    let mut owners = HashMap::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Some((session, node)) = ctx.keys.session_token_of(sample.key_expr().as_str())
            && node != ctx.cluster.node()
        {
            owners.insert(session.to_string(), node.to_string());
        }
    }
    Ok(owners)
}

/// Moves the files of a stored session that `other` owns now out of the way, to
/// `<state_dir>/superseded/<id>-<unix seconds>/`, and says so: serving it too would give a
/// robot two daemons' commands.
fn supersede(ctx: &Context, name: &str, path: &Path, other: &str) {
    let secs = ctx.clock.now_ns() / 1_000_000_000;
    let to = ctx
        .state_dir
        .join("superseded")
        .join(format!("{name}-{secs}"));
    let moved = std::fs::create_dir_all(ctx.state_dir.join("superseded"))
        .and_then(|()| std::fs::rename(path, &to));
    match moved {
        Ok(()) => tracing::error!(
            session = name,
            owner = other,
            kept = %to.display(),
            "not serving this session: node {other:?} owns it now (its standby took it over \
             while this daemon was down). Its files here are kept where `kept` says, as they \
             were when this daemon stopped; delete them once you no longer need them. To \
             serve the session here again, delete it on {other:?} and create it here"
        ),
        Err(e) => tracing::error!(
            session = name,
            owner = other,
            "not serving this session: node {other:?} owns it now; its files could not be \
             moved aside ({e}) and stay in place, unserved, until they are"
        ),
    }
}

/// Restores the `stored` sessions and starts them, answering `unavailable` for them meanwhile;
/// one that cannot be restored is logged, its token dropped, its files left as they are for
/// a person to look at.
pub(crate) async fn restore_all(
    ctx: &Arc<Context>,
    stored: Vec<(String, PathBuf)>,
) -> Result<(), DaemonError> {
    for (name, path) in stored {
        restore_one(ctx, &name, path, false).await?;
    }
    Ok(())
}

/// Restores the session stored in `path` and starts it (`taken_over`: from a standby's copy,
/// so the states its agents missed are counted). False if it could not be restored.
pub(crate) async fn restore_one(
    ctx: &Arc<Context>,
    name: &str,
    path: PathBuf,
    taken_over: bool,
) -> Result<bool, DaemonError> {
    let limits = read(&ctx.limits).clone();
    let req_limits = limits.request.clone();
    let recordings = ctx.recordings.clone();
    let restored = tokio::task::spawn_blocking(move || {
        restore(SessionDir::at(path), &req_limits, &recordings)
    })
    .await
    .map_err(DaemonError::RestoreTask)?;
    match restored {
        Ok(r) => {
            let id = r.session.id().to_string();
            let next = r.session.next_index();
            let changes = changes::start(ctx.clone(), id.clone(), r.session.current());
            let handle = ctx
                .launch(r.session, r.files, limits.queue_depth, changes, taken_over)
                .await?;
            if !read(&ctx.registry).tokens.contains_key(&id) {
                let token = session_token(ctx, &id).await?;
                write(&ctx.registry).tokens.insert(id.clone(), token);
            }
            if let Some(other) = ctx.cluster.owners(&id).first() {
                tracing::error!(
                    session = id,
                    other,
                    "restored a session that node {other:?} owns too: both serve it; delete \
                     it on one of them"
                );
            }
            tracing::info!(
                session = id,
                replayed = r.replayed,
                records = next,
                "restored"
            );
            write(&ctx.registry).sessions.insert(id, handle);
            Ok(true)
        }
        // The files are kept as they are for a person to look at; the session is not
        // this daemon's any more.
        Err(e) => {
            write(&ctx.registry).tokens.remove(name);
            tracing::error!(session = name, "not restored: {e}");
            Ok(false)
        }
    }
}

/// Declares this daemon's ownership of session `id` on the network.
pub(crate) async fn session_token(
    ctx: &Context,
    id: &str,
) -> Result<zenoh::liveliness::LivelinessToken, DaemonError> {
    ctx.zenoh
        .liveliness()
        .declare_token(ctx.keys.session_token(id, ctx.cluster.node()))
        .await
        .map_err(DaemonError::Zenoh)
}
