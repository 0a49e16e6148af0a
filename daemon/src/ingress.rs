//! The hot path in: the callbacks of the `state` subscriber and the `step` queryable. They
//! only check the key and envelope, decode, and hand the state to its session's worker (a
//! bounded queue: when it is full the state is dropped and counted); refusals are answered
//! on the command key or as the query's reply.

use std::time::Instant;

use ergodic_protocol::{ErrorCode, ErrorReply, Message, State};
use zenoh::Wait;
use zenoh::query::Query;
use zenoh::sample::Sample;

use crate::context::Context;
use crate::job::{Arrival, Job, Route};
use crate::stats::Stage;
use crate::wire::{decode_payload, encode_or_internal, mime, reply};

/// Checks a state's key and envelope; the session it names, if it is a valid id.
fn state_of(
    ctx: &Context,
    key: &str,
    leaf: &str,
    msg: Result<Message, ErrorReply>,
) -> (Option<String>, Result<State, ErrorReply>) {
    let session = ctx.keys.session_of(key, leaf).map(str::to_string);
    let r = msg.and_then(|m| match m {
        Message::State(s) if Some(&s.session) == session.as_ref() => Ok(s),
        Message::State(s) if session.is_none() => Err(ErrorReply::new(
            ErrorCode::WrongKey,
            format!(
                "key {key} does not name a session: its chunk before /{leaf} is no session id \
                 (1-64 of [A-Za-z0-9_-])"
            ),
        )
        .with_field("session")
        .with_seq(s.seq)),
        Message::State(s) => Err(ErrorReply::new(
            ErrorCode::WrongKey,
            format!(
                "state for session {} sent on key {key}",
                ergodic_protocol::keys::shown(&s.session)
            ),
        )
        .with_field("session")
        .with_seq(s.seq)),
        _ => Err(ErrorReply::new(
            ErrorCode::WrongKey,
            format!("only states are accepted on {key}"),
        )),
    });
    (session, r)
}

/// When a state's callback started and when it is queued (now), with the ingress stage timed.
fn arrival(ctx: &Context, received: Instant) -> Arrival {
    let queued = Instant::now();
    ctx.counters
        .stages
        .record(Stage::Ingress, queued.duration_since(received));
    Arrival { received, queued }
}

/// A state published on a session's `state` key.
pub(crate) fn on_state(ctx: &Context, sample: Sample) {
    let received = Instant::now();
    let (encoding, msg) = decode_payload(Some(sample.payload()), Some(sample.encoding()));
    let key = sample.key_expr().as_str();
    let refusal = match ctx.unready() {
        Some(e) => e,
        None => {
            let (_, state) = state_of(ctx, key, "state", msg);
            let result = state.and_then(|state| {
                let id = state.session.clone();
                let seq = state.seq;
                ctx.enqueue(
                    &id,
                    Job::State {
                        state,
                        route: Route::Native {
                            encoding,
                            query: None,
                        },
                        arrival: arrival(ctx, received),
                    },
                )
                .map_err(|(e, _)| e.with_seq(seq))
            });
            match result {
                Ok(()) => return,
                // A flood of full-queue drops is counted (in `dropped`), not answered one
                // by one.
                Err(e) if e.code == ErrorCode::Unavailable => return,
                Err(e) => e,
            }
        }
    };
    // Another daemon's session is its to refuse (and one nobody owns, the first node's).
    let chunk = ctx.keys.chunk_of(key, "state");
    if !ctx.answers_for(chunk) {
        return;
    }
    let refusal = ctx.unless_owner_down(refusal, chunk);
    ctx.count_refusal(&refusal);
    // On the command key beside the state key, whether or not its chunk is a valid session
    // id: whoever published the state listens there.
    if let Some(chunk) = chunk {
        let bytes = encode_or_internal(Message::Error(refusal), encoding);
        let _ = ctx
            .zenoh
            .put(ctx.keys.command(chunk), bytes)
            .encoding(mime(encoding))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .wait();
    }
}

/// A state sent as a query on a session's `step` key (request/response).
pub(crate) fn on_step(ctx: &Context, query: Query) {
    let received = Instant::now();
    let (encoding, msg) = decode_payload(query.payload(), query.encoding());
    let key = query.key_expr().as_str().to_string();
    if let Some(e) = ctx.unready() {
        if !ctx.answers_for(ctx.keys.chunk_of(&key, "step")) {
            return;
        }
        ctx.count_refusal(&e);
        reply(&query, Message::Error(e), encoding);
        return;
    }
    let (_, state) = state_of(ctx, &key, "step", msg);
    let refused = match state {
        Ok(state) => {
            let id = state.session.clone();
            let seq = state.seq;
            match ctx.enqueue(
                &id,
                Job::State {
                    state,
                    route: Route::Native {
                        encoding,
                        query: Some(query),
                    },
                    arrival: arrival(ctx, received),
                },
            ) {
                Ok(()) => return,
                Err((e, Some(q))) => (e.with_seq(seq), q),
                Err((_, None)) => return,
            }
        }
        Err(e) => (e, query),
    };
    let (e, query) = refused;
    let chunk = ctx.keys.chunk_of(&key, "step");
    if !ctx.answers_for(chunk) {
        return;
    }
    let e = ctx.unless_owner_down(e, chunk);
    if e.code != ErrorCode::Unavailable {
        ctx.count_refusal(&e);
    }
    reply(&query, Message::Error(e), encoding);
}
