//! `mesometry model`: build a built-in CAD model and write it, or sample its surface.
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
    mesometry model --part ball --sample 5 --out ball.ply")]
pub struct ModelArgs {
    /// Which part to build.
    #[arg(long, value_enum)]
    pub part: Part,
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
    let spinner = ctx.spinner(&format!("building {}", args.part.name()));
    let model = build(args.part, &args.params)?.model;
    spinner.finish_and_clear();
    let mut summary = serde_json::json!({
        "part": args.part.name(),
        "out": args.out.display().to_string(),
        "faces": model.faces.len(),
        "surface_kinds": model.face_kind_counts(),
        "features": model.features.iter().map(|f| f.name.clone()).collect::<Vec<_>>(),
        "triangles": model.mesh.triangles.len(),
        "volume_um3": model.mesh.volume(),
        "area_um2": model.mesh.area(),
        "chordal_tolerance_um": model.chordal_tolerance,
    });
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
            "{}: {} faces ({}), {} features{} → {}",
            args.part.name(),
            model.faces.len(),
            model.face_kind_counts().iter().map(|(k, n)| format!("{n} {k}")).collect::<Vec<_>>().join(", "),
            model.features.len(),
            summary.get("points").map(|p| format!(", {p} points")).unwrap_or_default(),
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
