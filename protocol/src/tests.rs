//! Round trips of every message in both encodings, strict decoding, keys and validation.

use ergodic_engine::rng::Rng;
use ergodic_engine::spec::{
    BasisSpec, ControllerSpec, DomainSpec, Method, PerAxis, ReferenceSpec, Spec,
};

use crate::*;

fn spec(d: usize) -> Spec {
    Spec {
        domain: DomainSpec {
            lower: vec![0.0; d],
            upper: vec![1.0; d],
        },
        basis: BasisSpec {
            k: PerAxis::One(6),
            quadrature: Some(12),
            tolerance: Some(1e-2),
            max_rank: None,
            method: Method::Quadrature,
        },
        reference: ReferenceSpec::Gmm {
            weights: vec![1.0],
            means: vec![vec![0.5; d]],
            covariances: vec![
                (0..d)
                    .map(|i| (0..d).map(|j| if i == j { 0.01 } else { 0.0 }).collect())
                    .collect(),
            ],
        },
        controller: ControllerSpec {
            max_rank: Some(6),
            product_tolerance: Some(1e-4),
            ..ControllerSpec::new(0.1, 0.01, vec![0.5; d])
        },
    }
}

fn vecf(rng: &mut Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.normal() * 1e3).collect()
}

fn name(rng: &mut Rng) -> String {
    (0..1 + rng.below(20))
        .map(|_| b"abcXYZ09_-"[rng.below(10)] as char)
        .collect()
}

/// One random instance of every message.
fn samples(rng: &mut Rng) -> Vec<Message> {
    let d = 1 + rng.below(7);
    let pose = Pose {
        position: [rng.normal(), rng.normal(), rng.normal()],
        orientation: [rng.normal(), rng.normal(), rng.normal(), rng.normal()],
    };
    let opt = |rng: &mut Rng, v: u64| if rng.below(2) == 0 { None } else { Some(v) };
    vec![
        Message::CreateSession(CreateSession {
            session: name(rng),
            spec: spec(d),
            orientation: (rng.below(2) == 0).then_some(Orientation {
                first_dim: 3,
                base: pose.orientation,
            }),
        }),
        Message::SessionInfo(SessionInfo {
            session: name(rng),
            dims: d as u32,
            lower: vecf(rng, d),
            upper: vecf(rng, d),
            x0: vecf(rng, d),
            dt: 0.1,
            u_max: 0.2,
            what_ranks: vec![3; d - 1],
            what_params: rng.next_u64(),
            w_max_rank: 8,
            w_ranks: vec![2; d - 1],
            preprocess_us: rng.next_u64(),
            steps: rng.next_u64(),
            unlogged: rng.next_u64(),
        }),
        Message::State(State {
            session: name(rng),
            agent: rng.next_u64() as u32,
            seq: rng.next_u64(),
            stamp_ns: rng.next_u64(),
            observation: if rng.below(2) == 0 {
                Observation::Point(vecf(rng, d))
            } else {
                Observation::Pose(pose)
            },
            velocity: None,
        }),
        Message::Command(Command {
            session: name(rng),
            agent: 7,
            seq: rng.next_u64(),
            stamp_ns: rng.next_u64(),
            velocity: vecf(rng, d),
            next: vecf(rng, d),
            pose: (rng.below(2) == 0).then_some(pose),
            metric: rng.uniform(),
            compute_us: rng.next_u64() as u32,
            acceleration: None,
        }),
        Message::Info(SessionRef { session: name(rng) }),
        Message::Reset(SessionRef { session: name(rng) }),
        Message::Snapshot(SessionRef { session: name(rng) }),
        Message::Delete(SessionRef { session: name(rng) }),
        Message::List,
        Message::Sessions(
            (0..rng.below(4))
                .map(|_| SessionSummary {
                    session: name(rng),
                    dims: 6,
                    steps: rng.next_u64(),
                    node: name(rng),
                })
                .collect(),
        ),
        Message::GetStats,
        Message::Stats(Stats {
            sessions: 1,
            states: rng.next_u64(),
            commands: 2,
            rejected: 3,
            malformed: 4,
            dropped: 5,
            retries: 6,
            unlogged: 7,
            recordings_pruned: rng.next_u64(),
            stages: vec![StageTimes {
                stage: "engine".into(),
                count: 3,
                sum_ns: rng.next_u64(),
                max_ns: 900,
                buckets: vec![StageBucket {
                    lo_ns: 512,
                    hi_ns: 544,
                    count: 3,
                }],
            }],
            node: name(rng),
            standby: StandbyStats {
                followed_by: name(rng),
                followed_mode: "sync".into(),
                in_step: rng.next_u64(),
                held: 2,
                other_arch: true,
                ..Default::default()
            },
        }),
        Message::Done(SessionRef { session: name(rng) }),
        Message::Error(ErrorReply {
            code: ErrorCode::InvalidState,
            message: "x".into(),
            field: Some("observation[2]".into()),
            seq: opt(rng, 9),
        }),
    ]
}

