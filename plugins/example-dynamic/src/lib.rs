//! # mesometry-example-dynamic
//!
//! A third-party-style mesometry plugin, built against `mesometry-plugin-api` alone (it
//! never links mesometry's geometry crates) and loaded at run time with
//! `--plugin path/to/libmesometry_example_dynamic.so`. It provides
//!
//! * the analysis **`example-flatness`**: for every feature whose name contains `top` or
//!   `bottom`, the peak-to-valley of the signed deviations of its points about the nominal
//!   plane (max − min: the flatness when the nominal plane is the reference, an upper bound
//!   of the minimum-zone flatness) and their mean deviation with its standard
//!   uncertainty;
//! * the model importer **`washer`**: a `.washer` text file describing an annular LIGA
//!   washer (`outer_diameter`, `inner_diameter`, `thickness` in µm) becomes a mesometry
//!   model JSON — top and bottom planes trimmed to the annulus, outer and inner cylinders,
//!   optionally an anti-rotation flat on the rim (`flat_distance`; without it the part is
//!   rotationally symmetric and a scan cannot be registered about its axis), features
//!   `top`, `bottom`, `outer rim`, `bore` (and `flat`) with nominals, and a closed
//!   tessellation with per-triangle face ids.
//!
//! Cargo features build deliberately broken variants for the host's tests:
//! `wrong-abi` exports an entry announcing ABI major + 1, `short-entry` one shorter than
//! the ABI's entry struct, `panic-in-analysis` makes the analysis panic.
//!
//! # Example
//! ```
//! use mesometry_example_dynamic::{parse_washer, washer_model_json};
//! let w = parse_washer("# a LIGA washer\nouter_diameter = 800\ninner_diameter = 300\nthickness = 150\n").unwrap();
//! assert_eq!((w.outer_diameter, w.inner_diameter, w.thickness), (800.0, 300.0, 150.0));
//! let json = washer_model_json(&w).unwrap();
//! assert_eq!(json["features"][3]["name"], "bore");
//! assert!(parse_washer("outer_diameter = 800\ninner_diameter = wide\n").unwrap_err().starts_with("line 2:"));
//! ```
#![warn(missing_docs)]

use mesometry_plugin_api::serde_json::{json, Value};
use mesometry_plugin_api::{Analysis, AnalysisView, Importer, Row, Section};
use std::f64::consts::TAU;

/// The `example-flatness` analysis (see the crate docs).
#[derive(Debug, Default, Clone, Copy)]
pub struct ExampleFlatness;

/// Whether a feature is one of the flat faces this analysis measures.
fn is_flat_feature(name: &str) -> bool {
    let n = name.to_lowercase();
    n.contains("top") || n.contains("bottom")
}

impl Analysis for ExampleFlatness {
    fn name(&self) -> &str {
        "example-flatness"
    }

    fn description(&self) -> &str {
        "peak-to-valley and mean deviation of the top and bottom faces (example dynamic plugin)"
    }

    fn analyze(&self, input: &AnalysisView) -> Result<Section, String> {
        if cfg!(feature = "panic-in-analysis") {
            panic!("example-flatness was built with the panic-in-analysis feature: deliberate panic");
        }

        let min_points: usize = input.option("min_points")?.unwrap_or(3);
        if min_points < 2 {
            return Err(format!("option min_points={min_points}: at least 2 points are needed for a peak-to-valley"));
        }
        let flat: Vec<&str> =
            input.model.features.iter().map(|f| f.name.as_str()).filter(|n| is_flat_feature(n)).collect();
        if flat.is_empty() {
            return Err(format!("model '{}' has no feature whose name contains 'top' or 'bottom'", input.model.name));
        }
        let u_surface = input.model.surface_uncertainty_um;
        let mut s = Section::new("Flatness of the top and bottom faces (example plugin)", self.name());
        for name in flat {
            let devs: Vec<f64> = input
                .points_of_feature(name)
                .unwrap_or_default()
                .into_iter()
                .map(|i| input.deviations[i])
                .filter(|d| d.is_finite())
                .collect();
            if devs.len() < min_points {
                s.notes.push(format!("{name}: {} points measure it, {min_points} are needed", devs.len()));
                continue;
            }
            let n = devs.len() as f64;
            let (lo, hi) = devs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &d| (lo.min(d), hi.max(d)));
            let mean = devs.iter().sum::<f64>() / n;
            let var = devs.iter().map(|d| (d - mean) * (d - mean)).sum::<f64>() / (n - 1.0);
            // The mean's uncertainty: the scatter's standard error and the instrument's
            // surface-position uncertainty, which averaging does not reduce.
            let u_mean = (var / n + u_surface * u_surface).sqrt();
            s.rows.push(Row::measured(format!("{name} flatness"), hi - lo, "um"));
            s.rows.push(Row::measured(format!("{name} mean deviation"), mean, "um").with_uncertainty(u_mean));
            s.rows.push(Row::measured(format!("{name} points"), n, "count"));
        }
        s.notes.push(
            "flatness = max − min of the signed deviations about the nominal plane (inliers inside the face); \
             an upper bound of the minimum-zone flatness"
                .into(),
        );
        Ok(s)
    }
}

