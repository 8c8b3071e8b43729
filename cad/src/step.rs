//! STEP AP203 / AP214 import and export (ISO 10303-21 files) through truck-stepio.
//!
//! # Import ([`read_step`], [`parse_step`])
//! The file is read by mesometry's own ISO 10303-21 reader (`step_p21`: comments
//! anywhere, complex instances, typed parameters, encoded strings; errors with line and
//! column), its product structure resolved (`step_assembly`: every solid, surface model
//! and void at each placement of each product occurrence), and every `CLOSED_SHELL` /
//! `OPEN_SHELL` is turned — once, then placed at each of its instances — into faces on
//! **exact** mesometry surfaces:
//!
//! * `PLANE`, `CYLINDRICAL_SURFACE`, `CONICAL_SURFACE`, `SPHERICAL_SURFACE`,
//!   `TOROIDAL_SURFACE` are read from the file's own entities (axis placement, radii,
//!   semi-angle), so radii are the file's numbers times the length unit — no fitting.
//! * `B_SPLINE_SURFACE_WITH_KNOTS` (rational or not) becomes a [`NurbsSurface`] with the
//!   file's knots, control points and weights — unless its sampled points and normals
//!   show it is a plane, cylinder or cone to 1e-9 of the part size (how truck writes
//!   those: rational patches), in which case it becomes that primitive.
//!   `SURFACE_OF_LINEAR_EXTRUSION` of a B-spline / NURBS curve becomes the exact NURBS
//!   of degree (p, 1) `S(u, v) = C(u) + v·d` over the extent the face uses.
//! * Anything else (`OFFSET_SURFACE`, `SURFACE_OF_REVOLUTION`, …) is
//!   [`CadError::Unsupported`] naming the face and the entity (`entity #123
//!   OFFSET_SURFACE`); an unparsable file is [`CadError::File`] with the path and the line.
//!
//! Trims: plane faces get their boundary loops in the plane's (u, v) — lines exact,
//! circle arcs recognised as [`TrimCurve::Arc`], other curves polylines within 1e-3 µm;
//! curved faces get the (u, v) polygon of their boundary (unwrapped across the seam,
//! poles of a sphere handled), stored as a [`Trim::Rect`] when it is one.
//!
//! A part keeps one feature per face (named after the file's face); in an assembly each
//! instance is one feature named after its product path and occurrence
//! (`AS1/LBA/LBRACKET#2`), see [`StepImportReport::instances`]. Closed shells are turned
//! to enclose a positive volume, voids of a `BREP_WITH_VOIDS` a negative one, so the
//! volume is outer minus voids. A closed shell whose tessellation is open by more than the
//! tolerance, a face truck-meshalgo cannot tessellate, AP242 tessellated geometry, a bare
//! surface and a face outside any shell are errors naming the entity, never a missing face.
//!
//! Known pitfalls of truck-stepio 0.3 handled here (see
//! `cad/tests/data/step-opencascade/README.md`): every `SURFACE_CURVE` is switched to its
//! 3-D curve before conversion (the parameter-space preference ignores edge vertices);
//! the length unit (`SI_UNIT` with prefix, or `CONVERSION_BASED_UNIT` such as the inch) is
//! read here and applied, coordinates become micrometres; faces or edges truck-stepio
//! silently drops are detected by counting and turned into errors; the tessellation is
//! truck-meshalgo's robust triangulation of the compressed shell (full-circle edges make
//! the uncompressed `Shell::extract` fail), at the asked chordal tolerance unless that
//! would exceed [`TRIANGLE_BUDGET`] triangles — estimated beforehand from truck's own
//! `parameter_division` of every face; the tolerance then doubles until the estimate fits
//! ([`StepImportReport::tolerance_raised_for`]). Each face's boundary vertices are put
//! back on the shared edge polylines before the weld, so faces meet exactly. Every call
//! into truck runs under `catch_unwind`: no input can panic through this module.
//!
//! # Export ([`write_step`], [`step_string`])
//! [`crate::brep::model_to_truck`] builds the welded B-rep of planes, cylinders, cones
//! and NURBS faces; whole spheres and tori (one face without edges) are added as faces
//! bounded by a `VERTEX_LOOP` on `SPHERICAL_SURFACE` / `TOROIDAL_SURFACE`. The solid is
//! written in millimetres (`SI_UNIT(.MILLI.,.METRE.)`, what truck-stepio declares) to a
//! temporary file that is renamed over the target, so no half-written file is left.
use crate::brep::{circle_arc, fit_cone, fit_cylinder, model_to_truck};
use crate::error::CadError;
use mesometry_core::mesh::ClosednessReport;
use mesometry_core::{
    Cone, Cylinder, Face, Feature, FeatureId, Model, NurbsSurface, Placement, Plane, Point3, Sphere, Surface,
    SurfaceGeometry, Torus, TriMesh, Trim, TrimCurve, TrimLoop, Units, Vector3,
};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::f64::consts::{FRAC_PI_2, TAU};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use truck_meshalgo::prelude::RobustMeshableShape;
use truck_modeling as tm;
use truck_stepio::r#in::alias as sa;
use truck_stepio::r#in::ruststep;
use truck_stepio::r#in::{PreferredSurfaceCurveRepresentation, Table};
use truck_topology::compress::{CompressedEdge, CompressedFace, CompressedShell, CompressedSolid};

use ruststep::ast::{EntityInstance, Name, Parameter, Record};
use tm::{BoundedCurve, Invertible, ParametricCurve, Transformed};

/// Options of [`parse_step_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReadOptions {
    /// Chordal tolerance of the tessellation (µm).
    pub chordal_tolerance: f64,
    /// Most triangles the tessellation may have; the tolerance is raised (doubled) until
    /// truck-meshalgo's estimate fits. Default [`TRIANGLE_BUDGET`].
    pub triangle_budget: f64,
}

impl Default for StepReadOptions {
    fn default() -> Self {
        StepReadOptions { chordal_tolerance: 0.05, triangle_budget: TRIANGLE_BUDGET }
    }
}

/// What [`read_step`] found in a file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepImportReport {
    /// Faces per mesometry surface kind (`plane`, `cylinder`, `cone`, `sphere`, `torus`,
    /// `nurbs`).
    pub face_counts: BTreeMap<String, usize>,
    /// Faces per STEP surface entity (`PLANE`, `CYLINDRICAL_SURFACE`, …).
    pub step_surface_counts: BTreeMap<String, usize>,
    /// The file's length unit.
    pub unit: Units,
    /// Micrometres per file length unit (1000 for mm, 25 400 for the inch).
    pub unit_to_micrometres: f64,
    /// Number of shells read.
    pub shells: usize,
    /// The solids (and surface models, and shells no solid lists) of the file at each of
    /// their placements in the product structure, in the model's face order.
    pub instances: Vec<StepInstance>,
    /// Names of the file's products (`PRODUCT`), in file order.
    pub products: Vec<String>,
    /// Items of the file's representations that carry no faces and were left out
    /// (curves, points, annotations …): entity type → count.
    pub skipped: BTreeMap<String, usize>,
    /// Closed shells whose tessellation enclosed a negative volume (an outer shell) or a
    /// positive one (a void of a `BREP_WITH_VOIDS`) and were turned around: a void's faces
    /// face into the void, whatever flags the writer set.
    pub shells_reoriented: usize,
    /// Whether the welded tessellation is closed and consistently oriented.
    pub mesh_closed: bool,
    /// Whether the model bounds a volume: every instance's shells are `CLOSED_SHELL`s
    /// (whose tessellations were checked to be closed within the tolerance, up to
    /// T-junction cracks of no width). `false` for a surface model or an open shell: then
    /// the mesh's volume means nothing.
    pub closed: bool,
    /// Edge-use statistics of the welded tessellation.
    pub closedness: ClosednessReport,
    /// Faces whose outward side from the file's flags (`same_sense` × `ORIENTED_FACE`
    /// orientation, or the recognised primitive's normal) disagreed with truck's oriented
    /// tessellation and were flipped to agree with it (0 for a consistent file).
    pub orientation_flips: usize,
    /// Boundary curves of plane faces written as polylines (B-spline edges).
    pub polyline_trim_curves: usize,
    /// Chordal tolerance (µm) the tessellation was made at — the model's
    /// `chordal_tolerance`. The asked [`StepReadOptions::chordal_tolerance`] unless
    /// [`Self::tolerance_raised_for`] says why not.
    pub tessellation_tolerance_um: f64,
    /// Why the tessellation tolerance is above the asked one, or `None`: the part's
    /// extent (more than 2·10⁶ asked tolerances across; the tolerance is then extent/2·10⁶)
    /// or the triangle budget ([`TRIANGLE_BUDGET`]: the asked tolerance would make more
    /// triangles, so it was doubled until the estimate fits; the message gives both counts).
    pub tolerance_raised_for: Option<String>,
    /// Triangles truck-meshalgo's own parameter divisions predict at the tolerance used
    /// (an upper bound: the full (u, v) grid over each face's parameter box, plus the edge
    /// polylines' points); compare with the mesh's actual count.
    pub estimated_triangles: usize,
}

/// One solid instance of a STEP file (see [`StepImportReport::instances`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepInstance {
    /// `product/…/product#n` for an assembly instance (the model's feature of its faces),
    /// or the item's `#id TYPE` for a part.
    pub name: String,
    /// The entity carrying the shells, `#id TYPE` (`#89 MANIFOLD_SOLID_BREP`).
    pub item: String,
    /// Its shells, `#id TYPE`, voids marked `(void)`.
    pub shells: Vec<String>,
    /// Whether every shell is a `CLOSED_SHELL`.
    pub closed: bool,
    /// Faces of the instance (a range of `Model::faces`).
    pub faces: std::ops::Range<usize>,
}

fn file_err(path: &Path, line: Option<usize>, message: impl Into<String>) -> CadError {
    CadError::File { path: path.display().to_string(), line, column: None, message: message.into() }
}

/// Reads a STEP file (AP203 / AP214) into a [`Model`] in micrometres; see the module docs.
///
/// # Example
/// ```
/// use mesometry_cad::step::read_step;
/// let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/step-opencascade");
/// let (model, report) = read_step(&dir.join("sphere.step")).unwrap();
/// assert_eq!(report.face_counts["sphere"], 1);
/// assert_eq!(model.units, mesometry_core::Units::Millimetre);
/// let mesometry_core::SurfaceGeometry::Sphere(s) = &model.faces[0].surface else { panic!() };
/// assert!((s.radius - 793.75).abs() < 1e-6); // 0.79375 mm, in µm
/// ```
pub fn read_step(path: &Path) -> Result<(Model, StepImportReport), CadError> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, None, format!("cannot read: {e}")))?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let line = 1 + e.as_bytes()[..e.utf8_error().valid_up_to()].iter().filter(|&&b| b == b'\n').count();
        file_err(path, Some(line), "not a text file (invalid UTF-8); STEP files are ISO 10303-21 text")
    })?;
    parse_step(&text, path)
}

/// [`read_step`] on text already in memory (`path` names the source in errors).
pub fn parse_step(text: &str, path: &Path) -> Result<(Model, StepImportReport), CadError> {
    parse_step_with(text, path, &StepReadOptions::default())
}

/// [`parse_step`] with options (chordal tolerance of the tessellation).
pub fn parse_step_with(text: &str, path: &Path, opts: &StepReadOptions) -> Result<(Model, StepImportReport), CadError> {
    if !(opts.chordal_tolerance.is_finite() && opts.chordal_tolerance > 1e-4) {
        return Err(CadError::InvalidParameter(format!(
            "chordal tolerance {} µm must exceed 1e-4 µm",
            opts.chordal_tolerance
        )));
    }
    if !(opts.triangle_budget.is_finite() && opts.triangle_budget >= 100.0) {
        return Err(CadError::InvalidParameter(format!("triangle budget {} must be at least 100", opts.triangle_budget)));
    }
    match catch_unwind(AssertUnwindSafe(|| import(text, path, opts))) {
        Ok(r) => r,
        Err(p) => {
            let why = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Err(file_err(path, None, format!("the STEP geometry could not be converted (truck panicked: {why})")))
        }
    }
}