/// A bincode payload that does not decode is refused with what is wrong in words, not the
/// decoder's Rust value (`UnexpectedEnd { additional: 2 }`).
#[test]
fn bincode_refusals_say_what_is_wrong() {
    let why = |bytes: &[u8]| match decode(bytes, Encoding::Bincode) {
        Err(CodecError::Malformed(m)) => m,
        other => panic!("{other:?}"),
    };
    // version 2, Info (variant 4), then a string length of 8 and no string.
    let truncated = why(&[2, 0, 4, 0, 0, 0, 8, 0, 0, 0, 0, 0, 0, 0]);
    assert!(
        truncated.contains("byte(s) before the message does"),
        "{truncated}"
    );
    let unknown = why(&[2, 0, 16, 0, 0, 0]);
    assert!(unknown.contains("16"), "{unknown}");
    assert!(!unknown.contains("{ "), "{unknown}");
    // Info with the one-byte string "\xff".
    let utf8 = why(&[2, 0, 4, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0xff]);
    assert!(utf8.starts_with("a string is not UTF-8"), "{utf8}");
}

/// Errors name messages and codes as the wire does: each name is the JSON tag.
#[test]
fn every_message_and_code_is_named_by_its_json_tag() {
    let tag = |v: serde_json::Value| match v {
        serde_json::Value::String(s) => s,
        serde_json::Value::Object(m) => m.keys().next().cloned().unwrap_or_default(),
        other => panic!("{other}"),
    };
    let mut messages = samples(&mut Rng::new(2));
    messages.push(Message::UpdateReference(UpdateReference {
        session: "s".into(),
        reference: ReferenceSpec::Uniform {},
        keep_history: true,
    }));
    messages.push(Message::ObserveAbsence(ObserveAbsence {
        session: "s".into(),
        center: vec![0.5],
        sigma: vec![0.1],
        p_detect: 0.9,
    }));
    assert_eq!(messages.len(), 16, "a sample of every message");
    for m in messages {
        assert_eq!(m.name(), tag(serde_json::to_value(&m).unwrap()));
    }
    use ErrorCode::*;
    for c in [
        Malformed,
        UnsupportedVersion,
        UnknownSession,
        SessionExists,
        InvalidSpec,
        InvalidState,
        TooLarge,
        Unavailable,
        WrongKey,
        Internal,
        SeqReused,
    ] {
        assert_eq!(c.name(), tag(serde_json::to_value(c).unwrap()));
    }
}

#[test]
fn every_message_round_trips_in_both_encodings() {
    let mut rng = Rng::new(1);
    for _ in 0..50 {
        for m in samples(&mut rng) {
            let env = Envelope::new(m);
            for enc in [Encoding::Bincode, Encoding::Json] {
                let bytes = encode(&env, enc).unwrap();
                assert_eq!(decode(&bytes, enc).unwrap(), env, "{enc:?}");
            }
        }
    }
}

