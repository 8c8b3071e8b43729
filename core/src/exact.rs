//! Making a mesh model exact: region growing with least-squares fits merges the triangles
//! of a tessellated CAD model (an STL, an OBJ) into faces on exact planes, spheres,
//! cylinders and cones, so that a mesh CAD still gets exact-surface registration and
//! per-feature deviation reports.
//!
//! # Method
//! 1. **Weld.** Vertices closer than [`ExactOptions::weld_tolerance`] are merged (an STL
//!    repeats every vertex per triangle) and edge adjacency is built on the welded ids.
//!    Triangle `t` of the result is triangle `t` of the input, so per-triangle labels keep
//!    their meaning.
//! 2. **Grow.** Regions are seeded from the largest unassigned triangle and grown over
//!    edge-adjacent triangles. A neighbour joins when it carries the same feature label,
//!    the dihedral angle across the shared edge is at most [`ExactOptions::angle_deg`]
//!    (a sharp edge stops every region), its normal agrees with the fitted surface's
//!    outward normal at its centroid within the same angle, and its vertices lie within
//!    [`ExactOptions::tolerance`] of the region's fitted surface. The surface is refitted
//!    (least squares on the region's vertices, [`crate::fit`]) whenever the region has
//!    grown by a quarter; a refit replaces the surface only if it still holds *every*
//!    vertex within the tolerance, so the invariant "all vertices within tolerance" holds
//!    throughout. When no neighbour fits, the rejected smooth neighbours are tried once
//!    more with a refit of the same kind that includes them, then with the more complex
//!    kinds in the order plane < sphere < cylinder < cone (all rejected neighbours
//!    together, then the nearest one alone; when those give fewer vertices than a cone
//!    fit needs, 7, the rejected neighbours together with their own smooth neighbours —
//!    a region seeded on the end strip of a band otherwise has one triangle of the next
//!    strip to try, 5 vertices, and could never turn into a cylinder). A region that
//!    turned curved but ends with fewer than [`ExactOptions::min_triangles`] triangles
//!    is cut back to the plane it was before: a few facets of any smooth curve fit
//!    *some* cylinder within tolerance, which says nothing about the design. Finally the
//!    simplest kind that holds the final region within tolerance is chosen.
//! 3. **Merge.** Growth is greedy and seed-dependent; adjacent regions of the same label
//!    that share a smooth edge are merged while their union passes the same test a grown
//!    region's final surface does (the kinds [`ExactOptions::min_triangles`] allows, every
//!    vertex within tolerance, every normal agreeing), smallest regions first.
//! 4. **Trim.** The region's boundary half-edges (the triangles are counter-clockwise
//!    seen from outside) are chained into loops and mapped into the surface's (u, v):
//!    planes in their placement frame (exact: the parameter plane is isometric), the
//!    periodic surfaces with u unwrapped along each loop. A loop that winds once around
//!    the axis (the two rims of a full cylinder or cone band) is joined to its partner by
//!    a seam segment into one polygon spanning one period; a single winding loop on a
//!    cone is closed through the apex, on a sphere through the pole inside the region
//!    (the sphere's axis is the region's mean normal direction); a closed sphere gets the
//!    full parameter rectangle. The trims are polylines through the mesh's boundary
//!    vertices, so they follow the tessellation's edges, not the design's exact curves.
//!    A region whose loops cannot be put into one of these forms keeps the (u, v)
//!    bounding rectangle of its vertices and is counted in
//!    [`ExactReport::approximate_trims`].
//! 5. **Leftovers.** Degenerate triangles (zero area, or collapsed by the weld) have no
//!    normal to grow with; each joins an adjacent region whose surface holds its vertices
//!    within tolerance, and otherwise becomes a face of its own on a plane through it —
//!    reported as unfitted ([`ExactReport::unfitted_triangles`]). Every non-degenerate
//!    triangle fits at least its own plane exactly, so nothing else is unfitted.
//!
//! Features: a face inherits the label of its triangles (regions never cross a label
//! boundary). Unlabelled faces get one feature each, named by surface kind and index
//! within the kind (`plane 3`, `cylinder 0`).
//!
//! Cost: a few least-squares fits per region (the cylinder and cone fits search axis
//! directions); the LIGA gear's STL (9088 triangles → 32 cylinders, 1812 planes, its
//! native faces) takes about 1.3–2.5 s in a release build (tolerance 10⁻⁴–4.5·10⁻⁴ µm),
//! of which the merge pass is a few hundredths.
//!
//! The output mesh is the welded input with `face_ids` = region index; the model
//! validates ([`Model::validate`]) and indexes ([`crate::index::ModelIndex`]).
//!
//! # Example
//! ```
//! use mesometry_core::exact::{exact_model_from_mesh, ExactOptions};
//! use mesometry_core::{Point3, TriMesh};
//! // A 100 µm cube, two triangles per side.
//! let v = (0..8).map(|i| Point3::new(
//!     100.0 * (i & 1) as f64, 100.0 * ((i >> 1) & 1) as f64, 100.0 * ((i >> 2) & 1) as f64)).collect();
//! let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
//! let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
//! let mesh = TriMesh { vertices: v, triangles, face_ids: vec![0; 12] };
//! let (model, report) = exact_model_from_mesh(&mesh, &[], &[], "cube", &ExactOptions::default()).unwrap();
//! assert_eq!(report.faces_by_kind["plane"], 6);
//! assert_eq!(model.faces.len(), 6);
//! assert!(report.max_fit_error < 1e-9);
//! ```
use crate::error::CoreError;
use crate::face::{Face, Trim, TrimLoop};
use crate::fit::{fit_circle, fit_cone, fit_cylinder, fit_plane, fit_sphere};
use crate::mesh::TriMesh;
use crate::model::{Feature, FeatureId, Model, Units};
use crate::placement::Placement;
use crate::shape::{Cone, Cylinder, Plane, Sphere};
use crate::surface::{Surface, SurfaceGeometry};
use crate::{Point3, Vector3};
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Options of [`exact_model_from_mesh`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExactOptions {
    /// Largest |distance| (µm) of any vertex of a region from its fitted surface.
    /// Default 0.5.
    pub tolerance: f64,
    /// Largest dihedral angle (degrees) across an edge inside a region, and largest angle
    /// between a triangle's normal and its surface's normal. Default 20.
    pub angle_deg: f64,
    /// Fewest triangles of a curved (sphere, cylinder, cone) face; a smaller curved
    /// region stays planar facets. Default 8.
    pub min_triangles: usize,
    /// Vertices closer than this (µm) are welded before growing. Default 1e-6.
    pub weld_tolerance: f64,
}

impl Default for ExactOptions {
    fn default() -> Self {
        ExactOptions {
            tolerance: 0.5,
            angle_deg: 20.0,
            min_triangles: 8,
            weld_tolerance: 1e-6,
        }
    }
}

/// What [`exact_model_from_mesh`] made of the mesh.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ExactReport {
    /// Number of faces per surface kind (`plane`, `sphere`, `cylinder`, `cone`).
    pub faces_by_kind: BTreeMap<String, usize>,
    /// Number of faces.
    pub faces: usize,
    /// Number of triangles (= input triangles).
    pub triangles: usize,
    /// Number of vertices after welding.
    pub vertices: usize,
    /// Largest |distance| (µm) of a vertex from its face's surface, over all faces.
    pub max_fit_error: f64,
    /// Per face: largest |distance| of its vertices from its surface (µm).
    pub face_fit_errors: Vec<f64>,
    /// Degenerate triangles that fitted no neighbouring face and became a plane face of
    /// their own.
    pub unfitted_triangles: usize,
    /// Faces whose trim is the (u, v) bounding rectangle of their vertices because their
    /// boundary loops could not be mapped into one of the supported forms.
    pub approximate_trims: usize,
}

