//! protocol/README.md against the code, so the page a client is written from cannot drift:
//! every marked example decodes to the message it names and re-encodes to the same bytes, every
//! row of the edge-case table gets the outcome the page states in both encodings, the
//! encodings table is what `Encoding::from_mime` does, and the workspace README's Python line
//! tells a new user what to install.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command as Process;

use ergodic_engine::spec::{
    BasisSpec, ControllerSpec, DomainSpec, Method, PerAxis, ReferenceSpec, Spec,
};
use ergodic_protocol::codec::MAX_MESSAGE_BYTES;
use ergodic_protocol::*;

const README: &str = include_str!("../README.md");
const WORKSPACE_README: &str = include_str!("../../README.md");

/// The comment markers this test reads; any other `<!-- ... -->` on the page is an error, so a
/// misspelt marker cannot hide an example from the test.
const MARKERS: [&str; 6] = [
    "json-example:",
    "json-input:",
    "bincode-example:",
    "edge-cases",
    "encodings",
    "pose-point",
];

fn spec_2d() -> Spec {
    Spec {
        domain: DomainSpec {
            lower: vec![0.0, 0.0],
            upper: vec![1.0, 1.0],
        },
        basis: BasisSpec {
            k: PerAxis::One(10),
            quadrature: None,
            tolerance: None,
            max_rank: None,
            method: Method::Quadrature,
        },
        reference: ReferenceSpec::Uniform {},
        controller: ControllerSpec::new(0.2, 0.1, vec![0.5, 0.5]),
    }
}

fn spec_6d() -> Spec {
    let mut s = spec_2d();
    s.domain = DomainSpec {
        lower: vec![0.0, 0.0, 0.0, -1.6, -1.6, -1.6],
        upper: vec![1.0, 1.0, 1.0, 1.6, 1.6, 1.6],
    };
    s.basis.k = PerAxis::One(4);
    s.controller.x0 = vec![0.5; 6];
    s
}

/// The message each named example on the page says it is.
fn expected(name: &str) -> Message {
    match name {
        "state" => Message::State(State {
            session: "arm1".into(),
            agent: 0,
            seq: 7,
            stamp_ns: 1_000_000,
            observation: Observation::Point(vec![0.25, 0.5]),
            velocity: None,
        }),
        "list" => Message::List,
        "sessions" => Message::Sessions(vec![
            SessionSummary {
                session: "arm1".into(),
                dims: 2,
                steps: 7,
                node: "cell-a".into(),
            },
            SessionSummary {
                session: "py".into(),
                dims: 2,
                steps: 300,
                node: "cell-b".into(),
            },
        ]),
        "error" => Message::Error(
            ErrorReply::new(ErrorCode::InvalidState, "coordinate 1 = NaN is not finite")
                .with_field("observation[1]")
                .with_seq(7),
        ),
        "command" => Message::Command(Command {
            session: "arm6".into(),
            agent: 0,
            seq: 7,
            stamp_ns: 1_000_000,
            velocity: vec![0.25, 0.0, 0.0, 0.0, 0.0, -0.25],
            next: vec![0.5, 0.5, 0.5, 0.0, 0.0, 0.0],
            pose: Some(Pose {
                position: [0.5; 3],
                orientation: [1.0, 0.0, 0.0, 0.0],
            }),
            metric: 0.25,
            compute_us: 42,
            acceleration: None,
        }),
        "create_session" => Message::CreateSession(CreateSession {
            session: "arm1".into(),
            spec: spec_2d(),
            orientation: None,
        }),
        "pose_state" => Message::State(State {
            session: "arm6".into(),
            agent: 0,
            seq: 8,
            stamp_ns: 1_010_000,
            observation: Observation::Pose(Pose {
                position: [0.5; 3],
                orientation: [0.0, 1.0, 0.0, 0.0],
            }),
            velocity: None,
        }),
        "stats" => Message::Stats(Stats {
            sessions: 1,
            states: 2,
            commands: 2,
            stages: vec![StageTimes {
                stage: "queue".into(),
                count: 2,
                sum_ns: 41_000,
                max_ns: 24_000,
                buckets: vec![
                    StageBucket {
                        lo_ns: 16_384,
                        hi_ns: 17_408,
                        count: 1,
                    },
                    StageBucket {
                        lo_ns: 23_552,
                        hi_ns: 24_576,
                        count: 1,
                    },
                ],
            }],
            node: "cell-a".into(),
            ..Stats::default()
        }),
        "update_reference" => Message::UpdateReference(UpdateReference {
            session: "arm1".into(),
            reference: ReferenceSpec::Gmm {
                weights: vec![1.0],
                means: vec![vec![0.3, 0.6]],
                covariances: vec![vec![vec![0.01, 0.0], vec![0.0, 0.01]]],
            },
            keep_history: true,
        }),
        "observe_absence" => Message::ObserveAbsence(ObserveAbsence {
            session: "arm1".into(),
            center: vec![0.4, 0.5],
            sigma: vec![0.05, 0.05],
            p_detect: 0.9,
        }),
        _ => panic!("README example {name:?} has no expected message in this test"),
    }
}

