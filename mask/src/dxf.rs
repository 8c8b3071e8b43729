//! DXF mask layouts through the `dxf` crate: LWPOLYLINE and POLYLINE with bulges (exact
//! arcs), LINE / ARC chained into closed loops, CIRCLE, clamped SPLINE, and INSERT
//! (block references, also arrayed) flattened with their transforms; `$INSUNITS` gives
//! the unit.
use crate::error::MaskError;
use crate::geom::{bulge_arc, ccw_sweep_deg, dist, ends, transformed, Affine};
use crate::layout::{chain, close, join, MaskLayout, MaskLoop, Piece, ReadReport};
use ::dxf::entities::{Entity, EntityType};
use ::dxf::enums::Units;
use ::dxf::Drawing;
use mesometry_cad::ProfileSegment;
use std::collections::BTreeMap;
use std::path::Path;

/// Options of [`read_dxf`].
#[derive(Debug, Clone, PartialEq)]
pub struct DxfOptions {
    /// µm per drawing unit, overriding `$INSUNITS` (which a file without it needs).
    pub unit_um: Option<f64>,
    /// Largest gap (µm) between the ends of LINE / ARC / open-polyline pieces that are
    /// chained into one loop, default 0.01 µm: far above the rounding of any CAD
    /// system's coordinates (≈ 1e-13 of them), far below a LIGA mask writer's 0.1 µm
    /// address grid, so a gap that large is a drawing error, not rounding.
    pub chain_tolerance_um: f64,
}

impl Default for DxfOptions {
    fn default() -> Self {
        DxfOptions { unit_um: None, chain_tolerance_um: 0.01 }
    }
}

/// µm per unit of `$INSUNITS`, `None` for unitless and for units no mask is drawn in.
fn units_um(u: Units) -> Option<(f64, &'static str)> {
    Some(match u {
        Units::Microns => (1.0, "µm"),
        Units::Millimeters => (1e3, "mm"),
        Units::Centimeters => (1e4, "cm"),
        Units::Meters => (1e6, "m"),
        Units::Nanometers => (1e-3, "nm"),
        Units::Angstroms => (1e-4, "Å"),
        Units::Inches => (25_400.0, "in"),
        Units::Mils => (25.4, "mil"),
        Units::Microinches => (0.0254, "µin"),
        _ => return None,
    })
}

/// Where the reader is: the transform from the entity's coordinates to µm, and the
/// block chain it came through.
#[derive(Clone)]
struct Context {
    to_um: Affine,
    block: Option<String>,
    depth: usize,
}

struct Reader<'a> {
    path: String,
    drawing: &'a Drawing,
    /// Closed loops found directly.
    loops: Vec<MaskLoop>,
    /// Open pieces by (layer, block) to chain.
    pieces: BTreeMap<(String, Option<String>), Vec<Piece>>,
    elements: usize,
    placements: usize,
    tol: f64,
}

fn label(e: &Entity) -> String {
    let kind = match &e.specific {
        EntityType::Line(_) => "LINE",
        EntityType::Arc(_) => "ARC",
        EntityType::Circle(_) => "CIRCLE",
        EntityType::LwPolyline(_) => "LWPOLYLINE",
        EntityType::Polyline(_) => "POLYLINE",
        EntityType::Insert(_) => "INSERT",
        EntityType::Ellipse(_) => "ELLIPSE",
        EntityType::Spline(_) => "SPLINE",
        _ => "entity",
    };
    format!("{kind} {}", e.common.handle.as_string())
}

