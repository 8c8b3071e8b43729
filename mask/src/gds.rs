//! GDSII stream layouts, read in-house: every error names the byte offset and record,
//! and no input panics (a record's length is checked against what is left before it is
//! read). BOUNDARY and PATH (path types 0, 1, 2, 4) become polygons on the integer
//! database grid; SREF and AREF are flattened with reflection, magnification and
//! rotation; the polygons of the chosen layers are united with `i_overlay` (so keyhole
//! cut lines open into real holes and overlapping polygons merge); then arc recovery
//! turns vertex runs that lie on a circle within the grid into exact arcs.
use crate::error::MaskError;
use crate::geom::Affine;
use crate::layout::{MaskLayout, MaskLoop, ReadReport};
use i_overlay::core::fill_rule::FillRule;
use i_overlay::core::overlay::{Overlay, ShapeType};
use i_overlay::core::overlay_rule::OverlayRule;
use i_overlay::i_float::int::point::IntPoint;
use mesometry_cad::ProfileSegment;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

/// Arc recovery: which vertex runs of a polygon become arcs.
///
/// A run of at least `min_vertices` consecutive vertices becomes one arc when every
/// vertex lies within `tolerance_grid` database units of the circle through the run's
/// ends that fits it best, each step turns the same way by at most `max_step_deg`, and
/// the run bulges off its chord by more than 10 × the tolerance (so a straight line of
/// vertices is never an arc). Rounding to the grid moves a vertex by at most √2/2 unit,
/// so the default 1.5 units accepts every grid-rounded circle point while a polygon
/// corner that is off the circle by more than 1.5 units is kept.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArcRecovery {
    /// Recover arcs at all (default true).
    pub enabled: bool,
    /// Largest distance of a run's vertex from its circle, database units (default 1.5).
    pub tolerance_grid: f64,
    /// Fewest vertices of a run (default 5: four chords; three points always lie on a
    /// circle, four can by chance, e.g. two chords of a gear's root).
    pub min_vertices: usize,
    /// Largest angle one chord of a run spans (degrees, default 10; a regular polygon
    /// with fewer than 36 sides is kept as drawn).
    pub max_step_deg: f64,
}

impl Default for ArcRecovery {
    fn default() -> Self {
        ArcRecovery { enabled: true, tolerance_grid: 1.5, min_vertices: 5, max_step_deg: 10.0 }
    }
}

/// Options of [`read_gds`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GdsOptions {
    /// µm per database unit, overriding the UNITS record.
    pub unit_um: Option<f64>,
    /// The cell to flatten (default: the only top cell).
    pub cell: Option<String>,
    /// Arc recovery.
    pub arc_recovery: ArcRecovery,
    /// The `layer/datatype` keys to build loops for (empty: all).
    pub layers: Vec<String>,
}

/// A polygon placed in the flattened layout, on the database grid.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatPolygon {
    /// `layer/datatype`.
    pub layer: String,
    /// Vertices, database units, without the closing repeat.
    pub points: Vec<[i64; 2]>,
    /// Byte offset of the element's record.
    pub offset: usize,
}

const NAMES: [&str; 60] = [
    "HEADER", "BGNLIB", "LIBNAME", "UNITS", "ENDLIB", "BGNSTR", "STRNAME", "ENDSTR", "BOUNDARY", "PATH", "SREF",
    "AREF", "TEXT", "LAYER", "DATATYPE", "WIDTH", "XY", "ENDEL", "SNAME", "COLROW", "TEXTNODE", "NODE", "TEXTTYPE",
    "PRESENTATION", "SPACING", "STRING", "STRANS", "MAG", "ANGLE", "UINTEGER", "USTRING", "REFLIBS", "FONTS",
    "PATHTYPE", "GENERATIONS", "ATTRTABLE", "STYPTABLE", "STRTYPE", "ELFLAGS", "ELKEY", "LINKTYPE", "LINKKEYS",
    "NODETYPE", "PROPATTR", "PROPVALUE", "BOX", "BOXTYPE", "PLEX", "BGNEXTN", "ENDEXTN", "TAPENUM", "TAPECODE",
    "STRCLASS", "RESERVED", "FORMAT", "MASK", "ENDMASKS", "LIBDIRSIZE", "SRFNAME", "LIBSECUR",
];

struct Record<'a> {
    offset: usize,
    kind: u8,
    data: &'a [u8],
}

impl Record<'_> {
    fn name(&self) -> &'static str {
        NAMES[self.kind as usize]
    }
}

#[derive(Debug, Clone)]
enum Element {
    Boundary { layer: String, xy: Vec<[i64; 2]>, offset: usize },
    Path { layer: String, xy: Vec<[i64; 2]>, width: i64, pathtype: i16, ext: [i64; 2], offset: usize },
    Ref { sname: String, reflect: bool, mag: f64, angle: f64, cols: i64, rows: i64, xy: Vec<[i64; 2]>, offset: usize },
}