/// The parsed entities of the DATA section, by id.
pub(crate) struct Ast<'a> {
    pub(crate) records: HashMap<u64, Vec<&'a Record>>,
}

impl<'a> Ast<'a> {
    pub(crate) fn name(&self, id: u64) -> String {
        match self.records.get(&id) {
            None => "(missing)".into(),
            Some(r) => r.iter().map(|r| r.name.as_str()).collect::<Vec<_>>().join(" "),
        }
    }
    /// The simple record `id` (or the record called `name` of a complex entity).
    pub(crate) fn record(&self, id: u64, name: Option<&str>) -> Option<&'a Record> {
        let rs = self.records.get(&id)?;
        match name {
            None if rs.len() == 1 => Some(rs[0]),
            None => None,
            Some(n) => rs.iter().copied().find(|r| r.name == n),
        }
    }
    pub(crate) fn has(&self, id: u64, name: &str) -> bool {
        self.records.get(&id).is_some_and(|rs| rs.iter().any(|r| r.name == name))
    }
}

pub(crate) fn params(r: &Record) -> &[Parameter] {
    match &r.parameter {
        Parameter::List(l) => l,
        p => std::slice::from_ref(p),
    }
}

pub(crate) fn as_ref(p: &Parameter) -> Option<u64> {
    match p {
        Parameter::Ref(Name::Entity(i)) => Some(*i),
        _ => None,
    }
}

pub(crate) fn as_real(p: &Parameter) -> Option<f64> {
    match p {
        Parameter::Real(x) => Some(*x),
        Parameter::Integer(i) => Some(*i as f64),
        Parameter::Typed { parameter, .. } => as_real(parameter),
        _ => None,
    }
}

pub(crate) fn as_list(p: &Parameter) -> Option<&[Parameter]> {
    match p {
        Parameter::List(l) => Some(l),
        _ => None,
    }
}

pub(crate) fn as_bool(p: &Parameter) -> Option<bool> {
    match p {
        Parameter::Enumeration(e) if e == "T" => Some(true),
        Parameter::Enumeration(e) if e == "F" => Some(false),
        _ => None,
    }
}

pub(crate) fn as_str(p: &Parameter) -> Option<&str> {
    match p {
        Parameter::String(s) => Some(s),
        _ => None,
    }
}

/// Length unit of the file in µm per unit, and the plane-angle unit in radians.
fn units_of(ast: &Ast, path: &Path) -> Result<(f64, f64), CadError> {
    fn resolve(ast: &Ast, id: u64, kind: &str, depth: usize) -> Option<f64> {
        if depth > 8 {
            return None;
        }
        if let Some(si) = ast.record(id, Some("SI_UNIT")) {
            let p = params(si);
            let prefix = match p.first() {
                Some(Parameter::Enumeration(e)) => match e.as_str() {
                    "MILLI" => 1e-3,
                    "CENTI" => 1e-2,
                    "DECI" => 1e-1,
                    "MICRO" => 1e-6,
                    "NANO" => 1e-9,
                    "KILO" => 1e3,
                    _ => return None,
                },
                _ => 1.0,
            };
            return match p.get(1) {
                Some(Parameter::Enumeration(n)) if n == "METRE" && kind == "LENGTH" => Some(prefix * 1e6),
                Some(Parameter::Enumeration(n)) if n == "RADIAN" && kind == "ANGLE" => Some(prefix),
                _ => None,
            };
        }
        if let Some(cb) = ast.record(id, Some("CONVERSION_BASED_UNIT")) {
            let measure = as_ref(params(cb).get(1)?)?;
            let m = ast.records.get(&measure)?.first()?;
            let p = params(m);
            let value = as_real(p.first()?)?;
            let base = resolve(ast, as_ref(p.get(1)?)?, kind, depth + 1)?;
            return Some(value * base);
        }
        None
    }
    let mut lengths = Vec::new();
    let mut angles = Vec::new();
    for (&id, rs) in &ast.records {
        let Some(ctx) = rs.iter().find(|r| r.name == "GLOBAL_UNIT_ASSIGNED_CONTEXT") else { continue };
        let ids: Vec<u64> = params(ctx).first().and_then(as_list).unwrap_or(&[]).iter().filter_map(as_ref).collect();
        for u in ids {
            if ast.has(u, "LENGTH_UNIT") {
                let f = resolve(ast, u, "LENGTH", 0).ok_or_else(|| {
                    CadError::Unsupported(format!(
                        "{}: length unit entity #{u} ({}) of context #{id} is not an SI metre or a conversion of one",
                        path.display(),
                        ast.name(u)
                    ))
                })?;
                lengths.push(f);
            } else if ast.has(u, "PLANE_ANGLE_UNIT") {
                if let Some(a) = resolve(ast, u, "ANGLE", 0) {
                    angles.push(a);
                }
            }
        }
    }
    let Some(&len) = lengths.first() else {
        return Err(file_err(path, None, "no length unit: no GLOBAL_UNIT_ASSIGNED_CONTEXT with a LENGTH_UNIT"));
    };
    if lengths.iter().any(|&l| (l - len).abs() > 1e-12 * len) {
        return Err(CadError::Unsupported(format!(
            "{}: representation contexts with different length units ({lengths:?} µm)",
            path.display()
        )));
    }
    Ok((len, angles.first().copied().unwrap_or(1.0)))
}

fn units_enum(um: f64) -> Units {
    let near = |x: f64| (um - x).abs() <= 1e-9 * x;
    if near(1.0) {
        Units::Micrometre
    } else if near(1e6) {
        Units::Metre
    } else if near(25_400.0) {
        Units::Inch
    } else {
        Units::Millimetre
    }
}

/// One face of a shell as the file states it.
struct StepFace {
    id: u64,
    name: String,
    surface_id: u64,
    /// `same_sense` of the face surface × orientation of an `ORIENTED_FACE`.
    same_sense: bool,
    orientation: bool,
}

fn shell_faces(ast: &Ast, shell_id: u64, path: &Path) -> Result<Vec<StepFace>, CadError> {
    let bad = |why: String| CadError::Unsupported(format!("{}: shell #{shell_id}: {why}", path.display()));
    let rec = ast.record(shell_id, None).ok_or_else(|| bad("not a simple entity".into()))?;
    let list = params(rec).get(1).and_then(as_list).ok_or_else(|| bad("no face list".into()))?;
    let mut out = Vec::new();
    for p in list {
        let fid = as_ref(p).ok_or_else(|| bad("a face is not a reference".into()))?;
        let (mut face_id, mut orientation) = (fid, true);
        if ast.has(fid, "ORIENTED_FACE") {
            let r = ast.record(fid, Some("ORIENTED_FACE")).unwrap_or_else(|| unreachable!());
            let pr = params(r);
            face_id = pr.get(2).and_then(as_ref).ok_or_else(|| bad(format!("ORIENTED_FACE #{fid} without a face")))?;
            orientation = pr.get(3).and_then(as_bool).unwrap_or(true);
        }
        let r = ast
            .record(face_id, Some("ADVANCED_FACE"))
            .or_else(|| ast.record(face_id, Some("FACE_SURFACE")))
            .ok_or_else(|| bad(format!("unsupported face entity #{face_id} {}", ast.name(face_id))))?;
        let pr = params(r);
        let name = pr.first().and_then(as_str).unwrap_or("").to_string();
        let surface_id = pr.get(2).and_then(as_ref).ok_or_else(|| bad(format!("face #{face_id} has no surface")))?;
        let same_sense = pr.get(3).and_then(as_bool).unwrap_or(true);
        out.push(StepFace { id: face_id, name, surface_id, same_sense, orientation });
    }
    Ok(out)
}

/// Axis-placement frame (origin, z, x) of an `AXIS2_PLACEMENT_3D`, in file units.
pub(crate) fn placement3d(ast: &Ast, id: u64) -> Option<(Point3, Vector3, Vector3)> {
    let r = ast.record(id, Some("AXIS2_PLACEMENT_3D"))?;
    let p = params(r);
    let loc = point(ast, as_ref(p.get(1)?)?)?;
    let z = p.get(2).and_then(as_ref).and_then(|i| direction(ast, i)).unwrap_or(Vector3::z());
    let x = p.get(3).and_then(as_ref).and_then(|i| direction(ast, i)).unwrap_or_else(|| {
        // ISO 10303-42 default: a direction not parallel to z.
        if z.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() }
    });
    Some((loc, z, x))
}

fn coords(ast: &Ast, id: u64, name: &str) -> Option<Vec<f64>> {
    let r = ast.record(id, Some(name))?;
    let l = as_list(params(r).get(1)?)?;
    l.iter().map(as_real).collect()
}

fn point(ast: &Ast, id: u64) -> Option<Point3> {
    let c = coords(ast, id, "CARTESIAN_POINT")?;
    (c.len() == 3).then(|| Point3::new(c[0], c[1], c[2]))
}

fn direction(ast: &Ast, id: u64) -> Option<Vector3> {
    let c = coords(ast, id, "DIRECTION")?;
    (c.len() == 3).then(|| Vector3::new(c[0], c[1], c[2]))
}

/// The exact elementary surface of a face from the file's entity (µm), if elementary.
fn elementary(ast: &Ast, sid: u64, um: f64, rad: f64) -> Option<Result<SurfaceGeometry, String>> {
    let rs = ast.records.get(&sid)?;
    if rs.len() != 1 {
        return None;
    }
    let r = rs[0];
    let kind = r.name.as_str();
    if !matches!(kind, "PLANE" | "CYLINDRICAL_SURFACE" | "CONICAL_SURFACE" | "SPHERICAL_SURFACE" | "TOROIDAL_SURFACE") {
        return None;
    }
    let p = params(r);
    let go = || -> Result<SurfaceGeometry, String> {
        let pos = p.get(1).and_then(as_ref).ok_or("no position")?;
        let (o, z, x) = placement3d(ast, pos).ok_or_else(|| format!("bad AXIS2_PLACEMENT_3D #{pos}"))?;
        let pl = Placement::try_new(Point3::from(o.coords * um), z, x).map_err(|e| e.to_string())?;
        let real = |i: usize| p.get(i).and_then(as_real).ok_or_else(|| format!("parameter {i} is not a number"));
        Ok(match kind {
            "PLANE" => SurfaceGeometry::Plane(Plane::from_placement(pl)),
            "CYLINDRICAL_SURFACE" => Cylinder::try_new(pl, real(2)? * um).map_err(|e| e.to_string())?.into(),
            "CONICAL_SURFACE" => Cone::try_new(pl, real(2)? * um, real(3)? * rad).map_err(|e| e.to_string())?.into(),
            "SPHERICAL_SURFACE" => Sphere::try_new(pl, real(2)? * um).map_err(|e| e.to_string())?.into(),
            _ => Torus::try_new(pl, real(2)? * um, real(3)? * um).map_err(|e| e.to_string())?.into(),
        })
    };
    Some(go())
}

fn np(p: tm::Point3) -> Point3 {
    Point3::new(p.x, p.y, p.z)
}

