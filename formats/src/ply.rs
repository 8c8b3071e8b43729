//! PLY point clouds through the `ply-rs-bw` crate.
//!
//! Reading accepts ASCII, binary little-endian and binary big-endian files. The `vertex`
//! element (or, failing that, `point`) must have scalar `x`, `y`, `z` properties of any
//! numeric type (`float` values are widened exactly to `f64`). When `nx`, `ny` and `nz`
//! are all present they become the normals; every other scalar vertex property becomes a
//! [`ScalarField`] of the same name, in header order. List properties of the vertex and
//! all other elements (faces, edges, …) are read — so a damaged face list is still
//! reported — and then dropped. Bytes after the last declared element are ignored.
//!
//! Hostile input: the header is parsed by the crate; before any element is read its
//! declared count is checked against the bytes left in the file (at least the fixed part
//! of a binary record, at least two bytes per property of an ASCII line), so a header
//! claiming 10¹² vertices is refused before anything is allocated from it. Records are
//! then read one at a time, which gives each error its byte offset (binary) or line
//! (ASCII).
//!
//! Writing emits `x y z [nx ny nz] scalars…` as `double` (default) or `float`, in ASCII,
//! binary little-endian (default) or binary big-endian. Doubles round-trip bit-exact in
//! every encoding (ASCII uses Rust's shortest round-trip formatting).
use crate::atomic::{wio, write_atomically};
use crate::error::{excerpt, FormatError, Position, Result};
use crate::xyz::check_writable;
use mesometry_core::cloud::ScalarField;
use mesometry_core::{Point3, PointCloud, Vector3};
use ply_rs_bw::parser::{ParseError, Parser, Reader};
use ply_rs_bw::ply::{
    Addable, ElementDef, Encoding, Header, PropertyAccess, PropertyAccessResult, PropertyDef, PropertyType,
    ScalarType, Version,
};
use ply_rs_bw::writer::Writer;
use std::collections::HashMap;
use std::io::{ErrorKind, Write};
use std::path::Path;
use std::rc::Rc;

/// PLY payload encoding for writing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyEncoding {
    /// Human-readable text.
    Ascii,
    /// Binary, little-endian (the default: compact and what most tools write).
    #[default]
    BinaryLittleEndian,
    /// Binary, big-endian.
    BinaryBigEndian,
}

/// Floating-point type of written coordinates, normals and scalars.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyPrecision {
    /// `double` (f64): exact.
    #[default]
    Double,
    /// `float` (f32): half the size, values rounded to nearest; values beyond f32's range
    /// are refused.
    Float,
}

/// Options for [`write_ply`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlyWriteOptions {
    /// Payload encoding.
    pub encoding: PlyEncoding,
    /// Number type of the vertex properties.
    pub precision: PlyPrecision,
}

/// A vertex as the parser fills it: the scalar property values in header order
/// (the parser calls the setters in that order); list properties are ignored.
struct VertexRecord(Vec<f64>);

impl PropertyAccess for VertexRecord {
    fn new() -> Self {
        VertexRecord(Vec::new())
    }
    fn set_property(&mut self, _: &str, _: ply_rs_bw::ply::Property) -> PropertyAccessResult {
        // Only list properties arrive here (every scalar setter is overridden).
        PropertyAccessResult::Ignored
    }
    fn set_char(&mut self, _: &str, v: i8) -> PropertyAccessResult {
        self.push(f64::from(v))
    }
    fn set_uchar(&mut self, _: &str, v: u8) -> PropertyAccessResult {
        self.push(f64::from(v))
    }
    fn set_short(&mut self, _: &str, v: i16) -> PropertyAccessResult {
        self.push(f64::from(v))
    }
    fn set_ushort(&mut self, _: &str, v: u16) -> PropertyAccessResult {
        self.push(f64::from(v))
    }
    fn set_int(&mut self, _: &str, v: i32) -> PropertyAccessResult {
        self.push(f64::from(v))
    }
    fn set_uint(&mut self, _: &str, v: u32) -> PropertyAccessResult {
        self.push(f64::from(v))
    }
    fn set_float(&mut self, _: &str, v: f32) -> PropertyAccessResult {
        self.push(f64::from(v))
    }
    fn set_double(&mut self, _: &str, v: f64) -> PropertyAccessResult {
        self.push(v)
    }
}