/// A GDSII library: database unit (µm), cells in file order.
struct Library {
    db_um: f64,
    cells: Vec<(String, Vec<Element>)>,
}

struct Parser<'a> {
    path: String,
    bytes: &'a [u8],
    pos: usize,
}

fn real8(b: &[u8]) -> f64 {
    // Excess-64 base-16: sign bit, 7-bit exponent, 56-bit mantissa.
    let neg = b[0] & 0x80 != 0;
    let exp = (b[0] & 0x7f) as i32 - 64;
    let mut m = 0u64;
    for &x in &b[1..8] {
        m = (m << 8) | x as u64;
    }
    let v = m as f64 / 2f64.powi(56) * 16f64.powi(exp);
    if neg {
        -v
    } else {
        v
    }
}

impl<'a> Parser<'a> {
    fn err(&self, offset: usize, rec: &str, message: String) -> MaskError {
        MaskError::Malformed { path: self.path.clone(), location: format!("byte {offset} ({rec} record)"), message }
    }

    fn next(&mut self) -> Result<Record<'a>, MaskError> {
        let off = self.pos;
        let left = self.bytes.len() - off;
        if left < 4 {
            return Err(self.err(off, "header", format!("truncated file: {left} bytes left where a 4-byte record header is due")));
        }
        let len = u16::from_be_bytes([self.bytes[off], self.bytes[off + 1]]) as usize;
        let kind = self.bytes[off + 2];
        if (kind as usize) >= NAMES.len() {
            return Err(self.err(off, &format!("type 0x{kind:02X}"), format!("unknown record type 0x{kind:02X}")));
        }
        let name = NAMES[kind as usize];
        if len < 4 || len % 2 != 0 {
            return Err(self.err(off, name, format!("record length {len} is not an even number ≥ 4")));
        }
        if len > left {
            return Err(self.err(off, name, format!("truncated file: the record claims {len} bytes, {left} are left")));
        }
        self.pos += len;
        Ok(Record { offset: off, kind, data: &self.bytes[off + 4..off + len] })
    }

    fn int2(&self, r: &Record) -> Result<i16, MaskError> {
        if r.data.len() < 2 {
            return Err(self.err(r.offset, r.name(), "expected a 2-byte integer".into()));
        }
        Ok(i16::from_be_bytes([r.data[0], r.data[1]]))
    }
    fn int4s(&self, r: &Record) -> Result<Vec<i64>, MaskError> {
        if r.data.len() % 4 != 0 {
            return Err(self.err(r.offset, r.name(), format!("{} data bytes are not 4-byte integers", r.data.len())));
        }
        Ok(r.data.chunks_exact(4).map(|c| i32::from_be_bytes([c[0], c[1], c[2], c[3]]) as i64).collect())
    }
    fn real(&self, r: &Record, i: usize) -> Result<f64, MaskError> {
        r.data
            .get(8 * i..8 * i + 8)
            .map(real8)
            .ok_or_else(|| self.err(r.offset, r.name(), "expected an 8-byte real".into()))
    }
    fn string(&self, r: &Record) -> String {
        String::from_utf8_lossy(r.data).trim_end_matches('\0').to_string()
    }
    fn xy(&self, r: &Record) -> Result<Vec<[i64; 2]>, MaskError> {
        let v = self.int4s(r)?;
        if v.len() % 2 != 0 {
            return Err(self.err(r.offset, "XY", "odd number of coordinates".into()));
        }
        Ok(v.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
    }

    fn library(&mut self) -> Result<Library, MaskError> {
        let first = self.next()?;
        if first.kind != 0x00 {
            return Err(self.err(first.offset, first.name(), "a GDSII stream starts with a HEADER record".into()));
        }
        let mut db_um = None;
        let mut cells = Vec::new();
        loop {
            let r = self.next()?;
            match r.kind {
                0x03 => {
                    // UNITS: user units per database unit, metres per database unit.
                    let m = self.real(&r, 1)?;
                    if !(m.is_finite() && m > 0.0) {
                        return Err(self.err(r.offset, "UNITS", format!("database unit {m} m is not positive")));
                    }
                    db_um = Some(m * 1e6);
                }
                0x05 => {
                    let name_rec = self.next()?;
                    if name_rec.kind != 0x06 {
                        return Err(self.err(name_rec.offset, name_rec.name(), "BGNSTR must be followed by STRNAME".into()));
                    }
                    let name = self.string(&name_rec);
                    let elements = self.cell()?;
                    cells.push((name, elements));
                }
                0x04 => break,
                _ => {} // BGNLIB, LIBNAME, REFLIBS, FONTS … carry no geometry.
            }
        }
        let db_um = db_um.ok_or_else(|| self.err(0, "UNITS", "the library has no UNITS record".into()))?;
        Ok(Library { db_um, cells })
    }

    fn cell(&mut self) -> Result<Vec<Element>, MaskError> {
        let mut out = Vec::new();
        loop {
            let r = self.next()?;
            match r.kind {
                0x07 => return Ok(out),
                0x08 | 0x09 | 0x0A | 0x0B => {
                    if let Some(e) = self.element(&r)? {
                        out.push(e);
                    }
                }
                0x0C | 0x15 | 0x2D => {
                    // TEXT, NODE, BOX: annotation; skip to ENDEL.
                    loop {
                        let s = self.next()?;
                        if s.kind == 0x11 {
                            break;
                        }
                    }
                }
                _ => return Err(self.err(r.offset, r.name(), "unexpected inside a structure (BGNSTR … ENDSTR)".into())),
            }
        }
    }

    fn element(&mut self, start: &Record) -> Result<Option<Element>, MaskError> {
        let (mut layer, mut datatype) = (None, 0i16);
        let mut xy = None;
        let (mut width, mut pathtype, mut ext) = (0i64, 0i16, [0i64, 0]);
        let (mut sname, mut reflect, mut mag, mut angle, mut colrow) = (None, false, 1.0, 0.0, None);
        loop {
            let r = self.next()?;
            match r.kind {
                0x11 => break,
                0x0D => layer = Some(self.int2(&r)?),
                0x0E => datatype = self.int2(&r)?,
                0x10 => xy = Some(self.xy(&r)?),
                0x0F => width = *self.int4s(&r)?.first().ok_or_else(|| self.err(r.offset, "WIDTH", "empty".into()))?,
                0x21 => pathtype = self.int2(&r)?,
                0x30 => ext[0] = *self.int4s(&r)?.first().ok_or_else(|| self.err(r.offset, "BGNEXTN", "empty".into()))?,
                0x31 => ext[1] = *self.int4s(&r)?.first().ok_or_else(|| self.err(r.offset, "ENDEXTN", "empty".into()))?,
                0x12 => sname = Some(self.string(&r)),
                0x1A => reflect = self.int2(&r)? as u16 & 0x8000 != 0,
                0x1B => mag = self.real(&r, 0)?,
                0x1C => angle = self.real(&r, 0)?,
                0x13 => {
                    if r.data.len() < 4 {
                        return Err(self.err(r.offset, "COLROW", "expected two 2-byte integers".into()));
                    }
                    let c = i16::from_be_bytes([r.data[0], r.data[1]]) as i64;
                    let w = i16::from_be_bytes([r.data[2], r.data[3]]) as i64;
                    colrow = Some((c, w));
                }
                0x26 | 0x2F | 0x2B | 0x2C => {} // ELFLAGS, PLEX, properties: no geometry.
                _ => return Err(self.err(r.offset, r.name(), format!("unexpected inside a {} element", start.name()))),
            }
        }
        let offset = start.offset;
        let xy = xy.ok_or_else(|| self.err(offset, start.name(), "element without an XY record".into()))?;
        let key = || -> Result<String, MaskError> {
            let l = layer.ok_or_else(|| self.err(offset, start.name(), "element without a LAYER record".into()))?;
            Ok(format!("{l}/{datatype}"))
        };
        Ok(Some(match start.kind {
            0x08 => {
                if xy.len() < 4 {
                    return Err(self.err(offset, "BOUNDARY", format!("{} points: a boundary needs at least 3 and the closing repeat", xy.len())));
                }
                Element::Boundary { layer: key()?, xy, offset }
            }
            0x09 => {
                if xy.len() < 2 {
                    return Err(self.err(offset, "PATH", "a path needs at least 2 points".into()));
                }
                if ![0, 1, 2, 4].contains(&pathtype) {
                    return Err(self.err(offset, "PATH", format!("path type {pathtype} (0, 1, 2 and 4 exist)")));
                }
                if width <= 0 {
                    // A zero or negative (absolute) width draws no area.
                    return Err(MaskError::Unsupported {
                        path: self.path.clone(),
                        location: format!("byte {offset} (PATH record)"),
                        message: format!("width {width}: zero-width and absolute-width paths are not outlines"),
                    });
                }
                Element::Path { layer: key()?, xy, width, pathtype, ext, offset }
            }
            _ => {
                let sname = sname.ok_or_else(|| self.err(offset, start.name(), "reference without SNAME".into()))?;
                if !(mag.is_finite() && mag > 0.0 && angle.is_finite()) {
                    return Err(self.err(offset, start.name(), format!("magnification {mag} / angle {angle}")));
                }
                let (cols, rows) = if start.kind == 0x0B {
                    let (c, r) = colrow.ok_or_else(|| self.err(offset, "AREF", "AREF without COLROW".into()))?;
                    if c < 1 || r < 1 || xy.len() != 3 {
                        return Err(self.err(offset, "AREF", format!("{c} × {r} array with {} points (needs ≥ 1 × 1 and 3)", xy.len())));
                    }
                    (c, r)
                } else {
                    if xy.len() != 1 {
                        return Err(self.err(offset, "SREF", format!("{} points (needs 1)", xy.len())));
                    }
                    (1, 1)
                };
                Element::Ref { sname, reflect, mag, angle, cols, rows, xy, offset }
            }
        }))
    }
}


