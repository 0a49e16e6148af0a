//! The two readers of the `replay --mcap` tests (`mcap_export.rs`): the `mcap` crate, and
//! `scripts/mcap_check.py` (Python's `mcap`; CDR by Cyclone DDS and by `mcap_ros2` from the
//! schema's text), each checked against what a channel should hold ([`Expected`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use ergodic_protocol::Pose;
use ergodic_protocol::ros::{Float64, PointStamped, PoseStamped, TwistStamped, from_cdr};
use serde_json::{Value, json};

use crate::common::ok;

/// What one channel should hold: its topic and types, and per message the log and publish
/// times and the message as ROS-shaped JSON (the fields of the ROS type, as
/// `scripts/mcap_check.py` prints them), its angular velocity left out for a pose session's
/// twist (checked on its own, [`rotates`]).
pub struct Expected {
    pub topic: String,
    pub schema: &'static str,
    pub schema_encoding: &'static str,
    pub encoding: &'static str,
    pub messages: Vec<(u64, u64, Value)>,
}

pub fn header(stamp_ns: u64, frame: &str) -> Value {
    json!({"stamp": {"sec": stamp_ns / 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000},
           "frame_id": frame})
}

pub fn xyz(v: &[f64]) -> Value {
    json!({"x": v[0], "y": v[1], "z": v[2]})
}

pub fn pose_json(stamp: u64, frame: &str, p: &Pose) -> Value {
    let [w, x, y, z] = p.orientation;
    json!({"header": header(stamp, frame), "pose": {"position": xyz(&p.position),
           "orientation": {"x": x, "y": y, "z": z, "w": w}}})
}