/// A truck B-spline / NURBS / extrusion surface as a mesometry NURBS (µm), the extrusion
/// over `v_range` (file units of the extrusion parameter).
fn nurbs_of(s: &sa::Surface, um: f64, v_range: Option<(f64, f64)>) -> Result<NurbsSurface, String> {
    let sc = |p: Point3| Point3::from(p.coords * um);
    match s {
        sa::Surface::BSplineSurface(b) => {
            let cps = b.control_points();
            let (cu, cv) = (cps.len(), cps[0].len());
            let pts: Vec<Point3> = cps.iter().flatten().map(|p| sc(np(*p))).collect();
            let (ku, kv) = b.knot_vecs();
            NurbsSurface::try_new(b.udegree(), b.vdegree(), ku.to_vec(), kv.to_vec(), cu, cv, pts, None)
                .map_err(|e| e.to_string())
        }
        sa::Surface::NurbsSurface(n) => {
            let cps = n.control_points();
            let (cu, cv) = (cps.len(), cps[0].len());
            let pts: Vec<Point3> =
                cps.iter().flatten().map(|h| sc(Point3::new(h.x / h.w, h.y / h.w, h.z / h.w))).collect();
            let w: Vec<f64> = cps.iter().flatten().map(|h| h.w).collect();
            let (ku, kv) = n.knot_vecs();
            NurbsSurface::try_new(n.udegree(), n.vdegree(), ku.to_vec(), kv.to_vec(), cu, cv, pts, Some(w))
                .map_err(|e| e.to_string())
        }
        sa::Surface::SweptCurve(sw) => match sw.as_ref() {
            sa::SweptCurve::ExtrudedCurve(e) => {
                let (v0, v1) = v_range.ok_or("extrusion without extent")?;
                let d = e.extruding_vector();
                let d = Vector3::new(d.x, d.y, d.z);
                let (knots, cps, w): (Vec<f64>, Vec<Point3>, Option<Vec<f64>>) = match e.entity_curve() {
                    sa::Curve3D::BSplineCurve(c) => {
                        (c.knot_vec().to_vec(), c.control_points().iter().map(|p| np(*p)).collect(), None)
                    }
                    sa::Curve3D::NurbsCurve(c) => (
                        c.knot_vec().to_vec(),
                        c.control_points().iter().map(|h| Point3::new(h.x / h.w, h.y / h.w, h.z / h.w)).collect(),
                        Some(c.control_points().iter().map(|h| h.w).collect()),
                    ),
                    sa::Curve3D::Line(l) => (vec![0.0, 0.0, 1.0, 1.0], vec![np(l.0), np(l.1)], None),
                    _ => return Err("an extrusion of a curve that is not a line or a B-spline".into()),
                };
                let degree = knots.len() - cps.len() - 1;
                let mut net = Vec::with_capacity(2 * cps.len());
                for p in &cps {
                    net.push(sc(p + d * v0));
                    net.push(sc(p + d * v1));
                }
                let w = w.map(|w| w.iter().flat_map(|&x| [x, x]).collect());
                NurbsSurface::try_new(degree, 1, knots, vec![v0, v0, v1, v1], cps.len(), 2, net, w).map_err(|e| e.to_string())
            }
            sa::SweptCurve::RevolutedCurve(_) => Err("SURFACE_OF_REVOLUTION is not supported".into()),
        },
        sa::Surface::ElementarySurface(_) => Err("elementary surface where a B-spline was expected".into()),
    }
}

/// Points along a face's boundary loops (µm), each loop a list of edges of points.
type Loops = Vec<Vec<(Vec<Point3>, Option<sa::Curve3D>)>>;

fn boundary_loops(cs: &CompressedShell<tm::Point3, sa::Curve3D, sa::Surface>, f: usize, um: f64, n: usize) -> Loops {
    let face = &cs.faces[f];
    let mut loops = Vec::new();
    for b in &face.boundaries {
        let mut edges = Vec::new();
        for ei in b {
            let c = &cs.edges[ei.index].curve;
            let (t0, t1) = c.range_tuple();
            let mut pts: Vec<Point3> =
                (0..=n).map(|k| Point3::from(np(c.subs(t0 + (t1 - t0) * k as f64 / n as f64)).coords * um)).collect();
            let mut curve = c.clone();
            if !ei.orientation {
                pts.reverse();
                curve.invert();
            }
            edges.push((pts, Some(curve)));
        }
        loops.push(edges);
    }
    loops
}

/// Plane trim from the boundary loops: lines, circle arcs, adaptive polylines.
fn plane_trim(plane: &Plane, loops: &Loops, um: f64, polylines: &mut usize) -> Result<Trim, String> {
    let pl = plane.placement;
    let uv = |p: &Point3| {
        let l = pl.to_local(p);
        [l.x, l.y]
    };
    let mut out = Vec::new();
    for lp in loops {
        let mut curves: Vec<TrimCurve> = Vec::new();
        for (pts, curve) in lp {
            let (a, b) = (uv(&pts[0]), uv(&pts[pts.len() - 1]));
            match curve {
                Some(sa::Curve3D::Line(_)) => curves.push(TrimCurve::Line { from: a, to: b }),
                Some(c) => {
                    let (t0, t1) = c.range_tuple();
                    let at = |t: f64| uv(&Point3::from(np(c.subs(t)).coords * um));
                    let s64: Vec<[f64; 2]> = (0..=64).map(|k| at(t0 + (t1 - t0) * k as f64 / 64.0)).collect();
                    if let Some(arc) = circle_arc(&s64) {
                        curves.push(arc);
                        continue;
                    }
                    // Polyline: double the segment count until every mid point of a
                    // segment lies within 1e-3 µm of its chord.
                    let mut n = 64;
                    let samples = loop {
                        let s: Vec<[f64; 2]> = (0..=n).map(|k| at(t0 + (t1 - t0) * k as f64 / n as f64)).collect();
                        let dev = (0..n)
                            .map(|k| {
                                let m = at(t0 + (t1 - t0) * (k as f64 + 0.5) / n as f64);
                                crate::tessellate::point_segment_distance(m, s[k], s[k + 1])
                            })
                            .fold(0.0, f64::max);
                        if dev <= 1e-3 || n >= 8192 {
                            break s;
                        }
                        n *= 2;
                    };
                    *polylines += 1;
                    curves.extend(samples.windows(2).map(|w| TrimCurve::Line { from: w[0], to: w[1] }));
                }
                None => curves.push(TrimCurve::Line { from: a, to: b }),
            }
        }
        // Snap each curve's start onto the previous curve's end (vertices agree only to the
        // writer's confusion tolerance, 1e-7 mm for OpenCascade).
        let n = curves.len();
        for i in 0..n {
            let e = curves[(i + n - 1) % n].end();
            if let TrimCurve::Line { from, .. } = &mut curves[i] {
                *from = e;
            } else {
                let s0 = curves[i].start();
                if let TrimCurve::Line { to, .. } = &mut curves[(i + n - 1) % n] {
                    *to = s0;
                }
            }
        }
        curves.retain(|c| !matches!(c, TrimCurve::Line { from, to } if from == to));
        if curves.is_empty() {
            continue;
        }
        out.push(TrimLoop::try_new(curves).map_err(|e| e.to_string())?);
    }
    if out.is_empty() {
        return Err("plane face without boundary".into());
    }
    Ok(Trim::Loops { loops: out })
}

