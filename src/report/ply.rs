//! deviations.ply: the registered points with the face normal at their foot points, the
//! signed deviation and its map colour — binary little-endian PLY with the standard
//! property names (`x y z`, `nx ny nz`, `red green blue` as `uchar`) that CloudCompare and
//! MeshLab read as positions, normals and colours; `deviation` (`double`) becomes a scalar
//! field in CloudCompare.
//!
//! A point without a correspondence has deviation NaN (CloudCompare treats NaN scalars as
//! invalid and hides them from the scalar range), the unassigned grey, and its own normal
//! from the cloud when it has one, else (0, 0, 0).
use mesometry_core::register::Correspondence;
use mesometry_core::{PointCloud, Vector3};
use mesometry_formats::atomic::write_atomically;
use mesometry_formats::FormatError;
use std::io::Write;
use std::path::Path;

/// Bytes per vertex record: seven doubles and three bytes.
pub const RECORD_BYTES: usize = 7 * 8 + 3;

/// The PLY header for `n` vertices.
pub fn header(n: usize, range_um: f64) -> String {
    format!(
        "ply\nformat binary_little_endian 1.0\n\
         comment mesometry deviation map, lengths in micrometres, model frame\n\
         comment deviation: signed normal distance to the nominal surface, positive = material outside nominal\n\
         comment colours: RdYlBu diverging map over +-{range_um} um; grey = no face within the correspondence distance (deviation nan)\n\
         element vertex {n}\n\
         property double x\nproperty double y\nproperty double z\n\
         property double nx\nproperty double ny\nproperty double nz\n\
         property double deviation\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n\
         end_header\n"
    )
}

/// Writes `path` atomically. `cloud`, `deviations` and `colours` have one entry per point
/// (checked by the caller).
pub fn write(
    path: &Path,
    cloud: &PointCloud,
    deviations: &[Option<Correspondence>],
    colours: &[[u8; 3]],
    range_um: f64,
) -> Result<(), FormatError> {
    write_atomically(path, |w| {
        let io = |e| FormatError::io(path, e);
        w.write_all(header(cloud.len(), range_um).as_bytes()).map_err(io)?;
        let mut rec = [0u8; RECORD_BYTES];
        for (i, p) in cloud.points.iter().enumerate() {
            let (n, d) = match &deviations[i] {
                Some(c) => (c.normal, c.signed_distance),
                None => (cloud.normals.as_ref().map_or(Vector3::zeros(), |ns| ns[i]), f64::NAN),
            };
            for (k, v) in [p.x, p.y, p.z, n.x, n.y, n.z, d].iter().enumerate() {
                rec[8 * k..8 * k + 8].copy_from_slice(&v.to_le_bytes());
            }
            rec[56..59].copy_from_slice(&colours[i]);
            w.write_all(&rec).map_err(io)?;
        }
        Ok(())
    })
}