/// A path's outline polygon (f64, database units): flush (0), round (1, half circles
/// every ≤ 5°), square (2, extended by half the width) or custom extensions (4); joints
/// mitred as GDSII viewers draw them.
fn path_polygon(xy: &[[i64; 2]], width: i64, pathtype: i16, ext: [i64; 2]) -> Vec<[f64; 2]> {
    let mut pts: Vec<[f64; 2]> = xy.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
    pts.dedup();
    let hw = width as f64 / 2.0;
    if pts.len() < 2 {
        return Vec::new();
    }
    let dir = |a: [f64; 2], b: [f64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l = dx.hypot(dy);
        [dx / l, dy / l]
    };
    let n = pts.len();
    let (e0, e1) = match pathtype {
        2 => (hw, hw),
        4 => (ext[0] as f64, ext[1] as f64),
        _ => (0.0, 0.0),
    };
    let d0 = dir(pts[0], pts[1]);
    let d1 = dir(pts[n - 2], pts[n - 1]);
    pts[0] = [pts[0][0] - d0[0] * e0, pts[0][1] - d0[1] * e0];
    pts[n - 1] = [pts[n - 1][0] + d1[0] * e1, pts[n - 1][1] + d1[1] * e1];
    // Left and right offset vertices with mitred joints.
    let mut left = Vec::with_capacity(n);
    let mut right = Vec::with_capacity(n);
    for i in 0..n {
        let da = if i > 0 { dir(pts[i - 1], pts[i]) } else { dir(pts[0], pts[1]) };
        let db = if i + 1 < n { dir(pts[i], pts[i + 1]) } else { da };
        let na = [-da[1], da[0]];
        let nb = [-db[1], db[0]];
        let m = [na[0] + nb[0], na[1] + nb[1]];
        let c = (m[0] * na[0] + m[1] * na[1]).max(1e-9);
        let k = hw / c;
        left.push([pts[i][0] + m[0] * k, pts[i][1] + m[1] * k]);
        right.push([pts[i][0] - m[0] * k, pts[i][1] - m[1] * k]);
    }
    let mut out = left;
    if pathtype == 1 {
        let cap = |c: [f64; 2], d: [f64; 2], out: &mut Vec<[f64; 2]>| {
            // From the left side around the end to the right side.
            let a0 = (d[0]).atan2(-d[1]);
            let m = 36;
            for k in 1..m {
                let a = a0 - std::f64::consts::PI * k as f64 / m as f64;
                out.push([c[0] + hw * a.cos(), c[1] + hw * a.sin()]);
            }
        };
        cap(pts[n - 1], d1, &mut out);
        out.extend(right.iter().rev());
        cap(pts[0], [-d0[0], -d0[1]], &mut out);
    } else {
        out.extend(right.iter().rev());
    }
    out
}