/// Surface kinds in order of complexity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    Plane,
    Sphere,
    Cylinder,
    Cone,
}

const KINDS: [Kind; 4] = [Kind::Plane, Kind::Sphere, Kind::Cylinder, Kind::Cone];

/// A fitted surface with the sign of its natural normal relative to the outward one.
#[derive(Debug, Clone)]
struct Fitted {
    kind: Kind,
    geom: SurfaceGeometry,
    sign: f64,
}

const NONE: u32 = u32::MAX;

/// Most points any curved fit needs ([`fit_kind`]: sphere 5, cylinder 6, cone 7).
const CURVED_MIN_POINTS: usize = 7;

/// The welded mesh with per-triangle data.
struct Ctx<'a> {
    vertices: Vec<Point3>,
    tris: Vec<[u32; 3]>,
    normals: Vec<Vector3>,
    areas: Vec<f64>,
    centroids: Vec<Point3>,
    degenerate: Vec<bool>,
    /// Edge neighbours of each triangle (all other users of each of its edges).
    neighbours: Vec<Vec<u32>>,
    labels: Vec<Option<u32>>,
    tol: f64,
    cos_angle: f64,
    opts: &'a ExactOptions,
}

/// Builds a [`Model`] on exact surfaces from a triangle mesh (µm) — see the module
/// documentation for the method.
///
/// `triangle_features[t]` is the feature label of triangle `t` (an index into
/// `feature_names`), `None` for unlabelled; an empty slice means no labels at all.
///
/// Errors ([`CoreError::InvalidInput`]): an empty mesh, a non-finite vertex, a vertex
/// index out of range, labels not one per triangle or out of range, duplicate feature
/// names, options out of range.
pub fn exact_model_from_mesh(
    mesh: &TriMesh,
    triangle_features: &[Option<u32>],
    feature_names: &[String],
    name: &str,
    opts: &ExactOptions,
) -> Result<(Model, ExactReport), CoreError> {
    let bad = |m: String| Err(CoreError::InvalidInput(m));
    if !(opts.tolerance.is_finite() && opts.tolerance > 0.0) {
        return bad(format!(
            "exact-model tolerance {} µm must be positive",
            opts.tolerance
        ));
    }
    if !(opts.angle_deg.is_finite() && opts.angle_deg > 0.0 && opts.angle_deg < 180.0) {
        return bad(format!(
            "exact-model angle {}° must be in (0, 180)",
            opts.angle_deg
        ));
    }
    if !(opts.weld_tolerance.is_finite() && opts.weld_tolerance >= 0.0) {
        return bad(format!(
            "weld tolerance {} µm must be ≥ 0",
            opts.weld_tolerance
        ));
    }
    if mesh.triangles.is_empty() {
        return bad("the mesh has no triangles".into());
    }
    if let Some(i) = mesh
        .vertices
        .iter()
        .position(|p| !p.iter().all(|c| c.is_finite()))
    {
        return bad(format!("mesh vertex {i} is not finite"));
    }
    let nv = mesh.vertices.len();
    if let Some(t) = mesh
        .triangles
        .iter()
        .position(|t| t.iter().any(|&i| i as usize >= nv))
    {
        return bad(format!(
            "triangle {t} refers to a vertex beyond the {nv} vertices"
        ));
    }
    let n = mesh.triangles.len();
    let labels: Vec<Option<u32>> = if triangle_features.is_empty() {
        vec![None; n]
    } else if triangle_features.len() != n {
        return bad(format!(
            "{} feature labels for {n} triangles",
            triangle_features.len()
        ));
    } else {
        triangle_features.to_vec()
    };
    if let Some(t) = labels
        .iter()
        .position(|l| l.is_some_and(|l| l as usize >= feature_names.len()))
    {
        return bad(format!(
            "triangle {t} is labelled with feature {} but there are {} feature names",
            labels[t].unwrap_or(0),
            feature_names.len()
        ));
    }
    let mut seen = HashSet::new();
    if let Some(dup) = feature_names.iter().find(|f| !seen.insert(f.as_str())) {
        return bad(format!("feature name '{dup}' is given twice"));
    }

    let (vertices, remap) = crate::mesh::weld_points(&mesh.vertices, opts.weld_tolerance);
    let tris: Vec<[u32; 3]> = mesh
        .triangles
        .iter()
        .map(|t| t.map(|i| remap[i as usize]))
        .collect();
    let ctx = Ctx::new(vertices, tris, labels, opts);

    // --- grow regions
    let mut assigned = vec![NONE; n];
    let mut regions: Vec<(Fitted, Vec<u32>)> = Vec::new();
    let mut order: Vec<u32> = (0..n as u32)
        .filter(|&t| !ctx.degenerate[t as usize])
        .collect();
    order.sort_by(|&a, &b| {
        ctx.areas[b as usize]
            .total_cmp(&ctx.areas[a as usize])
            .then(a.cmp(&b))
    });
    let mut grower = Grower::new(&ctx);
    for &seed in &order {
        if assigned[seed as usize] != NONE {
            continue;
        }
        let Some((fitted, members)) = grower.grow(seed, &assigned) else {
            continue;
        };
        let id = regions.len() as u32;
        for &t in &members {
            assigned[t as usize] = id;
        }
        regions.push((fitted, members));
    }

    // --- merge adjacent regions whose union is one surface (undoes unlucky seeds)
    merge_regions(&ctx, &mut regions, &mut assigned);

    // --- degenerate leftovers: join an adjacent region that holds them, else own plane
    let mut unfitted = 0;
    let mut changed = true;
    while changed {
        changed = false;
        for t in 0..n {
            if assigned[t] != NONE {
                continue;
            }
            let joined = ctx.neighbours[t]
                .iter()
                .map(|&m| assigned[m as usize])
                .filter(|&r| r != NONE)
                .find(|&r| {
                    let (f, members) = &regions[r as usize];
                    ctx.labels[members[0] as usize] == ctx.labels[t]
                        && ctx.tris[t]
                            .iter()
                            .all(|&v| dist(&f.geom, &ctx.vertices[v as usize]) <= ctx.tol)
                });
            if let Some(r) = joined {
                assigned[t] = r;
                regions[r as usize].1.push(t as u32);
                changed = true;
            }
        }
    }
    for (t, slot) in assigned.iter_mut().enumerate() {
        if *slot == NONE {
            let fitted = degenerate_plane(&ctx, t)?;
            *slot = regions.len() as u32;
            regions.push((fitted, vec![t as u32]));
            unfitted += 1;
        }
    }

    // --- faces, trims, features
    let mut features: Vec<Feature> = feature_names
        .iter()
        .map(|f| Feature::new(f.clone(), None))
        .collect();
    let mut names: HashSet<String> = feature_names.iter().cloned().collect();
    let mut kind_counter: BTreeMap<&'static str, usize> = BTreeMap::new();
    let mut faces = Vec::with_capacity(regions.len());
    let mut fit_errors = Vec::with_capacity(regions.len());
    let mut approximate = 0;
    for (fitted, members) in &regions {
        let (face_geom, reversed) = final_surface(&ctx, fitted, members)?;
        let (trim, exact_trim) = build_trim(&ctx, &face_geom, members);
        if !exact_trim {
            approximate += 1;
        }
        let label = ctx.labels[members[0] as usize];
        let feature = match label {
            Some(l) => FeatureId(l),
            None => {
                let kind = kind_name(fitted.kind);
                let k = kind_counter.entry(kind).or_insert(0);
                let mut nm = format!("{kind} {k}");
                *k += 1;
                let mut extra = 2;
                while names.contains(&nm) {
                    nm = format!("{kind} {} ({extra})", *k - 1);
                    extra += 1;
                }
                names.insert(nm.clone());
                features.push(Feature::new(nm, None));
                FeatureId(features.len() as u32 - 1)
            }
        };
        let err = region_vertices(&ctx, members)
            .iter()
            .map(|&v| dist(&face_geom, &ctx.vertices[v as usize]))
            .fold(0.0f64, f64::max);
        fit_errors.push(err);
        faces.push(Face::new(face_geom, reversed, trim, Some(feature)));
    }
    let out_mesh = TriMesh {
        vertices: ctx.vertices.clone(),
        triangles: ctx.tris.clone(),
        face_ids: assigned,
    };
    let model = Model {
        name: name.into(),
        units: Units::Micrometre,
        faces,
        features,
        mesh: out_mesh,
        chordal_tolerance: 0.0,
        analyses: Vec::new(),
    };
    model.validate()?;
    let report = ExactReport {
        faces_by_kind: model.face_kind_counts(),
        faces: model.faces.len(),
        triangles: n,
        vertices: model.mesh.vertices.len(),
        max_fit_error: fit_errors.iter().copied().fold(0.0, f64::max),
        face_fit_errors: fit_errors,
        unfitted_triangles: unfitted,
        approximate_trims: approximate,
    };
    Ok((model, report))
}