#[test]
fn decoding_is_strict() {
    let env = Envelope::new(Message::Reset(SessionRef {
        session: "s1".into(),
    }));
    // bincode: unknown version, trailing byte, truncation
    let mut b = encode(&env, Encoding::Bincode).unwrap();
    let mut old = b.clone();
    old[0] = 0;
    assert_eq!(
        decode(&old, Encoding::Bincode),
        Err(CodecError::UnsupportedVersion { got: 0 })
    );
    b.push(0);
    assert_eq!(
        decode(&b, Encoding::Bincode),
        Err(CodecError::TrailingBytes { extra: 1 })
    );
    b.pop();
    for cut in 0..b.len() {
        assert!(
            decode(&b[..cut], Encoding::Bincode).is_err(),
            "truncated at {cut}"
        );
    }
    // a string length far beyond the message is refused, not allocated
    let mut huge = b.clone();
    huge[6..14].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(matches!(
        decode(&huge, Encoding::Bincode),
        Err(CodecError::Malformed(_))
    ));
    // JSON: version, trailing garbage, unknown field, missing version, wrong type
    let j = |s: &str| decode(s.as_bytes(), Encoding::Json);
    assert!(j(r#"{"version":2,"message":{"reset":{"session":"s1"}}}"#).is_ok());
    // A version-1 peer is told which version this side speaks.
    let v1 = j(r#"{"version":1,"message":"list"}"#);
    assert_eq!(v1, Err(CodecError::UnsupportedVersion { got: 1 }));
    let reply = ErrorReply::from(&v1.unwrap_err());
    assert_eq!(reply.code, ErrorCode::UnsupportedVersion);
    assert!(reply.message.contains("speaks 2"), "{}", reply.message);
    assert!(matches!(
        j(r#"{"version":2,"message":"list"} x"#),
        Err(CodecError::Malformed(_))
    ));
    assert!(matches!(
        j(r#"{"version":2,"message":{"reset":{"session":"s1","extra":1}}}"#),
        Err(CodecError::Malformed(_))
    ));
    assert!(matches!(
        j(r#"{"message":"list"}"#),
        Err(CodecError::Malformed(_))
    ));
    assert!(matches!(
        j(r#"{"version":2,"message":{"reset":{"session":5}}}"#),
        Err(CodecError::Malformed(_))
    ));
    // oversize
    let big = vec![b' '; codec::MAX_MESSAGE_BYTES + 1];
    assert!(matches!(
        decode(&big, Encoding::Json),
        Err(CodecError::TooLarge { .. })
    ));
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = Rng::new(2);
    let good = encode(
        &Envelope::new(samples(&mut rng).remove(3)),
        Encoding::Bincode,
    )
    .unwrap();
    for i in 0..20_000 {
        let mut b: Vec<u8> = if i % 2 == 0 {
            (0..rng.below(200)).map(|_| rng.next_u64() as u8).collect()
        } else {
            let mut g = good.clone();
            let k = rng.below(g.len());
            g[k] = rng.next_u64() as u8; // one corrupted byte of a valid message
            g
        };
        if i % 7 == 0 {
            b.insert(0, b'{');
        }
        let _ = decode(&b, Encoding::Bincode);
        let _ = decode(&b, Encoding::Json);
    }
}

#[test]
fn keys_and_session_ids() {
    let k = Keys::new("lab/arm1/ergodic").unwrap();
    assert_eq!(k.state("s1"), "lab/arm1/ergodic/s1/state");
    assert_eq!(k.command("s1"), "lab/arm1/ergodic/s1/command");
    assert_eq!(k.step("s1"), "lab/arm1/ergodic/s1/step");
    assert_eq!(k.admin(AdminOp::Create), "lab/arm1/ergodic/admin/create");
    assert_eq!(k.liveliness(), "lab/arm1/ergodic/daemon/alive");
    assert_eq!(
        k.session_of("lab/arm1/ergodic/s1/state", "state"),
        Some("s1")
    );
    assert_eq!(k.session_of("lab/arm1/ergodic/s1/step", "state"), None);
    assert_eq!(k.session_of("other/s1/state", "state"), None);
    assert_eq!(k.session_of("lab/arm1/ergodic/a/b/state", "state"), None);
    for bad in ["", "a//b", "a/*", "a/**/b", "a/$x", "/a", "a/"] {
        assert!(Keys::new(bad).is_err(), "{bad:?}");
    }
    for bad in ["", "admin", "daemon", "a/b", "a*", &"x".repeat(65), "é"] {
        assert!(keys::check_session(bad).is_err(), "{bad:?}");
    }
    assert!(keys::check_session("arm-1_a").is_ok());
    // A refusal quotes a long id by its head and length, not whole.
    let e = keys::check_session(&"é".repeat(100_000))
        .unwrap_err()
        .to_string();
    assert!(e.len() < 400 && e.contains("(200000 bytes)"), "{e}");
    assert_eq!(keys::shown("arm-1"), "\"arm-1\"");
}

fn create(spec: Spec) -> CreateSession {
    CreateSession {
        session: "s1".into(),
        spec,
        orientation: None,
    }
}

#[test]
fn create_requests_are_capped_and_validated() {
    let limits = Limits::default();
    assert!(check_create(&create(spec(3)), &limits).is_ok());
    let mut s = spec(3);
    s.basis.k = PerAxis::One(1000);
    let e = check_create(&create(s), &limits).unwrap_err();
    assert_eq!(
        (e.code, e.field.as_deref()),
        (ErrorCode::TooLarge, Some("basis.k"))
    );
    let mut s = spec(3);
    s.domain.lower = vec![0.0; 50];
    assert_eq!(
        check_create(&create(s), &limits).unwrap_err().code,
        ErrorCode::TooLarge
    );
    let mut s = spec(2);
    s.reference = ReferenceSpec::Samples {
        file: None,
        samples: Some(vec![vec![0.5, 0.5]; 200_000]),
        components: Some(2),
        regularization: None,
        seed: None,
    };
    assert_eq!(
        check_create(&create(s), &limits)
            .unwrap_err()
            .field
            .as_deref(),
        Some("reference.samples")
    );
    let mut s = spec(2);
    s.reference = ReferenceSpec::Samples {
        file: Some("/etc/passwd".into()),
        samples: None,
        components: None,
        regularization: None,
        seed: None,
    };
    assert_eq!(
        check_create(&create(s), &limits)
            .unwrap_err()
            .field
            .as_deref(),
        Some("reference.file")
    );
    // a default N over the limit (a component of deviation 0.01 in 1D needs more than the
    // default limit's 64 nodes) says that it is the default and what to do
    let mut s = spec(1);
    s.basis.quadrature = None;
    s.basis.tolerance = None;
    s.reference = ReferenceSpec::Gmm {
        weights: vec![1.0],
        means: vec![vec![0.5]],
        covariances: vec![vec![vec![1e-4]]],
    };
    let e = check_create(&create(s), &limits).unwrap_err();
    assert_eq!(
        (e.code, e.field.as_deref()),
        (ErrorCode::TooLarge, Some("basis.quadrature"))
    );
    assert!(
        e.message.contains("default follows") && e.message.contains("closed_form"),
        "{}",
        e.message
    );
    // the spec's own validation: a non-positive-definite covariance, named
    let mut s = spec(2);
    s.reference = ReferenceSpec::Gmm {
        weights: vec![1.0],
        means: vec![vec![0.5, 0.5]],
        covariances: vec![vec![vec![0.01, 0.02], vec![0.02, 0.01]]],
    };
    let e = check_create(&create(s), &limits).unwrap_err();
    assert_eq!(
        (e.code, e.field.as_deref()),
        (ErrorCode::InvalidSpec, Some("reference.covariances[0]"))
    );
    let mut c = create(spec(3));
    c.session = "no/slash".into();
    assert_eq!(
        check_create(&c, &limits).unwrap_err().field.as_deref(),
        Some("session")
    );
    let mut c = create(spec(3));
    c.orientation = Some(Orientation {
        first_dim: 0,
        base: [1.0, 0.0, 0.0, 0.0],
    });
    assert_eq!(
        check_create(&c, &limits).unwrap_err().field.as_deref(),
        Some("orientation")
    );
}

fn state(obs: Observation) -> State {
    State {
        session: "s1".into(),
        agent: 0,
        seq: 42,
        stamp_ns: 0,
        observation: obs,
        velocity: None,
    }
}

#[test]
fn states_are_checked_against_the_session() {
    let c = check_create(&create(spec(3)), &Limits::default()).unwrap();
    let dom = &c.spec.domain;
    assert_eq!(
        check_state(&state(Observation::Point(vec![0.1, 0.2, 0.3])), dom, None).unwrap(),
        vec![0.1, 0.2, 0.3]
    );
    // slightly outside: accepted (the engine clamps); far outside or NaN: refused, with seq
    assert!(check_state(&state(Observation::Point(vec![1.5, 0.2, 0.3])), dom, None).is_ok());
    for (p, field) in [
        (vec![2.5, 0.2, 0.3], "observation[0]"),
        (vec![0.1, f64::NAN, 0.3], "observation[1]"),
        (vec![0.1, 0.2], "observation"),
    ] {
        let e = check_state(&state(Observation::Point(p)), dom, None).unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref(), e.seq),
            (ErrorCode::InvalidState, Some(field), Some(42))
        );
    }
    // a pose needs an orientation; with one, it maps to position + tangent vector
    let pose = Pose {
        position: [0.5, 0.5, 0.5],
        orientation: [1.0, 0.0, 0.0, 0.0],
    };
    assert!(check_state(&state(Observation::Pose(pose)), dom, None).is_err());
    let mut c6 = create(spec(6));
    c6.orientation = Some(Orientation {
        first_dim: 3,
        base: [1.0, 0.0, 0.0, 0.0],
    });
    let c6 = check_create(&c6, &Limits::default()).unwrap();
    let p = check_state(
        &state(Observation::Pose(pose)),
        &c6.spec.domain,
        c6.orientation.as_ref(),
    )
    .unwrap();
    assert_eq!(p, vec![0.5, 0.5, 0.5, 0.0, 0.0, 0.0]);
    let bad = Pose {
        orientation: [0.0; 4],
        ..pose
    };
    let e = check_state(
        &state(Observation::Pose(bad)),
        &c6.spec.domain,
        c6.orientation.as_ref(),
    )
    .unwrap_err();
    assert_eq!(e.field.as_deref(), Some("observation.orientation"));
}

/// A uniform reference with a field is refused (a unit variant ignored it), and reads and
/// writes the JSON it always did, so stored specs mean what they meant.
#[test]
fn a_uniform_reference_refuses_fields_and_reads_as_before() {
    let text = r#"{"kind":"uniform"}"#;
    let r: ReferenceSpec = serde_json::from_str(text).unwrap();
    assert_eq!(r, ReferenceSpec::Uniform {});
    assert_eq!(serde_json::to_string(&r).unwrap(), text);
    let e = serde_json::from_str::<ReferenceSpec>(r#"{"kind":"uniform","weights":[1.0]}"#)
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown field `weights`"), "{e}");
}

/// A stopped samples fit is refused as a stop (`unavailable` at a shutdown, `too_large`
/// past the budget), and a spec that is wrong is `invalid_spec` whatever the token says.
#[test]
fn a_stopped_fit_is_a_stop_and_a_bad_spec_stays_invalid() {
    use ergodic_engine::cancel::Cancel;
    let samples = |rows: Vec<Vec<f64>>| ReferenceSpec::Samples {
        file: None,
        samples: Some(rows),
        components: Some(2),
        regularization: None,
        seed: None,
    };
    let mut rng = Rng::new(3);
    let good: Vec<Vec<f64>> = (0..200).map(|_| vecf(&mut rng, 2)).collect();
    let req = |reference| CreateSession {
        session: "s".into(),
        spec: spec(2).with_reference(reference),
        orientation: None,
    };
    let limits = Limits::default();
    assert!(check_create_with(&req(samples(good.clone())), &limits, &Cancel::new()).is_ok());
    let cancelled = Cancel::new();
    cancelled.cancel();
    let past = Cancel::never().with_deadline(std::time::Instant::now());
    for (cancel, code) in [
        (&cancelled, ErrorCode::Unavailable),
        (&past, ErrorCode::TooLarge),
    ] {
        let e = check_create_with(&req(samples(good.clone())), &limits, cancel).unwrap_err();
        assert_eq!(e.code, code, "{}", e.message);
        let mut bad = good.clone();
        bad[7].push(0.5);
        let e = check_create_with(&req(samples(bad)), &limits, cancel).unwrap_err();
        assert_eq!(e.code, ErrorCode::InvalidSpec, "{}", e.message);
        assert_eq!(e.field.as_deref(), Some("reference.samples[7]"));
    }
}

// README.md's examples and edge cases are checked by tests/conformance.rs.
