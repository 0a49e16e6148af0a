//! A standby on the network (`[standby] follow = "<owner>"`): it answers
//! `<prefix>/node/<me>/replica` with what the owner's shipper sends (applied to the copies by
//! `follow.rs`), announces itself with the token `<prefix>/node/<owner>/standby/<me>/<mode>`,
//! and, when the owner's name has been gone from the network for longer than the grace, moves
//! the copies into its own sessions and restores them, as a restart would, and serves them
//! from then on (it follows nobody after that).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::sync_channel;
use std::time::{Duration, Instant};

use zenoh::Wait;

use crate::context::Context;
use crate::error::DaemonError;
use crate::follow::{Follow, lock};
use crate::registry::{read, write};
use crate::replica::{Ack, Batch, decode, encode};
use crate::store::sessions_dir;
use crate::stored::{restore_one, session_token};

/// Batches the standby's queue holds before the owner's further batches wait in Zenoh.
const QUEUE: usize = 64;

/// A running standby's declarations and its takeover task.
pub(crate) struct Following {
    _replica: zenoh::query::Queryable<()>,
    _owner: zenoh::pubsub::Subscriber<()>,
    task: tokio::task::JoinHandle<()>,
}

impl Following {
    /// Stops following (the daemon shuts down).
    pub(crate) fn stop(self) {
        self.task.abort();
    }
}

/// Starts following, if `[standby]` says so: the replica queryable (answered on a thread of
/// its own, which writes the copies), the watch on the owner's name, the standby token and
/// the task that takes over.
pub(crate) async fn start(ctx: &Arc<Context>) -> Result<Option<Following>, DaemonError> {
    let Some(follow) = ctx.standby.clone() else {
        return Ok(None);
    };
    let owner = follow.config.follow.clone();
    let (tx, rx) = sync_channel::<zenoh::query::Query>(QUEUE);
    let replica = ctx
        .zenoh
        .declare_queryable(ctx.keys.replica(ctx.cluster.node()))
        .callback(move |q| {
            let _ = tx.try_send(q);
        })
        .await
        .map_err(DaemonError::Zenoh)?;
    let (c, f) = (ctx.clone(), follow.clone());
    std::thread::Builder::new()
        .name("standby".into())
        .spawn(move || {
            while let Ok(q) = rx.recv() {
                let max = read(&c.limits).max_sessions;
                let power = c.durability == crate::config::Durability::Power;
                let ack = match q.payload().map(|p| p.to_bytes()) {
                    Some(bytes) => match decode::<Batch>(&bytes) {
                        Ok(batch) => f.apply(batch, max, power),
                        Err(e) => Ack::Refused(format!("a batch that does not decode: {e}")),
                    },
                    None => Ack::Refused("an empty batch".into()),
                };
                let _ = q.reply(q.key_expr().clone(), encode(&ack)).wait();
            }
        })
        .map_err(DaemonError::Thread)?;
    let f = follow.clone();
    let watch = ctx
        .zenoh
        .liveliness()
        .declare_subscriber(ctx.keys.node_tokens(&owner))
        .history(true)
        .callback(move |s| f.owner_token(s.kind() == zenoh::sample::SampleKind::Put))
        .await
        .map_err(DaemonError::Zenoh)?;
    let token = ctx
        .zenoh
        .liveliness()
        .declare_token(ctx.keys.standby_token(
            &owner,
            ctx.cluster.node(),
            follow.config.mode.name(),
            &ctx.zenoh.zid().to_string(),
        ))
        .await
        .map_err(DaemonError::Zenoh)?;
    tracing::info!(
        owner,
        mode = follow.config.mode.name(),
        copies = lock(&follow.copies).next.len(),
        "following"
    );
    let c = ctx.clone();
    let task = tokio::spawn(async move {
        loop {
            tokio::time::sleep(Duration::from_millis(100)).await;
            if !follow.due() {
                continue;
            }
            match owner_up(&c, &owner).await {
                Ok(false) => {}
                Ok(true) => {
                    follow.owner_token(true);
                    continue;
                }
                // Asked again at the next tick.
                Err(_) => continue,
            }
            if take_over(&c, &follow).await {
                drop(token);
                return;
            }
        }
    });
    Ok(Some(Following {
        _replica: replica,
        _owner: watch,
        task,
    }))
}