/// The examples marked `<!-- KIND: name -->`, by name: a JSON block's line, or a bincode
/// block's hex (the leading two-digit hex words of each indented line; the rest is comment).
fn examples(kind: &str) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let tag = format!("<!-- {kind}: ");
    for (at, _) in README.match_indices(&tag) {
        let rest = &README[at + tag.len()..];
        let end = rest.find(" -->").expect("marker without -->");
        let name = rest[..end].to_string();
        let mut lines = rest[end..]
            .lines()
            .skip(1)
            .skip_while(|l| l.trim().is_empty());
        let bytes = if kind.starts_with("json") {
            assert_eq!(
                lines.next(),
                Some("```json"),
                "{kind} {name}: no ```json block"
            );
            let text: Vec<&str> = lines.take_while(|l| *l != "```").collect();
            assert_eq!(text.len(), 1, "{kind} {name}: one payload, one line");
            text[0].as_bytes().to_vec()
        } else {
            let block: Vec<&str> = lines.take_while(|l| l.starts_with("    ")).collect();
            assert!(!block.is_empty(), "{kind} {name}: no indented hex block");
            block
                .iter()
                .flat_map(|l| {
                    l.split_whitespace()
                        .take_while(|w| w.len() == 2 && w.chars().all(|c| c.is_ascii_hexdigit()))
                })
                .map(|w| u8::from_str_radix(w, 16).unwrap())
                .collect()
        };
        assert!(
            out.insert(name.clone(), bytes).is_none(),
            "{kind} {name} twice"
        );
    }
    out
}

fn json_example(name: &str) -> Vec<u8> {
    examples("json-example").remove(name).unwrap()
}

fn bincode_example(name: &str) -> Vec<u8> {
    examples("bincode-example").remove(name).unwrap()
}

fn hex(cell: &str) -> Vec<u8> {
    cell.split_whitespace()
        .map(|w| u8::from_str_radix(w, 16).unwrap_or_else(|_| panic!("{w:?} is not hex")))
        .collect()
}

/// The first code span of a table cell, when the cell starts with one.
fn literal(cell: &str) -> Option<&str> {
    let rest = cell.strip_prefix('`')?;
    Some(&rest[..rest.find('`')?])
}

/// The rows of the table after `<!-- marker -->`, header and separator skipped.
fn table(marker: &str) -> Vec<Vec<String>> {
    let at = README
        .find(&format!("<!-- {marker} -->"))
        .unwrap_or_else(|| panic!("README has no {marker} table"));
    README[at..]
        .lines()
        .skip(1)
        .take_while(|l| l.starts_with('|'))
        .skip(2)
        .map(|l| {
            l.trim()
                .trim_matches('|')
                .split('|')
                .map(|c| c.trim().to_string())
                .collect()
        })
        .collect()
}

fn code_name(code: ErrorCode) -> String {
    serde_json::to_value(code)
        .unwrap()
        .as_str()
        .unwrap()
        .to_string()
}

