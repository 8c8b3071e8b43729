//! The part recipe (TOML, see `docs/masks.md`): the mask file, its layers and their z
//! ranges, drafts, the unit override and feature naming.
use crate::build::{build_model, BuildOptions, FeatureNaming, LayerSpec};
use crate::dxf::{read_dxf, DxfOptions};
use crate::error::MaskError;
use crate::layout::{MaskLayout, ReadReport};
use mesometry_core::Model;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// One layer of a recipe.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecipeLayer {
    /// The mask layer: a DXF layer name, or a GDSII `layer/datatype` (`1/0`).
    pub layer: String,
    /// More mask layers united into this level.
    #[serde(default)]
    pub also: Vec<String>,
    /// Feature name of the sidewalls (default: `layer`).
    pub name: Option<String>,
    /// Bottom (µm).
    pub bottom: f64,
    /// Top (µm).
    pub top: f64,
    /// Sidewall draft (degrees), default 0.
    #[serde(default)]
    pub draft_deg: f64,
    /// Feature naming: `layer` (default), `loop`, `block`.
    #[serde(default)]
    pub features: FeatureNaming,
}

/// A part recipe.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// The mask file (`.dxf`, `.gds`), relative to the recipe's folder.
    pub mask: PathBuf,
    /// Model name (default: the mask file's stem).
    pub name: Option<String>,
    /// µm per file unit, overriding the file's own (DXF `$INSUNITS`; GDSII database
    /// unit).
    pub unit_um: Option<f64>,
    /// GDSII: the top cell to flatten (default: the only cell no other places).
    pub cell: Option<String>,
    /// DXF: largest gap (µm) closed when chaining pieces (default 0.01).
    pub chain_tolerance_um: Option<f64>,
    /// GDSII: arc recovery (default on).
    #[serde(default)]
    pub arc_recovery: Option<crate::gds::ArcRecovery>,
    /// Chordal tolerance of the tessellation (µm), default 0.05.
    pub chordal_tolerance_um: Option<f64>,
    /// The levels.
    pub layers: Vec<RecipeLayer>,
}

/// What [`build_recipe`] made: the model and what the reader found.
#[derive(Debug, Clone)]
pub struct RecipeResult {
    /// The model.
    pub model: Model,
    /// The reader's report (unit, elements, placements, arcs recovered).
    pub report: ReadReport,
}

/// Reads a recipe file.
pub fn read_recipe(path: &Path) -> Result<Recipe, MaskError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| MaskError::Io { path: name.clone(), message: e.to_string() })?;
    toml::from_str(&text).map_err(|e| MaskError::Recipe { path: name, message: e.to_string() })
}

/// Reads the mask a recipe names (by extension: `.dxf`, `.gds` / `.gdsii` / `.gds2`).
pub fn read_mask(recipe: &Recipe, base: &Path) -> Result<MaskLayout, MaskError> {
    let mask = if recipe.mask.is_absolute() { recipe.mask.clone() } else { base.join(&recipe.mask) };
    let ext = mask.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    match ext.as_str() {
        "dxf" => {
            let mut o = DxfOptions { unit_um: recipe.unit_um, ..Default::default() };
            if let Some(t) = recipe.chain_tolerance_um {
                o.chain_tolerance_um = t;
            }
            read_dxf(&mask, &o)
        }
        "gds" | "gdsii" | "gds2" => {
            let o = crate::gds::GdsOptions {
                unit_um: recipe.unit_um,
                cell: recipe.cell.clone(),
                arc_recovery: recipe.arc_recovery.clone().unwrap_or_default(),
                layers: recipe.layers.iter().flat_map(|l| std::iter::once(l.layer.clone()).chain(l.also.clone())).collect(),
            };
            crate::gds::read_gds(&mask, &o)
        }
        _ => Err(MaskError::Recipe {
            path: mask.display().to_string(),
            message: "a mask is a .dxf or a .gds file".into(),
        }),
    }
}

/// Builds the model a recipe describes; `base` is the folder relative mask paths start
/// from (the recipe's).
///
/// # Example
/// ```
/// use mesometry_mask::recipe::{build_recipe, Recipe};
/// let dir = tempfile::tempdir().unwrap();
/// // A 200 × 100 µm rectangle as a closed LWPOLYLINE (R2000: R12 has neither
/// // LWPOLYLINE nor $INSUNITS).
/// let mut d = dxf::Drawing::new();
/// d.header.version = dxf::enums::AcadVersion::R2000;
/// d.header.default_drawing_units = dxf::enums::Units::Microns;
/// let mut p = dxf::entities::LwPolyline::default();
/// for (x, y) in [(0.0, 0.0), (200.0, 0.0), (200.0, 100.0), (0.0, 100.0)] {
///     p.vertices.push(dxf::LwPolylineVertex { x, y, ..Default::default() });
/// }
/// p.set_is_closed(true);
/// d.add_entity(dxf::entities::Entity::new(dxf::entities::EntityType::LwPolyline(p)));
/// d.save_file(dir.path().join("bar.dxf")).unwrap();
/// let r: Recipe = toml::from_str("mask = 'bar.dxf'\n[[layers]]\nlayer = '0'\nbottom = 0\ntop = 50\n").unwrap();
/// let built = build_recipe(&r, dir.path()).unwrap();
/// assert_eq!(built.model.faces.len(), 6);
/// assert!((built.model.mesh.volume() - 200.0 * 100.0 * 50.0).abs() < 1e-6);
/// ```
pub fn build_recipe(recipe: &Recipe, base: &Path) -> Result<RecipeResult, MaskError> {
    let layout = read_mask(recipe, base)?;
    let layers: Vec<LayerSpec> = recipe
        .layers
        .iter()
        .map(|l| LayerSpec {
            sources: std::iter::once(l.layer.clone()).chain(l.also.clone()).collect(),
            name: l.name.clone(),
            bottom: l.bottom,
            top: l.top,
            draft_deg: l.draft_deg,
            naming: l.features,
        })
        .collect();
    let name = recipe
        .name
        .clone()
        .unwrap_or_else(|| recipe.mask.file_stem().map_or("mask-part".into(), |s| s.to_string_lossy().into_owned()));
    let opts = BuildOptions { name, chordal_tolerance: recipe.chordal_tolerance_um.unwrap_or(0.05) };
    let model = build_model(&layout, &layers, &opts)?;
    Ok(RecipeResult { model, report: layout.report })
}

/// [`read_recipe`] then [`build_recipe`] relative to the recipe's folder.
pub fn build_recipe_file(path: &Path) -> Result<RecipeResult, MaskError> {
    let r = read_recipe(path)?;
    build_recipe(&r, path.parent().unwrap_or(Path::new(".")))
}