impl VertexRecord {
    fn push(&mut self, v: f64) -> PropertyAccessResult {
        self.0.push(v);
        PropertyAccessResult::Set
    }
}

/// Any non-vertex element: parsed (so it is checked) and dropped.
struct SkipRecord;

impl PropertyAccess for SkipRecord {
    fn new() -> Self {
        SkipRecord
    }
}

/// A vertex as the writer reads it: values looked up by property name.
struct OutRecord {
    index: Rc<HashMap<String, usize>>,
    values: Vec<f64>,
}

impl PropertyAccess for OutRecord {
    fn new() -> Self {
        OutRecord { index: Rc::new(HashMap::new()), values: Vec::new() }
    }
    fn get_double(&self, name: &str) -> Option<f64> {
        self.index.get(name).map(|&i| self.values[i])
    }
    fn get_float(&self, name: &str) -> Option<f32> {
        // Range was checked before writing; `as` rounds to nearest.
        self.index.get(name).map(|&i| self.values[i] as f32)
    }
}

fn scalar_size(t: &ScalarType) -> u64 {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// The fewest bytes one record of `def` occupies: exact for binary records without
/// lists; for ASCII two bytes per property (one character and a separator or newline).
fn min_record_bytes(def: &ElementDef, encoding: Encoding) -> u64 {
    let n = match encoding {
        Encoding::Ascii => 2 * def.properties.len() as u64,
        _ => def
            .properties
            .values()
            .map(|p| match &p.data_type {
                PropertyType::Scalar(t) => scalar_size(t),
                PropertyType::List(index, _) => scalar_size(index),
            })
            .sum(),
    };
    n.max(1)
}

/// The crate's error message as one line, without its own `Line N:` prefix.
fn crate_message(e: &ParseError) -> String {
    let s = e.to_string();
    let s = match (e.line(), s.split_once(": ")) {
        (Some(_), Some((head, tail))) if head.starts_with("Line ") => tail.to_owned(),
        _ => s,
    };
    let one_line: String = s.split(['\n', '\r', '\t']).map(str::trim).filter(|p| !p.is_empty()).collect::<Vec<_>>().join("; ");
    excerpt_long(&one_line)
}

fn excerpt_long(s: &str) -> String {
    const MAX: usize = 200;
    if s.chars().count() <= MAX {
        s.to_owned()
    } else {
        s.chars().take(MAX).chain(std::iter::once('…')).collect()
    }
}

/// 1-based line in the header text on which `element NAME` is declared.
fn element_line(header: &[u8], name: &str) -> Position {
    let text = String::from_utf8_lossy(header);
    for (i, l) in text.lines().enumerate() {
        let mut it = l.split_whitespace();
        if it.next() == Some("element") && it.next() == Some(name) {
            return Position::Line(i as u64 + 1);
        }
    }
    Position::Unknown
}

/// Column of each named vertex property among the scalar properties, in header order.
struct VertexLayout {
    n_scalars: usize,
    xyz: [usize; 3],
    normals: Option<[usize; 3]>,
    /// (name, column) of every other scalar property.
    extra: Vec<(String, usize)>,
}

fn vertex_layout(def: &ElementDef, path: &Path, at: Position) -> Result<VertexLayout> {
    let mut col: HashMap<&str, usize> = HashMap::new();
    let mut order: Vec<&str> = Vec::new();
    for (name, p) in &def.properties {
        match p.data_type {
            PropertyType::Scalar(_) => {
                col.insert(name.as_str(), order.len());
                order.push(name.as_str());
            }
            PropertyType::List(..) if matches!(name.as_str(), "x" | "y" | "z") => {
                return Err(FormatError::BadHeader {
                    path: path.to_owned(),
                    at,
                    detail: format!("vertex property '{name}' is a list, not a scalar"),
                });
            }
            PropertyType::List(..) => {}
        }
    }
    let get = |n: &str| col.get(n).copied();
    let mut xyz = [0; 3];
    for (k, n) in ["x", "y", "z"].iter().enumerate() {
        xyz[k] = get(n).ok_or_else(|| FormatError::BadHeader {
            path: path.to_owned(),
            at,
            detail: format!("element '{}' has no '{n}' property", def.name),
        })?;
    }
    let normals = match (get("nx"), get("ny"), get("nz")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let taken = |n: &str| matches!(n, "x" | "y" | "z") || (normals.is_some() && matches!(n, "nx" | "ny" | "nz"));
    let extra = order.iter().enumerate().filter(|(_, n)| !taken(n)).map(|(i, n)| (n.to_string(), i)).collect();
    Ok(VertexLayout { n_scalars: order.len(), xyz, normals, extra })
}

/// Accumulates vertices into the cloud's columns.
struct CloudBuilder<'a> {
    layout: &'a VertexLayout,
    points: Vec<Point3>,
    normals: Vec<Vector3>,
    scalars: Vec<Vec<f64>>,
}

impl CloudBuilder<'_> {
    fn push(&mut self, v: &[f64], path: &Path, at: Position) -> Result<()> {
        if v.len() != self.layout.n_scalars {
            // The parser calls one setter per scalar property; anything else is a bug in
            // the record, reported rather than indexed out of bounds.
            return Err(FormatError::Malformed {
                path: path.to_owned(),
                at,
                detail: format!("vertex record has {} values, header declares {}", v.len(), self.layout.n_scalars),
            });
        }
        let finite = |cols: [usize; 3]| -> Result<[f64; 3]> {
            let c = [v[cols[0]], v[cols[1]], v[cols[2]]];
            match c.iter().find(|x| !x.is_finite()) {
                Some(bad) => Err(FormatError::NonFinite { path: path.to_owned(), at, found: bad.to_string() }),
                None => Ok(c),
            }
        };
        let [x, y, z] = finite(self.layout.xyz)?;
        self.points.push(Point3::new(x, y, z));
        if let Some(nc) = self.layout.normals {
            let [a, b, c] = finite(nc)?;
            self.normals.push(Vector3::new(a, b, c));
        }
        for (s, (_, c)) in self.scalars.iter_mut().zip(&self.layout.extra) {
            s.push(v[*c]);
        }
        Ok(())
    }
}

