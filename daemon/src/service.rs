//! The daemon as a whole: [`run`] opens Zenoh, follows the other daemons' tokens
//! ([`crate::cluster`]), declares one subscriber for every session's states, one queryable
//! for every session's request/response steps and one for every admin request (and, with the
//! ROS 2 face on, one for every session's ROS poses) and its own admin queryable, announces
//! its stored sessions (their tokens; `stored.rs`), takes its node name on the network,
//! restores the sessions, starts shipping records to a standby that follows it
//! (`shipper.rs`) and, with `[standby]`, following another daemon (`standby.rs`), declares
//! the liveliness token, serves until told to stop, and shuts down. The
//! subscriber and queryables exist before the stored sessions are restored and answer
//! `unavailable` until they are; the liveliness token is declared once everything is
//! served. The path of one control step is in docs/ARCHITECTURE.md.

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use ergodic_protocol::Stats;
use tokio::sync::oneshot;

use crate::admin::on_admin;
use crate::cluster::Change;
use crate::config::{Config, DaemonLimits};
use crate::context::{Context, InFlight};
use crate::error::DaemonError;
use crate::ingress::{on_state, on_step};
use crate::job::{Handle, Job};
use crate::registry::{read, write};
use crate::ros2::on_pose;
use crate::standby::{self, Following};
use crate::stats::Clock;
use crate::store::sessions_dir;
use crate::stored::{announce_stored, restore_all};

/// Runs a daemon with `config` and `clock` (the wall clock of its records' timestamps) until
/// the future `until` makes of it ends, then shuts it down: the admin requests in flight are
/// waited for up to half of `shutdown_timeout_s` (then cancelled), every session is
/// snapshotted within the rest and Zenoh is closed. `until` gets the daemon once it is
/// listening, with every stored session restored: `ergodicd` waits there for SIGTERM (and
/// reloads on SIGHUP); a test sends its requests, then returns.
pub async fn run<F, Fut>(
    config: &Config,
    clock: Arc<dyn Clock>,
    until: F,
) -> Result<(), DaemonError>
where
    F: FnOnce(Daemon) -> Fut,
    Fut: Future<Output = ()>,
{
    let server = start(config, clock).await?;
    until(Daemon {
        ctx: server.ctx.clone(),
    })
    .await;
    shutdown(server, config.shutdown_timeout).await
}

/// A future of the daemon's own, boxed in a function that is never inlined, so that the code
/// polling it is compiled once, in this crate. Polled straight from the generic [`run`], the
/// whole start and shutdown (every async function they call) were compiled again into each
/// caller: `ergodicd`'s `main` took 22 s to compile in release, 4 s now.
type Boxed<'a, T> = std::pin::Pin<Box<dyn Future<Output = Result<T, DaemonError>> + Send + 'a>>;

#[inline(never)]
fn start(config: &Config, clock: Arc<dyn Clock>) -> Boxed<'_, Server> {
    Box::pin(Server::start(config, clock))
}

#[inline(never)]
fn shutdown(server: Server, timeout: Duration) -> Boxed<'static, ()> {
    Box::pin(server.shutdown(timeout))
}

/// A running daemon, as [`run`] lends it: what can be asked of it or changed while it runs.
#[derive(Clone)]
pub struct Daemon {
    ctx: Arc<Context>,
}

impl Daemon {
    /// Replaces the limits (SIGHUP); sessions already made keep theirs.
    pub fn set_limits(&self, limits: DaemonLimits) {
        *write(&self.ctx.limits) = limits;
    }

    /// True unless some session has been busy with one job for longer than `stall`.
    pub fn healthy(&self, stall: Duration) -> bool {
        let now = self.ctx.epoch.elapsed().as_nanos() as u64;
        read(&self.ctx.registry).healthy(now, stall)
    }

    /// The counters.
    pub fn stats(&self) -> Stats {
        self.ctx.stats()
    }
}

