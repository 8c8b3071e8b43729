//! `mesometry info`: read a model or point-cloud file and summarise it — the quickest way
//! to check that a file is what it should be before measuring with it.
use crate::error::CliError;
use crate::output::{print_json, Context};
use clap::Args;
use super::units::{cloud_read_options, cloud_units, model_unit_scale, parse_units};
use mesometry_formats::read_cloud;
use std::path::PathBuf;

/// Arguments of `mesometry info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// A model (`.json`, STEP `.step`/`.stp`, mesh `.stl`/`.obj`/`.gltf`/`.glb`) or a point cloud (`.xyz`, `.txt`, `.asc`, `.csv`, `.ply`, NIST `.ds`,
    /// E57 `.e57`, PCD `.pcd`).
    pub file: PathBuf,
    /// Length unit of a point cloud's coordinates: um, mm, m or in [default: um; E57
    /// files: m, as their specification says].
    #[arg(long, value_name = "UNIT")]
    pub cloud_units: Option<String>,
    /// Length unit of a mesh model file (STL, OBJ; default mm; glTF m). A model JSON is in
    /// µm by definition: only `um` is accepted for it.
    #[arg(long, value_name = "UNIT")]
    pub model_units: Option<String>,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `mesometry info`.
pub fn run(args: &InfoArgs, _ctx: &Context) -> Result<(), CliError> {
    let read_options = cloud_read_options(args.cloud_units.as_deref())?;
    let is_model = args.file.extension().and_then(|e| e.to_str()).is_some_and(|e| {
        ["json", "step", "stp", "stl", "obj", "gltf", "glb"].contains(&e.to_ascii_lowercase().as_str())
    });
    let summary = if is_model {
        let scale = model_unit_scale(&args.file, args.model_units.as_deref())?;
        let ext = args.file.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
        // A STEP file says more than its model: products, instances, shells, what was left out.
        let (m, step) = if ext == "step" || ext == "stp" {
            let (m, r) = mesometry_cad::step::read_step(&args.file)?;
            (m, Some(r))
        } else {
            (super::part::load_model_file(&args.file, scale)?, None)
        };
        let (lo, hi) = m.mesh.bounds().unwrap_or_default();
        let closed = match &step {
            Some(r) => r.closed,
            None => m.mesh.check_closed().is_closed_and_oriented(),
        };
        let mut summary = serde_json::json!({
            "file": args.file.display().to_string(),
            "kind": "model",
            "name": m.name,
            "faces": m.faces.len(),
            "surface_kinds": m.face_kind_counts(),
            "features": m.features.iter().map(|f| serde_json::json!({
                "name": f.name,
                "faces": m.feature_id(&f.name).map_or(0, |id| m.faces_of_feature(id).count()),
                "nominals": f.nominals.iter().map(|n| serde_json::json!({"name": n.name, "value": n.value, "unit": n.unit})).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
            "triangles": m.mesh.triangles.len(),
            "closed": closed,
            "area_um2": m.mesh.area(),
            "bounds_um": [[lo.x, lo.y, lo.z], [hi.x, hi.y, hi.z]],
        });
        // An open model bounds no volume: the field is absent rather than a meaningless number.
        if closed {
            summary["volume_um3"] = serde_json::json!(m.mesh.volume());
        }
        if let Some(r) = &step {
            let solid_kinds = ["MANIFOLD_SOLID_BREP", "BREP_WITH_VOIDS", "FACETED_BREP"];
            let is_solid = |item: &str| solid_kinds.iter().any(|k| item.ends_with(k));
            summary["step"] = serde_json::json!({
                "unit": r.unit,
                "products": r.products,
                "instances": r.instances.iter().map(|i| serde_json::json!({
                    "name": i.name,
                    "item": i.item,
                    "shells": i.shells,
                    "closed": i.closed,
                    "faces": i.faces.len(),
                })).collect::<Vec<_>>(),
                "solids": r.instances.iter().filter(|i| is_solid(&i.item)).count(),
                "shells": r.instances.iter().map(|i| i.shells.len()).sum::<usize>(),
                "open_shells": r.instances.iter().flat_map(|i| &i.shells).filter(|s| s.contains("OPEN_SHELL")).count(),
                "skipped": r.skipped,
                "shells_reoriented": r.shells_reoriented,
                "tessellation_tolerance_um": r.tessellation_tolerance_um,
                "tolerance_raised_for": r.tolerance_raised_for,
            });
        }
        summary
    } else {
        if let Some(u) = &args.model_units {
            parse_units("--model-units", u)?;
        }
        let c = read_cloud(&args.file, &read_options)?;
        let (lo, hi) = c.bounds().unwrap_or_default();
        serde_json::json!({
            "file": args.file.display().to_string(),
            "kind": "cloud",
            "points": c.len(),
            "normals": c.normals.is_some(),
            "scalars": c.scalars.iter().map(|s| s.name.clone()).collect::<Vec<_>>(),
            "bounds_um": [[lo.x, lo.y, lo.z], [hi.x, hi.y, hi.z]],
            "file_units": cloud_units(&args.file, args.cloud_units.as_deref())?.symbol(),
        })
    };
    if args.json {
        print_json(&summary);
    } else {
        println!("{}", serde_json::to_string_pretty(&summary).expect("a JSON value serialises"));
    }
    Ok(())
}