/// The first two edges of a closed grid polygon that cross properly (each through the
/// other's interior, not collinear): GDSII forbids such boundaries. Edges that touch at
/// a vertex or overlap collinearly — a keyhole's cut line — are allowed. Exact in i128.
fn proper_crossing(p: &[[i64; 2]]) -> Option<(usize, usize)> {
    let n = p.len();
    let orient = |a: [i64; 2], b: [i64; 2], c: [i64; 2]| -> i128 {
        ((b[0] - a[0]) as i128 * (c[1] - a[1]) as i128 - (b[1] - a[1]) as i128 * (c[0] - a[0]) as i128).signum()
    };
    let bbox: Vec<[i64; 4]> = (0..n)
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % n]);
            [a[0].min(b[0]), a[0].max(b[0]), a[1].min(b[1]), a[1].max(b[1])]
        })
        .collect();
    // Sweep on x: edges sorted by their left end; only overlapping spans are tested.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| bbox[i][0]);
    for (k, &i) in order.iter().enumerate() {
        for &j in &order[k + 1..] {
            if bbox[j][0] > bbox[i][1] {
                break;
            }
            if bbox[j][2] > bbox[i][3] || bbox[i][2] > bbox[j][3] {
                continue;
            }
            let (a, b, c, d) = (p[i], p[(i + 1) % n], p[j], p[(j + 1) % n]);
            let (o1, o2, o3, o4) = (orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b));
            if o1 * o2 < 0 && o3 * o4 < 0 {
                return Some((i.min(j), i.max(j)));
            }
        }
    }
    None
}

/// Most placements a flattened hierarchy may have (10⁴ gears by AREF are 10⁴).
const MAX_PLACEMENTS: i64 = 10_000_000;
/// Most polygons a flattened layout may have.
const MAX_ELEMENTS: usize = 10_000_000;