fn kind_name(k: Kind) -> &'static str {
    match k {
        Kind::Plane => "plane",
        Kind::Sphere => "sphere",
        Kind::Cylinder => "cylinder",
        Kind::Cone => "cone",
    }
}

/// |distance| of `p` from the surface.
fn dist(g: &SurfaceGeometry, p: &Point3) -> f64 {
    g.project(p).signed_distance.abs()
}

impl<'a> Ctx<'a> {
    fn new(
        vertices: Vec<Point3>,
        tris: Vec<[u32; 3]>,
        labels: Vec<Option<u32>>,
        opts: &'a ExactOptions,
    ) -> Self {
        let n = tris.len();
        let mut normals = Vec::with_capacity(n);
        let mut areas = Vec::with_capacity(n);
        let mut centroids = Vec::with_capacity(n);
        let mut degenerate = Vec::with_capacity(n);
        for t in &tris {
            let [a, b, c] = t.map(|i| vertices[i as usize]);
            let nrm = (b - a).cross(&(c - a));
            let l = nrm.norm();
            let e2 = (b - a)
                .norm_squared()
                .max((c - b).norm_squared())
                .max((a - c).norm_squared());
            // A triangle whose area is below 1e-12 of its longest edge squared has a
            // normal dominated by rounding (its angles are below ~1e-12 rad).
            let degen = t[0] == t[1]
                || t[1] == t[2]
                || t[0] == t[2]
                || l.is_nan()
                || l <= 1e-12 * e2
                || e2 == 0.0;
            degenerate.push(degen);
            normals.push(if degen { Vector3::zeros() } else { nrm / l });
            areas.push(0.5 * l);
            centroids.push(Point3::from((a.coords + b.coords + c.coords) / 3.0));
        }
        let mut edges: HashMap<(u32, u32), Vec<u32>> = HashMap::with_capacity(3 * n);
        for (ti, t) in tris.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if a != b {
                    edges
                        .entry((a.min(b), a.max(b)))
                        .or_default()
                        .push(ti as u32);
                }
            }
        }
        let mut neighbours = vec![Vec::new(); n];
        for users in edges.values() {
            for &a in users {
                for &b in users {
                    if a != b && !neighbours[a as usize].contains(&b) {
                        neighbours[a as usize].push(b);
                    }
                }
            }
        }
        Ctx {
            vertices,
            tris,
            normals,
            areas,
            centroids,
            degenerate,
            neighbours,
            labels,
            tol: opts.tolerance,
            cos_angle: opts.angle_deg.to_radians().cos(),
            opts,
        }
    }
}

/// Distinct vertices of a set of triangles.
fn region_vertices(ctx: &Ctx, members: &[u32]) -> Vec<u32> {
    let mut seen = HashSet::new();
    let mut out = Vec::new();
    for &t in members {
        for &v in &ctx.tris[t as usize] {
            if seen.insert(v) {
                out.push(v);
            }
        }
    }
    out
}