/// What a running daemon owns: its declarations, the admin loops and the Rerun sink.
struct Server {
    ctx: Arc<Context>,
    viz: ergodic_viz::Sink,
    states: zenoh::pubsub::Subscriber<()>,
    poses: Option<zenoh::pubsub::Subscriber<()>>,
    steps: zenoh::query::Queryable<()>,
    token: zenoh::liveliness::LivelinessToken,
    /// Its node name on the network, and its view of the other daemons' tokens.
    name: zenoh::liveliness::LivelinessToken,
    watching: Vec<zenoh::pubsub::Subscriber<()>>,
    admin: Vec<tokio::task::JoinHandle<()>>,
    /// This daemon as a standby of another, when `[standby]` says so.
    following: Option<Following>,
}

impl Server {
    /// Opens Zenoh, restores every stored session and starts serving. Returns once listening.
    async fn start(config: &Config, clock: Arc<dyn Clock>) -> Result<Self, DaemonError> {
        let dir = sessions_dir(&config.state_dir);
        std::fs::create_dir_all(&dir).map_err(|error| DaemonError::StateDir {
            path: dir.clone(),
            error,
        })?;
        let viz = ergodic_viz::Sink::start(
            &config.rerun,
            ergodic_viz::StreamOptions {
                recording_id: config.rerun_recording_id.clone(),
                ..Default::default()
            },
        )?;
        let zenoh = zenoh::open(config.zenoh_config()?)
            .await
            .map_err(DaemonError::Zenoh)?;
        let ctx = Arc::new(Context::new(config, zenoh.clone(), clock, viz.handle()));
        let watching = watch_cluster(&ctx).await?;

        let c = ctx.clone();
        let states = zenoh
            .declare_subscriber(ctx.keys.all_states())
            .callback(move |s| on_state(&c, s))
            .await
            .map_err(DaemonError::Zenoh)?;
        let c = ctx.clone();
        let steps = zenoh
            .declare_queryable(ctx.keys.all_steps())
            .callback(move |q| on_step(&c, q))
            .await
            .map_err(DaemonError::Zenoh)?;
        // The ROS 2 face's poses, when it is on.
        let poses = match ctx.ros.clone() {
            Some(keys) => {
                let c = ctx.clone();
                let s = zenoh
                    .declare_subscriber(keys.poses())
                    .callback(move |s| on_pose(&c, &keys, s))
                    .await
                    .map_err(DaemonError::Zenoh)?;
                Some(s)
            }
            None => None,
        };
        // The admin keys answer `unavailable` from here on: the unaddressed ones while this
        // daemon is alone, its own from before its name's token shows (a client that sees
        // the name asks there at once), so that no request meets silence.
        let admin = vec![
            serve_admin(&ctx, ctx.keys.all_admin(), false).await?,
            serve_admin(&ctx, ctx.keys.node_all_admin(ctx.cluster.node()), true).await?,
        ];
        let stored = announce_stored(&ctx).await?;
        let name = claim_node(&ctx)
            .await
            .inspect_err(|_| admin.iter().for_each(|a| a.abort()))?;
        restore_all(&ctx, stored).await?;
        let mut watching = watching;
        watching.push(ship_to_standby(&ctx).await?);
        let following = standby::start(&ctx).await?;
        ctx.ready.store(true, Ordering::Release);
        let token = zenoh
            .liveliness()
            .declare_token(ctx.keys.liveliness())
            .await
            .map_err(DaemonError::Zenoh)?;
        tracing::info!(node = ctx.cluster.node(), prefix = ctx.keys.prefix(), listen = ?config.zenoh.listen, sessions = read(&ctx.registry).sessions.len(), "listening");
        Ok(Self {
            ctx,
            viz,
            states,
            poses,
            steps,
            token,
            name,
            watching,
            admin,
            following,
        })
    }