/// What the daemon answers a payload with: `ok`, or the error code. A state is also checked
/// against a 2D session on [0, 1]^2, as the edge-case table says.
fn outcome(bytes: &[u8], enc: Encoding) -> String {
    let env = match decode(bytes, enc) {
        Ok(env) => env,
        Err(e) => return code_name(ErrorReply::from(&e).code),
    };
    // Whatever decodes re-encodes to bytes that decode to the same message (compared as
    // bytes: a NaN is not equal to itself).
    let written = encode(&env, enc).unwrap();
    assert_eq!(
        encode(&decode(&written, enc).unwrap(), enc).unwrap(),
        written
    );
    if let Message::State(s) = &env.message {
        let create = CreateSession {
            session: "a".into(),
            spec: spec_2d(),
            orientation: None,
        };
        let checked = check_create(&create, &Limits::default()).unwrap();
        if let Err(e) = check_state(s, &checked.spec.domain, None) {
            return code_name(e.code);
        }
    }
    "ok".into()
}

fn replace_once(bytes: &[u8], from: &[u8], to: &[u8]) -> Vec<u8> {
    let hits: Vec<usize> = (0..=bytes.len() - from.len())
        .filter(|&i| &bytes[i..i + from.len()] == from)
        .collect();
    assert_eq!(hits.len(), 1, "{from:02x?} must occur once");
    let mut out = bytes[..hits[0]].to_vec();
    out.extend_from_slice(to);
    out.extend_from_slice(&bytes[hits[0] + from.len()..]);
    out
}