/// The parameters of a `.washer` file (µm).
#[derive(Debug, Clone, PartialEq)]
pub struct WasherParams {
    /// Part name (`name = …`, default `liga-washer`).
    pub name: String,
    /// Outer diameter D (µm).
    pub outer_diameter: f64,
    /// Inner (bore) diameter d < D (µm).
    pub inner_diameter: f64,
    /// Thickness t (µm).
    pub thickness: f64,
    /// Distance from the axis of an anti-rotation flat on the outer rim (µm, the plane
    /// x = `flat_distance`, d/2 < it < D/2), or `None` for a round washer. A round washer
    /// is rotationally symmetric — a scan of it cannot fix the rotation about its axis —
    /// so measured washers carry a flat, as the LIGA gear carries its keyway.
    pub flat_distance: Option<f64>,
    /// Largest allowed distance between the tessellation and the exact cylinders (µm,
    /// default 0.5).
    pub chordal_tolerance: f64,
}

/// A positive length, optionally followed by `um`/`µm`.
fn length(value: &str) -> Option<f64> {
    let v = value.trim();
    let v = v.strip_suffix("um").or_else(|| v.strip_suffix("µm")).unwrap_or(v).trim_end();
    v.parse::<f64>().ok().filter(|x| x.is_finite() && *x > 0.0)
}

/// Parses a `.washer` file: `key = value` lines, `#` comments, blank lines; lengths in
/// µm. Errors start with `line N:` when the fault is on a line.
pub fn parse_washer(text: &str) -> Result<WasherParams, String> {
    let mut name: Option<String> = None;
    let mut values: [Option<(f64, usize)>; 5] = [None; 5];
    const KEYS: [&str; 5] = ["outer_diameter", "inner_diameter", "thickness", "chordal_tolerance", "flat_distance"];
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let (key, value) =
            content.split_once('=').ok_or_else(|| format!("line {line}: expected `key = value`, found '{content}'"))?;
        let (key, value) = (key.trim(), value.trim());
        if key == "name" {
            if name.is_some() {
                return Err(format!("line {line}: 'name' is given twice"));
            }
            if value.is_empty() {
                return Err(format!("line {line}: the name is empty"));
            }
            name = Some(value.to_owned());
            continue;
        }
        let slot = KEYS.iter().position(|&k| k == key).ok_or_else(|| {
            format!(
                "line {line}: unknown key '{key}' (expected name, outer_diameter, inner_diameter, thickness, \
                 chordal_tolerance, flat_distance)"
            )
        })?;
        if let Some((_, first)) = values[slot] {
            return Err(format!("line {line}: '{key}' is given twice (first on line {first})"));
        }
        let x =
            length(value).ok_or_else(|| format!("line {line}: {key} = '{value}' is not a positive length in µm"))?;
        values[slot] = Some((x, line));
    }
    let need = |i: usize| values[i].ok_or_else(|| format!("missing '{}' (add a line `{} = <µm>`)", KEYS[i], KEYS[i]));
    let (outer, _) = need(0)?;
    let (inner, inner_line) = need(1)?;
    let (thickness, _) = need(2)?;
    let (tol, tol_line) = values[3].unwrap_or((0.5, 0));
    if inner >= outer {
        return Err(format!(
            "line {inner_line}: inner_diameter {inner} µm must be smaller than outer_diameter {outer} µm"
        ));
    }
    if tol >= inner / 2.0 {
        return Err(format!("line {tol_line}: chordal_tolerance {tol} µm must be smaller than the bore radius"));
    }
    let flat = values[4];
    if let Some((f, line)) = flat {
        if !(f > inner / 2.0 && f < outer / 2.0) {
            return Err(format!(
                "line {line}: flat_distance {f} µm must lie between the bore radius {} µm and the outer radius {} µm",
                inner / 2.0,
                outer / 2.0
            ));
        }
    }
    Ok(WasherParams {
        name: name.unwrap_or_else(|| "liga-washer".into()),
        outer_diameter: outer,
        inner_diameter: inner,
        thickness,
        chordal_tolerance: tol,
        flat_distance: flat.map(|(f, _)| f),
    })
}

