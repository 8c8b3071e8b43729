//! `mesometry info`: read a model or point-cloud file and summarise it — the quickest way
//! to check that a file is what it should be before measuring with it.
use crate::error::CliError;
use crate::output::{print_json, Context};
use clap::Args;
use mesometry_core::Units;
use mesometry_formats::{read_cloud, read_model_json, CloudReadOptions};
use std::path::PathBuf;

/// Arguments of `mesometry info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// A model JSON (`.json`) or a point cloud (`.xyz`, `.txt`, `.asc`, `.csv`, `.ply`, NIST `.ds`).
    pub file: PathBuf,
    /// Length unit of a point cloud's coordinates: um, mm, m or in.
    #[arg(long, default_value = "um", value_name = "UNIT")]
    pub cloud_units: String,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `mesometry info`.
pub fn run(args: &InfoArgs, _ctx: &Context) -> Result<(), CliError> {
    let units = Units::parse(&args.cloud_units)
        .ok_or_else(|| CliError::Usage(format!("--cloud-units {}: expected um, mm, m or in", args.cloud_units)))?;
    let is_model = args.file.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("json"));
    let summary = if is_model {
        let m = read_model_json(&args.file)?;
        let (lo, hi) = m.mesh.bounds().unwrap_or_default();
        serde_json::json!({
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
            "closed": m.mesh.check_closed().is_closed_and_oriented(),
            "volume_um3": m.mesh.volume(),
            "area_um2": m.mesh.area(),
            "bounds_um": [[lo.x, lo.y, lo.z], [hi.x, hi.y, hi.z]],
        })
    } else {
        let c = read_cloud(&args.file, &CloudReadOptions { unit_scale: units.to_micrometres(), ..Default::default() })?;
        let (lo, hi) = c.bounds().unwrap_or_default();
        serde_json::json!({
            "file": args.file.display().to_string(),
            "kind": "cloud",
            "points": c.len(),
            "normals": c.normals.is_some(),
            "scalars": c.scalars.iter().map(|s| s.name.clone()).collect::<Vec<_>>(),
            "bounds_um": [[lo.x, lo.y, lo.z], [hi.x, hi.y, hi.z]],
        })
    };
    if args.json {
        print_json(&summary);
    } else {
        println!("{}", serde_json::to_string_pretty(&summary).expect("a JSON value serialises"));
    }
    Ok(())
}