/// Least-squares surface of `kind` through `points`, oriented by the triangles' normals.
fn fit_kind(ctx: &Ctx, kind: Kind, points: &[Point3], tris: &[u32]) -> Option<Fitted> {
    let geom: SurfaceGeometry = match kind {
        Kind::Plane => {
            let f = fit_plane(points).ok()?;
            Plane::try_new(f.point, f.normal).ok()?.into()
        }
        Kind::Sphere => {
            if points.len() < 5 {
                return None;
            }
            let f = fit_sphere(points).ok()?;
            Sphere::try_new(Placement::from_axis(f.center, Vector3::z()).ok()?, f.radius)
                .ok()?
                .into()
        }
        Kind::Cylinder => {
            if points.len() < 6 {
                return None;
            }
            // Two candidates: the least-squares cylinder of the vertices, and the cylinder
            // about the axis the facet normals are perpendicular to with the circle fitted
            // to the vertices projected along it. The vertices of a strip of full-height
            // facets (two rows, a short arc) are also matched by a cylinder lying across
            // the strip, of radius half its height, which the vertex fit may prefer; the
            // facets' normals, all perpendicular to the true axis, are not ambiguous. The
            // candidate closer to the vertices among those the normals agree with wins.
            let mut cands: Vec<SurfaceGeometry> = Vec::new();
            if let Ok(f) = fit_cylinder(points) {
                if let Ok(c) = Placement::from_axis(f.point, f.direction)
                    .and_then(|pl| Cylinder::try_new(pl, f.radius))
                {
                    cands.push(c.into());
                }
            }
            if let Some(c) = cylinder_from_normals(ctx, points, tris) {
                cands.push(c.into());
            }
            return cands
                .into_iter()
                .filter_map(|g| {
                    let f = orient(ctx, Kind::Cylinder, g, tris);
                    let agree = tris.iter().all(|&t| normal_agrees(ctx, &f, t));
                    let worst = points
                        .iter()
                        .map(|p| dist(&f.geom, p))
                        .fold(0.0f64, f64::max);
                    agree.then_some((f, worst))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|x| x.0);
        }
        Kind::Cone => {
            if points.len() < 7 {
                return None;
            }
            let f = fit_cone(points).ok()?;
            Cone::try_new(
                Placement::from_axis(f.point, f.direction).ok()?,
                f.radius_at_point,
                f.half_angle,
            )
            .ok()?
            .into()
        }
    };
    Some(orient(ctx, kind, geom, tris))
}

/// The surface with the sign that makes its normal agree with the triangles' (outward)
/// normals by area-weighted majority.
fn orient(ctx: &Ctx, kind: Kind, geom: SurfaceGeometry, tris: &[u32]) -> Fitted {
    let s: f64 = tris
        .iter()
        .map(|&t| {
            ctx.areas[t as usize]
                * ctx.normals[t as usize].dot(&geom.project(&ctx.centroids[t as usize]).normal)
        })
        .sum();
    Fitted {
        kind,
        geom,
        sign: if s < 0.0 { -1.0 } else { 1.0 },
    }
}

/// Cylinder about the direction least represented in the facet normals (the
/// smallest-eigenvalue eigenvector of Σ area·n nᵀ — on a cylinder every facet normal is
/// perpendicular to the axis), through the least-squares circle of the points projected
/// along it.
fn cylinder_from_normals(ctx: &Ctx, points: &[Point3], tris: &[u32]) -> Option<Cylinder> {
    let mut m = nalgebra::Matrix3::zeros();
    for &t in tris {
        let n = ctx.normals[t as usize];
        m += n * n.transpose() * ctx.areas[t as usize];
    }
    let eig = nalgebra::SymmetricEigen::new(m);
    let i = (0..3).min_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))?;
    let axis: Vector3 = eig.eigenvectors.column(i).into_owned().normalize();
    let o = points[0];
    let flat: Vec<Point3> = points
        .iter()
        .map(|p| p - axis * axis.dot(&(p - o)))
        .collect();
    let c = fit_circle(&flat).ok()?;
    Cylinder::try_new(Placement::from_axis(c.center, axis).ok()?, c.radius).ok()
}

/// Whether triangle `t`'s normal agrees with the oriented surface normal at its centroid.
fn normal_agrees(ctx: &Ctx, f: &Fitted, t: u32) -> bool {
    let n = f.geom.project(&ctx.centroids[t as usize]).normal * f.sign;
    ctx.normals[t as usize].dot(&n) >= ctx.cos_angle
}

/// Whether `f` holds all `verts` within tolerance and agrees with all `tris`' normals.
fn holds(ctx: &Ctx, f: &Fitted, verts: &[u32], tris: &[u32]) -> bool {
    verts
        .iter()
        .all(|&v| dist(&f.geom, &ctx.vertices[v as usize]) <= ctx.tol)
        && tris.iter().all(|&t| normal_agrees(ctx, f, t))
}

/// Largest |distance| of the triangles' edge midpoints from the surface.
fn midpoint_error(ctx: &Ctx, f: &Fitted, tris: &[u32]) -> f64 {
    let mut worst = 0.0f64;
    for &t in tris {
        let tr = ctx.tris[t as usize];
        for k in 0..3 {
            let (a, b) = (
                ctx.vertices[tr[k] as usize],
                ctx.vertices[tr[(k + 1) % 3] as usize],
            );
            worst = worst.max(dist(&f.geom, &Point3::from((a.coords + b.coords) * 0.5)));
        }
    }
    worst
}

/// The surface for a set of triangles among `kinds`: of the kinds whose least-squares
/// fit holds every vertex within tolerance, the simplest whose edge midpoints are within
/// one tolerance of the best midpoint error. Vertices alone can be ambiguous — the two
/// rims of a one-row cylinder band lie on a sphere too — and the triangles decide: the
/// facets of a tessellation hug the surface they were made from (the chordal error),
/// while the other surface bulges away from them (17 µm for a 150 µm band of radius 150).
fn choose_kind(
    ctx: &Ctx,
    kinds: &[Kind],
    pts: &[Point3],
    verts: &[u32],
    tris: &[u32],
) -> Option<Fitted> {
    let mut ok: Vec<(Fitted, f64)> = Vec::new();
    for &k in kinds {
        if let Some(f) = fit_kind(ctx, k, pts, tris) {
            if holds(ctx, &f, verts, tris) {
                let m = midpoint_error(ctx, &f, tris);
                ok.push((f, m));
            }
        }
    }
    let best = ok.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
    ok.into_iter().find(|x| x.1 <= best + ctx.tol).map(|x| x.0)
}

/// Region-growing state, reused across seeds (stamped marks avoid clearing).
struct Grower<'c, 'a> {
    ctx: &'c Ctx<'a>,
    tri_mark: Vec<u32>,
    vert_mark: Vec<u32>,
    stamp: u32,
}