/// Largest angular step for which the sagitta `r (1 − cos(Δ/2))` of a circle of radius `r`
/// stays within `tol`.
fn max_step(r: f64, tol: f64) -> f64 {
    2.0 * (1.0 - tol / r).clamp(-1.0, 1.0).acos()
}

/// Number of equal steps of at most `step` covering `angle` (at least `min`).
fn steps(angle: f64, step: f64, min: usize) -> Result<usize, String> {
    let k = (angle / step).ceil().max(min as f64);
    if !k.is_finite() || k > 1.0e6 {
        return Err(format!("the chordal tolerance needs more than a million segments over {angle} rad"));
    }
    Ok(k as usize)
}

fn placement(origin: [f64; 3], axis: [f64; 3], ref_direction: [f64; 3]) -> Value {
    json!({"origin": origin, "axis": axis, "ref_direction": ref_direction})
}

/// The model JSON (mesometry's model format) of the washer, axis z, bottom in z = 0:
/// faces 0 bottom (outward −z), 1 top, 2 outer cylinder, 3 bore (reversed: the material
/// is outside it) and, with a flat, 4 the flat (plane x = f, outward +x); features `top`
/// (nominal `height` = t), `bottom` (`height` = 0), `outer rim` (`radius`, `diameter`),
/// `bore` (`radius`, `diameter`) and `flat` (`distance`).
///
/// The tessellation puts one vertex on each of the four boundary curves (outer rim at
/// bottom and top, bore at bottom and top) at every angle of one list — the rim's arc
/// and the flat's angular range each cut into equal steps short enough for the chordal
/// tolerance, the flat's corners among them — so adjacent faces share their vertices and
/// the mesh is closed. On the flat the outer vertices lie on the line x = f. The model's
/// `chordal_tolerance` is the largest actual sagitta.
pub fn washer_model_json(w: &WasherParams) -> Result<Value, String> {
    let (big_r, r, t) = (w.outer_diameter / 2.0, w.inner_diameter / 2.0, w.thickness);
    let step = max_step(big_r, w.chordal_tolerance);
    // Half the angle the flat subtends (0 without a flat).
    let theta0 = w.flat_distance.map_or(0.0, |f| (f / big_r).acos());
    let arc = TAU - 2.0 * theta0;
    let k_arc = steps(arc, step, 12)?;
    let k_flat = if theta0 > 0.0 { steps(2.0 * theta0, step, 1)? } else { 0 };
    // Angles in increasing order from θ0 (the flat's upper corner) round to 2π + θ0
    // (exclusive); the arc first, then the flat.
    let mut angles: Vec<(f64, bool)> = (0..k_arc).map(|i| (theta0 + arc * i as f64 / k_arc as f64, true)).collect();
    angles.extend((0..k_flat).map(|i| (TAU - theta0 + 2.0 * theta0 * i as f64 / k_flat as f64, false)));
    let n = angles.len();
    let d_arc = arc / k_arc as f64;
    let d_flat = if k_flat > 0 { 2.0 * theta0 / k_flat as f64 } else { 0.0 };
    let sagitta = (big_r * (1.0 - (d_arc / 2.0).cos())).max(r * (1.0 - (d_arc.max(d_flat) / 2.0).cos()));
    let outer = |a: f64, on_arc: bool, z: f64| -> [f64; 3] {
        match w.flat_distance {
            Some(f) if !on_arc => [f, f * a.tan(), z],
            _ => [big_r * a.cos(), big_r * a.sin(), z],
        }
    };
    // Vertex blocks: outer bottom, outer top, inner bottom, inner top.
    let mut vertices: Vec<[f64; 3]> = Vec::with_capacity(4 * n);
    vertices.extend(angles.iter().map(|&(a, on_arc)| outer(a, on_arc, 0.0)));
    vertices.extend(angles.iter().map(|&(a, on_arc)| outer(a, on_arc, t)));
    vertices.extend(angles.iter().map(|&(a, _)| [r * a.cos(), r * a.sin(), 0.0]));
    vertices.extend(angles.iter().map(|&(a, _)| [r * a.cos(), r * a.sin(), t]));
    let (ob, ot, ib, it) = (0, n, 2 * n, 3 * n);
    let mut triangles: Vec<[usize; 3]> = Vec::with_capacity(8 * n);
    let mut face_ids: Vec<u32> = Vec::with_capacity(8 * n);
    let mut push = |tri: [usize; 3], face: u32| {
        triangles.push(tri);
        face_ids.push(face);
    };
    for (i, &(_, on_arc)) in angles.iter().enumerate() {
        let j = (i + 1) % n;
        // The outer side between angles i and j is the rim's arc or the flat.
        let side = if on_arc { 2 } else { 4 };
        // Counter-clockwise seen from outside the material.
        push([ib + i, ob + j, ob + i], 0); // bottom, seen from below
        push([ib + i, ib + j, ob + j], 0);
        push([it + i, ot + i, ot + j], 1); // top, seen from above
        push([it + i, ot + j, it + j], 1);
        push([ob + i, ob + j, ot + j], side); // outer rim or flat, seen from outside
        push([ob + i, ot + j, ot + i], side);
        push([ib + i, it + j, ib + j], 3); // bore, seen from the axis
        push([ib + i, it + i, it + j], 3);
    }
    // The outer boundary in the top's (x, y) parameter plane, counter-clockwise; the
    // bottom's plane is (x, −y), and the outline is symmetric under y → −y, so the same
    // loops serve both.
    let mut outer_loop =
        vec![json!({"type": "arc", "center": [0.0, 0.0], "radius": big_r, "start_angle": theta0, "sweep": arc})];
    if let Some(f) = w.flat_distance {
        let s = (big_r * big_r - f * f).sqrt();
        outer_loop.push(json!({"type": "line", "from": [f, -s], "to": [f, s]}));
    }
    let annulus = json!({"type": "loops", "loops": [
        {"curves": outer_loop},
        {"curves": [{"type": "arc", "center": [0.0, 0.0], "radius": r, "start_angle": 0.0, "sweep": -TAU}]}
    ]});
    let z_up = placement([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]);
    let mut faces = vec![
        json!({"surface": {"type": "plane", "placement": placement([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0])},
               "reversed": false, "trim": annulus, "feature": 1}),
        json!({"surface": {"type": "plane", "placement": placement([0.0, 0.0, t], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])},
               "reversed": false, "trim": annulus, "feature": 0}),
        json!({"surface": {"type": "cylinder", "placement": z_up, "radius": big_r},
               "reversed": false, "trim": {"type": "rect", "u": [theta0, theta0 + arc], "v": [0.0, t]}, "feature": 2}),
        json!({"surface": {"type": "cylinder", "placement": z_up, "radius": r},
               "reversed": true, "trim": {"type": "rect", "u": [0.0, TAU], "v": [0.0, t]}, "feature": 3}),
    ];
    let mut features = vec![
        json!({"name": "top", "nominals": [{"name": "height", "value": t, "unit": "um"}]}),
        json!({"name": "bottom", "nominals": [{"name": "height", "value": 0.0, "unit": "um"}]}),
        json!({"name": "outer rim", "nominals": [
            {"name": "radius", "value": big_r, "unit": "um"},
            {"name": "diameter", "value": w.outer_diameter, "unit": "um"}]}),
        json!({"name": "bore", "nominals": [
            {"name": "radius", "value": r, "unit": "um"},
            {"name": "diameter", "value": w.inner_diameter, "unit": "um"}]}),
    ];
    if let Some(f) = w.flat_distance {
        let s = (big_r * big_r - f * f).sqrt();
        // Plane x = f: u along +y (ref_direction), v along axis × ref = x × y = +z.
        faces.push(json!({"surface": {"type": "plane", "placement": placement([f, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])},
                          "reversed": false, "trim": {"type": "rect", "u": [-s, s], "v": [0.0, t]}, "feature": 4}));
        features.push(json!({"name": "flat", "nominals": [{"name": "distance", "value": f, "unit": "um"}]}));
    }
    Ok(json!({
        "name": w.name,
        "units": "micrometre",
        "faces": faces,
        "features": features,
        "mesh": {"vertices": vertices, "triangles": triangles, "face_ids": face_ids},
        "chordal_tolerance": sagitta,
        "analyses": ["example-flatness"]
    }))
}

