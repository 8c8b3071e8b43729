//! Mask layers → an exact extruded [`Model`]: the loops of the chosen layers become one
//! [`Profile`], every edge drafted as the layer says and named as the layer says, and the
//! extruder makes the planes, cylinders (cones when drafted) and B-spline walls.
use crate::error::MaskError;
use crate::geom::first_crossing;
use crate::layout::MaskLayout;
use mesometry_cad::{extrude, ExtrudeOptions, Profile, ProfileEdge, ProfileLoop};
use mesometry_core::{Model, Nominal};

/// How the sidewall faces of a layer are named as features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureNaming {
    /// One feature per layer: the layer's name.
    #[default]
    Layer,
    /// One feature per loop: `NAME loop K` (K from 1, in file order).
    Loop,
    /// One feature per DXF block a loop was inserted from (the layer's name for loops
    /// drawn directly).
    Block,
}

/// One mask layer of a part: which loops, which z range, which draft, which names.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerSpec {
    /// Mask layers taken (DXF layer names, GDSII `layer/datatype`): their loops together.
    pub sources: Vec<String>,
    /// Feature name of the layer's sidewalls (default: the first source).
    pub name: Option<String>,
    /// Bottom of the layer (µm).
    pub bottom: f64,
    /// Top of the layer (µm).
    pub top: f64,
    /// Sidewall draft (degrees), positive widening the outline going up (see
    /// [`ProfileEdge::draft_deg`]).
    pub draft_deg: f64,
    /// How sidewall features are named.
    pub naming: FeatureNaming,
}

impl Default for LayerSpec {
    fn default() -> Self {
        LayerSpec { sources: Vec::new(), name: None, bottom: 0.0, top: 150.0, draft_deg: 0.0, naming: FeatureNaming::Layer }
    }
}

/// Options of [`build_model`].
#[derive(Debug, Clone, PartialEq)]
pub struct BuildOptions {
    /// Model name, default `mask-part`.
    pub name: String,
    /// Chordal tolerance of the tessellation (µm), default 0.05 as the built-in gear's.
    pub chordal_tolerance: f64,
}

impl Default for BuildOptions {
    fn default() -> Self {
        BuildOptions { name: "mask-part".into(), chordal_tolerance: 0.05 }
    }
}