/// Splits the next line (with its terminator) off `cur`; `None` at the end.
fn next_line<'a>(cur: &mut &'a [u8]) -> Option<(&'a [u8], bool)> {
    if cur.is_empty() {
        return None;
    }
    match cur.iter().position(|&b| b == b'\n') {
        Some(i) => {
            let (l, r) = cur.split_at(i + 1);
            *cur = r;
            Some((l, true))
        }
        None => {
            let l = *cur;
            *cur = &[];
            Some((l, false))
        }
    }
}

/// Explains why the crate rejected an ASCII data line, in this crate's terms.
fn diagnose_ascii_line(
    line: &str,
    terminated: bool,
    def: &ElementDef,
    e: &ParseError,
    path: &Path,
    at: Position,
) -> FormatError {
    let tokens: Vec<&str> = line.split_whitespace().collect();
    for t in &tokens {
        match t.parse::<f64>() {
            Err(_) => return FormatError::NotANumber { path: path.to_owned(), at, found: excerpt(t) },
            Ok(v) if !v.is_finite() => return FormatError::NonFinite { path: path.to_owned(), at, found: excerpt(t) },
            Ok(_) => {}
        }
    }
    let scalar_only = def.properties.values().all(|p| matches!(p.data_type, PropertyType::Scalar(_)));
    if scalar_only && tokens.len() < def.properties.len() {
        if !terminated {
            return FormatError::Truncated {
                path: path.to_owned(),
                at,
                detail: format!("the last '{}' line is cut short", def.name),
            };
        }
        return FormatError::FieldCount {
            path: path.to_owned(),
            at,
            expected: def.properties.len().to_string(),
            found: tokens.len(),
        };
    }
    FormatError::Malformed { path: path.to_owned(), at, detail: crate_message(e) }
}