/// Equal JSON, floats by their bits.
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) if x.is_f64() || y.is_f64() => {
            x.as_f64().unwrap().to_bits() == y.as_f64().unwrap().to_bits()
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

/// Whether `v` is what `schema` allows, for the keywords the export's JSON Schemas use
/// (`type`, `properties`, `required`, `additionalProperties: false`, `items`, `minItems`,
/// `maxItems`, `minimum`); an unknown keyword fails, so that none goes unchecked.
fn conforms(schema: &Value, v: &Value) -> Result<(), String> {
    let s = schema.as_object().ok_or("a schema is an object")?;
    for (k, rule) in s {
        let ok = match k.as_str() {
            "$schema" | "title" | "description" => true,
            "type" => match rule.as_str().unwrap() {
                "object" => v.is_object(),
                "array" => v.is_array(),
                "string" => v.is_string(),
                "number" => v.is_number(),
                "integer" => v.is_u64() || v.is_i64(),
                "null" => v.is_null(),
                t => return Err(format!("type {t}")),
            },
            "minimum" => v.as_f64().is_some_and(|x| x >= rule.as_f64().unwrap()),
            "minItems" => v
                .as_array()
                .is_some_and(|a| a.len() as u64 >= rule.as_u64().unwrap()),
            "maxItems" => v
                .as_array()
                .is_some_and(|a| a.len() as u64 <= rule.as_u64().unwrap()),
            "items" => {
                for x in v.as_array().into_iter().flatten() {
                    conforms(rule, x)?;
                }
                true
            }
            "required" => rule
                .as_array()
                .unwrap()
                .iter()
                .all(|name| v.get(name.as_str().unwrap()).is_some()),
            "properties" => {
                for (name, x) in v.as_object().into_iter().flatten() {
                    if let Some(p) = rule.get(name) {
                        conforms(p, x).map_err(|e| format!("{name}: {e}"))?;
                    }
                }
                true
            }
            "additionalProperties" => {
                let known = s["properties"].as_object().unwrap();
                rule == &Value::Bool(false)
                    && v.as_object()
                        .is_some_and(|o| o.keys().all(|k| known.contains_key(k)))
            }
            other => return Err(format!("unchecked keyword {other}")),
        };
        if !ok {
            return Err(format!("{k} {rule} refuses it"));
        }
    }
    Ok(())
}

/// A CDR message decoded by the protocol crate, as ROS-shaped JSON.
fn decode(schema: &str, data: &[u8]) -> Value {
    let h = |h: &ergodic_protocol::ros::Header| json!({"stamp": {"sec": h.stamp.sec, "nanosec": h.stamp.nanosec}, "frame_id": h.frame_id});
    match schema {
        "geometry_msgs/msg/PoseStamped" => {
            let m: PoseStamped = from_cdr(data).unwrap();
            let [x, y, z, w] = m.orientation_xyzw;
            json!({"header": h(&m.header), "pose": {"position": xyz(&m.position),
                   "orientation": {"x": x, "y": y, "z": z, "w": w}}})
        }
        "geometry_msgs/msg/PointStamped" => {
            let m: PointStamped = from_cdr(data).unwrap();
            json!({"header": h(&m.header), "point": xyz(&m.point)})
        }
        "geometry_msgs/msg/TwistStamped" => {
            let m: TwistStamped = from_cdr(data).unwrap();
            json!({"header": h(&m.header), "twist": {"linear": xyz(&m.linear), "angular": xyz(&m.angular)}})
        }
        "std_msgs/msg/Float64" => json!({"data": from_cdr::<Float64>(data).unwrap().data}),
        _ => serde_json::from_slice(data).unwrap(),
    }
}

fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

fn wxyz(v: &Value) -> [f64; 4] {
    let o = &v["pose"]["orientation"];
    let f = |k: &str| o[k].as_f64().unwrap();
    let n = (f("w").powi(2) + f("x").powi(2) + f("y").powi(2) + f("z").powi(2)).sqrt();
    [f("w") / n, f("x") / n, f("y") / n, f("z") / n]
}

/// Whether turning at `angular` (base frame) for `dt` takes the state's orientation to the
/// command's, within 1e-9 (q and -q alike).
fn rotates(angular: &Value, dt: f64, state: &Value, command: &Value) -> bool {
    let w: Vec<f64> = ["x", "y", "z"]
        .iter()
        .map(|k| angular[k].as_f64().unwrap())
        .collect();
    let norm = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let half = norm * dt / 2.0;
    let s = if norm > 0.0 {
        half.sin() / norm
    } else {
        dt / 2.0
    };
    let turn = [half.cos(), w[0] * s, w[1] * s, w[2] * s];
    let got = qmul(turn, wxyz(state));
    let want = wxyz(command);
    let d = |sign: f64| {
        got.iter()
            .zip(want)
            .map(|(g, w)| (g - sign * w).abs())
            .fold(0.0, f64::max)
    };
    d(1.0).min(d(-1.0)) < 1e-9
}

/// Reads `file` with the `mcap` crate and checks it against `want`.
pub fn check_with_rust(file: &Path, want: &[Expected], dt: f64) {
    let bytes = std::fs::read(file).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    let stats = summary.stats.as_ref().expect("statistics in the summary");
    assert_eq!(stats.channel_count as usize, want.len());
    assert_eq!(summary.channels.len(), want.len());
    let total: usize = want.iter().map(|w| w.messages.len()).sum();
    assert_eq!(stats.message_count as usize, total);
    let mut got: BTreeMap<String, Vec<mcap::Message>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        got.entry(m.channel.topic.clone()).or_default().push(m);
    }
    assert_eq!(
        got.len(),
        want.len(),
        "{:?}",
        got.keys().collect::<Vec<_>>()
    );
    let mut decoded: BTreeMap<&str, Vec<Value>> = BTreeMap::new();
    for w in want {
        let msgs = &got[&w.topic];
        let ch = &msgs[0].channel;
        let schema = ch.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            (w.schema, w.schema_encoding),
            "{}",
            w.topic
        );
        assert_eq!(ch.message_encoding, w.encoding, "{}", w.topic);
        assert_eq!(
            stats.channel_message_counts[&ch.id] as usize,
            w.messages.len(),
            "{}",
            w.topic
        );
        assert_eq!(msgs.len(), w.messages.len(), "{}", w.topic);
        if w.schema_encoding == "ros2msg" {
            assert!(
                !schema.data.is_empty(),
                "{}: an empty ros2msg schema",
                w.topic
            );
        }
        let json_schema: Option<Value> = (w.schema_encoding == "jsonschema")
            .then(|| serde_json::from_slice(&schema.data).unwrap());
        if let Some(s) = &json_schema {
            assert_eq!(s["title"], w.schema, "{}", w.topic);
        }
        for (n, (m, (log, publish, value))) in msgs.iter().zip(&w.messages).enumerate() {
            let at = format!("{} message {}", w.topic, n + 1);
            assert_eq!(m.sequence as usize, n + 1, "{at}: sequences count from 1");
            assert_eq!((m.log_time, m.publish_time), (*log, *publish), "{at}");
            let mut v = decode(w.schema, &m.data);
            if let Some(s) = &json_schema {
                conforms(s, &v).unwrap_or_else(|e| panic!("{at}: {e}: {v}"));
            }
            decoded.entry(&w.topic).or_default().push(v.clone());
            if !value["twist"].is_null() && value["twist"].get("angular").is_none() {
                v["twist"].as_object_mut().unwrap().remove("angular");
            }
            assert!(same(&v, value), "{at}: got {v}, the recording says {value}");
        }
    }
    // A pose session's angular velocity turns each state's orientation into its command's.
    if want[0].schema == "geometry_msgs/msg/PoseStamped" {
        let (states, commands) = (
            &decoded[want[0].topic.as_str()],
            &decoded[want[1].topic.as_str()],
        );
        let twists = &decoded[want[2].topic.as_str()];
        let mut turning = 0;
        for (i, t) in twists.iter().enumerate() {
            let angular = &t["twist"]["angular"];
            assert!(
                rotates(angular, dt, &states[i], &commands[i]),
                "twist {}: {t}",
                i + 1
            );
            turning += usize::from(angular["x"].as_f64().unwrap() != 0.0);
        }
        assert!(
            turning > twists.len() / 2,
            "the session barely turns: {turning}"
        );
    }
}

