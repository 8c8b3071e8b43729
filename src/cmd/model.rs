//! `mesometry model`: build a built-in CAD model, or a part from its mask layout (a
//! recipe, or one layer of a DXF / GDSII file), and write it, or sample its surface.
use crate::error::CliError;
use crate::output::{print_json, Context};
use super::part::{build, Part};
use clap::Args;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_formats::{write_cloud, write_model_json, CloudFormat, CloudWriteOptions};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `mesometry model`.
#[derive(Debug, Args)]
#[command(after_help = "Examples:\n  \
    mesometry model --part liga-gear --out gear.json\n  \
    mesometry model --part liga-gear --param bore_radius=101 --param inner_hub_draft_deg=0.4 --out as-built.json\n  \
    mesometry model --part liga-gear --param 'flank=\"spline\"' --out gear-spline.json\n  \
    mesometry model --part liga-gear --out gear.step\n  \
    mesometry model --part liga-gear --out gear.stl\n  \
    mesometry model --part ball --sample 5 --out ball.ply\n  \
    mesometry model --recipe part.toml --out part.json\n  \
    mesometry model --mask part.gds --layer 1/0 --thickness 150 --out part.json")]
pub struct ModelArgs {
    /// Which built-in part to build (or give --recipe, or --mask).
    #[arg(long, value_enum, required_unless_present_any = ["recipe", "mask"], conflicts_with_all = ["recipe", "mask"])]
    pub part: Option<Part>,
    /// A part recipe (TOML, see docs/masks.md): mask file, layers, z ranges, drafts.
    #[arg(long, conflicts_with = "mask")]
    pub recipe: Option<PathBuf>,
    /// A mask layout (.dxf, .gds) of which one layer is extruded (with --layer, --thickness).
    #[arg(long, requires_all = ["layer", "thickness"])]
    pub mask: Option<PathBuf>,
    /// With --mask: the layer (DXF layer name, GDSII layer/datatype such as 1/0).
    #[arg(long, requires = "mask")]
    pub layer: Option<String>,
    /// With --mask: the thickness (µm); the part stands on z = 0.
    #[arg(long, requires = "mask")]
    pub thickness: Option<f64>,
    /// With --mask: the sidewall draft (degrees, positive widening upwards), default 0.
    #[arg(long, requires = "mask")]
    pub draft: Option<f64>,
    /// Output file: model JSON (`.json`), STEP (`.step`: exact surfaces, mm), a mesh (`.stl`,
    /// `.obj` in mm; `.gltf`, `.glb` in m; one group per feature), or with `--sample` a
    /// point cloud (`.xyz`, `.ply`, `.pcd`, `.e57`).
    #[arg(long)]
    pub out: PathBuf,
    /// Sample the surface every SPACING_UM micrometres (one point per SPACING_UM² of area,
    /// on the exact surfaces, with outward normals) and write the cloud instead of the model.
    #[arg(long, value_name = "SPACING_UM")]
    pub sample: Option<f64>,
    /// Override one builder parameter, KEY=VALUE (VALUE in JSON; repeatable). The keys are
    /// the fields of the part's parameter struct, e.g. `bore_radius`, `thickness`,
    /// `inner_hub_draft_deg`, `web_arms` for the gear; `diameter` for the ball; `turns` for
    /// the spring. An unknown key is an error that lists the valid ones.
    #[arg(long = "param", value_name = "KEY=VALUE")]
    pub params: Vec<String>,
    /// Print a JSON summary (faces per surface kind, features, volume, area, points) on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `mesometry model`.
pub fn run(args: &ModelArgs, ctx: &Context) -> Result<(), CliError> {
    let start = Instant::now();
    // Check everything about the request before doing any work.
    if let Some(s) = args.sample {
        if !(s.is_finite() && s > 0.0) {
            return Err(CliError::Usage(format!("--sample {s}: the spacing must be a positive number of µm")));
        }
        CloudFormat::from_path(&args.out)?;
    } else if !MODEL_OUTPUTS.iter().any(|e| has_extension(&args.out, e)) {
        return Err(CliError::Usage(format!(
            "{}: unsupported model output; write model JSON (.json), STEP (.step, .stp), a mesh (.stl, .obj, \
             .gltf, .glb), or use --sample with a cloud format (.xyz, .ply, .pcd, .e57)",
            args.out.display()
        )));
    }
    let name = match (&args.part, &args.recipe, &args.mask) {
        (Some(p), _, _) => p.name().to_string(),
        (_, Some(r), _) => r.display().to_string(),
        (_, _, Some(m)) => m.display().to_string(),
        _ => return Err(CliError::Usage("give --part, --recipe or --mask".into())),
    };
    if args.part.is_none() && !args.params.is_empty() {
        return Err(CliError::Usage("--param applies to built-in parts, not to a recipe or mask".into()));
    }
    let spinner = ctx.spinner(&format!("building {name}"));
    let mut mask_report = None;
    let model = match (args.part, &args.recipe, &args.mask) {
        (Some(part), _, _) => build(part, &args.params)?.model,
        (_, Some(recipe), _) => {
            let built = mesometry_mask::recipe::build_recipe_file(recipe).map_err(|e| CliError::Usage(e.to_string()))?;
            mask_report = Some(built.report);
            built.model
        }
        (_, _, Some(mask)) => {
            let built = super::part::build_mask_layer(
                mask,
                args.layer.as_deref().unwrap_or_default(),
                args.thickness.unwrap_or_default(),
                args.draft.unwrap_or(0.0),
            )?;
            mask_report = Some(built.report);
            built.model
        }
        _ => unreachable!("checked above"),
    };
    spinner.finish_and_clear();
    let mut summary = serde_json::json!({
        "part": name,
        "out": args.out.display().to_string(),
        "faces": model.faces.len(),
        "surface_kinds": model.face_kind_counts(),
        "features": model.features.iter().map(|f| f.name.clone()).collect::<Vec<_>>(),
        "triangles": model.mesh.triangles.len(),
        "volume_um3": model.mesh.volume(),
        "area_um2": model.mesh.area(),
        "chordal_tolerance_um": model.chordal_tolerance,
    });
    if let Some(r) = &mask_report {
        summary["mask"] = serde_json::json!({
            "unit_um": r.unit_um,
            "unit_source": r.unit_source,
            "elements": r.elements,
            "placements": r.placements,
            "polygons_before_union": r.polygons_before_union,
            "arcs_recovered": r.arcs_recovered,
        });
    }
    match args.sample {
        Some(spacing) => {
            let spinner = ctx.spinner("sampling the surface");
            let cloud = sample_surface(&model, &SampleOptions { spacing, face_ids: true })
                .map_err(|e| CliError::Usage(format!("--sample {spacing}: {e}")))?;
            spinner.finish_and_clear();
            write_cloud(&args.out, &cloud, &CloudWriteOptions::default())?;
            summary["points"] = cloud.len().into();
        }
        None => {
            if has_extension(&args.out, "json") {
                write_model_json(&args.out, &model)?
            } else if has_extension(&args.out, "step") || has_extension(&args.out, "stp") {
                // Exact surfaces, in mm, for a CAD system.
                mesometry_cad::step::write_step(&model, &args.out)?
            } else {
                // The tessellation, one group per feature: STL and OBJ in mm, glTF in m.
                mesometry_formats::mesh::write_model_mesh(&args.out, &model)?
            }
        }
    }
    summary["seconds"] = start.elapsed().as_secs_f64().into();
    if args.json {
        print_json(&summary);
    } else {
        eprintln!(
            "{}: {} faces ({}), {} features{}{} → {}",
            name,
            model.faces.len(),
            model.face_kind_counts().iter().map(|(k, n)| format!("{n} {k}")).collect::<Vec<_>>().join(", "),
            model.features.len(),
            summary.get("points").map(|p| format!(", {p} points")).unwrap_or_default(),
            mask_report.as_ref().filter(|r| r.arcs_recovered > 0).map(|r| format!(", {} arcs recovered", r.arcs_recovered)).unwrap_or_default(),
            args.out.display()
        );
    }
    Ok(())
}

/// Extensions `mesometry model --out` writes a model to.
const MODEL_OUTPUTS: [&str; 7] = ["json", "step", "stp", "stl", "obj", "gltf", "glb"];

fn has_extension(p: &Path, ext: &str) -> bool {
    p.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case(ext))
}