    /// Stops serving, waits for the admin requests in flight (a create's preprocessing is
    /// cancelled once half of `timeout` has passed, so that the final snapshots keep the
    /// other half), snapshots every session and closes Zenoh.
    async fn shutdown(self, timeout: Duration) -> Result<(), DaemonError> {
        let start = tokio::time::Instant::now();
        let deadline = start + timeout;
        self.admin.iter().for_each(tokio::task::JoinHandle::abort);
        if let Some(f) = self.following {
            f.stop();
        }
        drop(self.watching);
        drop(self.states);
        drop(self.poses);
        drop(self.steps);
        self.ctx.finish_admin(start + timeout / 2, deadline).await;
        let handles: Vec<(String, Handle)> = write(&self.ctx.registry).sessions.drain().collect();
        let mut waits = Vec::new();
        for (id, h) in handles {
            let (tx, rx) = oneshot::channel();
            let stop = Job::Stop {
                delete: false,
                done: tx,
            };
            if Handle::send_waiting(&h.tx, h.cell.as_ref(), stop) {
                waits.push((id, rx, h));
            }
        }
        for (id, rx, h) in waits {
            match tokio::time::timeout_at(deadline, rx).await {
                Ok(Ok(Ok(()))) => {
                    let _ = tokio::task::spawn_blocking(move || h.join()).await;
                    tracing::info!(session = id, "snapshot written, stopped");
                }
                Ok(Ok(Err(e))) => {
                    tracing::error!(session = id, "stopping failed: {}", e.message)
                }
                Ok(Err(_)) => tracing::error!(session = id, "final snapshot failed"),
                Err(_) => tracing::error!(session = id, "final snapshot did not finish in time"),
            }
        }
        self.ctx.ship.stop();
        drop(self.token);
        write(&self.ctx.registry).tokens.clear();
        drop(self.name);
        let dropped = self.viz.dropped();
        // Handles in the (now stopped) sessions are gone; this flushes the recording.
        let viz = self.viz;
        let _ = tokio::task::spawn_blocking(move || viz.close()).await;
        if dropped > 0 {
            tracing::warn!(dropped, "rerun frames dropped under pressure");
        }
        self.ctx.zenoh.close().await.map_err(DaemonError::Zenoh)
    }
}

/// Declares the admin queryable on `key` and answers each request on it in a task of its own
/// (`addressed`: the key names this daemon).
async fn serve_admin(
    ctx: &Arc<Context>,
    key: String,
    addressed: bool,
) -> Result<tokio::task::JoinHandle<()>, DaemonError> {
    let q = ctx
        .zenoh
        .declare_queryable(key)
        .await
        .map_err(DaemonError::Zenoh)?;
    let c = ctx.clone();
    Ok(tokio::spawn(async move {
        while let Ok(query) = q.recv_async().await {
            let guard = InFlight::new(c.clone());
            tokio::spawn(async move {
                on_admin(guard.0.clone(), query, addressed).await;
                drop(guard);
            });
        }
    }))
}

/// How long a daemon waits for its node name to be let go before it refuses to start: longer
/// than Zenoh's default lease (10 s), after which a killed holder's token is gone.
const NODE_WAIT: Duration = Duration::from_secs(15);