impl Reader<'_> {
    fn malformed(&self, location: String, message: String) -> MaskError {
        MaskError::Malformed { path: self.path.clone(), location, message }
    }
    fn unsupported(&self, location: String, message: String) -> MaskError {
        MaskError::Unsupported { path: self.path.clone(), location, message }
    }

    /// The map of an entity's object coordinate system into the world's: the identity
    /// for the normal +z; a mirror in x for −z (the arbitrary-axis rule gives OCS x =
    /// −WCS x); anything else is not a planar mask entity.
    fn ocs(&self, e: &Entity, n: &dxf::Vector) -> Result<Affine, MaskError> {
        let len = (n.x * n.x + n.y * n.y + n.z * n.z).sqrt();
        if n.x.abs() <= 1e-12 * len && n.y.abs() <= 1e-12 * len && n.z > 0.0 {
            Ok(Affine::IDENTITY)
        } else if n.x.abs() <= 1e-12 * len && n.y.abs() <= 1e-12 * len && n.z < 0.0 {
            Ok(Affine { m: [[-1.0, 0.0], [0.0, 1.0]], t: [0.0, 0.0] })
        } else {
            Err(self.unsupported(label(e), format!("extrusion direction ({}, {}, {}) is not ±z: not in the mask plane", n.x, n.y, n.z)))
        }
    }

    fn map(&self, e: &Entity, segs: Vec<ProfileSegment>, a: &Affine) -> Result<Vec<ProfileSegment>, MaskError> {
        segs.iter()
            .map(|s| {
                transformed(s, a).ok_or_else(|| {
                    self.unsupported(label(e), "an arc under a non-uniform block scale would be an ellipse".into())
                })
            })
            .collect()
    }

    fn closed(&mut self, e: &Entity, ctx: &Context, segs: Vec<ProfileSegment>) {
        self.loops.push(MaskLoop { layer: e.common.layer.clone(), source: label(e), block: ctx.block.clone(), edges: segs });
    }

    fn open(&mut self, e: &Entity, ctx: &Context, segs: Vec<ProfileSegment>) {
        self.pieces
            .entry((e.common.layer.clone(), ctx.block.clone()))
            .or_default()
            .push(Piece { segments: segs, source: label(e) });
    }

    /// A polyline's vertices `(x, y, bulge)` into segments; closed if flagged or if its
    /// ends meet within the tolerance (the closing vertex then dropped).
    fn polyline(&mut self, e: &Entity, ctx: &Context, verts: Vec<(f64, f64, f64)>, flagged_closed: bool, a: &Affine) -> Result<(), MaskError> {
        let pts: Vec<[f64; 2]> = verts.iter().map(|v| a.apply([v.0, v.1])).collect();
        if pts.len() < 2 {
            return Err(self.malformed(label(e), format!("{} vertices: not a loop", pts.len())));
        }
        let mirror = a.det() < 0.0;
        let n = pts.len();
        let meets = dist(pts[0], pts[n - 1]) <= self.tol;
        let closed = flagged_closed || meets;
        // Without the closed flag but with a closing vertex, the last segment is the
        // one before it.
        let count = if flagged_closed { n } else { n - 1 };
        let mut segs = Vec::new();
        for i in 0..count {
            let (p, q) = (pts[i], pts[(i + 1) % n]);
            if dist(p, q) == 0.0 {
                continue; // A repeated vertex is not an edge.
            }
            let b = if mirror { -verts[i].2 } else { verts[i].2 };
            let s = if b == 0.0 { ProfileSegment::Line { from: p, to: q } } else { bulge_arc(p, q, b) };
            segs.push(s);
        }
        if segs.is_empty() {
            return Err(self.malformed(label(e), "all vertices coincide".into()));
        }
        let snap = 1e-12 * self.tol.max(1.0);
        if closed {
            let mut out = Vec::new();
            for s in segs {
                join(&mut out, s, snap);
            }
            close(&mut out, snap);
            self.closed(e, ctx, out);
        } else {
            self.open(e, ctx, segs);
        }
        Ok(())
    }

    fn entity(&mut self, e: &Entity, ctx: &Context) -> Result<(), MaskError> {
        if e.common.is_in_paper_space {
            return Ok(()); // Paper space is the drawing sheet, not the mask.
        }
        self.elements += 1;
        match &e.specific {
            EntityType::Line(l) => {
                let a = ctx.to_um;
                let (p, q) = (a.apply([l.p1.x, l.p1.y]), a.apply([l.p2.x, l.p2.y]));
                if dist(p, q) == 0.0 {
                    return Err(self.malformed(label(e), "zero length".into()));
                }
                self.open(e, ctx, vec![ProfileSegment::Line { from: p, to: q }]);
            }
            EntityType::Arc(c) => {
                let a = ctx.to_um.then_after(&self.ocs(e, &c.normal)?);
                let sweep = ccw_sweep_deg(c.start_angle, c.end_angle);
                if !(c.radius > 0.0) {
                    return Err(self.malformed(label(e), format!("radius {}", c.radius)));
                }
                let s = ProfileSegment::Arc { center: [c.center.x, c.center.y], radius: c.radius, start_angle: c.start_angle.to_radians(), sweep };
                let segs = self.map(e, vec![s], &a)?;
                if (sweep - std::f64::consts::TAU).abs() < 1e-15 {
                    self.closed(e, ctx, segs);
                } else {
                    self.open(e, ctx, segs);
                }
            }
            EntityType::Circle(c) => {
                let a = ctx.to_um.then_after(&self.ocs(e, &c.normal)?);
                if !(c.radius > 0.0) {
                    return Err(self.malformed(label(e), format!("radius {}", c.radius)));
                }
                let s = ProfileSegment::Arc { center: [c.center.x, c.center.y], radius: c.radius, start_angle: 0.0, sweep: std::f64::consts::TAU };
                let segs = self.map(e, vec![s], &a)?;
                self.closed(e, ctx, segs);
            }
            EntityType::LwPolyline(p) => {
                let a = ctx.to_um.then_after(&self.ocs(e, &p.extrusion_direction)?);
                let verts = p.vertices.iter().map(|v| (v.x, v.y, v.bulge)).collect();
                self.polyline(e, ctx, verts, p.is_closed(), &a)?;
            }
            EntityType::Polyline(p) => {
                if p.is_polyface_mesh() || p.is_3d_polygon_mesh() || p.is_3d_polyline() {
                    return Err(self.unsupported(label(e), "a 3-D polyline or mesh is not a mask outline".into()));
                }
                let a = ctx.to_um.then_after(&self.ocs(e, &p.normal)?);
                let verts = p.vertices().map(|v| (v.location.x, v.location.y, v.bulge)).collect();
                self.polyline(e, ctx, verts, p.is_closed(), &a)?;
            }
            EntityType::Spline(s) => {
                let a = ctx.to_um.then_after(&self.ocs(e, &s.normal)?);
                let weights = (!s.weight_values.is_empty()).then(|| s.weight_values.clone());
                let seg = ProfileSegment::Spline {
                    degree: s.degree_of_curve.max(0) as usize,
                    knots: s.knot_values.clone(),
                    control_points: s.control_points.iter().map(|p| [p.x, p.y]).collect(),
                    weights,
                };
                let seg = transformed(&seg, &a).expect("splines map under any affine map");
                if let Err(err) = mesometry_cad::curve2d::Curve2d::from_segment(&seg) {
                    return Err(self.unsupported(label(e), format!("{err} (only clamped B-splines and NURBS with control points are read; fit-point-only splines are not)")));
                }
                let (p0, p1) = ends(&seg);
                if dist(p0, p1) <= self.tol {
                    self.closed(e, ctx, vec![seg]);
                } else {
                    self.open(e, ctx, vec![seg]);
                }
            }
            EntityType::Ellipse(_) => {
                return Err(self.unsupported(label(e), "ELLIPSE is not read yet (an elliptic wall is not an exact face of the extruder); draw it as a SPLINE or a polyline".into()));
            }
            EntityType::Insert(ins) => {
                if ctx.depth >= 32 {
                    return Err(self.malformed(label(e), format!("block '{}' nested more than 32 deep (a block that inserts itself?)", ins.name)));
                }
                let drawing = self.drawing;
                let block = drawing
                    .blocks()
                    .find(|b| b.name == ins.name)
                    .ok_or_else(|| self.malformed(label(e), format!("inserts block '{}', which the file does not define", ins.name)))?;
                let ocs = self.ocs(e, &ins.extrusion_direction)?;
                let (sx, sy) = (ins.x_scale_factor, ins.y_scale_factor);
                if sx == 0.0 || sy == 0.0 {
                    return Err(self.malformed(label(e), "zero scale factor".into()));
                }
                let (sn, cs) = ins.rotation.to_radians().sin_cos();
                let rot = Affine { m: [[cs, -sn], [sn, cs]], t: [0.0, 0.0] };
                let scale = Affine { m: [[sx, 0.0], [0.0, sy]], t: [0.0, 0.0] };
                let base = Affine { m: Affine::IDENTITY.m, t: [-block.base_point.x, -block.base_point.y] };
                let (cols, rows) = (ins.column_count.max(1), ins.row_count.max(1));
                for r in 0..rows {
                    for c in 0..cols {
                        // Array offsets are along the rotated block axes.
                        let off = rot.apply([c as f64 * ins.column_spacing, r as f64 * ins.row_spacing]);
                        let place = Affine { m: Affine::IDENTITY.m, t: [ins.location.x + off[0], ins.location.y + off[1]] };
                        let local = ocs.then_after(&place.then_after(&rot.then_after(&scale.then_after(&base))));
                        let inner = Context { to_um: ctx.to_um.then_after(&local), block: Some(block.name.clone()), depth: ctx.depth + 1 };
                        self.placements += 1;
                        for be in &block.entities {
                            // Entities on layer 0 inside a block take the INSERT's layer.
                            if be.common.layer == "0" && e.common.layer != "0" {
                                let mut be = be.clone();
                                be.common.layer = e.common.layer.clone();
                                self.entity(&be, &inner)?;
                            } else {
                                self.entity(be, &inner)?;
                            }
                        }
                    }
                }
            }
            // Text, dimensions, hatches, points … are annotation, not outline.
            _ => self.elements -= 1,
        }
        Ok(())
    }
}

