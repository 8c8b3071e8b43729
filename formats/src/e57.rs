//! E57 point clouds (ASTM E2807, the scanner exchange standard), read and written with the
//! [`e57`](https://crates.io/crates/e57) crate.
//!
//! An E57 file holds any number of scans (`data3D` entries), each with its own pose (a
//! rotation quaternion and a translation into the file's common frame) and its points in
//! Cartesian (`cartesianX/Y/Z`) or spherical (`sphericalRange/Azimuth/Elevation`)
//! coordinates. [`parse_e57`] reads **every** scan, converts spherical coordinates to
//! Cartesian, applies each scan's pose, drops the points a scanner marked invalid (no
//! return, or a direction only), and concatenates the scans in file order. Lengths in E57
//! are metres by the specification, so the reader returns **metres**; [`crate::read_cloud`]
//! turns them into micrometres (×10⁶) unless told that the file is in another unit.
//!
//! Intensity and colour, when every scan has them, become the scalar fields `intensity`,
//! `red`, `green`, `blue` (the raw values as stored, not normalised); a file with more than
//! one scan also gets a `scan` scalar (0-based scan index of each point).
//!
//! Hostile input: the binary header (signature, physical length, XML offset and length)
//! is checked against the bytes actually present before the library is asked to read
//! anything, a scan that claims more records than the file has bits is refused before any
//! point is read, and nothing is reserved from a declared count beyond what the file size
//! allows. Errors name the file and, where known, the byte offset; a panic inside the
//! library (it has none known, but it parses untrusted bytes) is caught and reported as a
//! malformed file.
use crate::atomic::{wio, write_atomically};
use crate::error::{FormatError, Position, Result};
use e57::{
    CartesianCoordinate, E57Reader, E57Writer, Record, RecordDataType, RecordName, RecordValue,
};
use mesometry_core::cloud::ScalarField;
use mesometry_core::{Point3, PointCloud};
use std::io::Cursor;
use std::path::Path;

/// Length of the fixed binary header at the start of every E57 file.
const HEADER_LEN: usize = 48;
/// The signature the header starts with.
const SIGNATURE: &[u8; 8] = b"ASTM-E57";

fn malformed(path: &Path, at: Position, detail: impl Into<String>) -> FormatError {
    FormatError::Malformed {
        path: path.to_owned(),
        at,
        detail: detail.into(),
    }
}

fn le_u64(d: &[u8], at: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[at..at + 8]);
    u64::from_le_bytes(b)
}

/// Checks the fixed header against the bytes present (before the library reads anything).
fn check_header(data: &[u8], path: &Path) -> Result<()> {
    if data.len() < HEADER_LEN {
        return Err(FormatError::Truncated {
            path: path.to_owned(),
            at: Position::Byte(data.len() as u64),
            detail: format!(
                "the E57 header needs {HEADER_LEN} bytes, the file has {}",
                data.len()
            ),
        });
    }
    if &data[..8] != SIGNATURE {
        return Err(FormatError::BadHeader {
            path: path.to_owned(),
            at: Position::Byte(0),
            detail: "not an E57 file (the first 8 bytes are not 'ASTM-E57')".into(),
        });
    }
    let phys_length = le_u64(data, 16);
    if phys_length != data.len() as u64 {
        return Err(FormatError::Truncated {
            path: path.to_owned(),
            at: Position::Byte(data.len() as u64),
            detail: format!(
                "the E57 header gives a file length of {phys_length} bytes, the file has {}",
                data.len()
            ),
        });
    }
    let xml_offset = le_u64(data, 24);
    let xml_length = le_u64(data, 32);
    // The XML section is stored in 1024-byte pages of which 1020 bytes are data, so its
    // physical extent is at least its logical length.
    if xml_offset
        .checked_add(xml_length)
        .is_none_or(|end| end > data.len() as u64)
    {
        return Err(FormatError::HeaderClaimExceedsFile {
            path: path.to_owned(),
            at: Position::Byte(24),
            element: "XML byte".into(),
            declared: xml_length,
            needed_bytes: xml_offset as u128 + xml_length as u128,
            available_bytes: data.len() as u64,
        });
    }
    Ok(())
}

