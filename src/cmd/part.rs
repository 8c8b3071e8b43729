//! Which model a command works on: a built-in part with parameter overrides, or a model
//! file — shared by `model` and `simulate`.
use crate::error::CliError;
use clap::ValueEnum;
use mesometry_cad::{calibration_ball, helical_spring, liga_gear, BallParams, GearParams, SpringParams};
use mesometry_core::analysis::{ModelSource, PluginRegistry};
use mesometry_core::exact::{exact_model_from_mesh, ExactOptions};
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
pub fn build_or_load_with(
    spec: &str,
    overrides: &[String],
    registry: &PluginRegistry,
    model_units: Option<&str>,
) -> Result<BuiltPart, CliError> {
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
    build_or_load_in(spec, overrides, model_units)
}

/// A built-in part name or a model file — model JSON, STEP, or a mesh (STL, OBJ, glTF,
/// GLB) — with the `--model-units` flag (mesh files only; see
/// [`super::units::model_unit_scale`]).
pub fn build_or_load_in(spec: &str, overrides: &[String], model_units: Option<&str>) -> Result<BuiltPart, CliError> {
    let scale = super::units::model_unit_scale(spec, model_units)?;
    if let Some(part) = Part::from_name(spec) {
        return build(part, overrides);
    }
    let path = Path::new(spec);
    if !overrides.is_empty() {
        return Err(CliError::Usage("--param applies to built-in parts, not to a model file".into()));
    }
    let model = load_model_file(path, scale)?;
    Ok(BuiltPart { model, params: serde_json::Value::Null, name: spec.into() })
}

/// How far (µm) a mesh vertex may lie from the exact surface its face is given. A CAD
/// system writes a mesh's vertices ON the exact surfaces, so they are off them only by the
/// file's rounding: 2⁻²⁴ of the coordinates for f32 formats (STL, glTF), a few times that
/// here to leave room for the fit. A looser tolerance would merge the facets of a curved
/// surface the CAD model itself has as facets (the gear's involute flanks) into wrong
/// planes and cylinders: the test `tests/register_stl_gear.rs` shows both.
fn mesh_fit_tolerance(mesh: &mesometry_core::TriMesh) -> f64 {
    let size = mesh.bounds().map_or(0.0, |(lo, hi)| (hi - lo).norm().max(lo.coords.amax()).max(hi.coords.amax()));
    (8.0 * size * f64::from(f32::EPSILON) / 2.0).max(1e-4)
}

/// The model formats [`load_model_file`] reads, by extension.
pub const MODEL_EXTENSIONS: &str = ".json, .step/.stp, .stl, .obj, .gltf/.glb, a part recipe .toml";

/// One layer of a mask layout extruded from z = 0 to `thickness` µm: the
/// `mesometry model --mask FILE --layer L --thickness T [--draft D]` shorthand for a
/// one-layer recipe.
pub fn build_mask_layer(
    mask: &Path,
    layer: &str,
    thickness: f64,
    draft_deg: f64,
) -> Result<mesometry_mask::recipe::RecipeResult, CliError> {
    let recipe = mesometry_mask::recipe::Recipe {
        mask: mask.to_path_buf(),
        name: None,
        unit_um: None,
        cell: None,
        chain_tolerance_um: None,
        arc_recovery: None,
        chordal_tolerance_um: None,
        layers: vec![mesometry_mask::recipe::RecipeLayer {
            layer: layer.to_string(),
            also: Vec::new(),
            name: None,
            bottom: 0.0,
            top: thickness,
            draft_deg,
            features: Default::default(),
        }],
    };
    mesometry_mask::recipe::build_recipe(&recipe, Path::new("")).map_err(|e| CliError::Usage(e.to_string()))
}

/// Reads a model file by its extension. Mesh files (`unit_scale` µm per file unit, else
/// the format's default) are made exact where they can be: triangles merged into planar,
/// cylindrical, conical and spherical faces ([`mesometry_core::exact`]); their features
/// come from a sidecar `FILE.features.json` when there is one, else from the file's groups
/// (OBJ groups, glTF nodes, STL solids) when it has more than one.
pub fn load_model_file(path: &Path, unit_scale: Option<f64>) -> Result<Model, CliError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    match ext.as_str() {
        "json" => Ok(mesometry_formats::read_model_json(path)?),
        "step" | "stp" => Ok(mesometry_cad::step::read_step(path)?.0),
        // A part recipe: the mask layout it names, extruded (docs/masks.md).
        "toml" => Ok(mesometry_mask::recipe::build_recipe_file(path).map_err(|e| CliError::Usage(e.to_string()))?.model),
        "stl" | "obj" | "gltf" | "glb" => {
            let lm = mesometry_formats::mesh::read_mesh(path, &mesometry_formats::mesh::MeshReadOptions { unit_scale })?;
            let sidecar = path.with_extension(format!("{ext}.features.json"));
            let (features, names) = if sidecar.is_file() {
                let labels = mesometry_formats::mesh::read_feature_labels(&sidecar)?;
                (labels.triangle_features(&lm)?, labels.names().to_vec())
            } else if lm.groups.len() > 1 {
                (lm.mesh.face_ids.iter().map(|&g| Some(g)).collect(), lm.groups.clone())
            } else {
                (Vec::new(), Vec::new())
            };
            let name = path.file_stem().map_or("mesh".into(), |s| s.to_string_lossy().into_owned());
            let opts = ExactOptions { tolerance: mesh_fit_tolerance(&lm.mesh), ..Default::default() };
            let (model, _) = exact_model_from_mesh(&lm.mesh, &features, &names, &name, &opts)
                .map_err(|e| CliError::Usage(format!("{}: cannot make exact faces from the mesh: {e}", path.display())))?;
            Ok(model)
        }
        _ => Err(CliError::Usage(format!(
            "{}: expected liga-gear, ball, spring or a model file ({MODEL_EXTENSIONS})",
            path.display()
        ))),
    }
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
