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

/// What can go wrong talking to a daemon.
#[derive(Debug, Error)]
pub enum ClientError {
    /// Zenoh could not be configured, opened or used.
    #[error("zenoh: {0}")]
    Zenoh(String),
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
    #[error("refused ({code:?}): {message}{}", field.as_ref().map(|f| format!(" [field {f}]")).unwrap_or_default())]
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
    let list = serde_json_list(endpoints);
    c.insert_json5("mode", "\"peer\"").map_err(zerr)?;
    c.insert_json5("connect/endpoints", &list).map_err(zerr)?;
    c.insert_json5("listen/endpoints", "[]").map_err(zerr)?;
    c.insert_json5("scouting/multicast/enabled", "false")
        .map_err(zerr)?;
    Ok(c)
}

/// A configuration read from a Zenoh JSON5 file, then made a local peer of `endpoints`.
pub fn peer_config_from_file(
    path: &std::path::Path,
    endpoints: &[String],
) -> Result<zenoh::Config, ClientError> {
    let base = zenoh::Config::from_file(path)
        .map_err(|e| ClientError::Zenoh(format!("{}: {e}", path.display())))?;
    peer_config_over(base, endpoints)
}

fn serde_json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// A subscription to a session's `command` key.
pub type CommandSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// A connection to a daemon.
pub struct Client {
    session: zenoh::Session,
    keys: Keys,
    encoding: Encoding,
    timeout: Duration,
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
        })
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

    /// Waits until the daemon's liveliness token is visible, up to `timeout`.
    pub async fn wait_for_daemon(&self, timeout: Duration) -> Result<(), ClientError> {
        let key = self.keys.liveliness();
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let replies = self
                .session
                .liveliness()
                .get(&key)
                .timeout(Duration::from_millis(500))
                .await
                .map_err(zerr)?;
            if replies.recv_async().await.is_ok() {
                return Ok(());
            }
            if std::time::Instant::now() >= deadline {
                return Err(ClientError::NoReply { key, timeout });
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Sends `message` to `key` as a query and decodes the first reply. A query that finds
    /// no queryable (the daemon is starting, or its declarations have not reached this peer
    /// yet) is sent again every 50 ms until the timeout.
    pub async fn query(&self, key: &str, message: Message) -> Result<Message, ClientError> {
        let bytes = encode(&Envelope::new(message), self.encoding)?;
        let deadline = tokio::time::Instant::now() + self.timeout;
        let reply = loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            let replies = self
                .session
                .get(key)
                .payload(bytes.clone())
                .encoding(mime(self.encoding))
                .timeout(left.max(Duration::from_millis(1)))
                .await
                .map_err(zerr)?;
            if let Ok(reply) = replies.recv_async().await {
                break reply;
            }
            if tokio::time::Instant::now() + Duration::from_millis(50) >= deadline {
                return Err(ClientError::NoReply {
                    key: key.to_string(),
                    timeout: self.timeout,
                });
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let sample = match reply.result() {
            Ok(sample) => sample,
            // ergodicd never sends an error reply; Zenoh answers a query that was routed but
            // not answered within its timeout with one saying "Timeout": that is no reply.
            Err(e) if e.payload().to_bytes().as_ref() == b"Timeout" => {
                return Err(ClientError::NoReply {
                    key: key.to_string(),
                    timeout: self.timeout,
                });
            }
            Err(e) => return Err(ClientError::Unexpected(format!("error reply {e:?}"))),
        };
        let encoding = Encoding::from_mime(&sample.encoding().to_string()).ok_or_else(|| {
            ClientError::Unexpected(format!("reply encoding {}", sample.encoding()))
        })?;
        let env = decode(&sample.payload().to_bytes(), encoding)?;
        match env.message {
            Message::Error(e) => Err(e.into()),
            m => Ok(m),
        }
    }

    async fn admin(&self, op: AdminOp, message: Message) -> Result<Message, ClientError> {
        self.query(&self.keys.admin(op), message).await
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

    /// The sessions.
    pub async fn list(&self) -> Result<Vec<SessionSummary>, ClientError> {
        match self.admin(AdminOp::List, Message::List).await? {
            Message::Sessions(s) => Ok(s),
            m => Err(unexpected(&m)),
        }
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

    /// The daemon's counters.
    pub async fn stats(&self) -> Result<Stats, ClientError> {
        match self.admin(AdminOp::Stats, Message::GetStats).await? {
            Message::Stats(s) => Ok(s),
            m => Err(unexpected(&m)),
        }
    }

    async fn done(&self, op: AdminOp, message: Message) -> Result<(), ClientError> {
        match self.admin(op, message).await? {
            Message::Done(_) => Ok(()),
            m => Err(unexpected(&m)),
        }
    }

    /// One request/response control step: the state in, its command out.
    pub async fn step(&self, state: State) -> Result<Command, ClientError> {
        let key = self.keys.step(&state.session);
        match self.query(&key, Message::State(state)).await? {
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
}