/// The `washer` model importer (see the crate docs).
#[derive(Debug, Default, Clone, Copy)]
pub struct WasherImporter;

impl Importer for WasherImporter {
    fn name(&self) -> &str {
        "washer"
    }

    fn extensions(&self) -> Vec<String> {
        vec!["washer".into()]
    }

    fn description(&self) -> &str {
        "annular LIGA washer from a .washer text file (example dynamic plugin)"
    }

    fn import(&self, _path: &str, bytes: &[u8]) -> Result<String, String> {
        let text = std::str::from_utf8(bytes).map_err(|e| format!("not UTF-8 text (byte {})", e.valid_up_to()))?;
        let w = parse_washer(text)?;
        Ok(washer_model_json(&w)?.to_string())
    }
}

#[cfg(not(any(feature = "wrong-abi", feature = "short-entry")))]
mesometry_plugin_api::export_plugin! {
    name: "mesometry-example-dynamic",
    version: env!("CARGO_PKG_VERSION"),
    analysis: ExampleFlatness,
    importer: WasherImporter,
}

/// The broken variants' entry, hand-written since `export_plugin!` always writes a
/// correct one: `wrong-abi` announces the *next* major ABI (as a plugin built against a
/// future API would), `short-entry` the right major but an entry struct shorter than the
/// ABI's. The host must refuse both after reading the three frozen leading fields.
#[cfg(any(feature = "wrong-abi", feature = "short-entry"))]
mod broken_entry {
    use mesometry_plugin_api::{PluginEntry, ABI_MAJOR, ABI_MINOR};
    use std::ptr::null;