/// Reads a DXF mask layout into closed loops in µm.
///
/// Errors: [`MaskError::Io`] / [`MaskError::Malformed`] for a file that does not parse;
/// [`MaskError::Malformed`] naming the entity for an open chain (with the dangling end,
/// and the nearest free end and its distance), degenerate entities or a missing block;
/// [`MaskError::Unsupported`] for ELLIPSE, non-planar entities, arcs under non-uniform
/// block scales, and a file without `$INSUNITS` and without [`DxfOptions::unit_um`].
///
/// # Example
/// ```
/// use mesometry_mask::dxf::{parse_dxf, DxfOptions};
/// // A 100 µm square drawn as four LINEs (in mm, $INSUNITS = 4), chained into one loop.
/// let mut d = dxf::Drawing::new();
/// d.header.default_drawing_units = dxf::enums::Units::Millimeters;
/// let corners = [(0.0, 0.0), (0.1, 0.0), (0.1, 0.1), (0.0, 0.1)];
/// for i in 0..4 {
///     let (a, b) = (corners[i], corners[(i + 1) % 4]);
///     let line = dxf::entities::Line::new(dxf::Point::new(a.0, a.1, 0.0), dxf::Point::new(b.0, b.1, 0.0));
///     d.add_entity(dxf::entities::Entity::new(dxf::entities::EntityType::Line(line)));
/// }
/// let layout = parse_dxf(&d, "square.dxf", &DxfOptions::default()).unwrap();
/// assert_eq!(layout.loops.len(), 1);
/// assert_eq!(layout.loops[0].edges.len(), 4);
/// assert_eq!(layout.report.unit_um, 1000.0);
/// ```
pub fn read_dxf(path: &Path, opts: &DxfOptions) -> Result<MaskLayout, MaskError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| MaskError::Io { path: name.clone(), message: e.to_string() })?;
    let drawing = Drawing::load(&mut bytes.as_slice())
        .map_err(|e| MaskError::Malformed { path: name.clone(), location: "DXF".into(), message: e.to_string() })?;
    parse_dxf(&drawing, &name, opts)
}