/// The flattened polygons of a library under `top`.
fn flatten(path: &str, lib: &Library, top: &str, report: &mut ReadReport) -> Result<Vec<FlatPolygon>, MaskError> {
    let cells: HashMap<&str, &Vec<Element>> = lib.cells.iter().map(|(n, e)| (n.as_str(), e)).collect();
    let mut out = Vec::new();
    let mut stack: Vec<&str> = Vec::new();
    #[allow(clippy::too_many_arguments)]
    fn walk<'a>(
        path: &str,
        cells: &HashMap<&'a str, &'a Vec<Element>>,
        name: &'a str,
        a: Affine,
        stack: &mut Vec<&'a str>,
        out: &mut Vec<FlatPolygon>,
        report: &mut ReadReport,
    ) -> Result<(), MaskError> {
        let els = cells[name];
        stack.push(name);
        for e in els.iter() {
            let round = |p: [f64; 2], offset: usize| -> Result<[i64; 2], MaskError> {
                let q = a.apply(p);
                let r = [q[0].round(), q[1].round()];
                // i_overlay works on i32; keep a margin of one bit for its sums.
                if r.iter().any(|c| c.abs() > 1.0e9 || !c.is_finite()) {
                    return Err(MaskError::Unsupported {
                        path: path.into(),
                        location: format!("byte {offset}"),
                        message: "a placed coordinate leaves ±10⁹ database units".into(),
                    });
                }
                Ok([r[0] as i64, r[1] as i64])
            };
            match e {
                Element::Boundary { layer, xy, offset } if report.elements >= MAX_ELEMENTS => {
                    return Err(MaskError::Unsupported {
                        path: path.into(),
                        location: format!("byte {offset}"),
                        message: format!("the flattened layout exceeds {MAX_ELEMENTS} polygons (layer {layer}, {} points)", xy.len()),
                    });
                }
                Element::Boundary { layer, xy, offset } => {
                    let mut pts = xy[..xy.len() - 1]
                        .iter()
                        .map(|p| round([p[0] as f64, p[1] as f64], *offset))
                        .collect::<Result<Vec<_>, _>>()?;
                    pts.dedup();
                    report.elements += 1;
                    out.push(FlatPolygon { layer: layer.clone(), points: pts, offset: *offset });
                }
                Element::Path { layer, xy, width, pathtype, ext, offset } => {
                    if report.elements >= MAX_ELEMENTS {
                        return Err(MaskError::Unsupported {
                            path: path.into(),
                            location: format!("byte {offset}"),
                            message: format!("the flattened layout exceeds {MAX_ELEMENTS} polygons"),
                        });
                    }
                    let poly = path_polygon(xy, *width, *pathtype, *ext);
                    let pts = poly.into_iter().map(|p| round(p, *offset)).collect::<Result<Vec<_>, _>>()?;
                    report.elements += 1;
                    out.push(FlatPolygon { layer: layer.clone(), points: pts, offset: *offset });
                }
                Element::Ref { sname, reflect, mag, angle, cols, rows, xy, offset } => {
                    let Some((child, _)) = cells.get_key_value(sname.as_str()) else {
                        return Err(MaskError::Malformed {
                            path: path.into(),
                            location: format!("byte {offset} (reference record)"),
                            message: format!("places cell '{sname}', which the library does not define"),
                        });
                    };
                    if stack.contains(child) || stack.len() > 64 {
                        return Err(MaskError::Malformed {
                            path: path.into(),
                            location: format!("byte {offset} (reference record)"),
                            message: format!("cell '{sname}' places itself (cycle {})", stack.join(" → ")),
                        });
                    }
                    let o = [xy[0][0] as f64, xy[0][1] as f64];
                    let (cv, rv) = if xy.len() == 3 {
                        (
                            [(xy[1][0] - xy[0][0]) as f64 / *cols as f64, (xy[1][1] - xy[0][1]) as f64 / *cols as f64],
                            [(xy[2][0] - xy[0][0]) as f64 / *rows as f64, (xy[2][1] - xy[0][1]) as f64 / *rows as f64],
                        )
                    } else {
                        ([0.0; 2], [0.0; 2])
                    };
                    // A bound on the flattened size, so that a hostile or corrupted
                    // hierarchy (an AREF of 32767 × 32767, nested arrays) is an error,
                    // not an exhausted memory.
                    if report.placements as i64 + rows * cols > MAX_PLACEMENTS {
                        return Err(MaskError::Unsupported {
                            path: path.into(),
                            location: format!("byte {offset} (reference record)"),
                            message: format!("the flattened hierarchy exceeds {MAX_PLACEMENTS} placements"),
                        });
                    }
                    for r in 0..*rows {
                        for c in 0..*cols {
                            let t = [o[0] + c as f64 * cv[0] + r as f64 * rv[0], o[1] + c as f64 * cv[1] + r as f64 * rv[1]];
                            let local = Affine::placement(t, angle.to_radians(), *mag, *reflect);
                            report.placements += 1;
                            walk(path, cells, child, a.then_after(&local), stack, out, report)?;
                        }
                    }
                }
            }
        }
        stack.pop();
        Ok(())
    }
    let Some((top, _)) = cells.get_key_value(top) else {
        return Err(MaskError::Recipe { path: path.into(), message: format!("the library has no cell '{top}'") });
    };
    walk(path, &cells, top, Affine::IDENTITY, &mut stack, &mut out, report)?;
    Ok(out)
}