/// Parses a PLY file held in memory; `path` names it in errors.
///
/// # Example
/// ```
/// use std::path::Path;
/// let ply = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
///             property float z\nproperty uchar quality\nend_header\n0 0 0 7\n1.5 2 3 9\n";
/// let cloud = mesometry_formats::ply::parse_ply(ply, Path::new("a.ply")).unwrap();
/// assert_eq!(cloud.points[1].x, 1.5);
/// assert_eq!(cloud.scalar("quality"), Some(&[7.0, 9.0][..]));
/// ```
pub fn parse_ply(data: &[u8], path: &Path) -> Result<PointCloud> {
    if data.is_empty() {
        return Err(FormatError::Empty { path: path.to_owned() });
    }
    let magic_ok = data.starts_with(b"ply\n") || data.starts_with(b"ply\r\n") || data == b"ply";
    if !magic_ok {
        return Err(FormatError::BadHeader {
            path: path.to_owned(),
            at: Position::Line(1),
            detail: "not a PLY file: the first line is not 'ply'".into(),
        });
    }
    let vparser = Parser::<VertexRecord>::new();
    let sparser = Parser::<SkipRecord>::new();
    let mut reader = Reader::new(data);
    let header = vparser.read_header(&mut reader).map_err(|e| {
        let at = e.line().map_or(Position::Unknown, |l| Position::Line(l as u64));
        if e.kind() == ErrorKind::UnexpectedEof {
            FormatError::Truncated { path: path.to_owned(), at, detail: "the file ends inside the header".into() }
        } else {
            FormatError::BadHeader { path: path.to_owned(), at, detail: crate_message(&e) }
        }
    })?;
    let rest: &[u8] = reader.into_inner();
    let header_len = data.len() - rest.len();
    let header_bytes = &data[..header_len];

    let vertex_name = ["vertex", "point"]
        .into_iter()
        .find(|n| header.elements.contains_key(*n))
        .ok_or_else(|| FormatError::BadHeader {
            path: path.to_owned(),
            at: Position::Unknown,
            detail: "no 'vertex' element".into(),
        })?;
    let vdef = &header.elements[vertex_name];
    let layout = vertex_layout(vdef, path, element_line(header_bytes, vertex_name))?;
    let mut cloud = CloudBuilder {
        layout: &layout,
        points: Vec::new(),
        normals: Vec::new(),
        scalars: vec![Vec::new(); layout.extra.len()],
    };

    let mut cur: &[u8] = rest;
    // Next ASCII payload line: the header's lines are all '\n'-terminated.
    let mut line_no = header_bytes.iter().filter(|&&b| b == b'\n').count() as u64 + 1;
    for (name, def) in &header.elements {
        let is_vertex = name == vertex_name;
        let offset = (data.len() - cur.len()) as u64;
        let available = cur.len() as u64;
        let per = min_record_bytes(def, header.encoding);
        let needed = def.count as u128 * per as u128;
        // An ASCII file's last line may lack its newline: one byte of slack.
        let slack = u128::from(header.encoding == Encoding::Ascii && def.count > 0);
        if needed > available as u128 + slack {
            return Err(FormatError::HeaderClaimExceedsFile {
                path: path.to_owned(),
                at: match header.encoding {
                    Encoding::Ascii => element_line(header_bytes, name),
                    _ => Position::Byte(offset),
                },
                element: name.clone(),
                declared: def.count as u64,
                needed_bytes: needed,
                available_bytes: available,
            });
        }
        if is_vertex {
            // Bounded by the file size through the check above.
            cloud.points.reserve(def.count);
        }
        for i in 0..def.count {
            match header.encoding {
                Encoding::Ascii => {
                    let at = Position::Line(line_no);
                    let Some((raw, terminated)) = next_line(&mut cur) else {
                        return Err(FormatError::Truncated {
                            path: path.to_owned(),
                            at,
                            detail: format!("the file ends after {i} of {} '{name}' lines", def.count),
                        });
                    };
                    let line = std::str::from_utf8(raw).map_err(|_| FormatError::Malformed {
                        path: path.to_owned(),
                        at,
                        detail: "data line is not valid UTF-8 text".into(),
                    })?;
                    let scalar_only = def.properties.values().all(|p| matches!(p.data_type, PropertyType::Scalar(_)));
                    let n_tokens = line.split_whitespace().count();
                    if is_vertex {
                        let rec = vparser
                            .read_ascii_element(line, def)
                            .map_err(|e| diagnose_ascii_line(line, terminated, def, &e, path, at))?;
                        if n_tokens != def.properties.len() && scalar_only {
                            return Err(FormatError::FieldCount {
                                path: path.to_owned(),
                                at,
                                expected: def.properties.len().to_string(),
                                found: n_tokens,
                            });
                        }
                        cloud.push(&rec.0, path, at)?;
                    } else {
                        sparser
                            .read_ascii_element(line, def)
                            .map_err(|e| diagnose_ascii_line(line, terminated, def, &e, path, at))?;
                        if n_tokens != def.properties.len() && scalar_only {
                            return Err(FormatError::FieldCount {
                                path: path.to_owned(),
                                at,
                                expected: def.properties.len().to_string(),
                                found: n_tokens,
                            });
                        }
                    }
                    line_no += 1;
                }
                enc => {
                    let start = (data.len() - cur.len()) as u64;
                    let at = Position::Byte(start);
                    let binary_err = |e: ParseError| {
                        if e.kind() == ErrorKind::UnexpectedEof {
                            FormatError::Truncated {
                                path: path.to_owned(),
                                at: Position::Byte(data.len() as u64),
                                detail: format!(
                                    "'{name}' record {i} of {} (from byte {start}) is incomplete",
                                    def.count
                                ),
                            }
                        } else {
                            FormatError::Malformed { path: path.to_owned(), at, detail: crate_message(&e) }
                        }
                    };
                    let big = enc == Encoding::BinaryBigEndian;
                    if is_vertex {
                        let rec = if big {
                            vparser.read_big_endian_element(&mut cur, def)
                        } else {
                            vparser.read_little_endian_element(&mut cur, def)
                        }
                        .map_err(binary_err)?;
                        cloud.push(&rec.0, path, at)?;
                    } else if big {
                        sparser.read_big_endian_element(&mut cur, def).map_err(binary_err)?;
                    } else {
                        sparser.read_little_endian_element(&mut cur, def).map_err(binary_err)?;
                    }
                }
            }
        }
    }
    let CloudBuilder { points, normals, scalars, .. } = cloud;
    let has_normals = layout.normals.is_some();
    Ok(PointCloud {
        points,
        normals: has_normals.then_some(normals),
        scalars: layout
            .extra
            .iter()
            .zip(scalars)
            .map(|((name, _), values)| ScalarField { name: name.clone(), values })
            .collect(),
    })
}