/// (u, v) polygon trim of a curved face from its boundary samples.
fn curved_trim(s: &SurfaceGeometry, loops: &Loops) -> Result<Trim, String> {
    let per_u = s.u_period();
    let per_v = s.v_period();
    let is_sphere = matches!(s, SurfaceGeometry::Sphere(_));
    if loops.is_empty() {
        return match s {
            SurfaceGeometry::Sphere(_) => Ok(Trim::Rect { u: [0.0, TAU], v: [-FRAC_PI_2, FRAC_PI_2] }),
            SurfaceGeometry::Torus(_) => Ok(Trim::Rect { u: [0.0, TAU], v: [0.0, TAU] }),
            _ => Err("a face without boundary on a surface that is not closed".into()),
        };
    }
    let unwrap = |prev: f64, x: f64, per: Option<f64>| match per {
        Some(p) => prev + (x - prev + p / 2.0).rem_euclid(p) - p / 2.0,
        None => x,
    };
    let mut polys: Vec<Vec<[f64; 2]>> = Vec::new();
    let mut open_in_u = false;
    for lp in loops {
        let pts: Vec<Point3> = lp.iter().flat_map(|(p, _)| p[..p.len() - 1].iter().copied()).collect();
        let mut raw: Vec<Option<[f64; 2]>> = Vec::new();
        for p in &pts {
            let pr = s.project(p);
            let pole = is_sphere && pr.uv[1].abs() > FRAC_PI_2 - 1e-7;
            raw.push(if pole { None } else { Some(pr.uv) });
        }
        let mut poly: Vec<[f64; 2]> = Vec::new();
        let n = raw.len();
        for k in 0..n {
            match raw[k] {
                Some(q) => {
                    let q = match poly.last() {
                        Some(l) => [unwrap(l[0], q[0], per_u), unwrap(l[1], q[1], per_v)],
                        None => q,
                    };
                    poly.push(q);
                }
                None => {
                    // A pole: the boundary runs along v = ±π/2 from the u of the edge
                    // arriving to the u of the edge leaving.
                    let vp = s.project(&pts[k]).uv[1].signum() * FRAC_PI_2;
                    let prev = (1..n).map(|d| raw[(k + n - d) % n]).find_map(|x| x);
                    let next = (1..n).map(|d| raw[(k + d) % n]).find_map(|x| x);
                    let (Some(a), Some(b)) = (prev, next) else { return Err("a boundary made of poles only".into()) };
                    let ua = match poly.last() {
                        Some(l) => unwrap(l[0], a[0], per_u),
                        None => a[0],
                    };
                    let ub = unwrap(ua, b[0], per_u);
                    poly.push([ua, vp]);
                    poly.push([ub, vp]);
                }
            }
        }
        if let (Some(p), Some(f)) = (per_u, poly.first()) {
            let l = poly[poly.len() - 1];
            if (unwrap(l[0], f[0], per_u) - f[0]).abs() > p / 2.0 {
                open_in_u = true;
            }
        }
        poly.dedup_by(|a, b| (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12);
        polys.push(poly);
    }
    let all = polys.iter().flatten();
    let (mut u0, mut u1, mut v0, mut v1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for q in all {
        (u0, u1, v0, v1) = (u0.min(q[0]), u1.max(q[0]), v0.min(q[1]), v1.max(q[1]));
    }
    if open_in_u {
        // Loops going round the axis (no seam edge): the face is the band between them.
        return Ok(Trim::Rect { u: [u0, u0 + per_u.unwrap_or(TAU)], v: [v0, v1] });
    }
    let eps = 1e-9 * (1.0 + u1.abs().max(u0.abs()) + v1.abs().max(v0.abs()));
    let on_rect =
        |q: &[f64; 2]| (q[0] - u0).abs() < eps || (q[0] - u1).abs() < eps || (q[1] - v0).abs() < eps || (q[1] - v1).abs() < eps;
    let edges_axis_aligned = polys.iter().all(|p| {
        (0..p.len()).all(|k| {
            let (a, b) = (p[k], p[(k + 1) % p.len()]);
            (a[0] - b[0]).abs() < eps || (a[1] - b[1]).abs() < eps
        })
    });
    if polys.len() == 1 && polys[0].iter().all(on_rect) && edges_axis_aligned {
        return Ok(Trim::Rect { u: [u0, u1], v: [v0, v1] });
    }
    // Hole loops into the outer loop's period.
    let mut out = Vec::new();
    for (i, mut p) in polys.into_iter().enumerate() {
        if let (Some(per), true) = (per_u, i > 0) {
            let mean = p.iter().map(|q| q[0]).sum::<f64>() / p.len() as f64;
            let k = ((mean - u0) / per).floor();
            for q in &mut p {
                q[0] -= k * per;
            }
        }
        // Drop collinear interior points (a circle edge maps to a straight uv line).
        let m = p.len();
        let keep: Vec<[f64; 2]> = (0..m)
            .filter(|&k| {
                let (a, b, c) = (p[(k + m - 1) % m], p[k], p[(k + 1) % m]);
                let cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
                cross.abs() > 1e-12 * (1.0 + (c[0] - a[0]).hypot(c[1] - a[1])).powi(2)
            })
            .map(|k| p[k])
            .collect();
        out.push(TrimLoop::polygon(if keep.len() >= 3 { &keep } else { &p }).map_err(|e| e.to_string())?);
    }
    Ok(Trim::Loops { loops: out })
}

/// A NURBS that is really a plane, cylinder or cone (how truck writes them): the primitive.
fn recognise(n: &NurbsSurface) -> Option<(SurfaceGeometry, bool)> {
    const N: usize = 9;
    let (du, dv) = n.domain();
    let mut pts = Vec::with_capacity(N * N);
    let mut nrm = Vec::with_capacity(N * N);
    for a in 0..N {
        for b in 0..N {
            let u = du[0] + (du[1] - du[0]) * a as f64 / (N - 1) as f64;
            let v = dv[0] + (dv[1] - dv[0]) * b as f64 / (N - 1) as f64;
            let d = n.eval(u, v);
            pts.push(d.point);
            nrm.push(d.normal()?);
        }
    }
    let tol = 1e-9 * n.size().max(1.0);
    if nrm.iter().all(|q| (q - nrm[0]).norm() < 1e-9) && pts.iter().all(|p| (p - pts[0]).dot(&nrm[0]).abs() < tol) {
        return Some((Plane::try_new(pts[0], nrm[0]).ok()?.into(), false));
    }
    if let Some((c, r)) = fit_cylinder(&pts, &nrm, tol) {
        return Some((c.into(), r));
    }
    fit_cone(&pts, &nrm, N, tol).map(|(c, r)| (c.into(), r))
}

/// Multiplies every length of the geometry entities by `f` (the file unit → mm), so
/// that truck works in millimetres whatever the file's unit: its fixed `TOLERANCE`
/// (1e-6) and the tessellation tolerance then mean the same everywhere. Lengths are the
/// coordinates of `CARTESIAN_POINT`s, the magnitude of `VECTOR`s and the radii / semi-axes
/// of conics and elementary surfaces (not the cone's semi-angle).
fn scale_lengths(entities: &mut [EntityInstance], f: f64) {
    fn scale(p: &mut Parameter, f: f64) {
        match p {
            Parameter::Real(x) => *x *= f,
            Parameter::Integer(i) => *p = Parameter::Real(*i as f64 * f),
            Parameter::List(l) => l.iter_mut().for_each(|q| scale(q, f)),
            Parameter::Typed { parameter, .. } => scale(parameter, f),
            _ => {}
        }
    }
    for e in entities {
        let recs: Vec<&mut Record> = match e {
            EntityInstance::Simple { record, .. } => vec![record],
            EntityInstance::Complex { subsuper, .. } => subsuper.0.iter_mut().collect(),
        };
        for r in recs {
            let idx: &[usize] = match r.name.as_str() {
                "CARTESIAN_POINT" | "VECTOR" | "CIRCLE" | "CYLINDRICAL_SURFACE" | "CONICAL_SURFACE" | "SPHERICAL_SURFACE"
                | "PARABOLA" => &[2],
                "ELLIPSE" | "HYPERBOLA" | "TOROIDAL_SURFACE" => &[2, 3],
                _ => continue,
            };
            let idx: &[usize] = if r.name == "CARTESIAN_POINT" { &[1] } else { idx };
            if let Parameter::List(l) = &mut r.parameter {
                for &i in idx {
                    if let Some(q) = l.get_mut(i) {
                        scale(q, f);
                    }
                }
            }
        }
    }
}

/// Multiplies the plane angles truck-stepio reads (a `CONICAL_SURFACE`'s semi-angle) by
/// `f`, the file's angle unit in radians.
fn scale_angles(entities: &mut [EntityInstance], f: f64) {
    for e in entities {
        let recs: Vec<&mut Record> = match e {
            EntityInstance::Simple { record, .. } => vec![record],
            EntityInstance::Complex { subsuper, .. } => subsuper.0.iter_mut().collect(),
        };
        for r in recs {
            if r.name != "CONICAL_SURFACE" {
                continue;
            }
            if let Parameter::List(l) = &mut r.parameter {
                match l.get_mut(3) {
                    Some(Parameter::Real(x)) => *x *= f,
                    Some(p @ Parameter::Integer(_)) => {
                        if let Parameter::Integer(i) = *p {
                            *p = Parameter::Real(i as f64 * f);
                        }
                    }
                    _ => {}
                }
            }
        }
    }
}

/// Scales every DIRECTION to unit length. ISO 10303-42 defines a direction by its ratios,
/// normalised where used; truck takes them as written, so the fuzz harness's sphere with
/// axis ratios (65535, 0, 1) was tessellated as an object 100 m across (4.5 s) while its
/// exact surface was the 1.6 mm ball. A zero or non-finite direction is an error.
fn normalize_directions(entities: &mut [EntityInstance]) -> Result<(), String> {
    for e in entities {
        let (id, recs): (u64, Vec<&mut Record>) = match e {
            EntityInstance::Simple { id, record } => (*id, vec![record]),
            EntityInstance::Complex { id, subsuper } => (*id, subsuper.0.iter_mut().collect()),
        };
        for r in recs {
            if r.name != "DIRECTION" {
                continue;
            }
            let Parameter::List(l) = &mut r.parameter else { continue };
            let Some(Parameter::List(ratios)) = l.get_mut(1) else { continue };
            let value = |p: &Parameter| match p {
                Parameter::Real(x) => Some(*x),
                Parameter::Integer(i) => Some(*i as f64),
                _ => None,
            };
            let Some(v) = ratios.iter().map(value).collect::<Option<Vec<f64>>>() else { continue };
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !(norm.is_finite() && norm > 0.0) {
                return Err(format!("DIRECTION #{id}: direction ratios {v:?} have no direction (zero or not finite)"));
            }
            for (p, x) in ratios.iter_mut().zip(v) {
                *p = Parameter::Real(x / norm);
            }
        }
    }
    Ok(())
}

/// Writes out the reference direction of every `AXIS2_PLACEMENT_3D` that omits it (`$`)
/// while its axis is the x axis. ISO 10303-42 then takes the y axis; truck-stepio takes
/// x whatever the axis, orthogonalises it to nothing and builds a frame of NaNs (a CATIA
/// V5 bracket of step-real: circles on x-axis placements, which then panicked truck's
/// circle division). A new `DIRECTION('',(0.,1.,0.))` entity is added for them.
fn fill_default_ref_directions(entities: &mut Vec<EntityInstance>) {
    let mut x_axes: HashSet<u64> = HashSet::new();
    let mut max_id = 0;
    for e in entities.iter() {
        let (id, recs): (u64, Vec<&Record>) = match e {
            EntityInstance::Simple { id, record } => (*id, vec![record]),
            EntityInstance::Complex { id, subsuper } => (*id, subsuper.0.iter().collect()),
        };
        max_id = max_id.max(id);
        for r in recs {
            if r.name != "DIRECTION" {
                continue;
            }
            let Some(v) = params(r).get(1).and_then(as_list).map(|l| l.iter().filter_map(as_real).collect::<Vec<f64>>()) else { continue };
            // Normalised already (normalize_directions).
            if v.len() == 3 && v[1].hypot(v[2]) < 1e-9 {
                x_axes.insert(id);
            }
        }
    }
    let y_id = max_id + 1;
    let mut used = false;
    for e in entities.iter_mut() {
        let EntityInstance::Simple { record, .. } = e else { continue };
        if record.name != "AXIS2_PLACEMENT_3D" {
            continue;
        }
        let Parameter::List(l) = &mut record.parameter else { continue };
        let on_x = l.get(2).and_then(as_ref).is_some_and(|d| x_axes.contains(&d));
        if on_x && matches!(l.get(3), Some(Parameter::NotProvided)) {
            l[3] = Parameter::Ref(Name::Entity(y_id));
            used = true;
        }
    }
    if used {
        entities.push(EntityInstance::Simple {
            id: y_id,
            record: Record {
                name: "DIRECTION".into(),
                parameter: Parameter::List(vec![
                    Parameter::String(String::new()),
                    Parameter::List(vec![Parameter::Real(0.0), Parameter::Real(1.0), Parameter::Real(0.0)]),
                ]),
            },
        });
    }
}

/// Largest length (mm) a coordinate or radius may have: 10 m, far beyond any part
/// mesometry measures, far below what makes the tessellation run for ever.
const MAX_LENGTH_MM: f64 = 1.0e4;
/// Largest integer (a degree, a knot multiplicity) a B-spline record may hold.
const MAX_SPLINE_INTEGER: i64 = 10_000;

/// Refuses numbers no real part has, before truck sees them: the fuzz harness found that
/// truck's tessellation of a surface 10¹² mm across, and the expansion of a knot
/// multiplicity of 2⁶³, never end (docs/robustness.md). Returns the extent of the
/// CARTESIAN_POINTs (mm; the data are in mm here).
fn check_magnitudes(ast: &Ast, path: &Path) -> Result<f64, CadError> {
    fn walk(p: &Parameter, f: &mut dyn FnMut(&Parameter) -> Result<(), String>) -> Result<(), String> {
        f(p)?;
        match p {
            Parameter::List(l) => l.iter().try_for_each(|q| walk(q, f)),
            Parameter::Typed { parameter, .. } => walk(parameter, f),
            _ => Ok(()),
        }
    }
    let mut ids: Vec<u64> = ast.records.keys().copied().collect();
    ids.sort_unstable();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for id in ids {
        for r in &ast.records[&id] {
            let name = r.name.as_str();
            let lengthy = matches!(
                name,
                "CARTESIAN_POINT" | "CYLINDRICAL_SURFACE" | "CONICAL_SURFACE" | "SPHERICAL_SURFACE"
                    | "TOROIDAL_SURFACE" | "CIRCLE" | "ELLIPSE" | "VECTOR"
            );
            let spline = name.starts_with("B_SPLINE") || name.starts_with("BEZIER");
            let point = name == "CARTESIAN_POINT";
            walk(&r.parameter, &mut |p| {
                let x = match p {
                    Parameter::Real(x) => *x,
                    Parameter::Integer(i) => {
                        // Degrees and knot multiplicities are ≥ 1; truck-stepio turns a
                        // negative one into a usize of 2⁶⁴ − 1 and a knot vector that
                        // fills the memory (the fuzz harness: 24 GB for a 10 KB file).
                        if spline && !(1..=MAX_SPLINE_INTEGER).contains(i) {
                            return Err(format!(
                                "{name} #{id}: {i} is not a plausible degree or knot multiplicity (1 to {MAX_SPLINE_INTEGER})"
                            ));
                        }
                        *i as f64
                    }
                    _ => return Ok(()),
                };
                // (Directions are checked, and normalised, by `normalize_directions`.)
                if lengthy && !x.is_finite() {
                    return Err(format!("{name} #{id}: a number is not finite"));
                }
                if lengthy && x.abs() > MAX_LENGTH_MM {
                    return Err(format!("{name} #{id}: {x} mm is beyond the {MAX_LENGTH_MM} mm any part measures"));
                }
                if point {
                    lo = lo.min(x);
                    hi = hi.max(x);
                }
                Ok(())
            })
            .map_err(|m| file_err(path, None, m))?;
        }
    }
    Ok(if hi >= lo { hi - lo } else { 0.0 })
}

type CShell = CompressedShell<tm::Point3, sa::Curve3D, sa::Surface>;
type UvRange = ((f64, f64), (f64, f64));

/// Triangle budget of the import's tessellation for the whole part. The mesh carries
/// volume, area, the BVH candidate search (bounded by the model's chordal tolerance, so a
/// coarser mesh stays correct), sampling (samples are projected onto the exact faces) and
/// display: none of them needs 10⁶ triangles on a LIGA part (the largest OpenCascade
/// fixture has 1.6·10⁵). Beyond it truck-meshalgo's time grows faster than the count
/// (its in-trim test is O(grid points × boundary points)): measured on the built-in
/// spring, 2.6·10⁵ triangles 8 s, 7·10⁵ 20 s, 1.05·10⁶ ~60 s, 10⁷ 400 s.
pub const TRIANGLE_BUDGET: f64 = 1.0e6;

/// The (u, v) box truck-meshalgo divides for face `f`: the bounding box of the face's
/// boundary in the surface's parameters (what `insert_surface` takes from the trimming
/// polygon), the whole period in a periodic direction the boundary winds around, the
/// surface's own range where the boundary says nothing (no boundary, or holes only).
/// Boundary points are the edges' 33 samples each, projected as truck-meshalgo projects
/// them (exact search first, nearest point second, hint chained along the loop).
fn face_uv_range(cs: &CShell, f: usize) -> Option<UvRange> {
    use tm::{SearchNearestParameter, SearchParameter, D2};
    let face = &cs.faces[f];
    let s = &face.surface;
    let (ur, vr) = tm::ParametricSurface::try_range_tuple(s);
    let periods = [tm::ParametricSurface::u_period(s), tm::ParametricSurface::v_period(s)];
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let mut wraps = [false; 2];
    let mut outer = false;
    for b in &face.boundaries {
        let mut prev: Option<(f64, f64)> = None;
        let mut first: Option<(f64, f64)> = None;
        let mut area = 0.0;
        for ei in b {
            let Some(e) = cs.edges.get(ei.index) else { continue };
            let (t0, t1) = e.curve.range_tuple();
            for k in 0..=32 {
                let k = if ei.orientation { k } else { 32 - k };
                let p = e.curve.subs(t0 + (t1 - t0) * k as f64 / 32.0);
                let found = SearchParameter::<D2>::search_parameter(s, p, prev, 100)
                    .or_else(|| SearchParameter::<D2>::search_parameter(s, p, None, 100))
                    .or_else(|| SearchNearestParameter::<D2>::search_nearest_parameter(s, p, prev, 100))
                    .or_else(|| SearchNearestParameter::<D2>::search_nearest_parameter(s, p, None, 100));
                let Some(mut uv) = found else { continue };
                if !(uv.0.is_finite() && uv.1.is_finite()) {
                    continue;
                }
                if let Some(q) = prev {
                    // Unwrap across the seam as truck-meshalgo does (nearest copy).
                    if let Some(per) = periods[0] {
                        uv.0 -= per * ((uv.0 - q.0) / per).round();
                    }
                    if let Some(per) = periods[1] {
                        uv.1 -= per * ((uv.1 - q.1) / per).round();
                    }
                    area += (q.0 + uv.0) * (uv.1 - q.1);
                }
                lo = [lo[0].min(uv.0), lo[1].min(uv.1)];
                hi = [hi[0].max(uv.0), hi[1].max(uv.1)];
                first.get_or_insert(uv);
                prev = Some(uv);
            }
        }
        if let (Some(a), Some(z)) = (first, prev) {
            for d in 0..2 {
                let (x0, x1) = if d == 0 { (a.0, z.0) } else { (a.1, z.1) };
                if periods[d].is_some_and(|per| (x1 - x0).abs() > 0.5 * per) {
                    wraps[d] = true;
                }
            }
            area += (z.0 + a.0) * (a.1 - z.1);
            outer |= area > 0.0;
        }
    }
    // A loop winding around a period is closed by truck-meshalgo along the range's ends:
    // an outer boundary.
    outer |= wraps[0] || wraps[1];
    let known = hi[0] >= lo[0] && hi[1] >= lo[1] && outer;
    let side = |r: Option<(f64, f64)>, d: usize| -> Option<(f64, f64)> {
        match (known, periods[d], r) {
            (true, Some(per), r) if wraps[d] => Some(r.unwrap_or((lo[d], lo[d] + per))),
            // Shifted by whole periods into the range, as truck-meshalgo shifts a loop.
            (true, Some(per), Some(r)) => {
                let shift = per * (((lo[d] + hi[d]) / 2.0 - r.0) / per).floor();
                Some((lo[d] - shift, hi[d] - shift))
            }
            (true, None, Some(r)) => Some((lo[d].max(r.0), hi[d].min(r.1))),
            (true, _, None) => Some((lo[d], hi[d])),
            // No boundary, or holes only: truck-meshalgo divides the surface's whole range.
            (false, _, r) => r,
        }
    };
    let (u, v) = (side(ur, 0)?, side(vr, 1)?);
    (u.1 >= u.0 && v.1 >= v.0).then_some((u, v))
}

/// truck-meshalgo's triangle count for `shells` at tolerance `tol` (mm), from its own
/// divisions: each face's `parameter_division` grid over its (u, v) box (two triangles a
/// cell; an upper bound for a trimmed face) plus the edge polylines' points (each the
/// corner of about one triangle in either face).
fn triangle_estimate(shells: &[(&CShell, Vec<Option<UvRange>>)], tol: f64) -> f64 {
    use tm::{ParameterDivision1D, ParameterDivision2D};
    let mut n = 0.0;
    for (cs, ranges) in shells {
        for e in &cs.edges {
            n += 2.0 * e.curve.parameter_division(e.curve.range_tuple(), tol).0.len() as f64;
        }
        for (face, r) in cs.faces.iter().zip(ranges) {
            if let Some(r) = r {
                let (ud, vd) = face.surface.parameter_division(*r, tol);
                n += 2.0 * (ud.len().saturating_sub(1) * vd.len().saturating_sub(1)) as f64;
            }
        }
    }
    n
}

/// How far (mm) a face's boundary vertex may lie from its edge's polyline point and still
/// be moved onto it. truck-meshalgo re-projects each edge polyline point onto every face
/// it bounds and evaluates the surface there; its Newton iterations stop at truck's
/// `TOLERANCE` (1e-6, mm here) relative to the derivatives, so the two faces' copies of a
/// point differ: measured 8.5e-8 mm on the spring's coil/cap circle (1.4e-7 of its size,
/// above the weld's 1e-7: 32 open edges at 1 µm). 10× `TOLERANCE`, but at most a tenth
/// of the tessellation tolerance, far below any triangle's edge.
fn snap_distance(tol_mm: f64) -> f64 {
    (10.0 * tm::TOLERANCE).min(0.1 * tol_mm)
}

/// The points of a shell's tessellated edges, hashed on a grid of `cell` mm.
struct EdgePoints {
    cell: f64,
    grid: HashMap<[i64; 3], Vec<tm::Point3>>,
}

impl EdgePoints {
    fn new(points: impl Iterator<Item = tm::Point3>, cell: f64) -> Self {
        let mut e = EdgePoints { cell, grid: HashMap::new() };
        for p in points {
            e.grid.entry(e.key(p)).or_default().push(p);
        }
        e
    }

    fn key(&self, p: tm::Point3) -> [i64; 3] {
        [(p.x / self.cell).floor() as i64, (p.y / self.cell).floor() as i64, (p.z / self.cell).floor() as i64]
    }

    /// The nearest edge point within `cell` of `p`.
    fn nearest(&self, p: tm::Point3) -> Option<tm::Point3> {
        use tm::MetricSpace;
        let k = self.key(p);
        let mut best: Option<(f64, tm::Point3)> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    for q in self.grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]).into_iter().flatten() {
                        let d = p.distance(*q);
                        if d <= self.cell && best.is_none_or(|(bd, _)| d < bd) {
                            best = Some((d, *q));
                        }
                    }
                }
            }
        }
        best.map(|(_, q)| q)
    }
}

