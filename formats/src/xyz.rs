//! ASCII XYZ point clouds.
//!
//! One point per line: `x y z`, `x y z nx ny nz`, or `x y z nx ny nz s0 s1 …`. Fields are
//! separated by whitespace, or by commas when the line contains a comma (CSV; an empty
//! field between two commas is an error, not skipped). `#` starts a comment that runs to
//! the end of the line; blank lines are ignored. Every data line must have the same number
//! of fields.
//!
//! Without a column header, 3 fields are a point, 6 a point and its normal, and more than
//! 6 a point, its normal and scalars named `scalar_0`, `scalar_1`, …; 4 or 5 fields are an
//! error (ambiguous). A comment line `# fields: x y z [nx ny nz] name …` before the first
//! data line names the columns: it must start with `x y z`, may continue with `nx ny nz`,
//! and every further name becomes a scalar field — so `# fields: x y z intensity` reads
//! four-column files. The writer always emits that line, so scalar names round-trip. A
//! first data line made only of non-numeric fields (`x,y,z,deviation` from a spreadsheet)
//! is read the same way as a column header; the geometric names are matched in any case.
//!
//! Coordinates and normals must be finite; scalar columns may hold `NaN` or `inf` (a
//! deviation map may mark points without a value). Numbers are written with Rust's
//! shortest round-trip formatting, so a written `f64` reads back bit-exact.
use crate::atomic::{wio, write_atomically};
use crate::error::{excerpt, FormatError, Position, Result};
use mesometry_core::cloud::ScalarField;
use mesometry_core::{Point3, PointCloud, Vector3};
use std::io::Write;
use std::path::Path;

const FIELDS_TAG: &str = "# fields:";

/// Column layout of an XYZ file.
struct Layout {
    normals: bool,
    scalar_names: Vec<String>,
}

impl Layout {
    fn columns(&self) -> usize {
        3 + if self.normals { 3 } else { 0 } + self.scalar_names.len()
    }

    fn from_count(n: usize) -> Option<Layout> {
        match n {
            3 => Some(Layout { normals: false, scalar_names: Vec::new() }),
            6 => Some(Layout { normals: true, scalar_names: Vec::new() }),
            n if n > 6 => Some(Layout { normals: true, scalar_names: (0..n - 6).map(|i| format!("scalar_{i}")).collect() }),
            _ => None,
        }
    }

    fn from_header(names: &[&str]) -> std::result::Result<Layout, String> {
        // The geometric columns are recognised in any case (`X,Y,Z` from a spreadsheet).
        let lower: Vec<String> = names.iter().map(|n| n.to_ascii_lowercase()).collect();
        let is = |i: usize, n: &str| lower.get(i).is_some_and(|l| l == n);
        if !(is(0, "x") && is(1, "y") && is(2, "z")) {
            return Err(format!("the '{FIELDS_TAG}' line must start with x y z, found {:?}", names.join(" ")));
        }
        let normals = is(3, "nx") && is(4, "ny") && is(5, "nz");
        let rest = &names[if normals { 6 } else { 3 }..];
        let mut seen = std::collections::HashSet::new();
        for n in rest {
            if matches!(n.to_ascii_lowercase().as_str(), "x" | "y" | "z" | "nx" | "ny" | "nz") {
                return Err(format!("column '{n}' is out of place in the '{FIELDS_TAG}' line"));
            }
            if !seen.insert(*n) {
                return Err(format!("column '{n}' is named twice"));
            }
        }
        Ok(Layout { normals, scalar_names: rest.iter().map(|s| s.to_string()).collect() })
    }
}

fn split_fields(content: &str) -> Vec<&str> {
    if content.contains(',') {
        content.split(',').map(str::trim).collect()
    } else {
        content.split_whitespace().collect()
    }
}