/// Parses a GDSII stream and flattens a cell: the polygons of every layer on the
/// database grid, and µm per database unit.
///
/// # Example
/// ```
/// use mesometry_mask::gds::{flatten_gds, GdsOptions};
/// // Truncated in the middle of a record: an error naming the byte offset, no panic.
/// let bytes = [0x00, 0x06, 0x00, 0x02, 0x02, 0x58, 0x00, 0x1C, 0x01];
/// let err = flatten_gds(&bytes, "cut.gds", &GdsOptions::default()).unwrap_err().to_string();
/// assert!(err.contains("byte 6") && err.contains("truncated"), "{err}");
/// ```
pub fn flatten_gds(bytes: &[u8], path: &str, opts: &GdsOptions) -> Result<(Vec<FlatPolygon>, ReadReport), MaskError> {
    let mut p = Parser { path: path.into(), bytes, pos: 0 };
    let lib = p.library()?;
    let (db_um, unit_source) = match opts.unit_um {
        Some(u) if u.is_finite() && u > 0.0 => (u, "override".to_string()),
        Some(u) => return Err(MaskError::Recipe { path: path.into(), message: format!("unit override {u} µm is not positive") }),
        None => (lib.db_um, "UNITS record".to_string()),
    };
    let top = match &opts.cell {
        Some(c) => c.clone(),
        None => {
            let placed: HashSet<&str> = lib
                .cells
                .iter()
                .flat_map(|(_, els)| els.iter())
                .filter_map(|e| if let Element::Ref { sname, .. } = e { Some(sname.as_str()) } else { None })
                .collect();
            let tops: Vec<&str> = lib.cells.iter().map(|(n, _)| n.as_str()).filter(|n| !placed.contains(n)).collect();
            match tops.as_slice() {
                [one] => one.to_string(),
                [] => return Err(MaskError::Malformed { path: path.into(), location: "library".into(), message: "no top cell (no cells, or every cell is placed)".into() }),
                many => {
                    return Err(MaskError::Recipe {
                        path: path.into(),
                        message: format!("the library has {} top cells ({}); name one with `cell`", many.len(), many.join(", ")),
                    })
                }
            }
        }
    };
    let mut report = ReadReport { unit_um: db_um, unit_source, ..Default::default() };
    let polys = flatten(path, &lib, &top, &mut report)?;
    Ok((polys, report))
}

/// The circle through `a` and `b` (ends of a run) that best fits `pts` (least squares
/// of the radial residuals over the centre's position on the ends' bisector, by Newton
/// steps from the three-point circle through the run's middle vertex). Returns centre
/// and radius.
fn fit_circle_through_ends(pts: &[[f64; 2]]) -> Option<([f64; 2], f64)> {
    let (a, b) = (pts[0], pts[pts.len() - 1]);
    let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l = dx.hypot(dy);
    if l == 0.0 {
        return None;
    }
    let n = [-dy / l, dx / l];
    let centre = |t: f64| [mid[0] + n[0] * t, mid[1] + n[1] * t];
    // Start: the circle through a, the middle vertex, b.
    let m = pts[pts.len() / 2];
    // |m − c(t)|² = |a − c(t)|² is linear in t.
    let (mx, my) = (m[0] - mid[0], m[1] - mid[1]);
    let (ax, ay) = (a[0] - mid[0], a[1] - mid[1]);
    let den = 2.0 * ((mx - ax) * n[0] + (my - ay) * n[1]);
    if den.abs() < 1e-300 {
        return None;
    }
    let mut t = ((mx * mx + my * my) - (ax * ax + ay * ay)) / den;
    let resid = |t: f64| -> f64 {
        let c = centre(t);
        let r = (a[0] - c[0]).hypot(a[1] - c[1]);
        pts.iter().map(|p| ((p[0] - c[0]).hypot(p[1] - c[1]) - r).powi(2)).sum()
    };
    // A few secant-Newton steps on the 1-D objective (its derivative by differences).
    for _ in 0..8 {
        let h = 1e-6 * (t.abs() + l);
        let (f0, fp, fm) = (resid(t), resid(t + h), resid(t - h));
        let g = (fp - fm) / (2.0 * h);
        let c2 = (fp - 2.0 * f0 + fm) / (h * h);
        if !(c2 > 0.0) {
            break;
        }
        let step = g / c2;
        t -= step;
        if step.abs() < 1e-12 * (t.abs() + l) {
            break;
        }
    }
    let c = centre(t);
    Some((c, (a[0] - c[0]).hypot(a[1] - c[1])))
}