/// A face's vertex positions with its boundary vertices (ends of triangle edges used
/// once) moved onto the shell's edge polyline points they are copies of, so the faces
/// sharing an edge share its points exactly and the weld closes them.
fn snap_boundary(positions: &[tm::Point3], tris: &[[usize; 3]], edges: &EdgePoints) -> Vec<tm::Point3> {
    let mut uses: HashMap<(usize, usize), u32> = HashMap::new();
    for t in tris {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *uses.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    let mut out = positions.to_vec();
    let mut done = HashSet::new();
    for (&(a, b), _) in uses.iter().filter(|(_, &n)| n == 1) {
        for v in [a, b] {
            if v < out.len() && done.insert(v) {
                if let Some(q) = edges.nearest(positions[v]) {
                    out[v] = q;
                }
            }
        }
    }
    out
}

/// What [`budget_tolerance`] chose.
struct Budgeted {
    /// Tolerance (mm) to give truck-meshalgo.
    tolerance: f64,
    /// [`triangle_estimate`] at it.
    estimate: f64,
    /// The count at the next finer step, which exceeds the budget: estimated, or (when
    /// `true`) predicted from the growth of the coarser steps and not computed. `None`
    /// when the asked tolerance fits, or when even the cap does not.
    rejected: Option<(f64, bool)>,
}

/// The tolerance (mm) to tessellate `shells` at: `asked`, or the finest of `asked`·2ᵏ
/// whose [`triangle_estimate`] fits `budget`, but never above `cap` (then the budget is
/// exceeded). Searched coarse to fine, from the largest step not above `start`: the
/// estimate costs about what truck's own division does (12 µs a triangle on the spring's
/// coil, whose every NURBS evaluation sums all control points), so starting at the asked
/// tolerance would cost what the budget is there to avoid. A finer step is not even
/// estimated when the growth of the last two (×2–×4 a halving: each direction of the
/// dyadic grid doubles or not) predicts it over the budget.
fn budget_tolerance(shells: &[(&CShell, Vec<Option<UvRange>>)], asked: f64, start: f64, cap: f64, budget: f64) -> Budgeted {
    let cap = cap.max(asked);
    let step = |k: i32| asked * 2f64.powi(k);
    let mut k = 0;
    while k < 64 && step(k + 1) <= start.min(cap) {
        k += 1;
    }
    let mut n = triangle_estimate(shells, step(k));
    // Too many already at the start: coarser, up to the cap.
    while n > budget && k < 64 && step(k + 1) <= cap {
        k += 1;
        n = triangle_estimate(shells, step(k));
    }
    if n > budget {
        return Budgeted { tolerance: step(k), estimate: n, rejected: None };
    }
    // Finer while the next step fits.
    let mut coarser: Option<f64> = None;
    while k > 0 {
        if let Some(c) = coarser.filter(|&c| c > 0.0) {
            let predicted = n * (n / c).clamp(1.0, 4.0);
            if predicted > budget {
                return Budgeted { tolerance: step(k), estimate: n, rejected: Some((predicted, true)) };
            }
        }
        let n1 = triangle_estimate(shells, step(k - 1));
        if n1 > budget {
            return Budgeted { tolerance: step(k), estimate: n, rejected: Some((n1, false)) };
        }
        k -= 1;
        coarser = Some(n);
        n = n1;
    }
    Budgeted { tolerance: asked, estimate: n, rejected: None }
}

/// The largest radius (mm; the data are in mm here) of a CIRCLE, or semi-axis of an
/// ELLIPSE, in the file.
fn largest_circle_mm(ast: &Ast) -> f64 {
    let mut r: f64 = 0.0;
    for rs in ast.records.values() {
        for rec in rs {
            let idx: &[usize] = match rec.name.as_str() {
                "CIRCLE" => &[2],
                "ELLIPSE" => &[2, 3],
                _ => continue,
            };
            for &i in idx {
                if let Some(x) = params(rec).get(i).and_then(as_real) {
                    if x.is_finite() {
                        r = r.max(x.abs());
                    }
                }
            }
        }
    }
    r
}

/// The widest gap of a tessellation: the boundary vertex (an end of a triangle edge used
/// once) farthest from the boundary of every other face, as `(face index, distance µm)`,
/// if that distance exceeds `tol` — or if the check would cost more than ~10⁸ distance
/// evaluations (then reported as an infinite gap: not verified is not accepted).
fn tessellation_gap(mesh: &TriMesh, tol: f64) -> Option<(usize, f64)> {
    let mut uses: HashMap<(u32, u32), (u32, u32)> = HashMap::new();
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            let e = uses.entry((a.min(b), a.max(b))).or_insert((0, mesh.face_ids[t]));
            e.0 += 1;
        }
    }
    let segments: Vec<(u32, u32, u32)> = uses.iter().filter(|(_, v)| v.0 == 1).map(|(k, v)| (k.0, k.1, v.1)).collect();
    if segments.is_empty() {
        return None;
    }
    let cell = tol.max(1e-9);
    let key = |p: &Point3| [(p.x / cell).floor() as i64, (p.y / cell).floor() as i64, (p.z / cell).floor() as i64];
    let mut grid: HashMap<[i64; 3], Vec<(u32, u32)>> = HashMap::new();
    for &(a, b, f) in &segments {
        for v in [a, b] {
            grid.entry(key(&mesh.vertices[v as usize])).or_default().push((v, f));
        }
    }
    // Vertices with a vertex of another face's boundary within `tol`: closed up to the weld.
    let mut far: Vec<(u32, u32)> = Vec::new();
    let mut seen = HashSet::new();
    for &(a, b, f) in &segments {
        for v in [a, b] {
            if !seen.insert((v, f)) {
                continue;
            }
            let p = mesh.vertices[v as usize];
            let k = key(&p);
            let mut near = false;
            'cells: for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        for &(w, g) in grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]).into_iter().flatten() {
                            if g != f && (mesh.vertices[w as usize] - p).norm() <= tol {
                                near = true;
                                break 'cells;
                            }
                        }
                    }
                }
            }
            if !near {
                far.push((v, f));
            }
        }
    }
    if far.is_empty() {
        return None;
    }
    if far.len() as f64 * segments.len() as f64 > 1e8 {
        return Some((far[0].1 as usize, f64::INFINITY));
    }
    // The rest: distance to the other faces' boundary segments (T-junctions).
    let mut worst: Option<(usize, f64)> = None;
    for (v, f) in far {
        let p = mesh.vertices[v as usize];
        let d = segments
            .iter()
            .filter(|s| s.2 != f)
            .map(|&(a, b, _)| {
                let (a, b) = (mesh.vertices[a as usize], mesh.vertices[b as usize]);
                let ab = b - a;
                let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-300)).clamp(0.0, 1.0);
                (a + ab * t - p).norm()
            })
            .fold(f64::INFINITY, f64::min);
        if d > tol && worst.is_none_or(|(_, w)| d > w) {
            worst = Some((f as usize, d));
        }
    }
    worst
}