/// One scan's points (already posed, in metres) and optional attributes.
struct Scan {
    points: Vec<Point3>,
    intensity: Option<Vec<f64>>,
    color: Option<[Vec<f64>; 3]>,
}

fn library_error(path: &Path, e: e57::Error) -> FormatError {
    // The library's messages are single sentences; keep them on one line.
    malformed(
        path,
        Position::Unknown,
        format!("E57: {}", e.to_string().replace('\n', " ")),
    )
}

fn read_scans(data: &[u8], path: &Path) -> Result<Vec<Scan>> {
    let mut reader = E57Reader::new(Cursor::new(data)).map_err(|e| library_error(path, e))?;
    let clouds = reader.pointclouds();
    if clouds.is_empty() {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    let bits = (data.len() as u128) * 8;
    let mut scans = Vec::with_capacity(clouds.len());
    for (k, pc) in clouds.iter().enumerate() {
        // Every stored record takes at least one bit of some byte stream (a prototype of
        // constant fields only is not a point cloud anyone writes), so more records than
        // the file has bits is a corrupt or hostile count.
        if pc.records as u128 > bits {
            return Err(FormatError::HeaderClaimExceedsFile {
                path: path.to_owned(),
                at: Position::Byte(pc.file_offset),
                element: format!("data3D[{k}] point"),
                declared: pc.records,
                needed_bytes: (pc.records as u128).div_ceil(8),
                available_bytes: data.len() as u64,
            });
        }
        if !(pc.has_cartesian() || pc.has_spherical()) {
            return Err(malformed(
                path,
                Position::Unknown,
                format!("E57 scan {k} has neither Cartesian nor spherical coordinates"),
            ));
        }
        let with_intensity = pc.has_intensity();
        let with_color = pc.has_color();
        let mut it = reader
            .pointcloud_simple(pc)
            .map_err(|e| library_error(path, e))?;
        it.spherical_to_cartesian(true);
        it.apply_pose(true);
        it.intensity_to_color(false);
        it.normalize_intensity(false);
        it.normalize_color(false);
        // Reserve no more than the file could hold (one point per byte at most).
        let cap = (pc.records as usize).min(data.len());
        let mut points = Vec::with_capacity(cap);
        let mut intensity = with_intensity.then(|| Vec::with_capacity(cap));
        let mut color = with_color.then(|| {
            [
                Vec::with_capacity(cap),
                Vec::with_capacity(cap),
                Vec::with_capacity(cap),
            ]
        });
        for (i, p) in it.enumerate() {
            let p = p.map_err(|e| {
                malformed(
                    path,
                    Position::Byte(pc.file_offset),
                    format!(
                        "E57 scan {k}, point {i}: {}",
                        e.to_string().replace('\n', " ")
                    ),
                )
            })?;
            let CartesianCoordinate::Valid { x, y, z } = p.cartesian else {
                continue; // no return, or a direction without a range: not a surface point
            };
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                return Err(FormatError::NonFinite {
                    path: path.to_owned(),
                    at: Position::Byte(pc.file_offset),
                    found: format!("scan {k}, point {i}: ({x}, {y}, {z})"),
                });
            }
            points.push(Point3::new(x, y, z));
            if let Some(v) = &mut intensity {
                v.push(p.intensity.map_or(f64::NAN, f64::from));
            }
            if let Some(c) = &mut color {
                let (r, g, b) = p.color.map_or((f64::NAN, f64::NAN, f64::NAN), |c| {
                    (c.red as f64, c.green as f64, c.blue as f64)
                });
                c[0].push(r);
                c[1].push(g);
                c[2].push(b);
            }
        }
        scans.push(Scan {
            points,
            intensity,
            color,
        });
    }
    Ok(scans)
}