impl<'c, 'a> Grower<'c, 'a> {
    fn new(ctx: &'c Ctx<'a>) -> Self {
        Grower {
            ctx,
            tri_mark: vec![0; ctx.tris.len()],
            vert_mark: vec![0; ctx.vertices.len()],
            stamp: 0,
        }
    }

    /// Grows the region of `seed`; returns its surface and triangles.
    /// `None` when the seed has no plane (left to the degenerate-triangle pass).
    fn grow(&mut self, seed: u32, assigned: &[u32]) -> Option<(Fitted, Vec<u32>)> {
        let ctx = self.ctx;
        self.stamp += 1;
        let stamp = self.stamp;
        let label = ctx.labels[seed as usize];
        let [a, b, c] = ctx.tris[seed as usize].map(|i| ctx.vertices[i as usize]);
        let plane = Plane::try_new(a, ctx.normals[seed as usize])
            .or_else(|_| Plane::try_new(a, (b - a).cross(&(c - a))))
            .ok()?;
        let mut surf = Fitted {
            kind: Kind::Plane,
            geom: plane.into(),
            sign: 1.0,
        };
        let mut members = vec![seed];
        let mut verts: Vec<u32> = Vec::new();
        self.tri_mark[seed as usize] = stamp;
        for &v in &ctx.tris[seed as usize] {
            if self.vert_mark[v as usize] != stamp {
                self.vert_mark[v as usize] = stamp;
                verts.push(v);
            }
        }
        let mut queue: VecDeque<(u32, u32)> = ctx.neighbours[seed as usize]
            .iter()
            .map(|&m| (m, seed))
            .collect();
        let mut rejected: Vec<(u32, u32)> = Vec::new();
        let mut next_refit = 4usize;
        // Plane state to fall back to if a curved region stays too small.
        let mut plane_snapshot: Option<(usize, Fitted)> = None;

        loop {
            while let Some((t, from)) = queue.pop_front() {
                let ti = t as usize;
                if self.tri_mark[ti] == stamp
                    || assigned[ti] != NONE
                    || ctx.degenerate[ti]
                    || ctx.labels[ti] != label
                    || ctx.normals[ti].dot(&ctx.normals[from as usize]) < ctx.cos_angle
                {
                    continue;
                }
                let fits = normal_agrees(ctx, &surf, t)
                    && ctx.tris[ti].iter().all(|&v| {
                        self.vert_mark[v as usize] == stamp
                            || dist(&surf.geom, &ctx.vertices[v as usize]) <= ctx.tol
                    });
                if !fits {
                    rejected.push((t, from));
                    continue;
                }
                self.accept(t, &mut members, &mut verts, &mut queue);
                if members.len() >= next_refit {
                    next_refit = members.len() + members.len() / 4 + 2;
                    let pts: Vec<Point3> =
                        verts.iter().map(|&v| ctx.vertices[v as usize]).collect();
                    if let Some(f) = fit_kind(ctx, surf.kind, &pts, &members) {
                        if holds(ctx, &f, &verts, &members) {
                            surf = f;
                        }
                    }
                }
            }
            // Stuck: try the rejected smooth neighbours with a refit, then with more
            // complex kinds.
            let mut cands: Vec<(u32, u32)> = Vec::new();
            for &(t, from) in &rejected {
                if self.tri_mark[t as usize] != stamp && !cands.iter().any(|c| c.0 == t) {
                    cands.push((t, from));
                }
            }
            rejected.clear();
            if cands.is_empty() {
                break;
            }
            let kinds: Vec<Kind> = KINDS.iter().copied().filter(|&k| k >= surf.kind).collect();
            let mut nearest = cands.clone();
            nearest.sort_by(|x, y| {
                self.max_residual(&surf, x.0)
                    .total_cmp(&self.max_residual(&surf, y.0))
            });
            let mut attempts: Vec<Vec<(u32, u32)>> = vec![cands.clone()];
            if cands.len() > 1 {
                attempts.push(nearest[..1].to_vec());
            }
            let mut switched = None;
            let mut ai = 0;
            while ai < attempts.len() {
                let set = &attempts[ai];
                let mut tri_set: Vec<u32> = members.clone();
                let mut vset = verts.clone();
                for &(t, _) in set.iter() {
                    tri_set.push(t);
                    for &v in &ctx.tris[t as usize] {
                        if self.vert_mark[v as usize] != stamp && !vset.contains(&v) {
                            vset.push(v);
                        }
                    }
                }
                let pts: Vec<Point3> = vset.iter().map(|&v| ctx.vertices[v as usize]).collect();
                if let Some(f) = choose_kind(ctx, &kinds, &pts, &vset, &tri_set) {
                    switched = Some((f, set.clone()));
                    break;
                }
                // Too few vertices to test every curved kind (a cone needs 7): a region
                // seeded on the end strip of a band has one neighbour triangle to try,
                // 5 vertices, and no cylinder could be fitted. Look one triangle further:
                // the candidates with their own smooth neighbours of the label.
                if ai == 0 && vset.len() < CURVED_MIN_POINTS {
                    let mut wider = set.clone();
                    for &(t, _) in set.iter() {
                        for &m in &ctx.neighbours[t as usize] {
                            let mi = m as usize;
                            if self.tri_mark[mi] != stamp
                                && assigned[mi] == NONE
                                && !ctx.degenerate[mi]
                                && ctx.labels[mi] == label
                                && ctx.normals[mi].dot(&ctx.normals[t as usize]) >= ctx.cos_angle
                                && !wider.iter().any(|w| w.0 == m)
                            {
                                wider.push((m, t));
                            }
                        }
                    }
                    if wider.len() > set.len() {
                        attempts.push(wider);
                    }
                }
                ai += 1;
            }
            match switched {
                Some((f, set)) => {
                    if f.kind != Kind::Plane && surf.kind == Kind::Plane && plane_snapshot.is_none()
                    {
                        plane_snapshot = Some((members.len(), surf.clone()));
                    }
                    surf = f;
                    for (t, _) in set {
                        self.accept(t, &mut members, &mut verts, &mut queue);
                    }
                    // Re-examine the other rejected neighbours against the new surface.
                    for c in cands {
                        queue.push_back(c);
                    }
                    next_refit = members.len() + members.len() / 4 + 2;
                }
                None => break,
            }
        }

        if surf.kind != Kind::Plane && members.len() < ctx.opts.min_triangles.max(1) {
            if let Some((len, plane)) = plane_snapshot.take() {
                for &t in &members[len..] {
                    self.tri_mark[t as usize] = 0;
                }
                members.truncate(len);
                surf = plane;
                verts = region_vertices(ctx, &members);
            }
        }
        // The simplest kind that holds the final region; else a final refit of the kind.
        let pts: Vec<Point3> = verts.iter().map(|&v| ctx.vertices[v as usize]).collect();
        let kinds: Vec<Kind> = KINDS
            .iter()
            .copied()
            .filter(|&k| {
                // A plane region's surface is the simplest already; a curved one was chosen
                // on the few triangles at hand when growth turned curved, so every curved
                // kind is weighed again on the whole region.
                if surf.kind == Kind::Plane {
                    k == Kind::Plane
                } else {
                    k == Kind::Plane || members.len() >= ctx.opts.min_triangles
                }
            })
            .collect();
        if let Some(f) = choose_kind(ctx, &kinds, &pts, &verts, &members) {
            surf = f;
        }
        Some((surf, members))
    }

