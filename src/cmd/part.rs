//! Which model a command works on: a built-in part with parameter overrides, or a model
//! file — shared by `model` and `simulate`.
use crate::error::CliError;
use clap::ValueEnum;
use mesometry_cad::{calibration_ball, helical_spring, liga_gear, BallParams, GearParams, SpringParams};
use mesometry_core::analysis::{ModelSource, PluginRegistry};
use mesometry_core::Model;
use mesometry_formats::FormatError;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::path::Path;

/// The built-in parts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Part {
    /// The reference paper's 62-tooth LIGA gear (addendum diameter 664 µm, 150 µm thick).
    LigaGear,
    /// The 1/16 in (1587.5 µm) calibration ball.
    Ball,
    /// A helical microspring (swept circle on a NURBS surface, planar end caps).
    Spring,
}

impl Part {
    /// The part's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Part::LigaGear => "liga-gear",
            Part::Ball => "ball",
            Part::Spring => "spring",
        }
    }

    /// Parses a command-line name.
    pub fn from_name(s: &str) -> Option<Part> {
        Part::from_str(s, true).ok()
    }
}

/// A built model with the parameters it was built from (JSON), for truth files and reports.
pub struct BuiltPart {
    /// The model.
    pub model: Model,
    /// The builder parameters after overrides (`null` for a model file).
    pub params: serde_json::Value,
    /// Name: the built-in part's or the model file's path.
    pub name: String,
}

/// Builds a built-in part with its default parameters overridden by `KEY=VALUE` pairs.
pub fn build(part: Part, overrides: &[String]) -> Result<BuiltPart, CliError> {
    let (model, params) = match part {
        Part::LigaGear => {
            let p = with_overrides(GearParams::default(), overrides)?;
            (liga_gear(&p)?, to_json(&p))
        }
        Part::Ball => {
            let p = with_overrides(BallParams::default(), overrides)?;
            (calibration_ball(&p)?, to_json(&p))
        }
        Part::Spring => {
            let p = with_overrides(SpringParams::default(), overrides)?;
            (helical_spring(&p)?, to_json(&p))
        }
    };
    Ok(BuiltPart { model, params, name: part.name().into() })
}

/// A built-in part name, a model JSON path, or a file a registered importer reads
/// (chosen by its extension).
pub fn build_or_load_with(spec: &str, overrides: &[String], registry: &PluginRegistry) -> Result<BuiltPart, CliError> {
    let path = Path::new(spec);
    if Part::from_name(spec).is_none() {
        if let Some(importer) = registry.importer_for(path) {
            if !overrides.is_empty() {
                return Err(CliError::Usage("--param applies to built-in parts, not to a model file".into()));
            }
            let bytes = std::fs::read(path).map_err(|e| CliError::Format(FormatError::io(path, e)))?;
            let model = importer
                .import(&ModelSource { path, bytes: &bytes })
                .map_err(|e| CliError::Usage(format!("{}: {} (model importer '{}')", path.display(), e, importer.name())))?;
            model
                .validate()
                .map_err(|e| CliError::Usage(format!("{}: importer '{}' made an invalid model: {e}", path.display(), importer.name())))?;
            return Ok(BuiltPart { model, params: serde_json::Value::Null, name: spec.into() });
        }
    }
    build_or_load(spec, overrides)
}

/// A built-in part name or a model JSON path.
pub fn build_or_load(spec: &str, overrides: &[String]) -> Result<BuiltPart, CliError> {
    if let Some(part) = Part::from_name(spec) {
        return build(part, overrides);
    }
    let path = Path::new(spec);
    if path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("json")) {
        if !overrides.is_empty() {
            return Err(CliError::Usage("--param applies to built-in parts, not to a model file".into()));
        }
        let model = mesometry_formats::read_model_json(path)?;
        return Ok(BuiltPart { model, params: serde_json::Value::Null, name: spec.into() });
    }
    Err(CliError::Usage(format!(
        "--part {spec}: expected liga-gear, ball, spring or a model file (.json)"
    )))
}

fn to_json<T: Serialize>(p: &T) -> serde_json::Value {
    serde_json::to_value(p).unwrap_or(serde_json::Value::Null)
}

/// Applies `KEY=VALUE` overrides to a parameter struct through its serde form, so every
/// field is settable and an unknown key or a wrongly typed value is reported by name.
pub fn with_overrides<T: Serialize + DeserializeOwned>(defaults: T, overrides: &[String]) -> Result<T, CliError> {
    let mut v = serde_json::to_value(&defaults).map_err(|e| CliError::Internal(e.to_string()))?;
    let obj = v.as_object_mut().ok_or_else(|| CliError::Internal("parameters are not a struct".into()))?;
    let keys: Vec<String> = obj.keys().cloned().collect();
    for o in overrides {
        let (k, val) = o
            .split_once('=')
            .ok_or_else(|| CliError::Usage(format!("--param {o}: expected KEY=VALUE")))?;
        let k = k.trim();
        if !obj.contains_key(k) {
            return Err(CliError::Usage(format!("--param {o}: unknown key '{k}'; valid keys: {}", keys.join(", "))));
        }
        // VALUE is JSON; a bare word that is not JSON is taken as a string.
        let parsed =
            serde_json::from_str(val.trim()).unwrap_or_else(|_| serde_json::Value::String(val.trim().into()));
        obj.insert(k.to_owned(), parsed);
    }
    serde_json::from_value(v).map_err(|e| CliError::Usage(format!("--param: {e}")))
}