fn bincode_string(s: &str) -> Vec<u8> {
    let mut out = (s.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(s.as_bytes());
    out
}

/// Payloads the table describes in words rather than spells out.
/// The create example in bincode, its spec's JSON text with `from` replaced by `to`.
fn create_with_spec_text(from: &[u8], to: &[u8]) -> Vec<u8> {
    let Message::CreateSession(c) = expected("create_session") else {
        unreachable!()
    };
    let build = |spec: &[u8]| {
        let mut b = vec![2, 0, 0, 0, 0, 0];
        b.extend(bincode_string("arm1"));
        b.extend(bincode_string(std::str::from_utf8(spec).unwrap()));
        b.push(0);
        b
    };
    let spec = serde_json::to_string(&c.spec).unwrap();
    // Built by hand, the create request is what the encoder writes...
    let env = Envelope::new(Message::CreateSession(c));
    assert_eq!(
        build(spec.as_bytes()),
        encode(&env, Encoding::Bincode).unwrap()
    );
    // ...so the same bytes with `to` for `from` differ in that alone.
    build(&replace_once(spec.as_bytes(), from, to))
}

fn described(id: &str, enc: Encoding) -> Vec<u8> {
    let text = |s: &[u8]| String::from_utf8(s.to_vec()).unwrap();
    let create = text(&json_example("create_session"));
    let padded = |len: usize| {
        let mut b = json_example("list");
        b.resize(len, b' ');
        b
    };
    match (id, enc) {
        ("empty", _) => vec![],
        ("duplicate-key-in-spec", Encoding::Json) => {
            replace_once(create.as_bytes(), br#""k":10"#, br#""k":10,"k":12"#)
        }
        ("duplicate-key-in-spec", Encoding::Bincode) => {
            create_with_spec_text(br#""k":10"#, br#""k":10,"k":12"#)
        }
        ("unknown-field-uniform", Encoding::Json) => replace_once(
            create.as_bytes(),
            br#""kind":"uniform""#,
            br#""kind":"uniform","weights":[1.0]"#,
        ),
        ("unknown-field-uniform", Encoding::Bincode) => create_with_spec_text(
            br#""kind":"uniform""#,
            br#""kind":"uniform","weights":[1.0]"#,
        ),
        ("byte-order-mark", Encoding::Json) => {
            [&[0xef, 0xbb, 0xbf][..], &json_example("list")].concat()
        }
        ("orientation-absent", Encoding::Json) => {
            replace_once(create.as_bytes(), br#","orientation":null"#, b"")
        }
        ("pose-absent", Encoding::Json) => replace_once(
            &json_example("command"),
            br#""pose":{"position":[0.5,0.5,0.5],"orientation":[1.0,0.0,0.0,0.0]},"#,
            b"",
        ),
        ("bad-utf8", Encoding::Json) => [
            &br#"{"version":2,"message":{"info":{"session":""#[..],
            &[0xff],
            br#""}}}"#,
        ]
        .concat(),
        ("nan", Encoding::Bincode) => replace_once(
            &bincode_example("state"),
            &0.25f64.to_le_bytes(),
            &f64::NAN.to_le_bytes(),
        ),
        ("infinity", Encoding::Bincode) => replace_once(
            &bincode_example("state"),
            &0.25f64.to_le_bytes(),
            &f64::INFINITY.to_le_bytes(),
        ),
        ("observation-unknown", Encoding::Bincode) => {
            let mut b = bincode_example("state");
            let at = 2 + 4 + 8 + "arm1".len() + 4 + 8 + 8;
            assert_eq!(
                b[at..at + 4],
                [0, 0, 0, 0],
                "observation variant of the example"
            );
            b[at] = 2;
            b
        }
        ("other-encoding", Encoding::Json) => bincode_example("list"),
        ("other-encoding", Encoding::Bincode) => json_example("list"),
        ("at-limit", Encoding::Json) => padded(MAX_MESSAGE_BYTES),
        ("oversize", _) => padded(MAX_MESSAGE_BYTES + 1),
        _ => panic!("edge case {id:?} in {enc:?} is described but this test cannot build it"),
    }
}

#[test]
fn every_marker_on_the_page_is_one_this_test_reads() {
    for (at, _) in README.match_indices("<!--") {
        let inner = README[at + 4..].trim_start();
        assert!(
            MARKERS.iter().any(|m| inner.starts_with(m)),
            "unknown README marker at byte {at}: {}",
            README[at..].chars().take(40).collect::<String>()
        );
    }
}

#[test]
fn every_example_is_what_the_encoder_writes() {
    let json = examples("json-example");
    let bin = examples("bincode-example");
    // The page shows these; losing one would be losing an answer a client needed.
    for name in [
        "state",
        "list",
        "sessions",
        "error",
        "command",
        "create_session",
        "pose_state",
        "stats",
    ] {
        assert!(json.contains_key(name), "no JSON example {name}");
    }
    for name in ["state", "list", "sessions", "error", "command"] {
        assert!(bin.contains_key(name), "no bincode example {name}");
    }
    for (examples, enc) in [(&json, Encoding::Json), (&bin, Encoding::Bincode)] {
        for (name, bytes) in examples {
            let env = Envelope::new(expected(name));
            assert_eq!(
                decode(bytes, enc).as_ref(),
                Ok(&env),
                "{enc:?} example {name} does not decode to its message"
            );
            let written = encode(&env, enc).unwrap();
            assert!(
                written == *bytes,
                "{enc:?} example {name} is not what the encoder writes:\n{}",
                match enc {
                    Encoding::Json => String::from_utf8_lossy(&written).into_owned(),
                    Encoding::Bincode => format!("{written:02x?}"),
                }
            );
        }
    }
    // Hand-written inputs decode to the same message, though they are not the encoder's form.
    let inputs = examples("json-input");
    assert!(inputs.contains_key("create_session"));
    for (name, bytes) in &inputs {
        assert_eq!(
            decode(bytes, Encoding::Json),
            Ok(Envelope::new(expected(name))),
            "JSON input {name}"
        );
        assert_ne!(
            Some(bytes),
            json.get(name),
            "input {name} is the canonical form"
        );
    }
}

#[test]
fn the_error_example_is_what_the_daemon_says_of_a_nan() {
    let Message::Error(example) = expected("error") else {
        unreachable!()
    };
    let checked = check_create(
        &CreateSession {
            session: "arm1".into(),
            spec: spec_2d(),
            orientation: None,
        },
        &Limits::default(),
    )
    .unwrap();
    let nan = State {
        session: "arm1".into(),
        agent: 0,
        seq: 7,
        stamp_ns: 0,
        observation: Observation::Point(vec![0.25, f64::NAN]),
        velocity: None,
    };
    assert_eq!(check_state(&nan, &checked.spec.domain, None), Err(example));
}

#[test]
fn the_pose_example_maps_to_the_point_the_page_states() {
    let at = README.find("<!-- pose-point -->").unwrap();
    let after = &README[at..];
    let stated: Vec<f64> =
        serde_json::from_str(literal(&after[after.find('`').unwrap()..]).unwrap()).unwrap();
    let create = CreateSession {
        session: "arm6".into(),
        spec: spec_6d(),
        orientation: Some(Orientation {
            first_dim: 3,
            base: [1.0, 0.0, 0.0, 0.0],
        }),
    };
    let checked = check_create(&create, &Limits::default()).unwrap();
    let Message::State(state) = decode(&json_example("pose_state"), Encoding::Json)
        .unwrap()
        .message
    else {
        panic!("the pose example is not a state")
    };
    let point = check_state(&state, &checked.spec.domain, checked.orientation.as_ref()).unwrap();
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&point), bits(&stated), "{point:?}");
    // The half-angle log: a rotation of pi about x is pi/2 along x, as the page says.
    assert_eq!(point[3], std::f64::consts::FRAC_PI_2);
    assert!(README.contains("`[1.5708, 0, 0]`"));
    // first_dim other than 3 is refused, naming the field.
    for first_dim in [0, 2, 4] {
        let mut bad = create.clone();
        bad.orientation = Some(Orientation {
            first_dim,
            base: [1.0, 0.0, 0.0, 0.0],
        });
        let e = check_create(&bad, &Limits::default()).unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::InvalidSpec, Some("orientation"))
        );
    }
}

