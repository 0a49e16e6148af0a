//! # ergodic-client
//!
//! A Rust client of `ergodicd` over Zenoh: the admin requests (create, info, list, reset,
//! snapshot, delete, stats), request/response control steps on `<prefix>/<session>/step`, and
//! the publish/subscribe pair `state` / `command`. It speaks `ergodic-protocol` and nothing
//! else, so what it does any language can do (see `protocol/README.md`).

use std::time::Duration;

use ergodic_protocol::{
    AdminOp, CodecError, Command, CreateSession, Encoding, Envelope, ErrorReply, KeyError, Keys,
    Message, ObserveAbsence, SessionInfo, SessionRef, SessionSummary, State, Stats,
    UpdateReference, decode, encode,
};
use thiserror::Error;
use zenoh::Wait;

mod endpoint;
mod zenoh_file;

pub use endpoint::{EndpointError, check_endpoint};
pub use zenoh_file::{ZenohFileError, named_mode, read_zenoh_file};

/// What can go wrong talking to a daemon.
#[derive(Debug, Error)]
pub enum ClientError {
    /// Zenoh could not be configured, opened or used.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A Zenoh JSON5 file cannot be used.
    #[error(transparent)]
    ZenohFile(#[from] ZenohFileError),
    /// A key prefix or session id is not valid.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// A message could not be encoded, or a reply decoded.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// No reply came within the timeout (is `ergodicd` running, on this prefix?).
    #[error("no reply on {key} within {timeout:?}: is ergodicd running with this prefix?")]
    NoReply {
        /// The key asked.
        key: String,
        /// The timeout.
        timeout: Duration,
    },
    /// The daemon refused the request.
    #[error("refused ({}): {message}{}", code.name(), field.as_ref().map(|f| format!(" [field {f}]")).unwrap_or_default())]
    Refused {
        /// The error code.
        code: ergodic_protocol::ErrorCode,
        /// The daemon's message.
        message: String,
        /// The offending field.
        field: Option<String>,
    },
    /// The daemon answered with a message that does not answer this request.
    #[error("unexpected reply: {0}")]
    Unexpected(String),
}

impl From<ErrorReply> for ClientError {
    fn from(e: ErrorReply) -> Self {
        Self::Refused {
            code: e.code,
            message: e.message,
            field: e.field,
        }
    }
}

fn zerr(e: impl std::fmt::Display) -> ClientError {
    ClientError::Zenoh(e.to_string())
}

/// A Zenoh configuration for a client on this machine: peer mode, connecting to `endpoints`
/// (for example `tcp/127.0.0.1:7447`), listening nowhere, multicast scouting off.
pub fn peer_config(endpoints: &[String]) -> Result<zenoh::Config, ClientError> {
    peer_config_over(zenoh::Config::default(), endpoints)
}

/// [`peer_config`] over a base configuration (one with credentials or TLS, say).
pub fn peer_config_over(
    mut c: zenoh::Config,
    endpoints: &[String],
) -> Result<zenoh::Config, ClientError> {
    let list = endpoint_list(endpoints);
    c.insert_json5("mode", "\"peer\"").map_err(zerr)?;
    c.insert_json5("connect/endpoints", &list).map_err(zerr)?;
    c.insert_json5("listen/endpoints", "[]").map_err(zerr)?;
    c.insert_json5("scouting/multicast/enabled", "false")
        .map_err(zerr)?;
    Ok(c)
}

/// A configuration read from a Zenoh JSON5 file (its relative paths resolved beside it),
/// connecting to `endpoints` and listening nowhere, multicast scouting off. A file that says
/// `mode: "client"` makes a client of the router `endpoints` names; any other, a local peer.
pub fn config_from_file(
    path: &std::path::Path,
    endpoints: &[String],
) -> Result<zenoh::Config, ClientError> {
    let c = read_zenoh_file(path)?;
    if named_mode(&c).as_deref() == Some("client") {
        router_client_config_over(c, endpoints)
    } else {
        peer_config_over(c, endpoints)
    }
}

/// A Zenoh configuration for a client of the router at `endpoints` (for example
/// `quic/10.0.0.1:7447`): it reaches the daemons through the router, listens nowhere, and
/// multicast scouting is off.
pub fn router_client_config(endpoints: &[String]) -> Result<zenoh::Config, ClientError> {
    router_client_config_over(zenoh::Config::default(), endpoints)
}

fn router_client_config_over(
    mut c: zenoh::Config,
    endpoints: &[String],
) -> Result<zenoh::Config, ClientError> {
    c.insert_json5("mode", "\"client\"").map_err(zerr)?;
    c.insert_json5("connect/endpoints", &endpoint_list(endpoints))
        .map_err(zerr)?;
    c.insert_json5("listen/endpoints", "[]").map_err(zerr)?;
    c.insert_json5("scouting/multicast/enabled", "false")
        .map_err(zerr)?;
    Ok(c)
}

/// Endpoints as the JSON5 list a Zenoh configuration's `listen/endpoints` or
/// `connect/endpoints` takes.
pub fn endpoint_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// A subscription to a session's `command` key.
pub type CommandSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// How long [`Client::step`] waits for one attempt's reply before it asks again.
pub const STEP_ATTEMPT: Duration = Duration::from_secs(1);

/// A connection to the daemons under one prefix. Admin requests go to whichever daemon owns
/// their session (the daemons settle it among themselves), or to one named daemon with
/// [`Client::with_node`]; `list` and `stats_all` gather every daemon's answer.
pub struct Client {
    session: zenoh::Session,
    keys: Keys,
    encoding: Encoding,
    timeout: Duration,
    /// Admin requests go to this daemon's own keys when set.
    node: Option<String>,
}

impl Client {
    /// Opens a Zenoh session and speaks to the daemon under `prefix`.
    pub async fn open(config: zenoh::Config, prefix: &str) -> Result<Self, ClientError> {
        let keys = Keys::new(prefix)?;
        let session = zenoh::open(config).await.map_err(zerr)?;
        Ok(Self {
            session,
            keys,
            encoding: Encoding::Bincode,
            timeout: Duration::from_secs(10),
            node: None,
        })
    }