/// Whether the owner's name is on the network, asked now (the watch could lag).
async fn owner_up(ctx: &Context, owner: &str) -> Result<bool, zenoh::Error> {
    let replies = ctx
        .zenoh
        .liveliness()
        .get(ctx.keys.node_tokens(owner))
        .timeout(ctx.claim_window)
        .await?;
    while let Ok(reply) = replies.recv_async().await {
        if reply.result().is_ok() {
            return Ok(true);
        }
    }
    Ok(false)
}

/// Takes the copies over: claims each session's id first (its token, as a restarting owner
/// announces its stored sessions, so that an owner coming back now finds them owned), waits
/// the claim window, and gives up if the owner is back or another node claimed one of them
/// meanwhile (it keeps its sessions; this daemon follows it on). Then moves each copy into
/// this daemon's sessions and restores it. A session another node owns, or this one holds
/// already, or beyond `max_sessions`, is left where it is, and said so. True once taken.
async fn take_over(ctx: &Arc<Context>, follow: &Follow) -> bool {
    let owner = &follow.config.follow;
    let gone = lock(&follow.down_since).map(|t| t.elapsed());
    let started = Instant::now();
    let max = read(&ctx.limits).max_sessions;
    let mut claimed = Vec::new();
    for (id, path) in follow.take() {
        let refusal = if let Some(other) = ctx.cluster.owners(&id).first() {
            Some(format!("node {other:?} owns it"))
        } else if read(&ctx.registry).sessions.len() + claimed.len() >= max {
            Some(format!(
                "this daemon would run more than its [limits] max_sessions ({max})"
            ))
        } else if sessions_dir(&ctx.state_dir).join(&id).exists() || read(&ctx.registry).holds(&id)
        {
            Some("this daemon has a session of that id".to_string())
        } else {
            None
        };
        if let Some(why) = refusal {
            tracing::error!(
                session = id,
                "not taken over: {why}; the copy stays in {}",
                path.display()
            );
            continue;
        }
        match session_token(ctx, &id).await {
            Ok(t) => {
                write(&ctx.registry).tokens.insert(id.clone(), t);
                claimed.push((id, path));
            }
            Err(e) => tracing::error!(session = id, "not taken over: {e}"),
        }
    }
    tokio::time::sleep(ctx.claim_window).await;
    let back = owner_up(ctx, owner).await.unwrap_or(true);
    if back
        || claimed
            .iter()
            .any(|(id, _)| !ctx.cluster.owners(id).is_empty())
    {
        for (id, _) in &claimed {
            write(&ctx.registry).tokens.remove(id);
        }
        follow.untake();
        tracing::warn!(
            owner,
            "the owner came back (or another daemon claimed its sessions) during the takeover: \
             it keeps them, and this daemon goes on following it"
        );
        return false;
    }
    let mut taken = 0;
    for (id, path) in claimed {
        let to = sessions_dir(&ctx.state_dir).join(&id);
        if let Err(e) = std::fs::rename(&path, &to) {
            write(&ctx.registry).tokens.remove(&id);
            tracing::error!(session = id, "not taken over: {e}");
            continue;
        }
        match restore_one(ctx, &id, to, true).await {
            Ok(true) => taken += 1,
            Ok(false) => {}
            Err(e) => tracing::error!(session = id, "not taken over: {e}"),
        }
    }
    follow.taken_over.fetch_add(taken, Ordering::Relaxed);
    tracing::warn!(
        owner,
        sessions = taken,
        owner_gone_ms = gone.map(|d| d.as_millis() as u64),
        restore_ms = started.elapsed().as_millis() as u64,
        "took over the sessions of the daemon this one followed; it follows nobody now"
    );
    true
}