#[test]
fn every_edge_case_gets_the_outcome_the_page_states() {
    let rows = table("edge-cases");
    let mut ids = Vec::new();
    let mut wrong = Vec::new();
    for row in &rows {
        assert_eq!(row.len(), 5, "edge-case row {row:?}");
        let id = literal(&row[0]).expect("case id in backticks");
        ids.push(id.to_string());
        let mut json_env = None;
        for (payload, stated, enc) in [
            (&row[1], &row[2], Encoding::Json),
            (&row[3], &row[4], Encoding::Bincode),
        ] {
            if payload == "—" {
                assert_eq!(stated, "—", "{id}: no payload but an outcome in {enc:?}");
                continue;
            }
            let bytes = match (literal(payload), enc) {
                (Some(text), Encoding::Json) => text.as_bytes().to_vec(),
                (Some(text), Encoding::Bincode) => hex(text),
                (None, _) if payload.starts_with("the same message") => {
                    let env: &Envelope = json_env.as_ref().expect("the same message as what?");
                    encode(env, enc).unwrap()
                }
                (None, _) => described(id, enc),
            };
            if enc == Encoding::Json {
                json_env = decode(&bytes, enc).ok();
            }
            let stated = literal(stated).unwrap_or_else(|| panic!("{id}: outcome {stated:?}"));
            let got = outcome(&bytes, enc);
            if got != stated {
                wrong.push(format!(
                    "{id} in {enc:?}: the page says {stated}, the code {got}"
                ));
            }
        }
    }
    assert!(wrong.is_empty(), "edge cases:\n{}", wrong.join("\n"));
    // The cases issue 18 asked the page to answer stay on it.
    for id in [
        "version-1",
        "version-missing",
        "integer-as-float",
        "u64-max",
        "u64-over",
        "duplicate-key",
        "optional-null",
        "optional-absent",
        "orientation-absent",
        "list-null",
        "nan",
        "trailing",
        "unknown-field",
        "unknown-message",
        "observation-unknown",
        "oversize",
    ] {
        assert!(
            ids.iter().any(|i| i == id),
            "edge case {id} is not on the page"
        );
    }
    // Outcomes that say more than `ok`: integers exact, floats read as the double they name.
    let row = |id: &str| {
        let r = rows.iter().find(|r| literal(&r[0]) == Some(id)).unwrap();
        literal(&r[1]).unwrap().as_bytes().to_vec()
    };
    let state = |id: &str| match decode(&row(id), Encoding::Json).unwrap().message {
        Message::State(s) => s,
        m => panic!("{id}: {m:?}"),
    };
    for (id, seq) in [("u64-max", u64::MAX), ("u64-over-2^53", (1 << 53) + 1)] {
        assert_eq!(state(id).seq, seq, "{id}");
        let env = decode(&row(id), Encoding::Json).unwrap();
        assert_eq!(encode(&env, Encoding::Json).unwrap(), row(id), "{id}");
    }
    assert_eq!(state("u64-max").agent, u32::MAX);
    let point = |id: &str| match state(id).observation {
        Observation::Point(p) => p.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        o => panic!("{o:?}"),
    };
    assert_eq!(
        point("float-as-integer"),
        [1.0f64.to_bits(), 0.0f64.to_bits()]
    );
    assert_eq!(
        point("float-exponent"),
        [0.5f64.to_bits(), 0.25f64.to_bits()]
    );
    assert_eq!(
        point("negative-zero"),
        [(-0.0f64).to_bits(), 0.5f64.to_bits()]
    );
    assert_eq!(
        decode(&row("whitespace"), Encoding::Json).unwrap().message,
        Message::List
    );
}