    fn accept(
        &mut self,
        t: u32,
        members: &mut Vec<u32>,
        verts: &mut Vec<u32>,
        queue: &mut VecDeque<(u32, u32)>,
    ) {
        let ctx = self.ctx;
        let stamp = self.stamp;
        self.tri_mark[t as usize] = stamp;
        members.push(t);
        for &v in &ctx.tris[t as usize] {
            if self.vert_mark[v as usize] != stamp {
                self.vert_mark[v as usize] = stamp;
                verts.push(v);
            }
        }
        for &m in &ctx.neighbours[t as usize] {
            if self.tri_mark[m as usize] != stamp {
                queue.push_back((m, t));
            }
        }
    }

    fn max_residual(&self, f: &Fitted, t: u32) -> f64 {
        self.ctx.tris[t as usize]
            .iter()
            .map(|&v| dist(&f.geom, &self.ctx.vertices[v as usize]))
            .fold(0.0, f64::max)
    }
}

/// Merges adjacent regions of the same label whose union still fits one surface, until
/// no pair merges; `regions` is compacted and `assigned` renumbered.
///
/// Growth is greedy: a region is grown to the end from one seed, and where it stops
/// depends on that seed and on the surface fitted so far. Before growth looked ahead
/// past a lone candidate triangle, a window fillet of the gear seeded on its end strip
/// stayed a 2-triangle plane beside the cylinder of the rest of the band (which strip
/// seeds first is decided by rounding noise in areas equal by design). Whatever leaves a
/// surface in two regions, here the two meet and their union is weighed as growth
/// weighs a final region ([`choose_kind`] over the kinds
/// [`ExactOptions::min_triangles`] allows).
///
/// Candidates are the region pairs sharing a smooth edge (dihedral within the angle, as
/// growth requires), smallest region first; a failed pair is not weighed again unless
/// one of its regions has changed since.
fn merge_regions(ctx: &Ctx, regions: &mut Vec<(Fitted, Vec<u32>)>, assigned: &mut [u32]) {
    let mut alive = vec![true; regions.len()];
    let mut version = vec![0u32; regions.len()];
    let mut failed: HashSet<(u32, u32, u32, u32)> = HashSet::new();
    loop {
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        let mut seen: HashSet<(u32, u32)> = HashSet::new();
        for t in 0..ctx.tris.len() {
            let a = assigned[t];
            if a == NONE {
                continue;
            }
            for &m in &ctx.neighbours[t] {
                let b = assigned[m as usize];
                if b == NONE
                    || b <= a
                    || ctx.labels[t] != ctx.labels[m as usize]
                    || ctx.normals[t].dot(&ctx.normals[m as usize]) < ctx.cos_angle
                {
                    continue;
                }
                if seen.insert((a, b))
                    && !failed.contains(&(a, b, version[a as usize], version[b as usize]))
                {
                    pairs.push((a, b));
                }
            }
        }
        if pairs.is_empty() {
            break;
        }
        let size = |r: u32| regions[r as usize].1.len();
        pairs.sort_by_key(|&(a, b)| (size(a).min(size(b)), size(a).max(size(b)), a, b));
        let mut touched = vec![false; regions.len()];
        let mut merged_any = false;
        for (a, b) in pairs {
            let (ai, bi) = (a as usize, b as usize);
            if touched[ai] || touched[bi] || !alive[ai] || !alive[bi] {
                continue;
            }
            let mut members = regions[ai].1.clone();
            members.extend_from_slice(&regions[bi].1);
            let verts = region_vertices(ctx, &members);
            let pts: Vec<Point3> = verts.iter().map(|&v| ctx.vertices[v as usize]).collect();
            let kinds: Vec<Kind> = KINDS
                .iter()
                .copied()
                .filter(|&k| k == Kind::Plane || members.len() >= ctx.opts.min_triangles)
                .collect();
            match choose_kind(ctx, &kinds, &pts, &verts, &members) {
                Some(f) => {
                    // The larger region keeps its index.
                    let (keep, gone) = if regions[ai].1.len() >= regions[bi].1.len() {
                        (ai, bi)
                    } else {
                        (bi, ai)
                    };
                    for &t in &regions[gone].1 {
                        assigned[t as usize] = keep as u32;
                    }
                    let gone_members = std::mem::take(&mut regions[gone].1);
                    regions[keep].1.extend(gone_members);
                    regions[keep].0 = f;
                    alive[gone] = false;
                    version[keep] += 1;
                    touched[ai] = true;
                    touched[bi] = true;
                    merged_any = true;
                }
                None => {
                    failed.insert((a, b, version[ai], version[bi]));
                }
            }
        }
        if !merged_any {
            break;
        }
    }
    // Compact.
    let mut new_id = vec![NONE; regions.len()];
    let mut kept = Vec::with_capacity(regions.len());
    for (i, r) in std::mem::take(regions).into_iter().enumerate() {
        if alive[i] {
            new_id[i] = kept.len() as u32;
            kept.push(r);
        }
    }
    for a in assigned.iter_mut() {
        if *a != NONE {
            *a = new_id[*a as usize];
        }
    }
    *regions = kept;
}

/// A plane face for a degenerate triangle: through its first vertex, normal to its
/// longest edge's direction if it has one.
fn degenerate_plane(ctx: &Ctx, t: usize) -> Result<Fitted, CoreError> {
    let [a, b, c] = ctx.tris[t].map(|i| ctx.vertices[i as usize]);
    let e = [b - a, c - b, a - c]
        .into_iter()
        .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()));
    let e = e.unwrap_or_else(Vector3::zeros);
    let axis = if e.norm() > 0.0 {
        Placement::from_axis(a, e)?.ref_direction
    } else {
        Vector3::z()
    };
    Ok(Fitted {
        kind: Kind::Plane,
        geom: Plane::try_new(a, axis)?.into(),
        sign: 1.0,
    })
}