/// Builds the extruded model of `layers` of a layout.
///
/// All layers must share one z range (several mask layers may be united into one
/// level); stacked levels are refused ([`MaskError::Unsupported`]) until the extruder
/// can merge a step into one closed solid. Errors name the file and the loops: a layer
/// with no loops, a zero or negative thickness, loops that cross (with their sources),
/// and whatever the extruder rejects.
///
/// # Example
/// ```
/// use mesometry_cad::ProfileSegment;
/// use mesometry_mask::{build_model, BuildOptions, LayerSpec, MaskLayout, MaskLoop};
/// let disk = MaskLoop {
///     layer: "1/0".into(),
///     edges: vec![ProfileSegment::Arc { center: [0.0, 0.0], radius: 50.0, start_angle: 0.0, sweep: std::f64::consts::TAU }],
///     ..Default::default()
/// };
/// let layout = MaskLayout { path: "disk.gds".into(), loops: vec![disk], ..Default::default() };
/// let layer = LayerSpec { sources: vec!["1/0".into()], top: 100.0, ..Default::default() };
/// let model = build_model(&layout, &[layer], &BuildOptions::default()).unwrap();
/// assert_eq!(model.face_kind_counts()["cylinder"], 1);
/// let exact = std::f64::consts::PI * 50.0 * 50.0 * 100.0;
/// let v = model.mesh.volume();
/// // The mesh is the inscribed polygon of sagitta ≤ 0.05 µm: (4/3)·0.05/50 = 1.3e-3 short.
/// assert!((v - exact).abs() < 1.5e-3 * exact, "{v} vs {exact}");
/// ```
pub fn build_model(layout: &MaskLayout, layers: &[LayerSpec], opts: &BuildOptions) -> Result<Model, MaskError> {
    let path = &layout.path;
    let recipe_err = |message: String| MaskError::Recipe { path: path.clone(), message };
    if layers.is_empty() {
        return Err(recipe_err("no layers chosen".into()));
    }
    for l in layers {
        let what = l.sources.join(", ");
        if !(l.bottom.is_finite() && l.top.is_finite()) || l.top <= l.bottom {
            return Err(recipe_err(format!(
                "layer {what}: z range bottom {} µm to top {} µm has no thickness (top must be above bottom)",
                l.bottom, l.top
            )));
        }
        if !l.draft_deg.is_finite() {
            return Err(recipe_err(format!("layer {what}: draft {} is not a number", l.draft_deg)));
        }
    }
    let (zb, zt) = (layers[0].bottom, layers[0].top);
    if let Some(l) = layers.iter().find(|l| l.bottom != zb || l.top != zt) {
        return Err(MaskError::Unsupported {
            path: path.clone(),
            location: format!("layer {}", l.sources.join(", ")),
            message: format!(
                "z range {}–{} µm differs from {}–{} µm: stacked multi-level parts are not built yet (the extruder makes one level; merging a step into one closed solid is still to do)",
                l.bottom, l.top, zb, zt
            ),
        });
    }
    let mut loops = Vec::new();
    let mut sources = Vec::new();
    for l in layers {
        let name = l.name.clone().unwrap_or_else(|| l.sources[0].clone());
        let mut k = 0;
        for src in &l.sources {
            let mine: Vec<_> = layout.loops.iter().filter(|m| &m.layer == src).collect();
            if mine.is_empty() {
                return Err(recipe_err(format!(
                    "layer '{src}' has no closed loops in the mask (its layers: {})",
                    layout.layers().join(", ")
                )));
            }
            for m in mine {
                k += 1;
                let feature = match l.naming {
                    FeatureNaming::Layer => name.clone(),
                    FeatureNaming::Loop => format!("{name} loop {k}"),
                    FeatureNaming::Block => m.block.clone().unwrap_or_else(|| name.clone()),
                };
                loops.push(ProfileLoop {
                    edges: m
                        .edges
                        .iter()
                        .map(|s| ProfileEdge::new(s.clone(), Some(&feature)).with_draft(l.draft_deg))
                        .collect(),
                });
                sources.push(format!("{} (layer {src})", m.source));
            }
        }
    }
    // Crossings named by the entities or records they come from (the extruder would
    // report loop indices only).
    let segs: Vec<Vec<_>> = loops.iter().map(|l| l.edges.iter().map(|e| e.segment.clone()).collect()).collect();
    let refs: Vec<&[mesometry_cad::ProfileSegment]> = segs.iter().map(|v| v.as_slice()).collect();
    let extent = layout_extent(&segs);
    if let Some((la, ea, lb, eb)) = first_crossing(&refs, extent) {
        let message = if la == lb {
            format!("the loop crosses or touches itself: its edges {} and {} meet", ea + 1, eb + 1)
        } else {
            format!("edge {} of this loop meets edge {} of {}", ea + 1, eb + 1, sources[lb])
        };
        return Err(MaskError::Malformed { path: path.clone(), location: sources[la].clone(), message });
    }
    let profile = Profile { loops };
    let eo = ExtrudeOptions {
        z_bottom: zb,
        z_top: zt,
        chordal_tolerance: opts.chordal_tolerance,
        name: opts.name.clone(),
        top_feature: Some("top".into()),
        bottom_feature: Some("bottom".into()),
    };
    let context = format!("layers {} from z {zb} to {zt} µm", layers.iter().flat_map(|l| l.sources.clone()).collect::<Vec<_>>().join(", "));
    let mut model = extrude(&profile, &eo).map_err(|source| MaskError::Model { path: path.clone(), context, source })?;
    let nom = |name: &str, value: f64, unit: &str| Nominal { name: name.into(), value, unit: unit.into() };
    for f in &mut model.features {
        match f.name.as_str() {
            "top" => f.nominals.extend([nom("z", zt, "um"), nom("thickness", zt - zb, "um")]),
            "bottom" => f.nominals.extend([nom("z", zb, "um"), nom("thickness", zt - zb, "um")]),
            _ => {
                if let Some(l) = layers.iter().find(|l| f.name.starts_with(l.name.as_deref().unwrap_or(&l.sources[0]))) {
                    f.nominals.push(nom("draft", l.draft_deg, "deg"));
                }
            }
        }
    }
    Ok(model)
}

fn layout_extent(loops: &[Vec<mesometry_cad::ProfileSegment>]) -> f64 {
    let mut m: f64 = 0.0;
    for l in loops {
        for s in l {
            let (a, b) = crate::geom::ends(s);
            m = m.max(a[0].abs()).max(a[1].abs()).max(b[0].abs()).max(b[1].abs());
        }
    }
    m.max(1.0)
}
