//! `mesometry fit`: least-squares (Gaussian) fit of one geometric element to a point
//! cloud, with its form error and standard uncertainties.
//!
//! Coordinates are used as they are in the file (no unit conversion, deliberately: a fit
//! reports in the unit the points were measured in), so every length in the result is in
//! the file's unit; `--cloud-units` only labels the JSON (`"units"`; default um, E57 m).
use crate::error::CliError;
use crate::output::{print_json, Context};
use clap::{Args, ValueEnum};
use mesometry_core::fit::{fit_circle, fit_cone, fit_cylinder, fit_line, fit_plane, fit_sphere};
use super::units::cloud_units;
use mesometry_core::{CoreError, Point3, Vector3};
use mesometry_formats::{read_cloud, CloudReadOptions};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The geometric element to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Element {
    /// Plane: centroid, normal, flatness.
    Plane,
    /// Straight line in space: centroid, direction, straightness.
    Line,
    /// Circle in space (L2 plane, projection, 2-D circle): centre, normal, radius, roundness.
    Circle,
    /// Sphere: centre, radius, sphericity.
    Sphere,
    /// Cylinder: axis point nearest the centroid, direction, radius, cylindricity.
    Cylinder,
    /// Cone: axis point nearest the centroid, direction (towards increasing radius),
    /// apex angle, distance from the axis point to the surface, form error.
    Cone,
}

/// Arguments of `mesometry fit`.
#[derive(Debug, Args)]
pub struct FitArgs {
    /// The element to fit.
    #[arg(value_enum)]
    pub element: Element,
    /// The measured points (.xyz/.txt/.asc/.csv, .ply or NIST .ds).
    #[arg(long)]
    pub cloud: PathBuf,
    /// Length unit of the cloud's coordinates (um, mm, m, in) [default: um; E57 files: m].
    /// Only recorded in the output ("units"): fit does not convert, so every length it
    /// reports is in the file's own unit (an E57 file's in metres).
    #[arg(long, value_name = "UNIT")]
    pub cloud_units: Option<String>,
    /// Print the result as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

fn p3(p: &Point3) -> Value {
    json!([p.x, p.y, p.z])
}

fn v3(v: &Vector3) -> Value {
    json!([v.x, v.y, v.z])
}

/// A fit error as a command-line error naming the file: bad input (too few points,
/// degenerate set, non-finite coordinate) exits 2, non-convergence 1.
fn fit_error(path: &Path, e: CoreError) -> CliError {
    match e {
        CoreError::NoConvergence(_) => CliError::Internal(format!("{}: {e}", path.display())),
        e => CliError::Usage(format!("{}: {e}", path.display())),
    }
}

/// Fits `element` to `points`; the result JSON of the command-line contract.
pub fn fit_json(element: Element, points: &[Point3]) -> Result<Value, CoreError> {
    Ok(match element {
        Element::Plane => {
            let f = fit_plane(points)?;
            json!({"point": p3(&f.point), "normal": v3(&f.normal), "flatness": f.flatness, "rms": f.rms, "n": f.n,
                "uncertainty": {"normal_rad": f.normal_sigma_rad, "offset": f.offset_sigma}})
        }
        Element::Line => {
            let f = fit_line(points)?;
            json!({"point": p3(&f.point), "direction": v3(&f.direction), "straightness": f.straightness, "rms": f.rms,
                "n": f.n, "uncertainty": {"direction_rad": f.direction_sigma_rad}})
        }
        Element::Circle => {
            let f = fit_circle(points)?;
            json!({"center": p3(&f.center), "normal": v3(&f.normal), "radius": f.radius, "diameter": f.diameter(),
                "roundness": f.roundness, "rms": f.rms, "n": f.n, "flatness": f.flatness,
                "uncertainty": {"radius": f.radius_sigma, "diameter": 2.0 * f.radius_sigma, "center": f.center_sigma}})
        }
        Element::Sphere => {
            let f = fit_sphere(points)?;
            json!({"center": p3(&f.center), "radius": f.radius, "diameter": f.diameter(), "rms": f.rms,
                "form_error": f.form_error, "n": f.n,
                "uncertainty": {"radius": f.radius_sigma, "diameter": 2.0 * f.radius_sigma, "center": f.center_sigma}})
        }
        Element::Cylinder => {
            let f = fit_cylinder(points)?;
            json!({"point": p3(&f.point), "direction": v3(&f.direction), "radius": f.radius, "diameter": f.diameter(),
                "rms": f.rms, "form_error": f.form_error, "n": f.n,
                "uncertainty": {"radius": f.radius_sigma, "diameter": 2.0 * f.radius_sigma,
                    "direction_rad": f.direction_sigma_rad}})
        }
        Element::Cone => {
            let f = fit_cone(points)?;
            json!({"point": p3(&f.point), "direction": v3(&f.direction), "apex_angle_deg": f.apex_angle_deg(),
                "distance_to_surface": f.distance_to_surface, "half_angle_deg": f.half_angle.to_degrees(),
                "radius_at_point": f.radius_at_point, "rms": f.rms, "form_error": f.form_error, "n": f.n,
                "uncertainty": {"apex_angle_deg": 2.0 * f.half_angle_sigma.to_degrees(),
                    "radius_at_point": f.radius_sigma, "direction_rad": f.direction_sigma_rad}})
        }
    })
}

/// Human-readable lines for a result JSON (keys in a fixed, readable order).
fn print_table(element: Element, v: &Value, units: &str) {
    println!("least-squares {element:?} fit of {} points (lengths in {units})", v["n"]);
    let vec = |x: &Value| {
        x.as_array()
            .map(|a| a.iter().map(|c| format!("{:.6}", c.as_f64().unwrap_or(f64::NAN))).collect::<Vec<_>>().join(", "))
            .unwrap_or_default()
    };
    let keys = [
        "center",
        "point",
        "normal",
        "direction",
        "radius",
        "diameter",
        "apex_angle_deg",
        "distance_to_surface",
        "flatness",
        "straightness",
        "roundness",
        "form_error",
        "rms",
    ];
    for k in keys {
        match &v[k] {
            Value::Array(_) => println!("  {k:20} ({})", vec(&v[k])),
            Value::Number(x) => println!("  {k:20} {:.6}", x.as_f64().unwrap_or(f64::NAN)),
            _ => {}
        }
    }
    if let Value::Object(u) = &v["uncertainty"] {
        for (k, x) in u {
            if let Some(x) = x.as_f64() {
                println!("  u({k}){:pad$} {x:.3e}", "", pad = 17usize.saturating_sub(k.len()));
            }
        }
    }
}

/// Runs `mesometry fit`.
pub fn run(args: &FitArgs, _ctx: &Context) -> Result<(), CliError> {
    let units = cloud_units(&args.cloud, args.cloud_units.as_deref())?;
    // No conversion, not even E57's metres → µm: results stay in the file's unit.
    let cloud = read_cloud(&args.cloud, &CloudReadOptions::in_units(1.0))?;
    let t0 = Instant::now();
    let mut v = fit_json(args.element, &cloud.points).map_err(|e| fit_error(&args.cloud, e))?;
    let seconds = t0.elapsed().as_secs_f64();
    if let Value::Object(m) = &mut v {
        m.insert("element".into(), json!(format!("{:?}", args.element).to_lowercase()));
        m.insert("units".into(), json!(units.symbol()));
        m.insert("file".into(), json!(args.cloud.display().to_string()));
        m.insert("seconds".into(), json!(seconds));
    }
    if args.json {
        print_json(&v);
    } else {
        print_table(args.element, &v, units.symbol());
    }
    Ok(())
}