#[test]
fn the_encodings_table_is_what_from_mime_does() {
    let rows = table("encodings");
    assert!(rows.len() >= 6);
    for row in rows {
        let mime = literal(&row[0]).expect("encoding in backticks");
        let stated = match row[1].as_str() {
            "JSON" => Some(Encoding::Json),
            "bincode" => Some(Encoding::Bincode),
            "refused" => None,
            other => panic!("{mime}: outcome {other:?}"),
        };
        assert_eq!(Encoding::from_mime(mime), stated, "{mime}");
    }
    // What the daemon sends is what it reads.
    for enc in [Encoding::Json, Encoding::Bincode] {
        assert_eq!(Encoding::from_mime(enc.mime()), Some(enc));
    }
}

/// The README's Python line has its install beside it, pinned to the Zenoh the daemon is
/// built with, and the client says what to install when the binding is missing.
#[test]
fn the_readme_python_line_says_what_to_install() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let line = "python3 examples/python/client.py --session py --steps 300";
    let install = "pip install -r examples/python/requirements.txt";
    let at = WORKSPACE_README
        .find(line)
        .expect("the README's Python line");
    let block_start = WORKSPACE_README[..at].rfind("```").unwrap();
    assert!(
        WORKSPACE_README[block_start..at].contains(install),
        "the install must come before the Python line, in the same block"
    );
    let lock = std::fs::read_to_string(root.join("Cargo.lock")).unwrap();
    let zenoh = lock
        .split("[[package]]")
        .find(|p| p.contains("\nname = \"zenoh\"\n"))
        .and_then(|p| p.lines().find_map(|l| l.strip_prefix("version = \"")))
        .map(|v| v.trim_end_matches('"'))
        .expect("zenoh in Cargo.lock");
    let reqs = std::fs::read_to_string(root.join("examples/python/requirements.txt")).unwrap();
    assert!(
        reqs.lines()
            .any(|l| l.trim() == format!("eclipse-zenoh=={zenoh}")),
        "requirements.txt must pin eclipse-zenoh=={zenoh}, the daemon's Zenoh"
    );
    // Without the binding (blocked here, whether or not it is installed): a sentence, no
    // traceback.
    let dir = root.join("examples/python");
    let script = dir.join("client.py");
    let run = format!(
        "import runpy, sys; sys.modules['zenoh'] = None; sys.path.insert(0, {dir:?}); \
         sys.argv = [{script:?}, '--session', 'py', '--steps', '300']; \
         runpy.run_path({script:?}, run_name='__main__')"
    );
    let Ok(out) = Process::new("python3").args(["-c", &run]).output() else {
        eprintln!("python3 not found: the client's message is not checked");
        return;
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(!stderr.contains("Traceback"), "{stderr}");
    assert!(stderr.contains(install), "{stderr}");
}