    static ENTRY: PluginEntry = PluginEntry {
        abi_major: if cfg!(feature = "wrong-abi") { ABI_MAJOR + 1 } else { ABI_MAJOR },
        abi_minor: ABI_MINOR,
        // Just the frozen head (major, minor, size) for `short-entry`.
        struct_size: if cfg!(feature = "short-entry") { 16 } else { std::mem::size_of::<PluginEntry>() },
        name: c"mesometry-example-dynamic".as_ptr(),
        version: c"0.1.0-broken".as_ptr(),
        capabilities: 0,
        analysis_name: null(),
        analysis_description: null(),
        analyze: None,
        importer_name: null(),
        importer_description: null(),
        extensions: null(),
        import: None,
        free_buffer: None,
    };

    /// The plugin's (broken) entry point.
    #[no_mangle]
    pub extern "C" fn mesometry_plugin_entry() -> *const PluginEntry {
        &ENTRY
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mesometry_plugin_api::{ModelInfo, NO_INDEX};
    use std::f64::consts::PI;

    #[test]
    fn washer_errors_name_the_line() {
        let cases = [
            ("outer_diameter = 800\ninner_diameter 300\n", "line 2: expected `key = value`"),
            ("# c\n\nouter_diameter = -8\n", "line 3: outer_diameter = '-8'"),
            (
                "outer_diameter = 800\nouter_diameter = 900\n",
                "line 2: 'outer_diameter' is given twice (first on line 1)",
            ),
            ("radius = 3\n", "line 1: unknown key 'radius'"),
            (
                "outer_diameter = 300\ninner_diameter = 800 um\nthickness = 1\n",
                "line 2: inner_diameter 800 µm must be smaller",
            ),
            ("outer_diameter = 800\ninner_diameter = 300\n", "missing 'thickness'"),
            (
                "outer_diameter = 800\ninner_diameter = 300\nthickness = 1\nflat_distance = 100\n",
                "line 4: flat_distance 100 µm must lie between",
            ),
        ];
        for (text, want) in cases {
            let e = parse_washer(text).unwrap_err();
            assert!(e.starts_with(want), "{text:?}: got {e:?}, want {want:?}");
        }
        let w = parse_washer(
            "name = w1\nouter_diameter = 800 µm # D\ninner_diameter=300um\nthickness = 150\nchordal_tolerance = 0.1\n",
        )
        .unwrap();
        assert_eq!(
            w,
            WasherParams {
                name: "w1".into(),
                outer_diameter: 800.0,
                inner_diameter: 300.0,
                thickness: 150.0,
                chordal_tolerance: 0.1,
                flat_distance: None,
            }
        );
    }

    #[test]
    fn steps_keep_the_sagitta_within_tolerance() {
        for (r, tol) in [(400.0, 0.5), (400.0, 0.01), (50.0, 2.0), (1000.0, 0.001)] {
            let k = steps(TAU, max_step(r, tol), 12).unwrap();
            let sag = |k: usize| r * (1.0 - (PI / k as f64).cos());
            assert!(sag(k) <= tol * (1.0 + 1e-12), "r {r} tol {tol}: k {k}");
            // Minimal: one step fewer would exceed the tolerance (unless clamped at 12).
            assert!(k == 12 || sag(k - 1) > tol, "r {r} tol {tol}: k {k} is not minimal");
        }
    }

    /// Hand-computed truth: points on "top" deviate by 1, 3, 2 (flatness 2, mean 2); on
    /// "bottom" by −1, −1 (below min_points 3); the outlier and the edge point are
    /// ignored.
    #[test]
    fn flatness_of_hand_made_input() {
        let model = ModelInfo::from_json(
            br#"{"name": "w", "features": [{"name": "top"}, {"name": "bottom"}, {"name": "bore"}],
                 "surface_uncertainty_um": 0.5}"#,
        )
        .unwrap();
        let pts = [[0.0; 3]; 8];
        let dev = [1.0, 3.0, 2.0, 100.0, -50.0, -1.0, -1.0, f64::NAN];
        let faces = [1, 1, 1, 1, 1, 0, 0, NO_INDEX];
        let edge = [0, 0, 0, 0, 1, 0, 0, 0];
        let inl = [1, 1, 1, 0, 1, 1, 1, 1];
        let ff = [1, 0, 2];
        let v = AnalysisView::new(&pts, &dev, &faces, &edge, &inl, &ff, model).unwrap();
        let s = ExampleFlatness.analyze(&v).unwrap();
        assert_eq!(s.row("top flatness").unwrap().measured, Some(2.0));
        let mean = s.row("top mean deviation").unwrap();
        assert_eq!(mean.measured, Some(2.0));
        // sample variance 1, n 3: u = √(1/3 + 0.25)
        assert!((mean.uncertainty.unwrap() - (1.0f64 / 3.0 + 0.25).sqrt()).abs() < 1e-15);
        assert_eq!(s.row("top points").unwrap().measured, Some(3.0));
        assert!(s.row("bottom flatness").is_none());
        assert!(s.notes[0].starts_with("bottom: 2 points measure it, 3 are needed"));
        let v2 = AnalysisView::new(&[], &[], &[], &[], &[], &[], ModelInfo::from_json(b"{\"name\": \"g\"}").unwrap())
            .unwrap();
        assert!(ExampleFlatness.analyze(&v2).unwrap_err().contains("no feature whose name contains"));
    }
}
