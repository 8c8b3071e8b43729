//! PCD point clouds (the Point Cloud Library's format, version 0.7), ASCII and binary.
//!
//! A PCD file is a text header — `VERSION`, `FIELDS`, `SIZE`, `TYPE`, `COUNT`, `WIDTH`,
//! `HEIGHT`, `VIEWPOINT`, `POINTS`, `DATA` — followed by `POINTS` records, as text lines
//! (`DATA ascii`) or packed little-endian binary records (`DATA binary`). The fields
//! `x y z` (required) are the point; `normal_x normal_y normal_z` the normal; a packed
//! `rgb`/`rgba` (4 bytes) becomes the scalars `red`, `green`, `blue`; `_` is padding; every
//! other field becomes a scalar of its name (`name_0`, `name_1`, … when its `COUNT` is more
//! than 1). `DATA binary_compressed` (LZF) is refused with a message saying so.
//!
//! A point whose `x`, `y` or `z` is NaN is PCL's "no measurement" marker (organised clouds
//! keep one record per pixel) and is skipped; an infinite coordinate, or a non-finite normal
//! of a kept point, is an error. PCD carries no length unit: like XYZ and PLY it is read as
//! micrometres unless the caller says otherwise ([`crate::CloudReadOptions`]). The
//! `VIEWPOINT` (the sensor pose) is not applied: PCL stores points in the cloud's frame.
//!
//! Hostile input: the header's record count is checked against the bytes after the header
//! (a binary record needs its full size, an ASCII record at least two bytes per value)
//! before anything is allocated from it; errors name the file and the header or data line
//! (ASCII) or the byte offset of the record (binary).
use crate::atomic::{wio, write_atomically};
use crate::error::{excerpt, FormatError, Position, Result};
use mesometry_core::cloud::ScalarField;
use mesometry_core::{Point3, PointCloud, Vector3};
use std::io::Write;
use std::path::Path;

/// A `FIELDS` entry with its `SIZE`, `TYPE` and `COUNT`.
#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    kind: u8,
    count: usize,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Binary,
}

/// Where each value of a record goes.
#[derive(Debug, Clone, Copy)]
enum Slot {
    X,
    Y,
    Z,
    Normal(usize),
    Scalar(usize),
    /// Packed 8-bit colour, three scalars starting at this index.
    Rgb(usize),
    Skip,
}

struct Header {
    fields: Vec<Field>,
    points: u64,
    encoding: Encoding,
    /// Byte offset of the first data byte.
    data_offset: usize,
    /// 1-based line number of the first data line.
    data_line: u64,
    /// 1-based line number of the `FIELDS` line.
    fields_line: u64,
}

fn bad(path: &Path, line: u64, detail: impl Into<String>) -> FormatError {
    FormatError::BadHeader {
        path: path.to_owned(),
        at: Position::Line(line),
        detail: detail.into(),
    }
}

fn parse_count(path: &Path, line: u64, key: &str, t: &str) -> Result<u64> {
    t.parse::<u64>().map_err(|_| {
        bad(
            path,
            line,
            format!("{key} {t:?} is not a non-negative integer"),
        )
    })
}

