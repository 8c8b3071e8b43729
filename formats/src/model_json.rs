//! The model JSON: `mesometry_core::Model` through serde (layout in
//! `docs/model-format.md`). Numbers are written in shortest round-trip form and read with
//! correct rounding, so a written model reads back exactly equal.
use crate::atomic::write_atomically;
use crate::error::{FormatError, Position, Result};
use mesometry_core::{
    Cone, CoreError, Cylinder, Model, Placement, Sphere, SurfaceGeometry, Torus,
};
use serde_json::error::Category;
use std::path::Path;

/// serde_json's message without its trailing ` at line L column C` (the position is
/// reported separately).
fn json_message(e: &serde_json::Error) -> String {
    let s = e.to_string();
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    s.strip_suffix(&suffix).unwrap_or(&s).to_owned()
}

fn json_error(e: serde_json::Error, path: &Path) -> FormatError {
    let at = if e.line() == 0 {
        Position::Unknown
    } else {
        Position::LineColumn { line: e.line() as u64, column: e.column() as u64 }
    };
    let detail = json_message(&e);
    match e.classify() {
        Category::Eof => FormatError::Truncated { path: path.to_owned(), at, detail },
        Category::Io => FormatError::io(path, e.into()),
        Category::Syntax | Category::Data => FormatError::Malformed { path: path.to_owned(), at, detail },
    }
}

/// A placement read from a file must be what [`Placement::try_new`] would have made:
/// finite, unit axes, orthogonal (to 1e-9 — a few hundred ulps more than a
/// normalisation leaves, far less than any real error).
fn check_placement(p: &Placement) -> std::result::Result<(), CoreError> {
    let q = Placement::try_new(p.origin, p.axis, p.ref_direction)?;
    let tol = 1e-9;
    if (q.axis - p.axis).norm() > tol || (q.ref_direction - p.ref_direction).norm() > tol {
        return Err(CoreError::InvalidGeometry(
            "placement axis and ref_direction must be orthogonal unit vectors".into(),
        ));
    }
    Ok(())
}

/// Re-runs the checked constructor of an analytic surface read from a file; serde alone
/// accepts a negative radius or a zero axis.
fn check_surface(s: &SurfaceGeometry) -> std::result::Result<(), CoreError> {
    match s {
        SurfaceGeometry::Plane(p) => check_placement(&p.placement),
        SurfaceGeometry::Cylinder(c) => {
            check_placement(&c.placement)?;
            Cylinder::try_new(c.placement, c.radius).map(drop)
        }
        SurfaceGeometry::Cone(c) => {
            check_placement(&c.placement)?;
            Cone::try_new(c.placement, c.radius, c.half_angle).map(drop)
        }
        SurfaceGeometry::Sphere(c) => {
            check_placement(&c.placement)?;
            Sphere::try_new(c.placement, c.radius).map(drop)
        }
        SurfaceGeometry::Torus(t) => {
            check_placement(&t.placement)?;
            Torus::try_new(t.placement, t.major_radius, t.minor_radius).map(drop)
        }
        // Deserialisation already ran `NurbsSurface::try_new`'s checks (and every
        // in-memory surface was built by it); re-running would rebuild its caches.
        SurfaceGeometry::Nurbs(_) => Ok(()),
    }
}

/// Full consistency check of a model: [`Model::validate`] plus every surface's own
/// parameter checks, errors prefixed with the face index.
pub fn validate_model(model: &Model) -> std::result::Result<(), CoreError> {
    model.validate()?;
    for (i, f) in model.faces.iter().enumerate() {
        check_surface(&f.surface).map_err(|e| CoreError::InconsistentModel(format!("face {i}: {e}")))?;
    }
    Ok(())
}

/// Parses a model JSON held in memory and validates it; `path` names it in errors.
///
/// # Example
/// ```
/// use std::path::Path;
/// let json = br#"{"name": "empty", "faces": [], "mesh": {"vertices": [], "triangles": [], "face_ids": []}}"#;
/// let m = mesometry_formats::model_json::parse_model_json(json, Path::new("m.json")).unwrap();
/// assert_eq!(m.name, "empty");
/// let e = mesometry_formats::model_json::parse_model_json(b"{\"name\": 3}", Path::new("m.json")).unwrap_err();
/// assert!(e.to_string().starts_with("m.json: line 1, column 10: invalid type"));
/// ```
pub fn parse_model_json(data: &[u8], path: &Path) -> Result<Model> {
    if data.iter().all(u8::is_ascii_whitespace) {
        return Err(FormatError::Empty { path: path.to_owned() });
    }
    let model: Model = serde_json::from_slice(data).map_err(|e| json_error(e, path))?;
    validate_model(&model).map_err(|source| FormatError::InvalidModel { path: path.to_owned(), source })?;
    Ok(model)
}

/// Reads a model JSON file and checks it ([`Model::validate`] and every surface's
/// parameters).
pub fn read_model_json(path: impl AsRef<Path>) -> Result<Model> {
    let path = path.as_ref();
    let data = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse_model_json(&data, path)
}

/// Writes a model as pretty-printed JSON, atomically. The model is validated first (JSON
/// cannot hold NaN, and an inconsistent model would not read back).
///
/// # Example
/// ```
/// use mesometry_core::{Model, TriMesh, Units};
/// let m = Model { name: "blank".into(), units: Units::Millimetre, faces: vec![], features: vec![],
///                 mesh: TriMesh::default(), chordal_tolerance: 0.5, analyses: vec![] };
/// let dir = tempfile::tempdir().unwrap();
/// let p = dir.path().join("m.json");
/// mesometry_formats::write_model_json(&p, &m).unwrap();
/// assert_eq!(mesometry_formats::read_model_json(&p).unwrap(), m);
/// ```
pub fn write_model_json(path: impl AsRef<Path>, model: &Model) -> Result<()> {
    let path = path.as_ref();
    validate_model(model).map_err(|source| FormatError::InvalidModel { path: path.to_owned(), source })?;
    write_atomically(path, |w| {
        serde_json::to_writer_pretty(&mut *w, model).map_err(|e| json_error(e, path))?;
        use std::io::Write;
        w.write_all(b"\n").map_err(|e| FormatError::io(path, e))
    })
}