/// One shell, converted and tessellated in its own coordinates (µm).
struct ShellMesh {
    faces: Vec<Face>,
    /// The file's face names (may be empty).
    face_names: Vec<String>,
    /// Welded; `face_ids` index `faces`.
    mesh: TriMesh,
    /// `(face entity, surface entity)` of each face, for messages.
    step_faces: Vec<(u64, u64)>,
}

/// Turns closed shells whose tessellation encloses the wrong sign of volume around, then
/// places every instance of `structure`: its shells' faces and triangles moved to the
/// instance's placement. A part (no product nesting) keeps one feature per face named
/// after the file's face; in an assembly each instance is one feature named after its
/// product path and occurrence number (`AS1/L-BRACKET#2`).
fn place_instances(
    ast: &Ast,
    structure: &crate::step_assembly::Structure,
    meshed: &mut HashMap<u64, ShellMesh>,
    report: &mut StepImportReport,
    path: &Path,
    tolerance_um: f64,
) -> Result<(Vec<Face>, Vec<Feature>, TriMesh), CadError> {
    let voids: HashSet<u64> = structure.instances.iter().flat_map(|i| i.shells.iter().filter(|s| s.1).map(|s| s.0)).collect();
    let mut ids: Vec<u64> = meshed.keys().copied().collect();
    ids.sort_unstable();
    for sid in ids {
        let sm = meshed.get_mut(&sid).unwrap_or_else(|| unreachable!());
        if !ast.has(sid, "CLOSED_SHELL") {
            continue;
        }
        // A closed shell whose tessellation is open beyond the tessellation tolerance has
        // lost or mis-trimmed a face: its area and volume would be silently wrong. Refused,
        // naming the face. (truck-meshalgo leaves T-junctions where two faces divide a shared
        // edge differently: cracks of no width, which change neither area nor volume.)
        if let Some((f, gap)) = tessellation_gap(&sm.mesh, tolerance_um) {
            return Err(CadError::Unsupported(format!(
                "{}: CLOSED_SHELL #{sid}: its tessellation is open: face #{} (entity #{} {}) ends {gap:.3} µm from the \
                 faces it shares edges with, more than the {tolerance_um} µm tolerance (truck-meshalgo could not trim it)",
                path.display(),
                sm.step_faces[f].0,
                sm.step_faces[f].1,
                ast.name(sm.step_faces[f].1)
            )));
        }
        let v = sm.mesh.volume();
        if (v < 0.0) != voids.contains(&sid) {
            for t in &mut sm.mesh.triangles {
                t.swap(1, 2);
            }
            for f in &mut sm.faces {
                f.reversed = !f.reversed;
            }
            report.shells_reoriented += 1;
        }
    }
    let assembly = structure.instances.iter().any(|i| i.path.len() >= 2);
    let mut faces: Vec<Face> = Vec::new();
    let mut features: Vec<Feature> = Vec::new();
    let mut mesh = TriMesh::default();
    let mut names = HashSet::new();
    let mut per_path: HashMap<String, usize> = HashMap::new();
    for inst in &structure.instances {
        let identity = inst.placement == nalgebra::Isometry3::identity();
        // The structure is in mm (the data were scaled), the model in µm.
        let mut iso = inst.placement;
        iso.translation.vector *= 1000.0;
        let name = if assembly {
            let base = if inst.path.is_empty() { format!("#{} {}", inst.item, inst.kind) } else { inst.path.join("/") };
            let n = per_path.entry(base.clone()).or_insert(0);
            *n += 1;
            format!("{base}#{n}")
        } else {
            format!("#{} {}", inst.item, inst.kind)
        };
        let feature = assembly.then(|| {
            features.push(Feature::new(name.clone(), None));
            FeatureId((features.len() - 1) as u32)
        });
        let first = faces.len();
        for &(sid, _) in &inst.shells {
            let sm = meshed.get(&sid).ok_or_else(|| {
                file_err(path, None, format!("{} #{}: its shell #{sid} {} is not a CLOSED_SHELL or OPEN_SHELL", inst.kind, inst.item, ast.name(sid)))
            })?;
            let base = faces.len();
            for (k, f) in sm.faces.iter().enumerate() {
                let mut f = if identity {
                    f.clone()
                } else {
                    crate::step_assembly::moved_face(f, &iso).map_err(|why| file_err(path, None, format!("instance {name}: {why}")))?
                };
                f.feature = Some(match feature {
                    Some(id) => id,
                    None => {
                        let fi = base + k;
                        let own = &sm.face_names[k];
                        let mut fname = if own.is_empty() { format!("face {fi}") } else { own.clone() };
                        if !names.insert(fname.clone()) {
                            fname = format!("{fname} (face {fi})");
                            names.insert(fname.clone());
                        }
                        features.push(Feature::new(fname, None));
                        FeatureId((features.len() - 1) as u32)
                    }
                });
                faces.push(f);
            }
            let b = mesh.vertices.len() as u32;
            mesh.vertices.extend(sm.mesh.vertices.iter().map(|p| if identity { *p } else { iso * p }));
            mesh.triangles.extend(sm.mesh.triangles.iter().map(|t| [t[0] + b, t[1] + b, t[2] + b]));
            mesh.face_ids.extend(sm.mesh.face_ids.iter().map(|&f| f + base as u32));
        }
        report.instances.push(StepInstance {
            name,
            item: format!("#{} {}", inst.item, inst.kind),
            shells: inst.shells.iter().map(|&(s, v)| format!("#{s} {}{}", ast.name(s), if v { " (void)" } else { "" })).collect(),
            closed: inst.shells.iter().all(|&(s, _)| ast.has(s, "CLOSED_SHELL")),
            faces: first..faces.len(),
        });
    }
    report.closed = !report.instances.is_empty() && report.instances.iter().all(|i| i.closed);
    report.products = structure.products.clone();
    report.skipped = structure.skipped.clone();
    Ok((faces, features, mesh))
}

