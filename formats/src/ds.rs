//! NIST `.ds` point sets (the data-set format of NIST's algorithm testing system for
//! least-squares fitting): the first line holds the number of points N, then N lines of
//! `x y z` separated by spaces or tabs. Blank lines are ignored; a count that differs from
//! the number of point lines is an error.
use crate::atomic::{wio, write_atomically};
use crate::error::{excerpt, FormatError, Position, Result};
use mesometry_core::{Point3, PointCloud};
use std::io::Write;
use std::path::Path;

/// Parses a `.ds` file held in memory; `path` names it in errors.
///
/// # Example
/// ```
/// use std::path::Path;
/// let c = mesometry_formats::ds::parse_ds(b"2\n1\t2\t3\n4 5 6\n", Path::new("p.ds")).unwrap();
/// assert_eq!(c.points[1].y, 5.0);
/// let e = mesometry_formats::ds::parse_ds(b"3\n1 2 3\n", Path::new("p.ds")).unwrap_err();
/// assert_eq!(e.to_string(), "p.ds: line 3: first line declares 3 points but the file holds 1");
/// ```
pub fn parse_ds(data: &[u8], path: &Path) -> Result<PointCloud> {
    let text = String::from_utf8_lossy(data);
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((i0, first)) = lines.next() else {
        return Err(FormatError::Empty { path: path.to_owned() });
    };
    let first_at = Position::Line(i0 as u64 + 1);
    let fields: Vec<&str> = first.split_whitespace().collect();
    if fields.len() != 1 {
        return Err(FormatError::FieldCount {
            path: path.to_owned(),
            at: first_at,
            expected: "1 (the point count)".into(),
            found: fields.len(),
        });
    }
    let declared: u64 = fields[0]
        .parse()
        .map_err(|_| FormatError::NotANumber { path: path.to_owned(), at: first_at, found: excerpt(fields[0]) })?;
    // Never reserve from the declared count alone: a point line takes at least 6 bytes.
    let mut points = Vec::with_capacity((declared as usize).min(data.len() / 6));
    let mut last_line = i0 as u64 + 1;
    for (i, line) in lines {
        let at = Position::Line(i as u64 + 1);
        last_line = i as u64 + 1;
        if points.len() as u64 == declared {
            return Err(FormatError::CountMismatch {
                path: path.to_owned(),
                at,
                declared,
                found: declared + 1 + count_remaining(&text, i),
            });
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 3 {
            return Err(FormatError::FieldCount { path: path.to_owned(), at, expected: "3".into(), found: f.len() });
        }
        let mut c = [0.0; 3];
        for (k, s) in f.iter().enumerate() {
            let v: f64 = s.parse().map_err(|_| FormatError::NotANumber { path: path.to_owned(), at, found: excerpt(s) })?;
            if !v.is_finite() {
                return Err(FormatError::NonFinite { path: path.to_owned(), at, found: excerpt(s) });
            }
            c[k] = v;
        }
        points.push(Point3::new(c[0], c[1], c[2]));
    }
    if (points.len() as u64) < declared {
        return Err(FormatError::CountMismatch {
            path: path.to_owned(),
            at: Position::Line(last_line + 1),
            declared,
            found: points.len() as u64,
        });
    }
    if points.is_empty() {
        return Err(FormatError::Empty { path: path.to_owned() });
    }
    Ok(PointCloud::from_points(points))
}

/// Non-blank lines after line index `i` (for the count in a mismatch message).
fn count_remaining(text: &str, i: usize) -> u64 {
    text.lines().skip(i + 1).filter(|l| !l.trim().is_empty()).count() as u64
}

/// Reads a NIST `.ds` point set.
pub fn read_ds(path: impl AsRef<Path>) -> Result<PointCloud> {
    let path = path.as_ref();
    let data = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse_ds(&data, path)
}

/// Writes the points of a cloud as a `.ds` point set (normals and scalars are not part of
/// the format and are dropped), coordinates divided by `unit_scale` (µm per file unit).
pub(crate) fn write_ds_scaled(path: &Path, cloud: &PointCloud, unit_scale: f64) -> Result<()> {
    if let Some(i) = cloud.points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(FormatError::Unwritable { path: path.to_owned(), detail: format!("point {i} is not finite") });
    }
    write_atomically(path, |w| {
        let e = wio(path);
        writeln!(w, "{}", cloud.len()).map_err(&e)?;
        for (i, p) in cloud.points.iter().enumerate() {
            let q = p / unit_scale;
            if !q.iter().all(|c| c.is_finite()) {
                return Err(FormatError::Unwritable { path: path.to_owned(), detail: format!("point {i} overflows when scaled") });
            }
            writeln!(w, "{}\t{}\t{}", q.x, q.y, q.z).map_err(&e)?;
        }
        Ok(())
    })
}

/// Writes a NIST `.ds` point set (points only), atomically.
pub fn write_ds(path: impl AsRef<Path>, cloud: &PointCloud) -> Result<()> {
    write_ds_scaled(path.as_ref(), cloud, 1.0)
}