/// Whether `pts` (a run) is an arc within the options; returns centre and radius.
fn run_is_arc(pts: &[[f64; 2]], o: &ArcRecovery) -> Option<([f64; 2], f64)> {
    let (c, r) = fit_circle_through_ends(pts)?;
    if !(r.is_finite() && r > 0.0) {
        return None;
    }
    let max_step = o.max_step_deg.to_radians();
    let mut turn = 0.0f64;
    for w in pts.windows(2) {
        let a0 = (w[0][1] - c[1]).atan2(w[0][0] - c[0]);
        let a1 = (w[1][1] - c[1]).atan2(w[1][0] - c[0]);
        let d = crate::geom::wrap(a1 - a0);
        if d == 0.0 || d.abs() > max_step || (turn != 0.0 && d.signum() != turn.signum()) {
            return None;
        }
        turn += d;
    }
    if pts.iter().any(|p| ((p[0] - c[0]).hypot(p[1] - c[1]) - r).abs() > o.tolerance_grid) {
        return None;
    }
    // Bulge off the chord: a nearly straight run is a line, not an arc.
    let (a, b) = (pts[0], pts[pts.len() - 1]);
    let l = (b[0] - a[0]).hypot(b[1] - a[1]);
    let bulge = pts
        .iter()
        .map(|p| ((p[0] - a[0]) * (b[1] - a[1]) - (p[1] - a[1]) * (b[0] - a[0])).abs() / l)
        .fold(0.0, f64::max);
    (bulge > 10.0 * o.tolerance_grid).then_some((c, r))
}

/// The pieces of a closed polygon from vertex `start` on: `(first vertex, vertex count,
/// circle)`, each either one chord (count 2, no circle) or the longest arc run that
/// starts there.
fn greedy_runs(p: &[[f64; 2]], start: usize, o: &ArcRecovery) -> Vec<(usize, usize, Option<([f64; 2], f64)>)> {
    let n = p.len();
    let run_pts = |s: usize, len: usize| -> Vec<[f64; 2]> { (0..len).map(|k| p[(s + k) % n]).collect() };
    let mut out = Vec::new();
    let mut i = 0;
    while i < n {
        let mut best = None;
        let mut len = o.min_vertices;
        while i + len - 1 <= n {
            match run_is_arc(&run_pts(start + i, len), o) {
                Some(cr) => {
                    best = Some((len, cr));
                    len += 1;
                }
                None => break,
            }
        }
        match best {
            Some((len, cr)) => {
                out.push(((start + i) % n, len, Some(cr)));
                i += len - 1;
            }
            None => {
                out.push(((start + i) % n, 2, None));
                i += 1;
            }
        }
    }
    out
}

/// A closed grid polygon → segments in µm, runs on circles as arcs. Returns the
/// segments and the number of arcs recovered.
fn recover_arcs(poly: &[[i64; 2]], db_um: f64, o: &ArcRecovery) -> (Vec<ProfileSegment>, usize) {
    let n = poly.len();
    let p: Vec<[f64; 2]> = poly.iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
    let um = |q: [f64; 2]| [q[0] * db_um, q[1] * db_um];
    let line = |a: usize, b: usize| ProfileSegment::Line { from: um(p[a % n]), to: um(p[b % n]) };
    if !o.enabled || n < o.min_vertices.max(3) {
        return ((0..n).map(|i| line(i, i + 1)).collect(), 0);
    }
    let run_pts = |s: usize, len: usize| -> Vec<[f64; 2]> { (0..len).map(|k| p[(s + k) % n]).collect() };
    // Full circle: every vertex on one circle (the run wraps onto itself).
    {
        let mut all = p.clone();
        all.push(p[0]);
        let (c, r) = {
            let cx = p.iter().map(|q| q[0]).sum::<f64>() / n as f64;
            let cy = p.iter().map(|q| q[1]).sum::<f64>() / n as f64;
            let r = p.iter().map(|q| (q[0] - cx).hypot(q[1] - cy)).sum::<f64>() / n as f64;
            ([cx, cy], r)
        };
        let on = p.iter().all(|q| ((q[0] - c[0]).hypot(q[1] - c[1]) - r).abs() <= o.tolerance_grid);
        let max_step = o.max_step_deg.to_radians();
        let steps_ok = (0..n).all(|i| {
            let (a, b) = (p[i], p[(i + 1) % n]);
            crate::geom::wrap((b[1] - c[1]).atan2(b[0] - c[0]) - (a[1] - c[1]).atan2(a[0] - c[0])).abs() <= max_step
        });
        if on && steps_ok && r > 10.0 * o.tolerance_grid {
            return (
                vec![ProfileSegment::Arc {
                    center: um(c),
                    radius: r * db_um,
                    start_angle: 0.0,
                    sweep: std::f64::consts::TAU * crate::geom::orientation(&p),
                }],
                1,
            );
        }
    }
    // A greedy pass from vertex 0 finds every arc at its true start and extends it to
    // its true end, except one that the seam at vertex 0 cuts. The end of the first arc
    // the pass finds is therefore a true joint: the second pass starts there, so no arc
    // spans the seam.
    let first_pass = greedy_runs(&p, 0, o);
    let start = first_pass.iter().find(|r| r.2.is_some()).map_or(0, |r| (r.0 + r.1 - 1) % n);
    let runs = if start == 0 { first_pass } else { greedy_runs(&p, start, o) };
    let mut segs = Vec::new();
    let mut arcs = 0;
    for (s, len, arc) in runs {
        match arc {
            Some((c, r)) => {
                let pts = run_pts(s, len);
                let a = pts[0];
                let mut sweep = 0.0;
                for w in pts.windows(2) {
                    sweep += crate::geom::wrap((w[1][1] - c[1]).atan2(w[1][0] - c[0]) - (w[0][1] - c[1]).atan2(w[0][0] - c[0]));
                }
                segs.push(ProfileSegment::Arc {
                    center: um(c),
                    radius: r * db_um,
                    start_angle: (a[1] - c[1]).atan2(a[0] - c[0]),
                    sweep,
                });
                arcs += 1;
            }
            None => segs.push(line(s, s + 1)),
        }
    }
    (segs, arcs)
}

