//! Reading a spec file: TOML syntax, the samples CSV it may name, then validation; and the
//! `[[events]]` beside the spec that `ergodic explore` applies (taken out of the file before
//! the spec is read: the spec itself has no such field).

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use ergodic_engine::events::{self, Event, EventSpec};
use ergodic_engine::spec::{BasisSpec, ControllerSpec, DomainSpec, ReferenceSpec, Spec, ValidSpec};
use serde::Deserialize;

/// Reads, completes (samples from `file`) and validates a spec; a file with `[[events]]`
/// is refused (only `ergodic explore` applies them).
pub fn load(path: &Path) -> Result<ValidSpec> {
    checked(path, &load_raw(path)?)
}

/// Validates a spec read from `path` (its errors naming the file) and says what a valid one
/// should still hear about.
fn checked(path: &Path, spec: &Spec) -> Result<ValidSpec> {
    let valid = spec
        .validate()
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    warn(path, "", &spec.reference, &valid);
    Ok(valid)
}

/// What a valid spec should still hear about (quadrature nodes that miss its mixture,
/// samples outside its domain), on stderr; `at` names the part of the file it is about (""
/// for the spec itself), whose reference as written is `reference`.
fn warn(path: &Path, at: &str, reference: &ReferenceSpec, valid: &ValidSpec) {
    let samples = reference.samples_warning(&valid.domain);
    for w in valid.quadrature_warning().into_iter().chain(samples) {
        eprintln!("warning: {}: {at}{w}", path.display());
    }
}

/// Reads a spec and its `[[events]]`, both checked: the events sorted by step (file order
/// among equal steps), every error naming the file and the field (`events[3].sigma[1]`).
pub fn load_with_events(path: &Path) -> Result<(ValidSpec, Vec<Event>)> {
    let (raw, specs) = read_file(path)?;
    let valid = checked(path, &raw)?;
    let events =
        events::validate(&specs, &raw, &valid).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    // An update keeps the run's nodes, which may miss the new mixture as a spec's could.
    for e in &events {
        if let (events::Action::Update { spec, .. }, EventSpec::Update { reference, .. }) =
            (&e.action, &specs[e.index])
        {
            warn(path, &format!("events[{}]: ", e.index), reference, spec);
        }
    }
    Ok((valid, events))
}

/// Reads a spec for a daemon: samples read from `file` travel inline (a daemon reads no
/// files), and the spec is validated here first so mistakes show with the file's name.
pub fn load_inline(path: &Path) -> Result<Spec> {
    let mut spec = load_raw(path)?;
    checked(path, &spec)?;
    if let ReferenceSpec::Samples { file, .. } = &mut spec.reference {
        *file = None;
    }
    Ok(spec)
}

fn load_raw(path: &Path) -> Result<Spec> {
    let mut spec = parse_spec(&read_text(path)?).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    read_reference_file(dir, &mut spec.reference, "reference")
        .map_err(|e| anyhow!("{}: {e:#}", path.display()))?;
    Ok(spec)
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read spec {}", path.display()))
}

/// The spec and its events as written, with every samples `file` read (relative to the spec).
fn read_file(path: &Path) -> Result<(Spec, Vec<EventSpec>)> {
    let (mut spec, mut events) =
        parse_spec_file(&read_text(path)?).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    read_reference_file(dir, &mut spec.reference, "reference")
        .map_err(|e| anyhow!("{}: {e:#}", path.display()))?;
    for (i, e) in events.iter_mut().enumerate() {
        if let EventSpec::Update { reference, .. } = e {
            read_reference_file(dir, reference, &format!("events[{i}].reference"))
                .map_err(|e| anyhow!("{}: {e:#}", path.display()))?;
        }
    }
    Ok((spec, events))
}

/// Fills a samples reference's points from its `file`, relative to `dir`.
fn read_reference_file(dir: &Path, reference: &mut ReferenceSpec, field: &str) -> Result<()> {
    if let ReferenceSpec::Samples {
        file: Some(f),
        samples,
        ..
    } = reference
        && samples.is_none()
    {
        let p = dir.join(f.as_str());
        *samples = Some(read_samples(&p).map_err(|e| anyhow!("{field}.file = {f:?}: {e:#}"))?);
    }
    Ok(())
}

/// A spec's TOML text, parsed but not validated (no file is read), for the commands that
/// read the spec alone: `[[events]]` are parsed and refused (only `explore` applies them).
pub fn parse_spec(text: &str) -> Result<Spec> {
    let (spec, events) = parse_spec_file(text)?;
    if !events.is_empty() {
        return Err(anyhow!(
            "events: only `ergodic explore` applies [[events]]; this command reads the spec alone"
        ));
    }
    Ok(spec)
}

/// A spec file as written: the spec's four tables and the `[[events]]` array beside them.
/// The spec's fields are named here one by one (so toml's errors keep their line and
/// column); [`SpecFile::split`] names every field of `Spec`, so a field added there fails
/// to compile here instead of being dropped.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    domain: DomainSpec,
    basis: BasisSpec,
    reference: ReferenceSpec,
    controller: ControllerSpec,
    #[serde(default)]
    events: Vec<toml::Value>,
}