/// The face's surface in its final frame: planes get the outward normal as axis (so
/// `reversed` is false), spheres the region's mean normal direction as polar axis (the
/// pole inside a cap, away from its boundary).
fn final_surface(
    ctx: &Ctx,
    f: &Fitted,
    members: &[u32],
) -> Result<(SurfaceGeometry, bool), CoreError> {
    Ok(match &f.geom {
        SurfaceGeometry::Plane(p) => {
            let pl = &p.placement;
            (Plane::try_new(pl.origin, pl.axis * f.sign)?.into(), false)
        }
        SurfaceGeometry::Sphere(s) => {
            let c = s.center();
            let mut m = Vector3::zeros();
            for &t in members {
                m += (ctx.centroids[t as usize] - c).normalize() * ctx.areas[t as usize];
            }
            let axis = if m.norm() > 1e-9 * ctx.areas.iter().sum::<f64>() {
                m
            } else {
                Vector3::z()
            };
            (
                Sphere::try_new(Placement::from_axis(c, axis)?, s.radius)?.into(),
                f.sign < 0.0,
            )
        }
        g => (g.clone(), f.sign < 0.0),
    })
}

/// Boundary loops of a region as vertex sequences (closing edge implied), each in the
/// direction of its triangles' edges (the region on the left seen from outside).
fn boundary_loops(ctx: &Ctx, members: &[u32]) -> Option<Vec<Vec<u32>>> {
    let mut directed: HashMap<(u32, u32), i32> = HashMap::new();
    for &t in members {
        let tr = ctx.tris[t as usize];
        if tr[0] == tr[1] || tr[1] == tr[2] || tr[0] == tr[2] {
            continue;
        }
        for k in 0..3 {
            *directed.entry((tr[k], tr[(k + 1) % 3])).or_insert(0) += 1;
        }
    }
    let mut out: HashMap<u32, Vec<u32>> = HashMap::new();
    let mut count = 0;
    let mut keys: Vec<&(u32, u32)> = directed.keys().collect();
    keys.sort();
    for &&(a, b) in &keys {
        let n = directed[&(a, b)] - directed.get(&(b, a)).copied().unwrap_or(0);
        for _ in 0..n.max(0) {
            out.entry(a).or_default().push(b);
            count += 1;
        }
    }
    let mut loops = Vec::new();
    let mut starts: Vec<u32> = out.keys().copied().collect();
    starts.sort();
    let mut used = 0;
    for s in starts {
        while out.get(&s).is_some_and(|v| !v.is_empty()) {
            let mut lp = vec![s];
            let mut cur = out.get_mut(&s)?.pop()?;
            used += 1;
            while cur != s {
                lp.push(cur);
                cur = out.get_mut(&cur)?.pop()?;
                used += 1;
                if used > count {
                    return None;
                }
            }
            loops.push(lp);
        }
    }
    (used == count).then_some(loops)
}

/// Trim of a region on its surface; the flag is false for the bounding-rectangle fallback.
fn build_trim(ctx: &Ctx, geom: &SurfaceGeometry, members: &[u32]) -> (Trim, bool) {
    let uv_of = |v: u32| geom.project(&ctx.vertices[v as usize]).uv;
    let fallback = || {
        let verts = region_vertices(ctx, members);
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for v in verts {
            let uv = uv_of(v);
            for k in 0..2 {
                lo[k] = lo[k].min(uv[k]);
                hi[k] = hi[k].max(uv[k]);
            }
        }
        if geom.u_period().is_some() && hi[0] - lo[0] > PI {
            (lo[0], hi[0]) = (-PI, PI);
        }
        (
            Trim::Rect {
                u: [lo[0], hi[0]],
                v: [lo[1], hi[1]],
            },
            false,
        )
    };
    let Some(loops) = boundary_loops(ctx, members) else {
        return fallback();
    };
    let periodic = geom.u_period().is_some();
    if !periodic {
        let mut tl = Vec::new();
        for lp in &loops {
            if lp.len() < 3 {
                continue;
            }
            let pts: Vec<[f64; 2]> = lp.iter().map(|&v| uv_of(v)).collect();
            match TrimLoop::polygon(&pts) {
                Ok(l) => tl.push(l),
                Err(_) => return fallback(),
            }
        }
        if tl.is_empty() {
            return fallback();
        }
        return (Trim::Loops { loops: tl }, true);
    }
    // Periodic: unwrap u along each loop.
    let mut plain: Vec<Vec<[f64; 2]>> = Vec::new();
    let mut winding: Vec<(i64, Vec<[f64; 2]>)> = Vec::new();
    for lp in &loops {
        if lp.len() < 2 {
            continue;
        }
        let mut pts: Vec<[f64; 2]> = Vec::with_capacity(lp.len() + 1);
        let mut prev = uv_of(lp[0]);
        prev[0] = wrap(prev[0]);
        pts.push(prev);
        for &v in lp[1..].iter().chain(std::iter::once(&lp[0])) {
            let mut q = uv_of(v);
            q[0] = prev[0] + wrap(q[0] - prev[0]);
            pts.push(q);
            prev = q;
        }
        let net = pts[pts.len() - 1][0] - pts[0][0];
        let k = (net / TAU).round() as i64;
        if k == 0 {
            pts.pop();
            plain.push(pts);
        } else {
            winding.push((k, pts));
        }
    }
    let mut tl = Vec::new();
    match winding.len() {
        0 if plain.is_empty() => {
            // A closed surface without boundary.
            let verts = region_vertices(ctx, members);
            let v = match geom {
                SurfaceGeometry::Sphere(_) => [-FRAC_PI_2, FRAC_PI_2],
                _ => {
                    let vs: Vec<f64> = verts.iter().map(|&v| uv_of(v)[1]).collect();
                    [
                        vs.iter().copied().fold(f64::INFINITY, f64::min),
                        vs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                    ]
                }
            };
            return (Trim::Rect { u: [-PI, PI], v }, true);
        }
        0 => {}
        1 => {
            let (k, a) = &winding[0];
            if k.abs() != 1 {
                return fallback();
            }
            let pole = match geom {
                SurfaceGeometry::Cone(c) => match c.apex_v() {
                    Some(v) => v,
                    None => return fallback(),
                },
                SurfaceGeometry::Sphere(s) => {
                    let verts = region_vertices(ctx, members);
                    let z: f64 = verts
                        .iter()
                        .map(|&v| s.placement.to_local(&ctx.vertices[v as usize]).z)
                        .sum();
                    if z >= 0.0 {
                        FRAC_PI_2
                    } else {
                        -FRAC_PI_2
                    }
                }
                _ => return fallback(),
            };
            let (first, last) = (a[0], a[a.len() - 1]);
            let mut pts = a.clone();
            pts.push([last[0], pole]);
            pts.push([first[0], pole]);
            match TrimLoop::polygon(&pts) {
                Ok(l) => tl.push(l),
                Err(_) => return fallback(),
            }
        }
        2 => {
            let ((ka, a), (kb, b)) = (&winding[0], &winding[1]);
            if ka.abs() != 1 || *kb != -*ka {
                return fallback();
            }
            // a runs from a0 to a0 ± 2π; join its end to the vertex of b nearest in u
            // (shifted to lie by it), run b once round, and close back to a0.
            let end = a[a.len() - 1];
            let m = b.len() - 1; // b's last point repeats its first, shifted
            let (j, shift) = (0..m)
                .map(|j| {
                    let s = ((end[0] - b[j][0]) / TAU).round() * TAU;
                    (j, s, (b[j][0] + s - end[0]).abs())
                })
                .min_by(|x, y| x.2.total_cmp(&y.2))
                .map(|(j, s, _)| (j, s))
                .unwrap_or((0, 0.0));
            let mut pts = a.clone();
            let base_shift = shift;
            let mut acc = 0.0;
            for i in 0..=m {
                let idx = (j + i) % m;
                if i > 0 && idx == 0 {
                    // Crossing b's own start: continue the unwrapped sequence.
                    acc += b[m][0] - b[0][0];
                }
                pts.push([b[idx][0] + base_shift + acc, b[idx][1]]);
            }
            match TrimLoop::polygon(&pts) {
                Ok(l) => tl.push(l),
                Err(_) => return fallback(),
            }
            // Holes go into the strip the band polygon spans.
            let lo = pts.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
            for h in &mut plain {
                let mean = h.iter().map(|p| p[0]).sum::<f64>() / h.len() as f64;
                let s = ((mean - lo) / TAU).floor() * TAU;
                for p in h.iter_mut() {
                    p[0] -= s;
                }
            }
        }
        _ => return fallback(),
    }
    for pts in &plain {
        if pts.len() < 3 {
            continue;
        }
        match TrimLoop::polygon(pts) {
            Ok(l) => tl.push(l),
            Err(_) => return fallback(),
        }
    }
    if tl.is_empty() {
        return fallback();
    }
    (Trim::Loops { loops: tl }, true)
}

