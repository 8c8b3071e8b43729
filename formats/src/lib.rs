//! # mesometry-formats
//!
//! Files in and out of mesometry: point clouds as ASCII XYZ ([`xyz`]), PLY ([`ply`], via
//! the `ply-rs-bw` crate), NIST `.ds` point sets ([`ds`]), E57 scanner files ([`e57`], via
//! the `e57` crate) and PCL's PCD ([`pcd`]), and the model JSON
//! ([`model_json`], documented in `docs/model-format.md`).
//!
//! Every reader treats its input as hostile: it never panics, never allocates from a
//! count a header declares beyond what the file's size allows, and reports problems as a
//! [`FormatError`] naming the file and the line (text) or byte offset (binary). Every
//! writer is atomic: it writes a temporary file in the target's directory and renames it
//! into place, so a failed write leaves no partial output. `f64` values round-trip
//! bit-exact through XYZ, PLY (`double`) and JSON.
//!
//! [`read_cloud`] / [`write_cloud`] choose the format from the file extension.
#![warn(missing_docs)]

pub mod atomic;
pub mod e57;
pub mod mesh;
pub mod pcd;
pub mod ds;
pub mod error;
pub mod model_json;
pub mod ply;
pub mod volume;
pub mod xyz;

pub use error::{FormatError, FormatErrorKind, Position, Result};
pub use model_json::{read_model_json, write_model_json};
pub use ply::{PlyEncoding, PlyPrecision, PlyWriteOptions};
pub use volume::{format_from_path, StackFormat, StackInfo, StackReader, StackWriter};

use mesometry_core::PointCloud;
use std::path::Path;

/// A point-cloud file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CloudFormat {
    /// ASCII `x y z [nx ny nz …]` (`.xyz`, `.txt`, `.asc`, `.csv`).
    Xyz,
    /// PLY, ASCII or binary (`.ply`).
    Ply,
    /// NIST `.ds` point set (`.ds`).
    NistDs,
    /// E57 (ASTM E2807) scanner exchange file (`.e57`), all scans, posed; metres by its
    /// specification ([`e57`]).
    E57,
    /// PCL's PCD v0.7, ASCII or binary (`.pcd`) ([`pcd`]).
    Pcd,
}

impl CloudFormat {
    /// The format implied by a file's extension (case-insensitive).
    ///
    /// # Example
    /// ```
    /// use mesometry_formats::CloudFormat;
    /// assert_eq!(CloudFormat::from_path("scan.PLY").unwrap(), CloudFormat::Ply);
    /// assert_eq!(CloudFormat::from_path("pts.csv").unwrap(), CloudFormat::Xyz);
    /// assert!(CloudFormat::from_path("scan.docx").is_err());
    /// ```
    pub fn from_path(path: impl AsRef<Path>) -> Result<CloudFormat> {
        let path = path.as_ref();
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("xyz" | "txt" | "asc" | "csv") => Ok(CloudFormat::Xyz),
            Some("ply") => Ok(CloudFormat::Ply),
            Some("ds") => Ok(CloudFormat::NistDs),
            Some("e57") => Ok(CloudFormat::E57),
            Some("pcd") => Ok(CloudFormat::Pcd),
            Some(e) => Err(FormatError::UnknownFormat {
                path: path.to_owned(),
                detail: format!("extension '.{e}' is not a point-cloud format (use .xyz, .txt, .asc, .csv, .ply, .ds, .e57 or .pcd)"),
            }),
            None => Err(FormatError::UnknownFormat {
                path: path.to_owned(),
                detail: "no file extension (use .xyz, .txt, .asc, .csv, .ply, .ds, .e57 or .pcd)".into(),
            }),
        }
    }

    /// Micrometres per file unit fixed by the format's specification (E57: metres,
    /// 10⁶), or `None` for formats that do not carry their unit (XYZ, PLY, `.ds`, PCD),
    /// which are read in the unit the caller gives (micrometres by default).
    ///
    /// # Example
    /// ```
    /// use mesometry_formats::CloudFormat;
    /// assert_eq!(CloudFormat::E57.stated_unit_scale(), Some(1e6));
    /// assert_eq!(CloudFormat::Pcd.stated_unit_scale(), None);
    /// ```
    pub fn stated_unit_scale(self) -> Option<f64> {
        match self {
            CloudFormat::E57 => Some(1e6),
            CloudFormat::Xyz | CloudFormat::Ply | CloudFormat::NistDs | CloudFormat::Pcd => None,
        }
    }
}

/// Options for [`read_cloud`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudReadOptions {
    /// Micrometres per file unit: coordinates are multiplied by it on read (1000 for a
    /// file in millimetres). Normals and scalars are not scaled. Default 1. For a format
    /// whose specification fixes the unit (E57: metres, see
    /// [`CloudFormat::stated_unit_scale`]) the specified unit is used instead, unless
    /// `override_stated_unit` is set.
    pub unit_scale: f64,
    /// Apply `unit_scale` even to a format whose specification states the unit (an E57
    /// file written in millimetres against the standard). Default `false`.
    pub override_stated_unit: bool,
    /// Read as this format instead of the one the extension implies.
    pub format: Option<CloudFormat>,
}

impl Default for CloudReadOptions {
    fn default() -> Self {
        CloudReadOptions { unit_scale: 1.0, override_stated_unit: false, format: None }
    }
}