fn import(text: &str, path: &Path, opts: &StepReadOptions) -> Result<(Model, StepImportReport), CadError> {
    // The reader bounds the nesting of parameter lists (MAX_NESTING), so neither it nor
    // truck-stepio's resolution of the records can overflow the stack on them.
    let parsed = crate::step_p21::read(text).map_err(|e| CadError::File {
        path: path.display().to_string(),
        line: Some(e.line),
        column: Some(e.column),
        message: format!("not a valid ISO 10303-21 file: {}", e.message),
    })?;
    let data0 = &parsed.section;
    // Instance names are unique (ISO 10303-21 §11). A duplicate would let the checks below
    // see one entity and truck-stepio resolve the other: the fuzz harness found a PCURVE
    // and a context both named #341, a reference cycle only truck saw (stack overflow).
    {
        let mut seen = HashSet::new();
        for &(id, line) in &parsed.lines {
            if !seen.insert(id) {
                return Err(file_err(path, Some(line), format!("entity #{id} is defined twice; instance names must be unique")));
            }
        }
    }
    let (um, rad) = {
        let mut records: HashMap<u64, Vec<&Record>> = HashMap::new();
        for e in &data0.entities {
            match e {
                EntityInstance::Simple { id, record } => records.insert(*id, vec![record]),
                EntityInstance::Complex { id, subsuper } => records.insert(*id, subsuper.0.iter().collect()),
            };
        }
        units_of(&Ast { records }, path)?
    };
    // From here on the data is in millimetres: 1000 µm each.
    let mut data = data0.clone();
    if (um - 1000.0).abs() > 1e-12 * um {
        scale_lengths(&mut data.entities, um / 1000.0);
    }
    // And plane angles in radians: truck-stepio takes a cone's semi-angle as radians
    // whatever the file's unit (CATIA V4 writes degrees: 26.57° read as 26.57 rad made a
    // surface truck-meshalgo could not tessellate, PRO7071 / PRO10363 of step-real).
    if (rad - 1.0).abs() > 1e-15 {
        scale_angles(&mut data.entities, rad);
    }
    normalize_directions(&mut data.entities).map_err(|why| file_err(path, None, why))?;
    fill_default_ref_directions(&mut data.entities);
    let data = &data;
    let file_um = um;
    let um = 1000.0;
    let rad = 1.0;
    let mut records: HashMap<u64, Vec<&Record>> = HashMap::new();
    for e in &data.entities {
        match e {
            EntityInstance::Simple { id, record } => records.insert(*id, vec![record]),
            EntityInstance::Complex { id, subsuper } => records.insert(*id, subsuper.0.iter().collect()),
        };
    }
    let ast = Ast { records };
    let extent_mm = check_magnitudes(&ast, path)?;
    let mut shells: Vec<u64> =
        ast.records.keys().copied().filter(|&id| ast.has(id, "CLOSED_SHELL") || ast.has(id, "OPEN_SHELL")).collect();
    shells.sort_unstable();
    crate::step_graph::check_reference_graph(&ast.records, &shells).map_err(|why| file_err(path, None, why))?;
    crate::step_graph::check_placements(&ast.records).map_err(|why| file_err(path, None, why))?;
    let structure = crate::step_assembly::structure(&ast, &shells).map_err(|why| file_err(path, None, why))?;
    // The tessellation's budget: at most ~2·10⁶ chordal tolerances across the part, so a
    // surface metres across is meshed coarser instead of for ever (a 1 mm LIGA part keeps
    // the asked tolerance up to a 100 mm part).
    let extent_chordal = extent_mm * 1000.0 / 2.0e6;
    let chordal = opts.chordal_tolerance.max(extent_chordal);
    let mut table = Table::from_data_section(data);
    for sc in table.surface_curve.values_mut() {
        sc.master_representation = PreferredSurfaceCurveRepresentation::Curve3D;
    }
    let mut shell_ids: Vec<u64> = table.shell.keys().copied().collect();
    shell_ids.sort_unstable();
    if shell_ids.is_empty() {
        let reps: Vec<String> = {
            let mut r: Vec<u64> = ast.records.keys().copied().filter(|&i| ast.name(i).ends_with("SHAPE_REPRESENTATION")).collect();
            r.sort_unstable();
            r.iter().take(3).map(|&i| format!("#{i} {}", ast.name(i))).collect()
        };
        return Err(file_err(
            path,
            None,
            format!(
                "no CLOSED_SHELL or OPEN_SHELL: the file holds no B-rep solid or surface model (representations: {})",
                if reps.is_empty() { "none".to_string() } else { reps.join(", ") }
            ),
        ));
    }
    let mut report = StepImportReport { unit: units_enum(file_um), unit_to_micrometres: file_um, shells: shell_ids.len(), ..Default::default() };
    // Smallest radius of an elementary sphere, cylinder or torus (µm): the triangle budget
    // may not raise the tolerance to where truck-meshalgo cannot divide it (see `small`).
    let mut min_radius = f64::INFINITY;
    let mut converted = Vec::new();
    for sid in shell_ids {
        let step_faces = shell_faces(&ast, sid, path)?;
        // Surfaces first: unsupported entities are named before truck is asked.
        for f in &step_faces {
            let name = ast.name(f.surface_id);
            let ok = matches!(
                name.as_str(),
                "PLANE" | "CYLINDRICAL_SURFACE" | "CONICAL_SURFACE" | "SPHERICAL_SURFACE" | "TOROIDAL_SURFACE"
                    | "B_SPLINE_SURFACE_WITH_KNOTS" | "BEZIER_SURFACE" | "SURFACE_OF_LINEAR_EXTRUSION"
            ) || (ast.has(f.surface_id, "B_SPLINE_SURFACE") && ast.has(f.surface_id, "RATIONAL_B_SPLINE_SURFACE"))
                || ast.has(f.surface_id, "B_SPLINE_SURFACE_WITH_KNOTS");
            if !ast.records.contains_key(&f.surface_id) {
                return Err(file_err(
                    path,
                    None,
                    format!("face #{} refers to surface entity #{}, which is not in the file", f.id, f.surface_id),
                ));
            }
            let small = |r: f64| r <= 2.0 * chordal;
            let elem = elementary(&ast, f.surface_id, um, rad);
            if let Some(Ok(
                SurfaceGeometry::Sphere(Sphere { radius: r, .. })
                | SurfaceGeometry::Cylinder(Cylinder { radius: r, .. })
                | SurfaceGeometry::Torus(Torus { minor_radius: r, .. }),
            )) = elem
            {
                min_radius = min_radius.min(r);
            }
            match elem {
                Some(Err(why)) => {
                    return Err(file_err(path, None, format!("face #{}: surface entity #{} {name}: {why}", f.id, f.surface_id)))
                }
                // truck-meshalgo cannot divide a surface whose radius is below its tolerance.
                Some(Ok(SurfaceGeometry::Sphere(Sphere { radius: r, .. })))
                | Some(Ok(SurfaceGeometry::Cylinder(Cylinder { radius: r, .. })))
                | Some(Ok(SurfaceGeometry::Torus(Torus { minor_radius: r, .. })))
                    if small(r) =>
                {
                    return Err(file_err(
                        path,
                        None,
                        format!(
                            "face #{}: surface entity #{} {name} has radius {r} µm, below twice the chordal tolerance {} µm",
                            f.id, f.surface_id, chordal
                        ),
                    ))
                }
                _ => {}
            }
            if !ok {
                return Err(CadError::Unsupported(format!(
                    "{}: face #{} uses entity #{} {name}, which is not a supported surface (plane, cylinder, cone, \
                     sphere, torus, B-spline, linear extrusion)",
                    path.display(),
                    f.id,
                    f.surface_id
                )));
            }
        }
        let holder = &table.shell[&sid];
        let cs = table
            .to_compressed_shell(holder)
            .map_err(|e| file_err(path, None, format!("shell #{sid}: {e}")))?;
        if cs.faces.len() != step_faces.len() {
            return Err(file_err(
                path,
                None,
                format!(
                    "shell #{sid}: {} of its {} faces could not be converted (a malformed or unsupported entity under a face)",
                    step_faces.len() - cs.faces.len(),
                    step_faces.len()
                ),
            ));
        }
        // Edges: every EDGE_CURVE under the faces must have become an edge.
        let mut edge_ids = HashSet::new();
        for f in &step_faces {
            let fr = ast.record(f.id, Some("ADVANCED_FACE")).or_else(|| ast.record(f.id, Some("FACE_SURFACE")));
            for b in fr.and_then(|r| params(r).get(1).and_then(as_list)).unwrap_or(&[]).iter().filter_map(as_ref) {
                let Some(bound) = ast.records.get(&b).and_then(|r| r.first()) else { continue };
                let Some(lp) = params(bound).get(1).and_then(as_ref) else { continue };
                if !ast.has(lp, "EDGE_LOOP") {
                    continue;
                }
                let l = ast.record(lp, Some("EDGE_LOOP")).unwrap_or_else(|| unreachable!());
                for oe in params(l).get(1).and_then(as_list).unwrap_or(&[]).iter().filter_map(as_ref) {
                    let ec = if ast.has(oe, "ORIENTED_EDGE") {
                        ast.record(oe, Some("ORIENTED_EDGE")).and_then(|r| params(r).get(3).and_then(as_ref))
                    } else {
                        Some(oe)
                    };
                    if let Some(ec) = ec {
                        edge_ids.insert(ec);
                    }
                }
            }
        }
        if cs.edges.len() != edge_ids.len() {
            let mut ids: Vec<u64> = edge_ids.iter().copied().collect();
            ids.sort_unstable();
            let bad = ids.iter().find(|&&e| {
                let curve = ast.record(e, Some("EDGE_CURVE")).and_then(|r| params(r).get(3).and_then(as_ref));
                !curve.is_some_and(|c| {
                    matches!(
                        ast.name(c).as_str(),
                        "LINE" | "CIRCLE" | "ELLIPSE" | "B_SPLINE_CURVE_WITH_KNOTS" | "SURFACE_CURVE" | "SEAM_CURVE"
                            | "POLYLINE" | "BEZIER_CURVE"
                    ) || ast.has(c, "B_SPLINE_CURVE")
                })
            });
            let what = match bad {
                Some(&e) => {
                    let c = ast.record(e, Some("EDGE_CURVE")).and_then(|r| params(r).get(3).and_then(as_ref));
                    match c {
                        Some(c) => format!("edge #{e} uses entity #{c} {}", ast.name(c)),
                        None => format!("edge #{e} ({}) has no curve", ast.name(e)),
                    }
                }
                None => "an edge's curve or vertices are malformed".into(),
            };
            return Err(CadError::Unsupported(format!(
                "{}: shell #{sid}: {} of {} edges could not be converted: {what}",
                path.display(),
                edge_ids.len() - cs.edges.len(),
                edge_ids.len().max(cs.edges.len())
            )));
        }
        converted.push((sid, step_faces, cs));
    }
    // The tessellation tolerance. truck-meshalgo's parameter division of spheres
    // overshoots the requested tolerance by up to 2× (measured: 0.0999 µm asked 0.05):
    // it is asked for half the chordal tolerance. Then the triangle budget: where the
    // asked tolerance would make more than TRIANGLE_BUDGET triangles (a NURBS coil is
    // divided as one tensor grid fine enough for its worst spot), the tolerance doubles
    // until it fits — never past half the smallest elementary radius, which stays above
    // twice the tolerance truck is given, as `small` requires.
    let mut tol_mm = 0.5 * chordal / 1000.0;
    // truck divides a circle as a unit circle scaled by its radius, at the tolerance over
    // the radius, and panics below its TOLERANCE (1e-6): a 64 mm bore cannot be divided
    // finer than 0.064 µm (measured: three CAD parts of step-real, "tolerance must be no
    // less than 1e-6"). The tolerance is raised to what the largest circle allows.
    let circle_floor = 1.01 * tm::TOLERANCE * largest_circle_mm(&ast);
    let circle_raised = circle_floor > tol_mm;
    if circle_raised {
        tol_mm = circle_floor;
    }
    {
        let shells: Vec<(&CShell, Vec<Option<UvRange>>)> =
            converted.iter().map(|(_, _, cs)| (cs, (0..cs.faces.len()).map(|f| face_uv_range(cs, f)).collect())).collect();
        // The search starts at 1/512 of the part: a few hundred divisions a face at most.
        // Never coarser than the part itself.
        let cap = (0.25 * min_radius / 1000.0).min(extent_mm);
        let budget = opts.triangle_budget;
        let b = budget_tolerance(&shells, tol_mm, extent_mm / 512.0, cap, budget);
        report.estimated_triangles = b.estimate.round() as usize;
        if b.tolerance > tol_mm {
            report.tolerance_raised_for = Some(match b.rejected {
                Some((n1, predicted)) => format!(
                    "triangle budget: {} {n1:.3e} triangles at {} µm exceed {budget:.0e}; {:.3e} at {} µm",
                    if predicted { "a predicted" } else { "an estimated" },
                    b.tolerance * 1000.0,
                    b.estimate,
                    2.0 * b.tolerance * 1000.0
                ),
                None => format!(
                    "triangle budget: {:.3e} triangles at {} µm, the coarsest tolerance allowed (half the smallest radius, \
                     or the part's size), still exceed {budget:.0e}",
                    b.estimate,
                    2.0 * b.tolerance * 1000.0
                ),
            });
        } else if circle_raised {
            report.tolerance_raised_for = Some(format!(
                "circle radius: truck-meshalgo divides a circle no finer than 1e-6 of its radius; the largest is {} mm",
                circle_floor / (1.01 * tm::TOLERANCE)
            ));
        } else if chordal > opts.chordal_tolerance {
            report.tolerance_raised_for = Some(format!(
                "part extent: {extent_mm} mm is more than 2·10⁶ asked tolerances across"
            ));
        }
        tol_mm = b.tolerance;
    }
    let chordal = 2.0 * tol_mm * 1000.0;
    report.tessellation_tolerance_um = chordal;
    // Each shell is converted and tessellated once, in its own coordinates; the instances
    // of the product structure are placed copies of it.
    let mut meshed_shells: HashMap<u64, ShellMesh> = HashMap::new();
    for (sid, step_faces, cs) in converted {
        let mut faces: Vec<Face> = Vec::new();
        let mut mesh = TriMesh::default();
        let mut face_names: Vec<String> = Vec::new();
        // From here on truck coordinates are mm: 1000 µm each.
        let k_um = 1000.0;
        let meshed = cs.robust_triangulation(tol_mm);
        let edge_points = EdgePoints::new(meshed.edges.iter().flat_map(|e| e.curve.iter().copied()), snap_distance(tol_mm));
        for (k, sf) in step_faces.iter().enumerate() {
            let fi = k;
            let ctx = |why: String| {
                CadError::Unsupported(format!("{}: face #{} (entity #{} {}): {why}", path.display(), sf.id, sf.surface_id, ast.name(sf.surface_id)))
            };
            let loops = boundary_loops(&cs, k, k_um, 16);
            let (surface, flag_rev) = match elementary(&ast, sf.surface_id, um, rad) {
                Some(r) => (r.map_err(&ctx)?, sf.same_sense != sf.orientation),
                None => {
                    let mut s = cs.faces[k].surface.clone();
                    if !sf.same_sense {
                        s.invert(); // undo truck-stepio's inversion: the file's parametrisation
                    }
                    let v_range = match &s {
                        sa::Surface::SweptCurve(sw) => match sw.as_ref() {
                            sa::SweptCurve::ExtrudedCurve(e) => {
                                let d = e.extruding_vector();
                                let d = Vector3::new(d.x, d.y, d.z);
                                let c = e.entity_curve();
                                let mut vr = (f64::INFINITY, f64::NEG_INFINITY);
                                for p in loops.iter().flatten().flat_map(|(p, _)| p) {
                                    // v = ((p − C(u))·d)/|d|² with u the curve's nearest parameter
                                    // to p − v·d; for a point on the surface p − C(u) ∥ d, so the
                                    // foot point of p on C seen along d: iterate twice.
                                    let q = tm::Point3::new(p.x / k_um, p.y / k_um, p.z / k_um);
                                    let mut v = 0.0;
                                    for _ in 0..3 {
                                        let target = q - tm::Vector3::new(d.x, d.y, d.z) * v;
                                        let u = tm::SearchNearestParameter::<tm::D1>::search_nearest_parameter(c, target, None, 100)
                                            .ok_or_else(|| ctx("extrusion parameter search failed".into()))?;
                                        let cu = np(c.subs(u));
                                        v = (np(q) - cu).dot(&d) / d.norm_squared();
                                    }
                                    vr = (vr.0.min(v), vr.1.max(v));
                                }
                                Some(vr)
                            }
                            _ => None,
                        },
                        _ => None,
                    };
                    // truck's surfaces are in mm here.
                    let n = nurbs_of(&s, k_um, v_range).map_err(&ctx)?;
                    match recognise(&n) {
                        Some((prim, r)) => (prim, r != (sf.same_sense != sf.orientation)),
                        None => (SurfaceGeometry::Nurbs(n), sf.same_sense != sf.orientation),
                    }
                }
            };
            let trim = match &surface {
                SurfaceGeometry::Plane(p) => plane_trim(p, &loops, k_um, &mut report.polyline_trim_curves).map_err(&ctx)?,
                s => curved_trim(s, &loops).map_err(&ctx)?,
            };
            *report.step_surface_counts.entry(ast.name(sf.surface_id)).or_insert(0) += 1;
            face_names.push(sf.name.trim().to_string());
            let mut face = Face::new(surface, flag_rev, trim, None);
            // Triangles of this face (truck orients them outward already).
            match &meshed.faces[k].surface {
                Some(poly) => {
                    let b = mesh.vertices.len() as u32;
                    let tris: Vec<[usize; 3]> = poly.faces().triangle_iter().map(|t| [t[0].pos, t[1].pos, t[2].pos]).collect();
                    let positions = snap_boundary(poly.positions(), &tris, &edge_points);
                    mesh.vertices.extend(positions.iter().map(|p| Point3::new(p.x * k_um, p.y * k_um, p.z * k_um)));
                    let t0 = mesh.triangles.len();
                    for t in poly.faces().triangle_iter() {
                        mesh.triangles.push([b + t[0].pos as u32, b + t[1].pos as u32, b + t[2].pos as u32]);
                        mesh.face_ids.push(fi as u32);
                    }
                    // Orientation check against the mesh: area-weighted agreement of the
                    // triangle normals with the face's outward normal.
                    let mut agree = 0.0;
                    for t in t0..mesh.triangles.len() {
                        let [a, bb, c] = mesh.triangle(t);
                        let nrm = (bb - a).cross(&(c - a));
                        let centroid = Point3::from((a.coords + bb.coords + c.coords) / 3.0);
                        agree += nrm.dot(&face.project(&centroid).normal);
                    }
                    if agree < 0.0 {
                        face.reversed = !face.reversed;
                        report.orientation_flips += 1;
                    }
                    if mesh.triangles.len() == t0 {
                        return Err(ctx("truck-meshalgo made no triangles for the face (a missing face would be \
                                        silently wrong)".into()));
                    }
                }
                None => return Err(ctx("truck-meshalgo could not tessellate the face".into())),
            }
            faces.push(face);
        }
        let size = mesh.bounds().map(|(a, b)| (b - a).norm()).unwrap_or(1.0).max(1.0);
    // Faces share their edges' polylines, but the robust triangulation re-projects the
    // boundary points onto each face's surface: the two copies of a shared point agree to
    // ~1e-9 of the part size (measured: welding at 1e-9 leaves the filleted box open, at
    // 1e-8 it closes), or worse on a NURBS (1.4e-7 on the spring), which `snap_boundary`
    // has already put back on the edge's points. Weld at 1e-7 of the size — 0.1 nm on a
    // 1 mm part, far below any triangle edge and the chordal tolerance.
        mesh.weld(1e-7 * size);
        meshed_shells.insert(sid, ShellMesh { faces, face_names, mesh, step_faces: step_faces.iter().map(|f| (f.id, f.surface_id)).collect() });
    }
    let (faces, features, mesh) = place_instances(&ast, &structure, &mut meshed_shells, &mut report, path, chordal)?;
    report.closedness = mesh.check_closed();
    report.mesh_closed = report.closedness.is_closed_and_oriented();
    let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "step".into());
    let model = Model {
        name,
        units: report.unit,
        faces,
        features,
        mesh,
        chordal_tolerance: chordal,
        analyses: Vec::new(),
    };
    model.validate()?;
    report.face_counts = model.face_kind_counts();
    Ok((model, report))
}