/// A Python with `mcap`, `mcap_ros2` and `cyclonedds` (installed into target/python-mcap from
/// scripts/mcap-requirements.txt when missing, once for all the tests): its extra
/// environment, or `None` when they cannot be installed (which fails the test under `CI=true`).
pub fn python_with_mcap() -> Option<Vec<(String, String)>> {
    static PYTHON: OnceLock<Option<Vec<(String, String)>>> = OnceLock::new();
    let env = PYTHON.get_or_init(|| {
        let has = |env: &[(String, String)]| {
            Command::new("python3")
                .args(["-c", "import mcap, mcap_ros2, cyclonedds"])
                .envs(env.iter().cloned())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        };
        if has(&[]) {
            return Some(vec![]);
        }
        let target = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .parent()
            .unwrap()
            .join("python-mcap");
        let env = vec![(
            "PYTHONPATH".to_string(),
            target.to_string_lossy().into_owned(),
        )];
        if has(&env) {
            return Some(env);
        }
        let st = Command::new("python3")
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
            ])
            .args(["--root-user-action=ignore", "--target"])
            .arg(&target)
            .arg("-r")
            .arg(workspace().join("scripts/mcap-requirements.txt"))
            .status();
        if st.is_ok_and(|s| s.success()) && has(&env) {
            return Some(env);
        }
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "pip could not install scripts/mcap-requirements.txt into {}",
            target.display()
        );
        eprintln!("skipped: pip could not install scripts/mcap-requirements.txt");
        None
    });
    env.clone()
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// Reads `file` with scripts/mcap_check.py and checks its summary against `want`.
pub fn check_with_python(file: &Path, want: &[Expected], env: &[(String, String)]) {
    let out = Command::new("python3")
        .arg(workspace().join("scripts/mcap_check.py"))
        .arg(file)
        .envs(env.iter().cloned())
        .output()
        .unwrap();
    let v: Value = serde_json::from_str(&ok(out)).unwrap();
    let total: usize = want.iter().map(|w| w.messages.len()).sum();
    assert_eq!(v["statistics"]["message_count"], total);
    assert_eq!(v["statistics"]["channel_count"], want.len());
    let chans = v["channels"].as_array().unwrap();
    assert_eq!(chans.len(), want.len(), "{v}");
    for (c, w) in chans.iter().zip(want) {
        let at = &w.topic;
        assert_eq!(c["topic"], *at);
        assert_eq!(c["schema_name"], w.schema, "{at}");
        assert_eq!(c["schema_encoding"], w.schema_encoding, "{at}");
        assert_eq!(c["message_encoding"], w.encoding, "{at}");
        assert_eq!(c["count"], w.messages.len(), "{at}");
        assert_eq!(c["stats_count"], w.messages.len(), "{at}");
        let (first, last) = (&w.messages[0], w.messages.last().unwrap());
        assert_eq!(c["first_log_time"], first.0, "{at}");
        assert_eq!(c["last_log_time"], last.0, "{at}");
        assert_eq!(c["first_publish_time"], first.1, "{at}");
        assert_eq!(c["last_publish_time"], last.1, "{at}");
        assert_eq!(c["first_sequence"], 1, "{at}");
        assert_eq!(c["sequences_count_from_1"], true, "{at}");
        let mut m = c["message"].clone();
        if first
            .2
            .get("twist")
            .is_some_and(|t| t.get("angular").is_none())
        {
            m["twist"].as_object_mut().unwrap().remove("angular");
        }
        assert!(
            same(&m, &first.2),
            "{at}: Python read {m}, the recording says {}",
            first.2
        );
    }
}
