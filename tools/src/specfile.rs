//! Reading a spec file: TOML syntax, the samples CSV it may name, then validation.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use ergodic_engine::spec::{ReferenceSpec, Spec, ValidSpec};

/// Reads, completes (samples from `file`) and validates a spec.
pub fn load(path: &Path) -> Result<ValidSpec> {
    let spec = load_raw(path)?;
    spec.validate()
        .map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Reads a spec for a daemon: samples read from `file` travel inline (a daemon reads no
/// files), and the spec is validated here first so mistakes show with the file's name.
pub fn load_inline(path: &Path) -> Result<Spec> {
    let mut spec = load_raw(path)?;
    spec.validate()
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    if let ReferenceSpec::Samples { file, .. } = &mut spec.reference {
        *file = None;
    }
    Ok(spec)
}

fn load_raw(path: &Path) -> Result<Spec> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read spec {}", path.display()))?;
    let mut spec = parse_spec(&text).map_err(|e| anyhow!("{}: {}", path.display(), e))?;
    if let ReferenceSpec::Samples {
        file: Some(f),
        samples,
        ..
    } = &mut spec.reference
        && samples.is_none()
    {
        let p = path.parent().unwrap_or(Path::new(".")).join(f.as_str());
        *samples = Some(read_samples(&p).map_err(|e| anyhow!("reference.file = {f:?}: {e:#}"))?);
    }
    Ok(spec)
}

/// A spec's TOML text, parsed but not validated (no file is read).
pub fn parse_spec(text: &str) -> Result<Spec, toml::de::Error> {
    toml::from_str(text)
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