/// Angle wrapped into (−π, π].
fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI {
        w - TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The gear's window fillet in small: wall A (2 triangles, along +x to the origin),
    /// `n` strips of a 10 µm quarter cylinder about (0, 10), wall B (2 triangles, up +y),
    /// all 150 µm tall, counter-clockwise seen from outside (convex corner).
    fn fillet(n: usize) -> (Vec<Point3>, Vec<[u32; 3]>) {
        let r = 10.0;
        let mut path = vec![Point3::new(-100.0, 0.0, 0.0)];
        for i in 0..=n {
            let th = FRAC_PI_2 * i as f64 / n as f64;
            path.push(Point3::new(r * th.sin(), r - r * th.cos(), 0.0));
        }
        path.push(Point3::new(r, r + 100.0, 0.0));
        let mut v = Vec::new();
        for p in &path {
            v.push(*p);
            v.push(p + Vector3::new(0.0, 0.0, 150.0));
        }
        let mut t = Vec::new();
        for i in 0..path.len() as u32 - 1 {
            let (a, b, c, d) = (2 * i, 2 * i + 2, 2 * i + 3, 2 * i + 1);
            t.push([a, b, c]);
            t.push([a, c, d]);
        }
        (v, t)
    }

    fn region(ctx: &Ctx, kinds: &[Kind], members: Vec<u32>) -> (Fitted, Vec<u32>) {
        let verts = region_vertices(ctx, &members);
        let pts: Vec<Point3> = verts.iter().map(|&v| ctx.vertices[v as usize]).collect();
        let f = choose_kind(ctx, kinds, &pts, &verts, &members).expect("the part fits its surface");
        (f, members)
    }

    /// What growth used to leave on the gear: the fillet's end strip as a plane of its
    /// own next to the rest of the band as a cylinder. The merge pass joins the two (their
    /// union is the cylinder, every vertex within tolerance) and leaves the walls alone
    /// (a wall and the tangent band are no one surface).
    #[test]
    fn merge_joins_a_split_cylinder_band_and_nothing_else() {
        let n = 9;
        let (v, t) = fillet(n);
        let nt = t.len() as u32;
        let opts = ExactOptions {
            tolerance: 1e-4,
            ..Default::default()
        };
        let ctx = Ctx::new(v, t, vec![Some(0); nt as usize], &opts);
        // The band as growth leaves it when seeded on its end strip: two 2-triangle planes
        // at one end, the cylinder, a 2-triangle plane at the other.
        let split = |ctx: &Ctx| {
            let regions = vec![
                region(ctx, &[Kind::Plane], vec![0, 1]),
                region(ctx, &[Kind::Plane], vec![2, 3]),
                region(ctx, &[Kind::Cylinder], (4..nt - 2).collect()),
                region(ctx, &[Kind::Plane], vec![nt - 2, nt - 1]),
            ];
            let assigned: Vec<u32> = (0..nt)
                .map(|t| match t {
                    0 | 1 => 0,
                    2 | 3 => 1,
                    _ if t >= nt - 2 => 3,
                    _ => 2,
                })
                .collect();
            (regions, assigned)
        };
        let (mut regions, mut assigned) = split(&ctx);
        merge_regions(&ctx, &mut regions, &mut assigned);
        assert_eq!(regions.len(), 3);
        let kinds: Vec<Kind> = regions.iter().map(|r| r.0.kind).collect();
        assert_eq!(kinds, [Kind::Plane, Kind::Cylinder, Kind::Plane]);
        let mut band = regions[1].1.clone();
        band.sort();
        assert_eq!(band, (2..nt - 2).collect::<Vec<_>>());
        for (t, &a) in assigned.iter().enumerate() {
            assert!(regions[a as usize].1.contains(&(t as u32)));
        }
        match &regions[1].0.geom {
            // Vertices on the circle to f64 rounding: the radius to far better than 1e-6.
            SurfaceGeometry::Cylinder(c) => assert!((c.radius - 10.0).abs() < 1e-6, "{}", c.radius),
            g => panic!("{g:?}"),
        }
        // Different labels never merge.
        let mut labels = vec![Some(0); nt as usize];
        labels[2] = Some(1);
        labels[3] = Some(1);
        let ctx = Ctx::new(ctx.vertices.clone(), ctx.tris.clone(), labels, &opts);
        let (mut regions, mut assigned2) = split(&ctx);
        merge_regions(&ctx, &mut regions, &mut assigned2);
        assert_eq!(regions.len(), 4);
    }
}