/// Parses an XYZ file held in memory; `path` names it in errors.
///
/// # Example
/// ```
/// use std::path::Path;
/// let cloud = mesometry_formats::xyz::parse_xyz(b"# two points\n1 2 3\n4,5,6\n", Path::new("a.xyz")).unwrap();
/// assert_eq!(cloud.len(), 2);
/// assert_eq!(cloud.points[1].z, 6.0);
///
/// let err = mesometry_formats::xyz::parse_xyz(b"1 2 3\n1 abc 3\n", Path::new("a.xyz")).unwrap_err();
/// assert_eq!(err.to_string(), "a.xyz: line 2: expected a number, found \"abc\"");
/// ```
pub fn parse_xyz(data: &[u8], path: &Path) -> Result<PointCloud> {
    let text = String::from_utf8_lossy(data);
    let mut layout: Option<Layout> = None;
    let mut points: Vec<Point3> = Vec::new();
    let mut normals: Vec<Vector3> = Vec::new();
    let mut scalars: Vec<Vec<f64>> = Vec::new();
    let mut values: Vec<f64> = Vec::new();
    for (idx, raw) in text.lines().enumerate() {
        let line_no = idx as u64 + 1;
        let at = Position::Line(line_no);
        let trimmed = raw.trim_start();
        if layout.is_none() {
            if let Some(rest) = trimmed.strip_prefix(FIELDS_TAG) {
                let names: Vec<&str> = rest.split_whitespace().collect();
                let l = Layout::from_header(&names)
                    .map_err(|detail| FormatError::BadHeader { path: path.to_owned(), at, detail })?;
                scalars = vec![Vec::new(); l.scalar_names.len()];
                layout = Some(l);
                continue;
            }
        }
        let content = match raw.find('#') {
            Some(i) => &raw[..i],
            None => raw,
        };
        let content = content.trim();
        if content.is_empty() {
            continue;
        }
        let fields = split_fields(content);
        // A first data line of nothing but names is a column header (CSV exports).
        if layout.is_none() && fields.iter().all(|f| !f.is_empty() && f.parse::<f64>().is_err()) {
            let l = Layout::from_header(&fields)
                .map_err(|detail| FormatError::BadHeader { path: path.to_owned(), at, detail })?;
            scalars = vec![Vec::new(); l.scalar_names.len()];
            layout = Some(l);
            continue;
        }
        let l = match &layout {
            Some(l) => l,
            None => {
                let l = Layout::from_count(fields.len()).ok_or_else(|| FormatError::FieldCount {
                    path: path.to_owned(),
                    at,
                    expected: "3, 6 or more than 6".into(),
                    found: fields.len(),
                })?;
                scalars = vec![Vec::new(); l.scalar_names.len()];
                layout.insert(l)
            }
        };
        if fields.len() != l.columns() {
            return Err(FormatError::FieldCount {
                path: path.to_owned(),
                at,
                expected: l.columns().to_string(),
                found: fields.len(),
            });
        }
        values.clear();
        for (c, f) in fields.iter().enumerate() {
            let v: f64 = f
                .parse()
                .map_err(|_| FormatError::NotANumber { path: path.to_owned(), at, found: excerpt(f) })?;
            // Geometry must be finite; scalar columns may carry NaN as "no value".
            let geometric = c < if l.normals { 6 } else { 3 };
            if geometric && !v.is_finite() {
                return Err(FormatError::NonFinite { path: path.to_owned(), at, found: excerpt(f) });
            }
            values.push(v);
        }
        points.push(Point3::new(values[0], values[1], values[2]));
        let mut k = 3;
        if l.normals {
            normals.push(Vector3::new(values[3], values[4], values[5]));
            k = 6;
        }
        for (s, v) in scalars.iter_mut().zip(&values[k..]) {
            s.push(*v);
        }
    }
    let layout = match layout {
        Some(l) if !points.is_empty() => l,
        _ => return Err(FormatError::Empty { path: path.to_owned() }),
    };
    Ok(PointCloud {
        points,
        normals: layout.normals.then_some(normals),
        scalars: layout
            .scalar_names
            .into_iter()
            .zip(scalars)
            .map(|(name, values)| ScalarField { name, values })
            .collect(),
    })
}