/// Reads a PLY point cloud (see the [module documentation](self)).
pub fn read_ply(path: impl AsRef<Path>) -> Result<PointCloud> {
    let path = path.as_ref();
    let data = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse_ply(&data, path)
}

/// Serialises a cloud as PLY into `w`, coordinates divided by `unit_scale` (µm per file
/// unit). The cloud must already have passed [`check_writable`].
pub(crate) fn format_ply<W: Write>(
    w: &mut W,
    cloud: &PointCloud,
    options: &PlyWriteOptions,
    unit_scale: f64,
    path: &Path,
) -> Result<()> {
    let e = wio(path);
    let mut names: Vec<String> = vec!["x".into(), "y".into(), "z".into()];
    if cloud.normals.is_some() {
        names.extend(["nx", "ny", "nz"].map(String::from));
    }
    names.extend(cloud.scalars.iter().map(|s| s.name.clone()));
    let stype = match options.precision {
        PlyPrecision::Double => ScalarType::Double,
        PlyPrecision::Float => ScalarType::Float,
    };
    let mut vdef = ElementDef::new("vertex".into());
    vdef.count = cloud.len();
    for n in &names {
        vdef.properties.add(PropertyDef::new(n.clone(), PropertyType::Scalar(stype.clone())));
    }
    let mut header = Header::new();
    header.encoding = match options.encoding {
        PlyEncoding::Ascii => Encoding::Ascii,
        PlyEncoding::BinaryLittleEndian => Encoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian => Encoding::BinaryBigEndian,
    };
    header.version = Version { major: 1, minor: 0 };
    header.comments.push("mesometry point cloud".into());
    header.comments.push(format!("one coordinate unit = {unit_scale} micrometres"));
    header.elements.add(vdef.clone());

    let writer = Writer::<OutRecord>::new();
    writer.write_header(w, &header).map_err(&e)?;
    let mut rec = OutRecord {
        index: Rc::new(names.iter().enumerate().map(|(i, n)| (n.clone(), i)).collect()),
        values: vec![0.0; names.len()],
    };
    for i in 0..cloud.len() {
        let p = cloud.points[i] / unit_scale;
        rec.values[..3].copy_from_slice(&[p.x, p.y, p.z]);
        let mut k = 3;
        if let Some(n) = &cloud.normals {
            rec.values[3..6].copy_from_slice(&[n[i].x, n[i].y, n[i].z]);
            k = 6;
        }
        for (j, s) in cloud.scalars.iter().enumerate() {
            rec.values[k + j] = s.values[i];
        }
        if let Some(bad) = unwritable_value(&rec.values, options, k) {
            return Err(FormatError::Unwritable { path: path.to_owned(), detail: format!("point {i}: {bad}") });
        }
        match header.encoding {
            Encoding::Ascii => writer.write_ascii_element(w, &rec, &vdef),
            Encoding::BinaryLittleEndian => writer.write_little_endian_element(w, &rec, &vdef),
            Encoding::BinaryBigEndian => writer.write_big_endian_element(w, &rec, &vdef),
        }
        .map_err(&e)?;
    }
    Ok(())
}