/// Reads a GDSII layout: the chosen layers' polygons united per layer (keyholes become
/// holes, overlaps merge), arcs recovered, in µm.
///
/// Errors name the byte offset and record: a truncated record, an unknown record type,
/// a record out of place, a reference to a missing cell or a cycle, a path type that
/// does not exist.
pub fn read_gds(path: &Path, opts: &GdsOptions) -> Result<MaskLayout, MaskError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| MaskError::Io { path: name.clone(), message: e.to_string() })?;
    parse_gds(&bytes, &name, opts)
}

/// [`read_gds`] on bytes in memory; `path` names them in errors.
pub fn parse_gds(bytes: &[u8], path: &str, opts: &GdsOptions) -> Result<MaskLayout, MaskError> {
    let (polys, mut report) = flatten_gds(bytes, path, opts)?;
    let mut by_layer: BTreeMap<String, Vec<&FlatPolygon>> = BTreeMap::new();
    for p in &polys {
        if opts.layers.is_empty() || opts.layers.contains(&p.layer) {
            by_layer.entry(p.layer.clone()).or_default().push(p);
        }
    }
    let mut loops = Vec::new();
    for (layer, ps) in by_layer {
        report.polygons_before_union += ps.len();
        for p in &ps {
            let pts = &p.points;
            if let Some((i, j)) = proper_crossing(pts) {
                let q = |k: usize| pts[k % pts.len()];
                return Err(MaskError::Malformed {
                    path: path.into(),
                    location: format!("byte {} (BOUNDARY or PATH record)", p.offset),
                    message: format!(
                        "the polygon on layer {layer} crosses itself: its edges {} and {} cross ({:?} → {:?} and {:?} → {:?}, database units)",
                        i + 1, j + 1, q(i), q(i + 1), q(j), q(j + 1)
                    ),
                });
            }
        }
        let mut overlay = Overlay::new(ps.iter().map(|p| p.points.len()).sum());
        for p in &ps {
            let c: Vec<IntPoint> = p.points.iter().map(|q| IntPoint::new(q[0] as i32, q[1] as i32)).collect();
            overlay.add_contour(&c, ShapeType::Subject);
        }
        // Non-zero fill: every polygon is material whatever its orientation; a keyhole's
        // cut line (traversed both ways) cancels and opens into the hole it encloses.
        let shapes = overlay.overlay(OverlayRule::Subject, FillRule::NonZero);
        let first = ps.first().map_or(0, |p| p.offset);
        let mut k = 0;
        for shape in shapes {
            for contour in shape {
                k += 1;
                let pts: Vec<[i64; 2]> = contour.iter().map(|q| [q.x as i64, q.y as i64]).collect();
                let (edges, arcs) = recover_arcs(&pts, report.unit_um, &opts.arc_recovery);
                report.arcs_recovered += arcs;
                let source = if ps.len() == 1 {
                    format!("polygon at byte {first} (united contour {k})")
                } else {
                    format!("united contour {k} of layer {layer} ({} polygons, the first at byte {first})", ps.len())
                };
                loops.push(MaskLoop { layer: layer.clone(), source, block: None, edges });
            }
        }
    }
    Ok(MaskLayout { path: path.into(), loops, report })
}