fn parse_header(data: &[u8], path: &Path) -> Result<Header> {
    let mut pos = 0usize;
    let mut line_no = 0u64;
    let mut names: Option<(u64, Vec<String>)> = None;
    let mut sizes: Option<(u64, Vec<usize>)> = None;
    let mut types: Option<(u64, Vec<u8>)> = None;
    let mut counts: Option<(u64, Vec<usize>)> = None;
    let (mut width, mut height, mut points): (Option<u64>, Option<u64>, Option<(u64, u64)>) =
        (None, None, None);
    let mut seen_keyword = false;
    while pos < data.len() {
        let end = data[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(data.len(), |e| pos + e);
        let raw = &data[pos..end];
        pos = (end + 1).min(data.len());
        line_no += 1;
        let text = std::str::from_utf8(raw)
            .map_err(|_| bad(path, line_no, "the PCD header is not text"))?;
        let text = text.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        let mut tok = text.split_whitespace();
        let key = tok.next().unwrap_or_default();
        let rest: Vec<&str> = tok.collect();
        let one = |what: &str| -> Result<&str> {
            match rest.as_slice() {
                [v] => Ok(v),
                _ => Err(bad(
                    path,
                    line_no,
                    format!("{what} takes one value, found {}", rest.len()),
                )),
            }
        };
        match key {
            "VERSION" => {
                let v = one("VERSION")?;
                if !matches!(v, "0.7" | ".7" | "0.6" | ".6" | "0.5" | ".5") {
                    return Err(bad(
                        path,
                        line_no,
                        format!("PCD version {v:?} is not supported (0.5 to 0.7)"),
                    ));
                }
            }
            "FIELDS" | "COLUMNS" => {
                names = Some((line_no, rest.iter().map(|s| s.to_string()).collect()))
            }
            "SIZE" => {
                let v = rest
                    .iter()
                    .map(|s| match s.parse::<usize>() {
                        Ok(n @ (1 | 2 | 4 | 8)) => Ok(n),
                        _ => Err(bad(
                            path,
                            line_no,
                            format!("SIZE {s:?} is not 1, 2, 4 or 8"),
                        )),
                    })
                    .collect::<Result<Vec<_>>>()?;
                sizes = Some((line_no, v));
            }
            "TYPE" => {
                let v = rest
                    .iter()
                    .map(|s| match *s {
                        "I" | "U" | "F" => Ok(s.as_bytes()[0]),
                        _ => Err(bad(path, line_no, format!("TYPE {s:?} is not I, U or F"))),
                    })
                    .collect::<Result<Vec<_>>>()?;
                types = Some((line_no, v));
            }
            "COUNT" => {
                let v = rest
                    .iter()
                    .map(|s| match s.parse::<usize>() {
                        Ok(n) if (1..=4096).contains(&n) => Ok(n),
                        _ => Err(bad(
                            path,
                            line_no,
                            format!("COUNT {s:?} is not an integer from 1 to 4096"),
                        )),
                    })
                    .collect::<Result<Vec<_>>>()?;
                counts = Some((line_no, v));
            }
            "WIDTH" => width = Some(parse_count(path, line_no, "WIDTH", one("WIDTH")?)?),
            "HEIGHT" => height = Some(parse_count(path, line_no, "HEIGHT", one("HEIGHT")?)?),
            "POINTS" => {
                points = Some((
                    line_no,
                    parse_count(path, line_no, "POINTS", one("POINTS")?)?,
                ))
            }
            "VIEWPOINT" => {
                if rest.len() != 7 || rest.iter().any(|s| s.parse::<f64>().is_err()) {
                    return Err(bad(
                        path,
                        line_no,
                        "VIEWPOINT takes 7 numbers (tx ty tz qw qx qy qz)",
                    ));
                }
            }
            "DATA" => {
                let encoding = match one("DATA")? {
                    "ascii" => Encoding::Ascii,
                    "binary" => Encoding::Binary,
                    "binary_compressed" => {
                        return Err(FormatError::UnknownFormat {
                            path: path.to_owned(),
                            detail: "PCD 'DATA binary_compressed' (LZF) is not supported; save the cloud with \
                                     'DATA binary' or 'DATA ascii'"
                                .into(),
                        })
                    }
                    other => return Err(bad(path, line_no, format!("DATA {other:?} is not ascii, binary or binary_compressed"))),
                };
                let Some((fl, names)) = names else {
                    return Err(bad(path, line_no, "no FIELDS line before DATA"));
                };
                let Some((sl, sizes)) = sizes else {
                    return Err(bad(path, line_no, "no SIZE line before DATA"));
                };
                let Some((tl, types)) = types else {
                    return Err(bad(path, line_no, "no TYPE line before DATA"));
                };
                let n = names.len();
                if n == 0 {
                    return Err(bad(path, fl, "FIELDS lists no field"));
                }
                if sizes.len() != n {
                    return Err(bad(
                        path,
                        sl,
                        format!("SIZE has {} entries for {n} FIELDS", sizes.len()),
                    ));
                }
                if types.len() != n {
                    return Err(bad(
                        path,
                        tl,
                        format!("TYPE has {} entries for {n} FIELDS", types.len()),
                    ));
                }
                let counts = match counts {
                    Some((cl, c)) if c.len() != n => {
                        return Err(bad(
                            path,
                            cl,
                            format!("COUNT has {} entries for {n} FIELDS", c.len()),
                        ))
                    }
                    Some((_, c)) => c,
                    None => vec![1; n],
                };
                let mut fields = Vec::with_capacity(n);
                for i in 0..n {
                    if types[i] == b'F' && sizes[i] < 4 {
                        return Err(bad(
                            path,
                            tl,
                            format!(
                                "field '{}': a float (F) has SIZE 4 or 8, not {}",
                                names[i], sizes[i]
                            ),
                        ));
                    }
                    fields.push(Field {
                        name: names[i].clone(),
                        size: sizes[i],
                        kind: types[i],
                        count: counts[i],
                    });
                }
                let Some(w) = width else {
                    return Err(bad(path, line_no, "no WIDTH line before DATA"));
                };
                let h = height.unwrap_or(1);
                let wh = w.checked_mul(h).ok_or_else(|| {
                    bad(path, line_no, format!("WIDTH {w} × HEIGHT {h} overflows"))
                })?;
                let points = match points {
                    Some((pl, p)) if p != wh => {
                        return Err(bad(
                            path,
                            pl,
                            format!("POINTS {p} differs from WIDTH {w} × HEIGHT {h} = {wh}"),
                        ))
                    }
                    Some((_, p)) => p,
                    None => wh,
                };
                return Ok(Header {
                    fields,
                    points,
                    encoding,
                    data_offset: pos,
                    data_line: line_no + 1,
                    fields_line: fl,
                });
            }
            _ if !seen_keyword => {
                return Err(bad(
                    path,
                    line_no,
                    format!(
                        "not a PCD file (found {:?} where a header keyword belongs)",
                        excerpt(text)
                    ),
                ))
            }
            _ => {
                return Err(bad(
                    path,
                    line_no,
                    format!("unknown PCD header keyword {:?}", excerpt(key)),
                ))
            }
        }
        seen_keyword = true;
    }
    if !seen_keyword {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    Err(FormatError::Truncated {
        path: path.to_owned(),
        at: Position::Line(line_no),
        detail: "the PCD header has no DATA line".into(),
    })
}

/// The slot of every value of a record, the scalar names, and whether normals are present.
fn layout(h: &Header, path: &Path, header_line: u64) -> Result<(Vec<Slot>, Vec<String>, bool)> {
    let find = |n: &str| h.fields.iter().position(|f| f.name == n);
    for axis in ["x", "y", "z"] {
        match find(axis) {
            None => return Err(bad(path, header_line, format!("FIELDS has no '{axis}'"))),
            Some(i) if h.fields[i].count != 1 => {
                return Err(bad(
                    path,
                    header_line,
                    format!("field '{axis}' must have COUNT 1"),
                ))
            }
            _ => {}
        }
    }
    let normal_idx: Vec<Option<usize>> = ["normal_x", "normal_y", "normal_z"]
        .iter()
        .map(|n| find(n))
        .collect();
    let normals = match normal_idx.iter().filter(|i| i.is_some()).count() {
        0 => false,
        3 if normal_idx.iter().flatten().all(|&i| h.fields[i].count == 1) => true,
        _ => {
            return Err(bad(
                path,
                header_line,
                "normal_x, normal_y and normal_z come together, each with COUNT 1",
            ))
        }
    };
    let mut slots = Vec::new();
    let mut scalars = Vec::new();
    for f in &h.fields {
        match f.name.as_str() {
            "x" => slots.push(Slot::X),
            "y" => slots.push(Slot::Y),
            "z" => slots.push(Slot::Z),
            "normal_x" => slots.push(Slot::Normal(0)),
            "normal_y" => slots.push(Slot::Normal(1)),
            "normal_z" => slots.push(Slot::Normal(2)),
            "_" => slots.extend(std::iter::repeat_n(Slot::Skip, f.count)),
            "rgb" | "rgba" if f.size == 4 && f.count == 1 => {
                slots.push(Slot::Rgb(scalars.len()));
                scalars.extend(["red", "green", "blue"].map(String::from));
            }
            name if f.count == 1 => {
                slots.push(Slot::Scalar(scalars.len()));
                scalars.push(name.to_owned());
            }
            name => {
                for k in 0..f.count {
                    slots.push(Slot::Scalar(scalars.len()));
                    scalars.push(format!("{name}_{k}"));
                }
            }
        }
    }
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = scalars.iter().find(|s| !seen.insert(s.as_str())) {
        return Err(bad(
            path,
            header_line,
            format!("field {dup:?} appears twice"),
        ));
    }
    Ok((slots, scalars, normals))
}

/// Collects records into a cloud, skipping NaN points.
struct Builder {
    points: Vec<Point3>,
    normals: Option<Vec<Vector3>>,
    scalars: Vec<Vec<f64>>,
}

impl Builder {
    fn push(&mut self, slots: &[Slot], values: &[f64], at: Position, path: &Path) -> Result<()> {
        let (mut p, mut n) = ([0.0f64; 3], [0.0f64; 3]);
        for (s, &v) in slots.iter().zip(values) {
            match *s {
                Slot::X => p[0] = v,
                Slot::Y => p[1] = v,
                Slot::Z => p[2] = v,
                Slot::Normal(k) => n[k] = v,
                _ => {}
            }
        }
        if p.iter().any(|c| c.is_nan()) {
            return Ok(()); // PCL's marker of a pixel without a measurement
        }
        if p.iter().any(|c| !c.is_finite()) {
            return Err(FormatError::NonFinite {
                path: path.to_owned(),
                at,
                found: format!("({}, {}, {})", p[0], p[1], p[2]),
            });
        }
        if let Some(ns) = &mut self.normals {
            if n.iter().any(|c| !c.is_finite()) {
                return Err(FormatError::NonFinite {
                    path: path.to_owned(),
                    at,
                    found: format!("normal ({}, {}, {})", n[0], n[1], n[2]),
                });
            }
            ns.push(Vector3::new(n[0], n[1], n[2]));
        }
        self.points.push(Point3::new(p[0], p[1], p[2]));
        for (s, &v) in slots.iter().zip(values) {
            match *s {
                Slot::Scalar(k) => self.scalars[k].push(v),
                Slot::Rgb(k) => {
                    // PCL packs 8-bit colour into the bits of a float (or a u32): 0x00RRGGBB.
                    let bits = v as u32;
                    self.scalars[k].push(((bits >> 16) & 0xff) as f64);
                    self.scalars[k + 1].push(((bits >> 8) & 0xff) as f64);
                    self.scalars[k + 2].push((bits & 0xff) as f64);
                }
                _ => {}
            }
        }
        Ok(())
    }
}

/// A binary value as `f64`; a packed `rgb` float keeps its bit pattern (as a `u32` value).
fn binary_value(b: &[u8], kind: u8, rgb: bool) -> f64 {
    let le = |n: usize| {
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(&b[..n]);
        u64::from_le_bytes(a)
    };
    let n = b.len();
    if rgb {
        return le(4) as u32 as f64;
    }
    match (kind, n) {
        (b'F', 4) => f32::from_bits(le(4) as u32) as f64,
        (b'F', _) => f64::from_bits(le(8)),
        (b'U', _) => le(n) as f64,
        // Sign-extend an n-byte integer.
        (_, _) => {
            let shift = 64 - 8 * n as u32;
            (((le(n) << shift) as i64) >> shift) as f64
        }
    }
}

/// Parses a PCD file held in memory.
///
/// # Example
/// ```
/// use mesometry_formats::pcd::parse_pcd;
/// let pcd = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n\
/// VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3\n4.5 5 6\n";
/// let c = parse_pcd(pcd, std::path::Path::new("a.pcd")).unwrap();
/// assert_eq!(c.len(), 2);
/// assert_eq!(c.points[1].x, 4.5);
/// // A header claiming more points than the file can hold is refused before allocating.
/// let huge = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1000000000000\nDATA binary\n";
/// assert!(parse_pcd(huge, std::path::Path::new("b.pcd")).is_err());
/// ```
pub fn parse_pcd(data: &[u8], path: &Path) -> Result<PointCloud> {
    if data.is_empty() {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    let h = parse_header(data, path)?;
    let (slots, names, with_normals) = layout(&h, path, h.fields_line)?;
    if h.points == 0 {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    let body = &data[h.data_offset..];
    let values_per_record = slots.len();
    // Fewest bytes the declared records need: the record size (binary), or one character
    // and one separator per value (ASCII; the last line may lack its newline).
    let (record_bytes, at) = match h.encoding {
        Encoding::Binary => (
            h.fields.iter().map(|f| f.size * f.count).sum::<usize>() as u128,
            Position::Byte(h.data_offset as u64),
        ),
        Encoding::Ascii => (2 * values_per_record as u128, Position::Line(h.data_line)),
    };
    let needed =
        h.points as u128 * record_bytes - if h.encoding == Encoding::Ascii { 1 } else { 0 };
    if needed > body.len() as u128 {
        return Err(FormatError::HeaderClaimExceedsFile {
            path: path.to_owned(),
            at,
            element: "point".into(),
            declared: h.points,
            needed_bytes: needed,
            available_bytes: body.len() as u64,
        });
    }
    let n = h.points as usize; // bounded by the file size just checked
    let mut b = Builder {
        points: Vec::with_capacity(n),
        normals: with_normals.then(|| Vec::with_capacity(n)),
        scalars: vec![Vec::with_capacity(n); names.len()],
    };
    let mut values = vec![0.0f64; values_per_record];
    match h.encoding {
        Encoding::Binary => {
            let rec = record_bytes as usize;
            // Byte width and type of every value slot.
            let widths: Vec<(usize, u8, bool)> = h
                .fields
                .iter()
                .flat_map(|f| {
                    let rgb = (f.name == "rgb" || f.name == "rgba") && f.size == 4 && f.count == 1;
                    std::iter::repeat_n((f.size, f.kind, rgb), f.count)
                })
                .collect();
            for i in 0..n {
                let start = i * rec;
                let r = &body[start..start + rec];
                let mut o = 0;
                for (v, &(w, kind, rgb)) in values.iter_mut().zip(&widths) {
                    *v = binary_value(&r[o..o + w], kind, rgb);
                    o += w;
                }
                b.push(
                    &slots,
                    &values,
                    Position::Byte((h.data_offset + start) as u64),
                    path,
                )?;
            }
        }
        Encoding::Ascii => {
            // The TYPE of each packed-colour slot (None for other slots).
            let rgb_slot: Vec<Option<u8>> = h
                .fields
                .iter()
                .flat_map(|f| {
                    let rgb = (f.name == "rgb" || f.name == "rgba") && f.size == 4 && f.count == 1;
                    std::iter::repeat_n(rgb.then_some(f.kind), f.count)
                })
                .collect();
            let mut line_no = h.data_line - 1;
            let mut read = 0usize;
            for raw in body.split(|&c| c == b'\n') {
                line_no += 1;
                let text = std::str::from_utf8(raw).map_err(|_| FormatError::Malformed {
                    path: path.to_owned(),
                    at: Position::Line(line_no),
                    detail: "data line is not text".into(),
                })?;
                let text = text.trim();
                if text.is_empty() {
                    continue;
                }
                let at = Position::Line(line_no);
                if read == n {
                    return Err(FormatError::Malformed {
                        path: path.to_owned(),
                        at,
                        detail: format!("more data lines than the {n} POINTS the header declares"),
                    });
                }
                let mut k = 0;
                for t in text.split_whitespace() {
                    if k < values_per_record {
                        let v = match rgb_slot[k] {
                            // ASCII PCD writes packed colour as the float whose bits are
                            // 0x00RRGGBB (TYPE F), or as that integer (TYPE U or I).
                            Some(b'F') => {
                                t.parse::<f32>().map(|f| f.to_bits() as f64).map_err(|_| ())
                            }
                            Some(_) => t.parse::<u32>().map(f64::from).map_err(|_| ()),
                            None => t.parse::<f64>().map_err(|_| ()),
                        };
                        values[k] = v.map_err(|_| FormatError::NotANumber {
                            path: path.to_owned(),
                            at,
                            found: excerpt(t),
                        })?;
                    }
                    k += 1;
                }
                if k != values_per_record {
                    return Err(FormatError::FieldCount {
                        path: path.to_owned(),
                        at,
                        expected: values_per_record.to_string(),
                        found: k,
                    });
                }
                b.push(&slots, &values, at, path)?;
                read += 1;
            }
            if read < n {
                return Err(FormatError::Truncated {
                    path: path.to_owned(),
                    at: Position::Line(line_no),
                    detail: format!("{read} data lines of the {n} POINTS the header declares"),
                });
            }
        }
    }
    if b.points.is_empty() {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    let scalars = names
        .into_iter()
        .zip(b.scalars)
        .map(|(name, values)| ScalarField { name, values })
        .collect();
    PointCloud::try_new(b.points, b.normals, scalars).map_err(|e| FormatError::Malformed {
        path: path.to_owned(),
        at: Position::Unknown,
        detail: e.to_string(),
    })
}

/// Writes a cloud as binary PCD v0.7 (atomically) with `double` fields — x y z, normals
/// as `normal_x normal_y normal_z`, then every scalar — so `f64` values round-trip
/// bit-exact. Coordinates are divided by `unit_scale` (µm per file unit).
pub(crate) fn write_pcd_scaled(path: &Path, cloud: &PointCloud, unit_scale: f64) -> Result<()> {
    crate::xyz::check_writable(cloud, path)?;
    if let Some(s) = cloud
        .scalars
        .iter()
        .find(|s| s.name.starts_with("normal_") || s.name == "_")
    {
        return Err(FormatError::Unwritable {
            path: path.to_owned(),
            detail: format!("scalar name {:?} clashes with a PCD field", s.name),
        });
    }
    write_atomically(path, |w| {
        let e = wio(path);
        let mut names = vec!["x", "y", "z"];
        if cloud.normals.is_some() {
            names.extend(["normal_x", "normal_y", "normal_z"]);
        }
        names.extend(cloud.scalars.iter().map(|s| s.name.as_str()));
        let rep = |v: &str| vec![v; names.len()].join(" ");
        let n = cloud.len();
        write!(
            w,
            "# .PCD v0.7 - Point Cloud Data file format (mesometry; one coordinate unit = {unit_scale} µm)\n\
             VERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\nWIDTH {n}\nHEIGHT 1\n\
             VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n",
            names.join(" "),
            rep("8"),
            rep("F"),
            rep("1")
        )
        .map_err(&e)?;
        for (i, p) in cloud.points.iter().enumerate() {
            let q = p / unit_scale;
            if !q.iter().all(|c| c.is_finite()) {
                return Err(FormatError::Unwritable {
                    path: path.to_owned(),
                    detail: format!("point {i} overflows when scaled"),
                });
            }
            for c in q.iter() {
                w.write_all(&c.to_le_bytes()).map_err(&e)?;
            }
            if let Some(ns) = &cloud.normals {
                for c in ns[i].iter() {
                    w.write_all(&c.to_le_bytes()).map_err(&e)?;
                }
            }
            for s in &cloud.scalars {
                w.write_all(&s.values[i].to_le_bytes()).map_err(&e)?;
            }
        }
        Ok(())
    })
}
