//! Feature labels for a mesh model, from a sidecar JSON file:
//!
//! ```json
//! {"features": [
//!   {"name": "bore", "triangles": [[0, 99], [200, 250]]},
//!   {"name": "top",  "groups": ["top"]}
//! ]}
//! ```
//!
//! A feature takes the triangles of inclusive index ranges `[first, last]` (the file's
//! triangle order, as [`read_mesh`](super::read_mesh) keeps it) and/or of named groups
//! (OBJ groups/objects, glTF node names, STL solid names). A triangle claimed by two
//! features, a range past the mesh's end, an unknown group or a repeated feature name is an
//! error, not a guess.
use super::LabelledMesh;
use crate::error::{FormatError, Position, Result};
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct Sidecar {
    features: Vec<FeatureSpec>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct FeatureSpec {
    name: String,
    #[serde(default)]
    triangles: Vec<[u64; 2]>,
    #[serde(default)]
    groups: Vec<String>,
}

/// Feature labels read by [`read_feature_labels`]: named features, each a set of
/// triangle ranges and mesh groups.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureLabels {
    path: PathBuf,
    names: Vec<String>,
    specs: Vec<FeatureSpec>,
}

/// Reads a feature-label sidecar JSON (format in the [module docs](self)). Syntax errors
/// give the JSON line and column.
///
/// # Example
/// ```
/// use mesometry_core::{Point3, TriMesh};
/// use mesometry_formats::mesh::{read_feature_labels, LabelledMesh};
/// let dir = tempfile::tempdir().unwrap();
/// let p = dir.path().join("labels.json");
/// std::fs::write(&p, r#"{"features": [{"name": "bore", "triangles": [[1, 2]]},
///                                     {"name": "top", "groups": ["lid"]}]}"#).unwrap();
/// let labels = read_feature_labels(&p).unwrap();
/// let v = vec![Point3::origin(); 3];
/// let mesh = LabelledMesh {
///     mesh: TriMesh { vertices: v, triangles: vec![[0, 1, 2]; 4], face_ids: vec![0, 0, 0, 1] },
///     groups: vec!["body".into(), "lid".into()],
///     unit_scale: 1000.0,
/// };
/// assert_eq!(labels.names(), ["bore", "top"]);
/// assert_eq!(labels.triangle_features(&mesh).unwrap(), [None, Some(0), Some(0), Some(1)]);
/// ```
pub fn read_feature_labels(path: &Path) -> Result<FeatureLabels> {
    let data = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    if data.iter().all(|b| b.is_ascii_whitespace()) {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    let sidecar: Sidecar = serde_json::from_slice(&data).map_err(|e| {
        let at = Position::LineColumn {
            line: e.line() as u64,
            column: e.column() as u64,
        };
        if e.is_eof() {
            FormatError::Truncated {
                path: path.to_owned(),
                at,
                detail: format!("feature labels: {e}"),
            }
        } else {
            FormatError::Malformed {
                path: path.to_owned(),
                at,
                detail: format!("feature labels: {e}"),
            }
        }
    })?;
    let mut names: Vec<String> = Vec::new();
    for f in &sidecar.features {
        let bad = |d: String| FormatError::Malformed {
            path: path.to_owned(),
            at: Position::Unknown,
            detail: d,
        };
        if f.name.trim().is_empty() {
            return Err(bad("a feature has an empty name".into()));
        }
        if names.contains(&f.name) {
            return Err(bad(format!("feature name '{}' is used twice", f.name)));
        }
        if f.triangles.is_empty() && f.groups.is_empty() {
            return Err(bad(format!(
                "feature '{}' names neither triangles nor groups",
                f.name
            )));
        }
        if let Some(r) = f.triangles.iter().find(|r| r[0] > r[1]) {
            return Err(bad(format!(
                "feature '{}': triangle range [{}, {}] is reversed",
                f.name, r[0], r[1]
            )));
        }
        names.push(f.name.clone());
    }
    Ok(FeatureLabels {
        path: path.to_owned(),
        names,
        specs: sidecar.features,
    })
}

impl FeatureLabels {
    /// The feature names, in file order; [`triangle_features`](Self::triangle_features)
    /// values index this.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The feature of each triangle of `mesh` (an index into [`names`](Self::names)),
    /// `None` for unlabelled triangles. Errors (naming the sidecar file) when a range
    /// passes the mesh's last triangle, a group is not in `mesh.groups`, or two features
    /// claim one triangle.
    pub fn triangle_features(&self, mesh: &LabelledMesh) -> Result<Vec<Option<u32>>> {
        let n = mesh.mesh.triangles.len();
        let bad = |d: String| FormatError::Malformed {
            path: self.path.clone(),
            at: Position::Unknown,
            detail: d,
        };
        let mut out: Vec<Option<u32>> = vec![None; n];
        for (fi, f) in self.specs.iter().enumerate() {
            let claim = |t: usize, out: &mut Vec<Option<u32>>| -> Result<()> {
                match out[t] {
                    Some(other) if other as usize != fi => Err(bad(format!(
                        "triangle {t} is claimed by features '{}' and '{}'",
                        self.names[other as usize], f.name
                    ))),
                    _ => {
                        out[t] = Some(fi as u32);
                        Ok(())
                    }
                }
            };
            for r in &f.triangles {
                if r[1] >= n as u64 {
                    return Err(bad(format!(
                        "feature '{}': triangle range [{}, {}] passes the mesh's last triangle ({} triangles)",
                        f.name, r[0], r[1], n
                    )));
                }
                for t in r[0] as usize..=r[1] as usize {
                    claim(t, &mut out)?;
                }
            }
            for g in &f.groups {
                let gi = mesh.groups.iter().position(|x| x == g).ok_or_else(|| {
                    bad(format!(
                        "feature '{}': the mesh has no group '{g}' (groups: {:?})",
                        f.name, mesh.groups
                    ))
                })? as u32;
                for t in 0..n {
                    if mesh.mesh.face_ids.get(t) == Some(&gi) {
                        claim(t, &mut out)?;
                    }
                }
            }
        }
        Ok(out)
    }
}