impl CloudReadOptions {
    /// Options that read every format in the given unit (µm per file unit), overriding
    /// what a format's specification says — what `--cloud-units` on the command line
    /// means.
    ///
    /// # Example
    /// ```
    /// use mesometry_formats::CloudReadOptions;
    /// let o = CloudReadOptions::in_units(1000.0);
    /// assert_eq!((o.unit_scale, o.override_stated_unit), (1000.0, true));
    /// ```
    pub fn in_units(unit_scale: f64) -> Self {
        CloudReadOptions { unit_scale, override_stated_unit: true, format: None }
    }

    /// The micrometres per file unit these options give a file of `format`.
    pub fn effective_unit_scale(&self, format: CloudFormat) -> f64 {
        match format.stated_unit_scale() {
            Some(s) if !self.override_stated_unit => s,
            _ => self.unit_scale,
        }
    }
}

/// Options for [`write_cloud`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudWriteOptions {
    /// Micrometres per file unit: coordinates are divided by it on write. Default 1.
    pub unit_scale: f64,
    /// Write this format instead of the one the extension implies.
    pub format: Option<CloudFormat>,
    /// PLY encoding and number type (ignored for other formats).
    pub ply: PlyWriteOptions,
}

impl Default for CloudWriteOptions {
    fn default() -> Self {
        CloudWriteOptions { unit_scale: 1.0, format: None, ply: PlyWriteOptions::default() }
    }
}

/// Refuses a unit scale (µm per file unit) that is not finite and positive.
pub(crate) fn check_scale(s: f64, path: &Path) -> Result<()> {
    if s.is_finite() && s > 0.0 {
        Ok(())
    } else {
        Err(FormatError::InvalidOption {
            path: path.to_owned(),
            detail: format!("unit scale {s} is not a finite positive number of micrometres per file unit"),
        })
    }
}

/// Reads a point cloud, choosing the format from the extension (or `options.format`), and
/// scales coordinates to micrometres.
///
/// # Example
/// ```
/// use mesometry_formats::{read_cloud, CloudReadOptions};
/// let dir = tempfile::tempdir().unwrap();
/// let p = dir.path().join("mm.xyz");
/// std::fs::write(&p, "0.5 1 2\n").unwrap();
/// let c = read_cloud(&p, &CloudReadOptions { unit_scale: 1000.0, ..Default::default() }).unwrap();
/// assert_eq!(c.points[0].x, 500.0);
/// let e = read_cloud(dir.path().join("missing.xyz"), &CloudReadOptions::default()).unwrap_err();
/// assert_eq!(e.kind(), mesometry_formats::FormatErrorKind::Io);
/// ```
pub fn read_cloud(path: impl AsRef<Path>, options: &CloudReadOptions) -> Result<PointCloud> {
    let path = path.as_ref();
    check_scale(options.unit_scale, path)?;
    let format = match options.format {
        Some(f) => f,
        None => CloudFormat::from_path(path)?,
    };
    let data = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    if data.is_empty() {
        return Err(FormatError::Empty { path: path.to_owned() });
    }
    let mut cloud = match format {
        CloudFormat::Xyz => xyz::parse_xyz(&data, path)?,
        CloudFormat::Ply => ply::parse_ply(&data, path)?,
        CloudFormat::NistDs => ds::parse_ds(&data, path)?,
        CloudFormat::E57 => e57::parse_e57(&data, path)?,
        CloudFormat::Pcd => pcd::parse_pcd(&data, path)?,
    };
    let s = options.effective_unit_scale(format);
    if s != 1.0 {
        for p in &mut cloud.points {
            *p = (p.coords * s).into();
        }
        if let Some(i) = cloud.points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(FormatError::NonFinite {
                path: path.to_owned(),
                at: Position::Unknown,
                found: format!("point {i} overflows when scaled by {s}"),
            });
        }
    }
    Ok(cloud)
}

/// Writes a point cloud (atomically), choosing the format from the extension (or
/// `options.format`). Normals and scalars are written where the format holds them
/// (XYZ, PLY and PCD; `.ds` and E57 hold points only). E57 is written in metres, as its
/// specification requires, whatever `unit_scale` says.
pub fn write_cloud(path: impl AsRef<Path>, cloud: &PointCloud, options: &CloudWriteOptions) -> Result<()> {
    let path = path.as_ref();
    check_scale(options.unit_scale, path)?;
    let format = match options.format {
        Some(f) => f,
        None => CloudFormat::from_path(path)?,
    };
    match format {
        CloudFormat::Xyz => xyz::write_xyz_scaled(path, cloud, options.unit_scale),
        CloudFormat::Ply => ply::write_ply_scaled(path, cloud, &options.ply, options.unit_scale),
        CloudFormat::NistDs => ds::write_ds_scaled(path, cloud, options.unit_scale),
        CloudFormat::Pcd => pcd::write_pcd_scaled(path, cloud, options.unit_scale),
        CloudFormat::E57 => {
            cloud.validate().map_err(|e| FormatError::Unwritable { path: path.to_owned(), detail: e.to_string() })?;
            let metres = cloud.points.iter().map(|p| (p.coords / 1e6).into()).collect();
            e57::write_e57(path, &PointCloud::from_points(metres))
        }
    }
}