impl SpecFile {
    fn split(self) -> (Spec, Vec<toml::Value>) {
        let spec = Spec {
            domain: self.domain,
            basis: self.basis,
            reference: self.reference,
            controller: self.controller,
        };
        (spec, self.events)
    }
}

/// A spec file's text: the spec and its events, each event checked key by key and type by
/// type (an error names `events[3].sigma[1]`), nothing validated against the spec yet.
pub fn parse_spec_file(text: &str) -> Result<(Spec, Vec<EventSpec>)> {
    let file: SpecFile = toml::from_str(text).map_err(|e| anyhow!("{e}"))?;
    let (spec, values) = file.split();
    let events = values
        .iter()
        .enumerate()
        .map(|(i, v)| parse_event(i, v))
        .collect::<Result<Vec<_>>>()?;
    Ok((spec, events))
}

/// One `[[events]]` table, every key and type checked with its name.
fn parse_event(i: usize, v: &toml::Value) -> Result<EventSpec> {
    let at = |k: &str| format!("events[{i}].{k}");
    let table = v
        .as_table()
        .ok_or_else(|| anyhow!("events[{i}] = {}: must be a table ([[events]])", show(v)))?;
    let kind = match table.get("kind") {
        Some(toml::Value::String(k)) => k.as_str(),
        Some(other) => {
            return Err(anyhow!(
                "{} = {}: must be a string",
                at("kind"),
                show(other)
            ));
        }
        None => {
            return Err(anyhow!(
                "{}: missing (\"update\" or \"absence\")",
                at("kind")
            ));
        }
    };
    let allowed: &[&str] = match kind {
        "update" => &["kind", "step", "reference", "keep_history"],
        "absence" => &["kind", "step", "center", "sigma", "p_detect"],
        other => {
            return Err(anyhow!(
                "{} = {other:?}: must be \"update\" or \"absence\"",
                at("kind")
            ));
        }
    };
    if let Some(k) = table.keys().find(|k| !allowed.contains(&k.as_str())) {
        return Err(anyhow!(
            "{}: unknown key (an {kind} event has {})",
            at(k),
            allowed.join(", ")
        ));
    }
    let need = |k: &str| table.get(k).ok_or_else(|| anyhow!("{}: missing", at(k)));
    let step = match need("step")? {
        toml::Value::Integer(n) if *n >= 0 => *n as u64,
        other => {
            return Err(anyhow!(
                "{} = {}: must be an integer >= 0",
                at("step"),
                show(other)
            ));
        }
    };
    Ok(match kind {
        "update" => EventSpec::Update {
            step,
            reference: ReferenceSpec::deserialize(need("reference")?.clone())
                .map_err(|e| anyhow!("{}: {}", at("reference"), e.to_string().trim_end()))?,
            keep_history: match table.get("keep_history") {
                None => true,
                Some(toml::Value::Boolean(b)) => *b,
                Some(other) => {
                    return Err(anyhow!(
                        "{} = {}: must be true or false",
                        at("keep_history"),
                        show(other)
                    ));
                }
            },
        },
        _ => EventSpec::Absence {
            step,
            center: numbers(need("center")?, &at("center"))?,
            sigma: numbers(need("sigma")?, &at("sigma"))?,
            p_detect: number(need("p_detect")?, &at("p_detect"))?,
        },
    })
}

/// A TOML value as an error shows it.
fn show(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("{s:?}"),
        toml::Value::Integer(n) => n.to_string(),
        toml::Value::Float(x) => x.to_string(),
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::Datetime(d) => d.to_string(),
        toml::Value::Array(_) => "an array".into(),
        toml::Value::Table(_) => "a table".into(),
    }
}

fn number(v: &toml::Value, field: &str) -> Result<f64> {
    match v {
        toml::Value::Float(x) => Ok(*x),
        toml::Value::Integer(n) => Ok(*n as f64),
        other => Err(anyhow!("{field} = {}: must be a number", show(other))),
    }
}

fn numbers(v: &toml::Value, field: &str) -> Result<Vec<f64>> {
    let items = v.as_array().ok_or_else(|| {
        anyhow!(
            "{field} = {}: must be an array of numbers, one per axis",
            show(v)
        )
    })?;
    items
        .iter()
        .enumerate()
        .map(|(j, x)| number(x, &format!("{field}[{j}]")))
        .collect()
}

/// A CSV of points, one per row; a first row that does not parse is taken as a header.
pub fn read_samples(path: &Path) -> Result<Vec<Vec<f64>>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read samples file {}", path.display()))?;
    parse_samples(&text, path)
}

/// [`read_samples`] on text already read; `path` names the file in errors.
pub fn parse_samples(text: &str, path: &Path) -> Result<Vec<Vec<f64>>> {
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let parsed: Result<Vec<f64>, _> =
            line.split(',').map(|v| v.trim().parse::<f64>()).collect();
        match parsed {
            Ok(v) => rows.push(v),
            Err(_) if rows.is_empty() && n == 0 => continue, // header
            Err(e) => {
                return Err(anyhow!(
                    "{}: line {}: {e} in {line:?}",
                    path.display(),
                    n + 1
                ));
            }
        }
    }
    if rows.is_empty() {
        return Err(anyhow!("{}: no samples", path.display()));
    }
    Ok(rows)
}