/// Why a record's values cannot be written with these options, if they cannot.
/// `first_scalar` is the column where scalar fields start (they may be NaN in binary).
fn unwritable_value(values: &[f64], options: &PlyWriteOptions, first_scalar: usize) -> Option<String> {
    for (c, &v) in values.iter().enumerate() {
        if !v.is_finite() {
            if c < first_scalar {
                return Some(format!("value {v} is not finite"));
            }
            if options.encoding == PlyEncoding::Ascii {
                return Some(format!("scalar value {v} cannot be written to ASCII PLY (its grammar has no NaN or inf)"));
            }
            continue;
        }
        if options.precision == PlyPrecision::Float && !(v as f32).is_finite() {
            return Some(format!("value {v} is outside the float32 range"));
        }
    }
    None
}

/// Writes a cloud as PLY (atomically), with normals and scalars when present.
///
/// # Example
/// ```
/// use mesometry_core::{Point3, PointCloud};
/// use mesometry_formats::ply::{read_ply, write_ply, PlyEncoding, PlyWriteOptions};
/// let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("c.ply");
/// let cloud = PointCloud::from_points(vec![Point3::new(0.1, -2.5e-7, 1.0 / 3.0)]);
/// let opts = PlyWriteOptions { encoding: PlyEncoding::Ascii, ..Default::default() };
/// write_ply(&path, &cloud, &opts).unwrap();
/// assert_eq!(read_ply(&path).unwrap(), cloud);
/// ```
pub fn write_ply(path: impl AsRef<Path>, cloud: &PointCloud, options: &PlyWriteOptions) -> Result<()> {
    write_ply_scaled(path.as_ref(), cloud, options, 1.0)
}

pub(crate) fn write_ply_scaled(path: &Path, cloud: &PointCloud, options: &PlyWriteOptions, unit_scale: f64) -> Result<()> {
    check_writable(cloud, path)?;
    write_atomically(path, |w| format_ply(w, cloud, options, unit_scale, path))
}