/// Parses an E57 file held in memory: every scan, posed, in **metres**.
///
/// # Example
/// ```
/// use mesometry_core::{Point3, PointCloud};
/// use mesometry_formats::e57::{parse_e57, write_e57};
/// let dir = tempfile::tempdir().unwrap();
/// let p = dir.path().join("scan.e57");
/// let cloud = PointCloud::from_points(vec![Point3::new(1e-3, 2e-3, 3e-3), Point3::new(0.0, 0.0, 1e-3)]);
/// write_e57(&p, &cloud).unwrap();
/// let back = parse_e57(&std::fs::read(&p).unwrap(), &p).unwrap();
/// assert_eq!(back.points, cloud.points);
/// assert!(parse_e57(b"not an e57 file at all, only text, padded to 48 bytes", &p).is_err());
/// ```
pub fn parse_e57(data: &[u8], path: &Path) -> Result<PointCloud> {
    if data.is_empty() {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    check_header(data, path)?;
    // The library parses untrusted bytes; should it ever panic, report a malformed file
    // instead of taking the process down.
    let scans = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read_scans(data, path)))
        .map_err(|_| {
            malformed(
                path,
                Position::Unknown,
                "E57: the file's structure could not be decoded",
            )
        })??;
    let n: usize = scans.iter().map(|s| s.points.len()).sum();
    if n == 0 {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    let mut points = Vec::with_capacity(n);
    let mut scalars = Vec::new();
    let all_intensity = scans.iter().all(|s| s.intensity.is_some());
    let all_color = scans.iter().all(|s| s.color.is_some());
    let mut intensity = Vec::new();
    let mut color: [Vec<f64>; 3] = Default::default();
    let mut scan_index = Vec::new();
    for (k, s) in scans.into_iter().enumerate() {
        scan_index.extend(std::iter::repeat_n(k as f64, s.points.len()));
        points.extend(s.points);
        if let (true, Some(v)) = (all_intensity, s.intensity) {
            intensity.extend(v);
        }
        if let (true, Some(c)) = (all_color, s.color) {
            for (dst, src) in color.iter_mut().zip(c) {
                dst.extend(src);
            }
        }
    }
    if all_intensity {
        scalars.push(ScalarField {
            name: "intensity".into(),
            values: intensity,
        });
    }
    if all_color {
        for (name, values) in ["red", "green", "blue"].into_iter().zip(color) {
            scalars.push(ScalarField {
                name: name.into(),
                values,
            });
        }
    }
    if scan_index.last().is_some_and(|&k| k > 0.0) {
        scalars.push(ScalarField {
            name: "scan".into(),
            values: scan_index,
        });
    }
    PointCloud::try_new(points, None, scalars)
        .map_err(|e| malformed(path, Position::Unknown, e.to_string()))
}

/// Writes `cloud` (coordinates in **metres**, as E57 requires) as a one-scan E57 file with
/// double-precision Cartesian coordinates and no pose, atomically. Normals and scalars are
/// not written (E57 has no standard field for them).
pub fn write_e57(path: &Path, cloud: &PointCloud) -> Result<()> {
    if let Err(e) = cloud.validate() {
        return Err(FormatError::Unwritable {
            path: path.to_owned(),
            detail: e.to_string(),
        });
    }
    if cloud.is_empty() {
        return Err(FormatError::Unwritable {
            path: path.to_owned(),
            detail: "an E57 scan needs at least one point".into(),
        });
    }
    let unwritable = |e: e57::Error| FormatError::Unwritable {
        path: path.to_owned(),
        detail: format!("E57: {e}"),
    };
    let mut bytes = Cursor::new(Vec::new());
    {
        let mut w = E57Writer::new(&mut bytes, "{mesometry-e57-file}").map_err(unwritable)?;
        let double = || RecordDataType::Double {
            min: None,
            max: None,
        };
        let prototype = vec![
            Record {
                name: RecordName::CartesianX,
                data_type: double(),
            },
            Record {
                name: RecordName::CartesianY,
                data_type: double(),
            },
            Record {
                name: RecordName::CartesianZ,
                data_type: double(),
            },
        ];
        let mut pc = w
            .add_pointcloud("{mesometry-e57-scan-0}", prototype)
            .map_err(unwritable)?;
        pc.set_name(Some("mesometry".into()));
        for p in &cloud.points {
            pc.add_point(vec![
                RecordValue::Double(p.x),
                RecordValue::Double(p.y),
                RecordValue::Double(p.z),
            ])
            .map_err(unwritable)?;
        }
        pc.finalize().map_err(unwritable)?;
        w.finalize().map_err(unwritable)?;
    }
    let bytes = bytes.into_inner();
    write_atomically(path, |f| {
        std::io::Write::write_all(f, &bytes).map_err(wio(path))
    })
}