/// Reads an XYZ file (see the [module documentation](self) for the layout).
pub fn read_xyz(path: impl AsRef<Path>) -> Result<PointCloud> {
    let path = path.as_ref();
    let data = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    if data.is_empty() {
        return Err(FormatError::Empty { path: path.to_owned() });
    }
    parse_xyz(&data, path)
}

/// Checks that a cloud can be written to a text or PLY file: lengths agree, points and
/// normals finite, scalar names usable as column names.
pub(crate) fn check_writable(cloud: &PointCloud, path: &Path) -> Result<()> {
    cloud.validate().map_err(|e| FormatError::Unwritable { path: path.to_owned(), detail: e.to_string() })?;
    let mut seen = std::collections::HashSet::new();
    for s in &cloud.scalars {
        let ok = !s.name.is_empty()
            && s.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            && s.name.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_');
        if !ok {
            return Err(FormatError::Unwritable {
                path: path.to_owned(),
                detail: format!("scalar name {:?} is not of the form [A-Za-z_][A-Za-z0-9_-]*", s.name),
            });
        }
        if matches!(s.name.as_str(), "x" | "y" | "z" | "nx" | "ny" | "nz") || !seen.insert(s.name.as_str()) {
            return Err(FormatError::Unwritable {
                path: path.to_owned(),
                detail: format!("scalar name {:?} clashes with another column", s.name),
            });
        }
    }
    Ok(())
}

/// Writes a cloud as XYZ text into `w` (coordinates divided by `unit_scale`, µm per
/// file unit). `path` is only used in error messages.
pub(crate) fn format_xyz<W: Write>(w: &mut W, cloud: &PointCloud, unit_scale: f64, path: &Path) -> Result<()> {
    let e = wio(path);
    writeln!(w, "# mesometry point cloud; one coordinate unit = {unit_scale} µm").map_err(&e)?;
    write!(w, "{FIELDS_TAG} x y z").map_err(&e)?;
    if cloud.normals.is_some() {
        write!(w, " nx ny nz").map_err(&e)?;
    }
    for s in &cloud.scalars {
        write!(w, " {}", s.name).map_err(&e)?;
    }
    writeln!(w).map_err(&e)?;
    for (i, p) in cloud.points.iter().enumerate() {
        // `{}` on f64 is the shortest representation that parses back to the same bits.
        let q = p / unit_scale;
        if !q.iter().all(|c| c.is_finite()) {
            return Err(FormatError::Unwritable { path: path.to_owned(), detail: format!("point {i} overflows when scaled") });
        }
        write!(w, "{} {} {}", q.x, q.y, q.z).map_err(&e)?;
        if let Some(n) = &cloud.normals {
            let n = n[i];
            write!(w, " {} {} {}", n.x, n.y, n.z).map_err(&e)?;
        }
        for s in &cloud.scalars {
            write!(w, " {}", s.values[i]).map_err(&e)?;
        }
        writeln!(w).map_err(&e)?;
    }
    Ok(())
}

/// Writes a cloud as XYZ (atomically), with normals and scalars when present.
///
/// # Example
/// ```
/// use mesometry_core::{Point3, PointCloud};
/// let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("c.xyz");
/// let cloud = PointCloud::from_points(vec![Point3::new(0.1, 0.2, 1.0 / 3.0)]);
/// mesometry_formats::xyz::write_xyz(&path, &cloud).unwrap();
/// assert_eq!(mesometry_formats::xyz::read_xyz(&path).unwrap(), cloud);
/// ```
pub fn write_xyz(path: impl AsRef<Path>, cloud: &PointCloud) -> Result<()> {
    write_xyz_scaled(path.as_ref(), cloud, 1.0)
}

pub(crate) fn write_xyz_scaled(path: &Path, cloud: &PointCloud, unit_scale: f64) -> Result<()> {
    check_writable(cloud, path)?;
    write_atomically(path, |w| format_xyz(w, cloud, unit_scale, path))
}