/// [`read_dxf`] on a drawing already loaded; `path` names it in errors.
pub fn parse_dxf(drawing: &Drawing, path: &str, opts: &DxfOptions) -> Result<MaskLayout, MaskError> {
    let (unit_um, unit_source) = match opts.unit_um {
        Some(u) if u.is_finite() && u > 0.0 => (u, "override".to_string()),
        Some(u) => {
            return Err(MaskError::Recipe { path: path.into(), message: format!("unit override {u} µm is not a positive number") })
        }
        None => {
            let u = drawing.header.default_drawing_units;
            let (um, name) = units_um(u).ok_or_else(|| MaskError::Unsupported {
                path: path.into(),
                location: "$INSUNITS".into(),
                message: format!("the drawing's unit is {u:?} (code {}); give the unit in the recipe (`unit_um`)", u as i16),
            })?;
            (um, format!("$INSUNITS = {} ({name})", u as i16))
        }
    };
    let mut r = Reader {
        path: path.into(),
        drawing,
        loops: Vec::new(),
        pieces: BTreeMap::new(),
        elements: 0,
        placements: 0,
        tol: opts.chain_tolerance_um,
    };
    let ctx = Context { to_um: Affine { m: [[unit_um, 0.0], [0.0, unit_um]], t: [0.0, 0.0] }, block: None, depth: 0 };
    for e in drawing.entities() {
        r.entity(e, &ctx)?;
    }
    let snap = 1e-12 * opts.chain_tolerance_um.max(1.0);
    for ((layer, block), pieces) in std::mem::take(&mut r.pieces) {
        let loops = chain(pieces, opts.chain_tolerance_um, snap).map_err(|o| {
            let nearest = match o.nearest {
                Some((src, q, d)) => format!("; the nearest free end is {src}'s at ({:.6}, {:.6}) µm, {d:.6} µm away", q[0], q[1]),
                None => "; no other open entity is left on the layer".into(),
            };
            MaskError::Malformed {
                path: path.into(),
                location: o.source.clone(),
                message: format!(
                    "open loop on layer '{layer}': the chain from ({:.6}, {:.6}) µm ends at ({:.6}, {:.6}) µm with no entity within the {} µm chain tolerance{nearest}",
                    o.chain_start[0], o.chain_start[1], o.at[0], o.at[1], opts.chain_tolerance_um
                ),
            }
        })?;
        for (edges, source) in loops {
            r.loops.push(MaskLoop { layer: layer.clone(), source, block: block.clone(), edges });
        }
    }
    let report = ReadReport { unit_um, unit_source, elements: r.elements, placements: r.placements, ..Default::default() };
    Ok(MaskLayout { path: path.into(), loops: r.loops, report })
}