/// Takes this daemon's node name on the network: refused if another daemon holds it for longer
/// than [`NODE_WAIT`], or claims it at the same moment with a smaller Zenoh id (so of two that
/// race, one starts).
async fn claim_node(ctx: &Context) -> Result<zenoh::liveliness::LivelinessToken, DaemonError> {
    let node = ctx.cluster.node();
    let zid = ctx.zenoh.zid().to_string();
    let holders = || async {
        let replies = ctx
            .zenoh
            .liveliness()
            .get(ctx.keys.node_tokens(node))
            .timeout(ctx.claim_window)
            .await
            .map_err(DaemonError::Zenoh)?;
        let mut zids = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result()
                && let Some((_, z)) = ctx.keys.node_token_of(sample.key_expr().as_str())
                && z != zid
            {
                zids.push(z.to_string());
            }
        }
        Ok::<_, DaemonError>(zids)
    };
    let taken = || DaemonError::NodeTaken {
        node: node.to_string(),
        prefix: ctx.keys.prefix().to_string(),
    };
    // A holder may be this daemon's own previous run, killed and not yet timed out by the
    // network (Zenoh's lease, 10 s by default): a live holder outlasts the wait. `rival`
    // says which holders count.
    let (holders, mine) = (&holders, zid.as_str());
    let released = move |rival: fn(&str, &str) -> bool| async move {
        let deadline = tokio::time::Instant::now() + NODE_WAIT;
        let mut warned = false;
        loop {
            let held: Vec<String> = holders()
                .await?
                .into_iter()
                .filter(|z| rival(z, mine))
                .collect();
            if held.is_empty() {
                return Ok::<_, DaemonError>(true);
            }
            if tokio::time::Instant::now() >= deadline {
                return Ok(false);
            }
            if !warned {
                tracing::warn!(
                    node,
                    holders = ?held,
                    "the node name is held: waiting up to {NODE_WAIT:?} in case the holder is \
                     this daemon's previous run, not yet timed out"
                );
                warned = true;
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    };
    if !released(|_, _| true).await? {
        return Err(taken());
    }
    let token = ctx
        .zenoh
        .liveliness()
        .declare_token(ctx.keys.node_token(node, &zid))
        .await
        .map_err(DaemonError::Zenoh)?;
    tokio::time::sleep(ctx.claim_window).await;
    // Of two that claim at once, the smaller Zenoh id keeps the name (a token first seen only
    // now may still be a previous run's, so it too gets the wait).
    if !released(|theirs, mine| theirs < mine).await? {
        return Err(taken());
    }
    Ok(token)
}

/// Starts the shipper, and follows the tokens of the daemons that follow this one into it
/// (history included).
async fn ship_to_standby(ctx: &Arc<Context>) -> Result<zenoh::pubsub::Subscriber<()>, DaemonError> {
    ctx.ship
        .start(
            ctx.zenoh.clone(),
            ctx.keys.clone(),
            ctx.cluster.node().to_string(),
        )
        .map_err(DaemonError::Thread)?;
    let c = ctx.clone();
    let me = ctx.cluster.node().to_string();
    ctx.zenoh
        .liveliness()
        .declare_subscriber(ctx.keys.standby_tokens(&me))
        .history(true)
        .callback(move |s| {
            if let Some((standby, mode, zid)) = c.keys.standby_token_of(&me, s.key_expr().as_str())
            {
                let up = s.kind() == zenoh::sample::SampleKind::Put;
                c.ship.follower(standby, mode, zid, up);
            }
        })
        .await
        .map_err(DaemonError::Zenoh)
}

/// Follows the other daemons' node and session tokens into the context's [`Cluster`] view
/// (history included, so tokens declared before this daemon started are seen).
async fn watch_cluster(
    ctx: &Arc<Context>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, DaemonError> {
    let change = |s: &zenoh::sample::Sample| match s.kind() {
        zenoh::sample::SampleKind::Put => Change::Up,
        zenoh::sample::SampleKind::Delete => Change::Down,
    };
    let c = ctx.clone();
    let nodes = ctx
        .zenoh
        .liveliness()
        .declare_subscriber(ctx.keys.all_node_tokens())
        .history(true)
        .callback(move |s| {
            if let Some((node, _)) = c.keys.node_token_of(s.key_expr().as_str()) {
                c.cluster.node_token(node, change(&s));
            }
        })
        .await
        .map_err(DaemonError::Zenoh)?;
    let c = ctx.clone();
    let sessions = ctx
        .zenoh
        .liveliness()
        .declare_subscriber(ctx.keys.all_session_tokens())
        .history(true)
        .callback(move |s| {
            let Some((session, node)) = c.keys.session_token_of(s.key_expr().as_str()) else {
                return;
            };
            let kind = change(&s);
            c.cluster.session_token(session, node, kind);
            if kind == Change::Up
                && node != c.cluster.node()
                && read(&c.registry).sessions.contains_key(session)
            {
                tracing::error!(
                    session,
                    other = node,
                    "node {node:?} owns this session too (a partition healed, or a restore of \
                     a copy): both serve it; delete it on one of them"
                );
            }
        })
        .await
        .map_err(DaemonError::Zenoh)?;
    Ok(vec![nodes, sessions])
}

#[cfg(test)]
mod tests;