// ---------------------------------------------------------------------------------------
// Export

fn tpt(p: Point3) -> tm::Point3 {
    tm::Point3::new(p.x, p.y, p.z)
}

fn tvec(v: Vector3) -> tm::Vector3 {
    tm::Vector3::new(v.x, v.y, v.z)
}

/// The model as one closed truck-stepio shell in millimetres.
fn step_shell(model: &Model) -> Result<CompressedShell<tm::Point3, sa::Curve3D, sa::Surface>, CadError> {
    let mm = 1e-3;
    // Whole spheres and tori have no edges: they go in as faces bounded by a vertex loop.
    let closed = |f: &Face| match (&f.surface, &f.trim) {
        (SurfaceGeometry::Sphere(_), Trim::Rect { u, v }) => u[1] - u[0] >= TAU * (1.0 - 1e-12) && v[0] <= -FRAC_PI_2 + 1e-12 && v[1] >= FRAC_PI_2 - 1e-12,
        (SurfaceGeometry::Torus(_), Trim::Rect { u, v }) => u[1] - u[0] >= TAU * (1.0 - 1e-12) && v[1] - v[0] >= TAU * (1.0 - 1e-12),
        _ => false,
    };
    let rest: Vec<usize> = (0..model.faces.len()).filter(|&i| !closed(&model.faces[i])).collect();
    let mut cs: CompressedShell<tm::Point3, sa::Curve3D, sa::Surface> =
        CompressedShell { vertices: Vec::new(), edges: Vec::new(), faces: Vec::new() };
    if !rest.is_empty() {
        let sub = Model { faces: rest.iter().map(|&i| model.faces[i].clone()).collect(), ..model.clone() };
        let mut sub = sub;
        sub.features.clear();
        for f in &mut sub.faces {
            f.feature = None;
        }
        let shell = model_to_truck(&sub)?;
        let shell = tm::builder::transformed(&shell, tm::Matrix4::from_scale(mm));
        let c = shell.compress();
        cs.vertices = c.vertices;
        for e in c.edges {
            let curve = match e.curve {
                tm::Curve::Line(l) => sa::Curve3D::Line(l),
                tm::Curve::BSplineCurve(b) => sa::Curve3D::BSplineCurve(b),
                tm::Curve::NurbsCurve(n) => sa::Curve3D::NurbsCurve(n),
                tm::Curve::IntersectionCurve(_) => return Err(CadError::Unsupported("an intersection-curve edge".into())),
            };
            cs.edges.push(CompressedEdge { vertices: e.vertices, curve });
        }
        for f in c.faces {
            let surface = match f.surface {
                tm::Surface::Plane(p) => sa::Surface::ElementarySurface(Box::new(sa::ElementarySurface::Plane(p))),
                tm::Surface::BSplineSurface(b) => sa::Surface::BSplineSurface(Box::new(b)),
                tm::Surface::NurbsSurface(n) => sa::Surface::NurbsSurface(Box::new(n)),
                tm::Surface::RevolutedCurve(_) => return Err(CadError::Unsupported("a revolved truck surface".into())),
            };
            cs.faces.push(CompressedFace { boundaries: f.boundaries, orientation: f.orientation, surface });
        }
    }
    for f in model.faces.iter().filter(|f| closed(f)) {
        let surface = match &f.surface {
            SurfaceGeometry::Sphere(s) => {
                let pl = s.placement;
                let m = frame(&pl, mm);
                let sphere = sa::Sphere(tm::Sphere::new(tm::Point3::new(0.0, 0.0, 0.0), s.radius * mm));
                sa::ElementarySurface::Sphere(tm::Processor::new(sphere).transformed(m))
            }
            SurfaceGeometry::Torus(t) => {
                let m = frame(&t.placement, mm);
                let torus = tm::Torus::new(tm::Point3::new(0.0, 0.0, 0.0), t.major_radius * mm, t.minor_radius * mm);
                sa::ElementarySurface::ToroidalSurface(tm::Processor::new(torus).transformed(m))
            }
            _ => unreachable!("only closed spheres and tori"),
        };
        cs.faces.push(CompressedFace {
            boundaries: Vec::new(),
            orientation: !f.reversed,
            surface: sa::Surface::ElementarySurface(Box::new(surface)),
        });
    }
    Ok(cs)
}

/// Rigid frame of a placement, origin scaled to mm.
fn frame(pl: &Placement, mm: f64) -> tm::Matrix4 {
    let (x, y, z) = (tvec(pl.ref_direction), tvec(pl.y_direction()), tvec(pl.axis));
    let o = tpt(Point3::from(pl.origin.coords * mm));
    tm::Matrix4::from_cols(x.extend(0.0), y.extend(0.0), z.extend(0.0), tm::Vector4::new(o.x, o.y, o.z, 1.0))
}

/// The model as ISO 10303-21 text (AP214 `MANIFOLD_SOLID_BREP`, millimetres).
///
/// Planes, cylinders and cones must share their edges exactly (see
/// [`crate::brep::model_to_truck`]); a whole sphere or torus is one face bounded by a
/// vertex loop. Cylinders and cones are written as the exact rational B-spline patches
/// truck builds (truck-stepio has no writer for `CYLINDRICAL_SURFACE`); [`read_step`]
/// recognises them again.
pub fn step_string(model: &Model) -> Result<String, CadError> {
    let cs = catch_unwind(AssertUnwindSafe(|| step_shell(model)))
        .map_err(|_| CadError::Unsupported("truck panicked building the B-rep of the model".into()))??;
    let solid = CompressedSolid { boundaries: vec![cs] };
    let text = catch_unwind(AssertUnwindSafe(|| {
        use std::fmt::Write;
        let mut s = String::new();
        let d = truck_stepio::out::CompleteStepDisplay::new(
            truck_stepio::out::StepModel::from(&solid),
            truck_stepio::out::StepHeaderDescriptor {
                file_name: format!("{}.step", model.name),
                organization_system: "mesometry".to_owned(),
                ..Default::default()
            },
        );
        write!(s, "{d}").map(|_| s)
    }))
    .map_err(|_| CadError::Unsupported("truck-stepio panicked writing the model".into()))?
    .map_err(|_| CadError::Unsupported("truck-stepio could not write a surface of the model".into()))?;
    Ok(text)
}

/// Writes `model` as a STEP file (see [`step_string`]) atomically: to a temporary file
/// in the same directory, then renamed over `path`.
///
/// # Example
/// ```
/// use mesometry_cad::step::{read_step, write_step};
/// use mesometry_cad::{calibration_ball, BallParams};
/// let ball = calibration_ball(&BallParams::default()).unwrap();
/// let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("ball.step");
/// write_step(&ball, &path).unwrap();
/// let (back, report) = read_step(&path).unwrap();
/// assert_eq!(report.face_counts["sphere"], 1);
/// let mesometry_core::SurfaceGeometry::Sphere(s) = &back.faces[0].surface else { panic!() };
/// assert!((s.radius - 793.75).abs() < 1e-9);
/// ```
pub fn write_step(model: &Model, path: &Path) -> Result<(), CadError> {
    let text = step_string(model)?;
    let io = |e: std::io::Error| file_err(path, None, format!("cannot write: {e}"));
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let stem = path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "model.step".into());
    let tmp = dir.join(format!(".{stem}.{}.tmp", std::process::id()));
    let result = (|| {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(io(e));
    }
    Ok(())
}