    /// Sends admin requests to the daemon named `node` only (`<prefix>/node/<node>/admin/<op>`):
    /// a create then makes the session there; a request about a session another daemon owns
    /// is answered `unknown_session`.
    pub fn with_node(mut self, node: &str) -> Result<Self, ClientError> {
        ergodic_protocol::check_node(node)?;
        self.node = Some(node.to_string());
        Ok(self)
    }

    /// Uses this encoding for requests (replies come back in the same).
    pub fn with_encoding(mut self, encoding: Encoding) -> Self {
        self.encoding = encoding;
        self
    }

    /// How long to wait for a reply (preprocessing a large spec can take seconds).
    pub fn with_timeout(mut self, timeout: Duration) -> Self {
        self.timeout = timeout;
        self
    }

    /// The keys in use.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// The underlying Zenoh session.
    pub fn zenoh(&self) -> &zenoh::Session {
        &self.session
    }

    /// The encoding requests use.
    pub fn encoding(&self) -> Encoding {
        self.encoding
    }

    /// Waits until a daemon is ready, up to `timeout`: until the liveliness token shows (a
    /// daemon declares it once its sessions are restored); with [`Client::with_node`], until
    /// that daemon answers too, since the token names no daemon and the chosen one may still
    /// be restoring (answering `unavailable`) while another is up.
    pub async fn wait_for_daemon(&self, timeout: Duration) -> Result<(), ClientError> {
        let key = self.keys.liveliness();
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let replies = self
                .session
                .liveliness()
                .get(&key)
                .timeout(Duration::from_millis(500))
                .await
                .map_err(zerr)?;
            if replies.recv_async().await.is_ok() {
                break;
            }
            if tokio::time::Instant::now() >= deadline {
                return Err(ClientError::NoReply { key, timeout });
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let Some(node) = &self.node else {
            return Ok(());
        };
        let key = self.keys.node_admin(node, AdminOp::Stats);
        loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            let ask = self.ask(
                &key,
                Message::GetStats,
                false,
                left.min(Duration::from_secs(1)),
                None,
            );
            match ask.await {
                Ok(_) => return Ok(()),
                Err(
                    ClientError::NoReply { .. }
                    | ClientError::Refused {
                        code: ergodic_protocol::ErrorCode::Unavailable,
                        ..
                    },
                ) if tokio::time::Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Err(ClientError::NoReply { .. }) => {
                    return Err(ClientError::NoReply { key, timeout });
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Sends `message` to `key` as a query and decodes the first reply. A query that finds
    /// no queryable (the daemon is starting, or its declarations have not reached this peer
    /// yet) is sent again every 50 ms until the timeout.
    pub async fn query(&self, key: &str, message: Message) -> Result<Message, ClientError> {
        let mut replies = self.ask(key, message, false, self.timeout, None).await?;
        Ok(replies.remove(0))
    }

    /// Sends `message` to every queryable on `key` and decodes the first reply, or (`all`)
    /// every reply that comes within `timeout`; at least one, or an error. An error reply
    /// from any daemon is the answer. With `attempt`, a query waits at most that long for
    /// its reply before it is sent again (one routed to a daemon that died may never be
    /// answered); only for requests that may be repeated.
    async fn ask(
        &self,
        key: &str,
        message: Message,
        all: bool,
        timeout: Duration,
        attempt: Option<Duration>,
    ) -> Result<Vec<Message>, ClientError> {
        let bytes = encode(&Envelope::new(message), self.encoding)?;
        let deadline = tokio::time::Instant::now() + timeout;
        let no_reply = || ClientError::NoReply {
            key: key.to_string(),
            timeout,
        };
        loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            // Every daemon gets it (the one that answers decides), and no reply is merged
            // with another's: two daemons' `list` replies share a key.
            let replies = self
                .session
                .get(key)
                .payload(bytes.clone())
                .encoding(mime(self.encoding))
                .target(zenoh::query::QueryTarget::All)
                .consolidation(zenoh::query::ConsolidationMode::None)
                .timeout(
                    attempt
                        .map_or(left, |a| a.min(left))
                        .max(Duration::from_millis(1)),
                )
                .await
                .map_err(zerr)?;
            let mut got = Vec::new();
            while let Ok(reply) = replies.recv_async().await {
                let sample = match reply.result() {
                    Ok(sample) => sample,
                    // ergodicd never sends an error reply; Zenoh answers a query that was
                    // routed but not answered within its timeout with one saying "Timeout".
                    Err(e) if e.payload().to_bytes().as_ref() == b"Timeout" => break,
                    Err(e) => return Err(ClientError::Unexpected(format!("error reply {e:?}"))),
                };
                let encoding =
                    Encoding::from_mime(&sample.encoding().to_string()).ok_or_else(|| {
                        ClientError::Unexpected(format!("reply encoding {}", sample.encoding()))
                    })?;
                match decode(&sample.payload().to_bytes(), encoding)?.message {
                    Message::Error(e) => return Err(e.into()),
                    m => got.push(m),
                }
                if !all {
                    break;
                }
            }
            if !got.is_empty() {
                return Ok(got);
            }
            if tokio::time::Instant::now() + Duration::from_millis(50) >= deadline {
                return Err(no_reply());
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// The key of admin request `op`: the unaddressed one, or the chosen node's.
    fn admin_key(&self, op: AdminOp) -> String {
        match &self.node {
            Some(node) => self.keys.node_admin(node, op),
            None => self.keys.admin(op),
        }
    }

    async fn admin(&self, op: AdminOp, message: Message) -> Result<Message, ClientError> {
        self.query(&self.admin_key(op), message).await
    }

    /// Creates a session (the daemon preprocesses before answering).
    pub async fn create(&self, req: CreateSession) -> Result<SessionInfo, ClientError> {
        match self
            .admin(AdminOp::Create, Message::CreateSession(req))
            .await?
        {
            Message::SessionInfo(i) => Ok(i),
            m => Err(unexpected(&m)),
        }
    }

    /// A session's description.
    pub async fn info(&self, session: &str) -> Result<SessionInfo, ClientError> {
        match self
            .admin(AdminOp::Info, Message::Info(sref(session)))
            .await?
        {
            Message::SessionInfo(i) => Ok(i),
            m => Err(unexpected(&m)),
        }
    }

    /// The node names of the daemons up under this prefix, from their liveliness tokens.
    pub async fn nodes(&self) -> Result<Vec<String>, ClientError> {
        let replies = self
            .session
            .liveliness()
            .get(self.keys.all_node_tokens())
            .timeout(Duration::from_millis(500).min(self.timeout))
            .await
            .map_err(zerr)?;
        let mut nodes = std::collections::BTreeSet::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result()
                && let Some((node, _)) = self.keys.node_token_of(sample.key_expr().as_str())
            {
                nodes.insert(node.to_string());
            }
        }
        Ok(nodes.into_iter().collect())
    }

    /// Waits until the daemons this peer reaches stop changing for `settle` (up to the
    /// timeout), and returns their node names. A peer that has just connected to one daemon
    /// meets the others through Zenoh's gossip a moment later; through a router it sees them
    /// at once.
    pub async fn wait_for_nodes(&self, settle: Duration) -> Result<Vec<String>, ClientError> {
        let deadline = tokio::time::Instant::now() + self.timeout;
        let mut last = self.nodes().await?;
        let mut since = tokio::time::Instant::now();
        loop {
            let now = tokio::time::Instant::now();
            if now >= since + settle || now >= deadline {
                return Ok(last);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
            let nodes = self.nodes().await?;
            if nodes != last {
                last = nodes;
                since = tokio::time::Instant::now();
            }
        }
    }

    /// Every daemon's answer to `op`: each node found by [`Client::nodes`] asked on its own
    /// keys (a peer that has just connected to one daemon may not reach the others' unaddressed
    /// queryables yet, and an empty `sessions` names no node), or the chosen node alone.
    async fn gather(&self, op: AdminOp, message: Message) -> Result<Vec<Message>, ClientError> {
        let nodes = match &self.node {
            Some(node) => vec![node.clone()],
            None => self.nodes().await?,
        };
        if nodes.is_empty() {
            return self
                .ask(&self.keys.admin(op), message, true, self.timeout, None)
                .await;
        }
        let mut all = Vec::with_capacity(nodes.len());
        for node in nodes {
            all.push(
                self.query(&self.keys.node_admin(&node, op), message.clone())
                    .await?,
            );
        }
        Ok(all)
    }

    /// The sessions of every daemon up (of the chosen node's alone with
    /// [`Client::with_node`]), by node, then id.
    pub async fn list(&self) -> Result<Vec<SessionSummary>, ClientError> {
        let mut all = Vec::new();
        for m in self.gather(AdminOp::List, Message::List).await? {
            match m {
                Message::Sessions(s) => all.extend(s),
                m => return Err(unexpected(&m)),
            }
        }
        all.sort_by(|a, b| (&a.node, &a.session).cmp(&(&b.node, &b.session)));
        Ok(all)
    }

    /// Forgets a session's trajectory.
    pub async fn reset(&self, session: &str) -> Result<(), ClientError> {
        self.done(AdminOp::Reset, Message::Reset(sref(session)))
            .await
    }

    /// Writes a session's snapshot now.
    pub async fn snapshot(&self, session: &str) -> Result<(), ClientError> {
        self.done(AdminOp::Snapshot, Message::Snapshot(sref(session)))
            .await
    }

    /// Deletes a session and its files.
    pub async fn delete(&self, session: &str) -> Result<(), ClientError> {
        self.done(AdminOp::Delete, Message::Delete(sref(session)))
            .await
    }

    /// Replaces a session's reference; returns once the change is in the session's log (the
    /// commands after it use the new reference). `keep_history = false` starts the session
    /// afresh on it, as a new session would.
    pub async fn update_reference(&self, update: UpdateReference) -> Result<(), ClientError> {
        self.done(AdminOp::UpdateReference, Message::UpdateReference(update))
            .await
    }

    /// Reports a look that saw nothing; returns once the lowered reference is in effect.
    pub async fn observe_absence(&self, look: ObserveAbsence) -> Result<(), ClientError> {
        self.done(AdminOp::ObserveAbsence, Message::ObserveAbsence(look))
            .await
    }

    /// The daemon's counters: of the one daemon on the network (or the chosen node); with
    /// several, an error that says to use [`Client::stats_all`].
    pub async fn stats(&self) -> Result<Stats, ClientError> {
        let mut all = self.stats_all().await?;
        match all.len() {
            1 => Ok(all.remove(0)),
            n => Err(ClientError::Unexpected(format!(
                "{n} daemons answered ({}): ask one with with_node, or all with stats_all",
                all.iter()
                    .map(|s| s.node.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))),
        }
    }

    /// The counters of every daemon up (see [`Client::list`]), by node.
    pub async fn stats_all(&self) -> Result<Vec<Stats>, ClientError> {
        let mut all = Vec::new();
        for m in self.gather(AdminOp::Stats, Message::GetStats).await? {
            match m {
                Message::Stats(s) => all.push(s),
                m => return Err(unexpected(&m)),
            }
        }
        all.sort_by(|a, b| a.node.cmp(&b.node));
        Ok(all)
    }

    async fn done(&self, op: AdminOp, message: Message) -> Result<(), ClientError> {
        match self.admin(op, message).await? {
            Message::Done(_) => Ok(()),
            m => Err(unexpected(&m)),
        }
    }

    /// One request/response control step: the state in, its command out. A state with no
    /// reply within [`STEP_ATTEMPT`] is asked again, with the same seq, until the timeout:
    /// a query routed to a daemon that died may never be answered, and the daemon (or its
    /// standby) applies a seq at most once, answering a repeat with the logged command.
    pub async fn step(&self, state: State) -> Result<Command, ClientError> {
        let key = self.keys.step(&state.session);
        let message = Message::State(state);
        let ask = self.ask(&key, message, false, self.timeout, Some(STEP_ATTEMPT));
        match ask.await?.remove(0) {
            Message::Command(c) => Ok(c),
            m => Err(unexpected(&m)),
        }
    }

    /// Publishes a state on `<prefix>/<session>/state` (the command comes on `command`).
    pub fn publish_state(&self, state: State) -> Result<(), ClientError> {
        let key = self.keys.state(&state.session);
        let bytes = encode(&Envelope::new(Message::State(state)), self.encoding)?;
        self.session
            .put(key, bytes)
            .encoding(mime(self.encoding))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .express(true)
            .wait()
            .map_err(zerr)
    }

    /// Subscribes to a session's commands (and the errors answering refused states).
    pub async fn subscribe_commands(
        &self,
        session: &str,
    ) -> Result<CommandSubscriber, ClientError> {
        self.session
            .declare_subscriber(self.keys.command(session))
            .await
            .map_err(zerr)
    }

    /// Closes the Zenoh session.
    pub async fn close(self) -> Result<(), ClientError> {
        self.session.close().await.map_err(zerr)
    }
}

/// Decodes a sample received from a `command` subscription.
pub fn decode_sample(sample: &zenoh::sample::Sample) -> Result<Message, ClientError> {
    let encoding = Encoding::from_mime(&sample.encoding().to_string())
        .ok_or_else(|| ClientError::Unexpected(format!("encoding {}", sample.encoding())))?;
    Ok(decode(&sample.payload().to_bytes(), encoding)?.message)
}

/// The Zenoh encoding of one of the protocol's encodings, from its name in the protocol crate
/// (`"application/json"` parses to Zenoh's predefined `APPLICATION_JSON`).
pub fn mime(e: Encoding) -> zenoh::bytes::Encoding {
    zenoh::bytes::Encoding::from(e.mime())
}

fn sref(session: &str) -> SessionRef {
    SessionRef {
        session: session.to_string(),
    }
}

fn unexpected(m: &Message) -> ClientError {
    let text = format!("{m:?}");
    ClientError::Unexpected(text.chars().take(200).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mime_is_the_protocols_name_and_zenohs_predefined_json() {
        assert_eq!(
            mime(Encoding::Json),
            zenoh::bytes::Encoding::APPLICATION_JSON
        );
        for enc in [Encoding::Bincode, Encoding::Json] {
            assert_eq!(mime(enc).to_string(), enc.mime());
            assert_eq!(Encoding::from_mime(&mime(enc).to_string()), Some(enc));
        }
    }

    fn json(c: &zenoh::Config, key: &str) -> serde_json::Value {
        serde_json::from_str(&c.get_json(key).unwrap()).unwrap()
    }

    #[test]
    fn a_file_that_says_client_makes_a_client_of_the_router_and_any_other_a_local_peer() {
        let dir = std::env::temp_dir().join(format!("ergodic-client-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("certs")).unwrap();
        std::fs::write(dir.join("certs/ca.pem"), "x").unwrap();
        let router = vec!["quic/10.0.0.1:7447".to_string()];
        for (mode, want) in [("client", "client"), ("peer", "peer"), ("router", "peer")] {
            let file = dir.join(format!("{mode}.json5"));
            std::fs::write(
                &file,
                format!(
                    "{{ mode: \"{mode}\", connect: {{ endpoints: [\"tcp/1.2.3.4:1\"] }},
                       listen: {{ endpoints: [\"tcp/0.0.0.0:7447\"] }},
                       transport: {{ link: {{ tls: {{ root_ca_certificate: \"certs/ca.pem\" }} }} }} }}"
                ),
            )
            .unwrap();
            let c = config_from_file(&file, &router).unwrap();
            assert_eq!(json(&c, "mode"), want, "{mode}");
            assert_eq!(json(&c, "connect/endpoints"), serde_json::json!(router));
            assert_eq!(json(&c, "listen/endpoints"), serde_json::json!([]));
            // The certificate's path is the file's directory's, whatever the working one.
            assert_eq!(
                json(&c, "transport/link/tls/root_ca_certificate"),
                dir.join("certs/ca.pem").to_str().unwrap()
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A Zenoh session on a unix socket under a fresh directory, nothing else.
    fn local(dir: &std::path::Path, listen: bool) -> zenoh::Config {
        let socket = format!("[\"unixsock-stream/{}\"]", dir.join("z.sock").display());
        let mut z = zenoh::Config::default();
        z.insert_json5("mode", "\"peer\"").unwrap();
        let (l, c) = if listen {
            (socket.as_str(), "[]")
        } else {
            ("[]", socket.as_str())
        };
        z.insert_json5("listen/endpoints", l).unwrap();
        z.insert_json5("connect/endpoints", c).unwrap();
        z.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        z
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_step_whose_query_is_never_answered_is_asked_again_with_the_same_seq() {
        let dir = std::env::temp_dir().join(format!("ergodic-client-step-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // A daemon that dies with the first query in hand: it holds it, never answering
        // and never finalising, and answers the next one.
        let daemon = zenoh::open(local(&dir, true)).await.unwrap();
        let queryable = daemon.declare_queryable("lab/arm/step").await.unwrap();
        let client = Client::open(local(&dir, false), "lab")
            .await
            .unwrap()
            .with_timeout(Duration::from_secs(6));
        let serve = tokio::spawn(async move {
            let mut held = Vec::new();
            let mut seqs = Vec::new();
            while let Ok(query) = queryable.recv_async().await {
                let bytes = query.payload().unwrap().to_bytes();
                let Message::State(s) = decode(&bytes, Encoding::Bincode).unwrap().message else {
                    panic!("not a state");
                };
                seqs.push(s.seq);
                if seqs.len() == 1 {
                    held.push(query);
                    continue;
                }
                let c = Command {
                    session: s.session,
                    agent: s.agent,
                    seq: s.seq,
                    stamp_ns: s.stamp_ns,
                    velocity: vec![0.0],
                    next: vec![0.5],
                    pose: None,
                    metric: 1.0,
                    compute_us: 1,
                    acceleration: None,
                };
                let bytes = encode(&Envelope::new(Message::Command(c)), Encoding::Bincode).unwrap();
                query
                    .reply(query.key_expr().clone(), bytes)
                    .encoding(mime(Encoding::Bincode))
                    .await
                    .unwrap();
                return seqs;
            }
            seqs
        });
        // The queryable's declaration reaches the client first.
        tokio::time::sleep(Duration::from_millis(500)).await;
        let state = State {
            session: "arm".into(),
            agent: 0,
            seq: 41,
            stamp_ns: 7,
            observation: ergodic_protocol::Observation::Point(vec![0.5]),
            velocity: None,
        };
        let t = std::time::Instant::now();
        let c = client
            .step(state)
            .await
            .expect("the second attempt is answered");
        let waited = t.elapsed();
        assert_eq!(c.seq, 41);
        assert_eq!(
            serve.await.unwrap(),
            vec![41, 41],
            "the same seq, asked twice"
        );
        assert!(
            waited >= STEP_ATTEMPT,
            "{waited:?}: asked again before an attempt ran out"
        );
        assert!(
            waited < Duration::from_secs(4),
            "{waited:?}: waited for the whole timeout"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
