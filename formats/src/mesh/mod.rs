//! Mesh model files: STL (ASCII and binary), Wavefront OBJ, glTF 2.0 (`.gltf` JSON and
//! `.glb` binary) — import with units and group names, export, and feature labels from a
//! sidecar JSON.
//!
//! A CAD system or another instrument hands a model over as triangles. [`read_mesh`] turns
//! such a file into a [`LabelledMesh`]: a [`TriMesh`] in micrometres whose `face_ids` are
//! the index of the triangle's *group* — an OBJ group or object, a glTF node (or its mesh's
//! name), an STL solid — and the group names. Units follow DESIGN.md: STL and OBJ carry
//! none and default to millimetres, glTF is metres by its specification;
//! [`MeshReadOptions::unit_scale`] overrides either. Vertices the file repeats (STL has
//! no sharing at all; glTF primitives and nodes each carry their own) are welded *exactly*
//! — equal coordinates only, nothing moves — so a closed surface reads as a closed mesh
//! ([`TriMesh::check_closed`]). Triangles are never dropped or reordered: triangle `t` of
//! the result is the file's `t`-th triangle (OBJ polygons fan-triangulated in order; glTF
//! in scene order, node by node, primitive by primitive), which is what the triangle
//! ranges of a feature-label sidecar ([`read_feature_labels`]) refer to.
//!
//! Every reader treats the file as hostile: errors are [`FormatError`]s naming the file
//! and the line (OBJ, ASCII STL), the JSON line and column (glTF) or the byte offset
//! (binary STL, GLB); nothing is allocated from a count a header claims before the file's
//! size is checked to hold it (a binary STL's triangle count against `84 + 50·n` bytes, a
//! glTF accessor's `count × stride` against its buffer view and buffer).
//!
//! Writers ([`write_mesh`], [`write_model_mesh`]) are atomic. STL and glTF store `f32`:
//! a coordinate `x` (file units) comes back as `f32(x)`, within `|x|·2⁻²⁴` (half an ulp);
//! OBJ is written with the shortest decimal that round-trips an `f64`, so it comes back to
//! the last bit of the file-unit value (one rounding of the unit scaling, ≤ 1 ulp, on top).
//!
//! Implementation: the binary STL writer is `stl_io`'s; the STL and OBJ readers are this
//! module's own (neither `stl_io` nor `tobj` reports where in the file an error is, and
//! `stl_io` takes a binary STL whose header begins with `solid` for ASCII); glTF
//! documents are parsed and validated by the `gltf` crate, and buffers, accessors and
//! the node hierarchy are read here, with the bounds checks above.
//!
//! # Example
//! ```
//! use mesometry_core::{Point3, TriMesh};
//! use mesometry_formats::mesh::{read_mesh, write_mesh, MeshReadOptions};
//! let dir = tempfile::tempdir().unwrap();
//! // A tetrahedron (µm), written as OBJ in millimetres and read back.
//! let m = TriMesh {
//!     vertices: vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1000.0, 0.0, 0.0),
//!                    Point3::new(0.0, 1000.0, 0.0), Point3::new(0.0, 0.0, 1000.0)],
//!     triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
//!     face_ids: vec![0, 0, 1, 1],
//! };
//! let p = dir.path().join("tet.obj");
//! write_mesh(&p, &m, &["base".into(), "top".into()], 1000.0).unwrap();
//! let r = read_mesh(&p, &MeshReadOptions::default()).unwrap();
//! assert_eq!(r.unit_scale, 1000.0);
//! assert_eq!(r.groups, ["base", "top"]);
//! assert_eq!(r.mesh.face_ids, m.face_ids);
//! assert!((r.mesh.volume() - 1e9 / 6.0).abs() < 1e-3);
//! assert!(r.mesh.check_closed().is_closed_and_oriented());
//! ```
use crate::error::{FormatError, Position, Result};
use mesometry_core::{Model, Point3, TriMesh};
use std::collections::HashMap;
use std::path::Path;

mod gltf;
mod labels;
mod obj;
mod stl;

pub use labels::{read_feature_labels, FeatureLabels};

/// Micrometres per millimetre: the default unit of STL and OBJ files.
pub const MM: f64 = 1e3;
/// Micrometres per metre: the unit of glTF files, by the glTF 2.0 specification.
pub const METRE: f64 = 1e6;

/// Options for [`read_mesh`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MeshReadOptions {
    /// Micrometres per file unit. `None`: the format's default — STL and OBJ millimetres
    /// (1000), glTF metres (10⁶, by its specification).
    pub unit_scale: Option<f64>,
}

/// A mesh read from a file, with the names of its groups.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledMesh {
    /// The triangles, in micrometres; `face_ids[t]` is the index in [`groups`](Self::groups)
    /// of the group triangle `t` belongs to.
    pub mesh: TriMesh,
    /// Group names: OBJ groups/objects, glTF node names (the mesh's name, or `node N`, when
    /// the node has none), STL solid names (a binary STL: the file stem). Only groups that
    /// hold triangles are listed, in order of first appearance.
    pub groups: Vec<String>,
    /// The micrometres per file unit that were applied.
    pub unit_scale: f64,
}

/// The mesh file formats, from the extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum MeshFormat {
    Stl,
    Obj,
    Gltf,
    Glb,
}

fn format_of(path: &Path) -> Result<MeshFormat> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("stl") => Ok(MeshFormat::Stl),
        Some("obj") => Ok(MeshFormat::Obj),
        Some("gltf") => Ok(MeshFormat::Gltf),
        Some("glb") => Ok(MeshFormat::Glb),
        other => Err(FormatError::UnknownFormat {
            path: path.to_owned(),
            detail: match other {
                Some(e) => {
                    format!("extension '.{e}' is not a mesh format (use .stl, .obj, .gltf or .glb)")
                }
                None => "no file extension (use .stl, .obj, .gltf or .glb)".into(),
            },
        }),
    }
}

/// Reads a mesh model file — `.stl` (ASCII or binary), `.obj`, `.gltf` or `.glb`, chosen
/// by the extension — into micrometres, with one group per OBJ group/object, glTF node or
/// STL solid. See the [module documentation](self) for units, welding and positions in
/// errors.
pub fn read_mesh(path: &Path, opts: &MeshReadOptions) -> Result<LabelledMesh> {
    let format = format_of(path)?;
    let scale = opts.unit_scale.unwrap_or(match format {
        MeshFormat::Stl | MeshFormat::Obj => MM,
        MeshFormat::Gltf | MeshFormat::Glb => METRE,
    });
    crate::check_scale(scale, path)?;
    let data = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse_mesh_bytes(&data, path, opts)
}

/// [`read_mesh`] on bytes already in memory (for fuzzing and for callers that have the
/// file's content): `path` gives the format by its extension, names the file in errors,
/// and is where a `.gltf`'s external buffers are looked for.
pub fn parse_mesh_bytes(data: &[u8], path: &Path, opts: &MeshReadOptions) -> Result<LabelledMesh> {
    let format = format_of(path)?;
    let scale = opts.unit_scale.unwrap_or(match format {
        MeshFormat::Stl | MeshFormat::Obj => MM,
        MeshFormat::Gltf | MeshFormat::Glb => METRE,
    });
    crate::check_scale(scale, path)?;
    if data.is_empty() {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    let raw = match format {
        MeshFormat::Stl => stl::parse_stl(data, path)?,
        MeshFormat::Obj => obj::parse_obj(data, path)?,
        MeshFormat::Gltf | MeshFormat::Glb => gltf::parse_gltf(data, path)?,
    };
    raw.finish(scale, path)
}

/// What a parser hands back: triangle soup or indexed triangles in file units (f64; a
/// glTF node transform already applied), with group names.
#[derive(Debug, Default)]
pub(crate) struct RawMesh {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub group_of_triangle: Vec<u32>,
    pub groups: Vec<String>,
}

impl RawMesh {
    /// Index of group `name`, created when new.
    pub(crate) fn group(&mut self, name: &str) -> u32 {
        match self.groups.iter().position(|g| g == name) {
            Some(i) => i as u32,
            None => {
                self.groups.push(name.to_owned());
                (self.groups.len() - 1) as u32
            }
        }
    }

    /// Welds exactly equal vertices, drops unused ones, scales to µm, checks finiteness.
    fn finish(self, scale: f64, path: &Path) -> Result<LabelledMesh> {
        if self.triangles.is_empty() {
            return Err(FormatError::Empty {
                path: path.to_owned(),
            });
        }
        // Groups in order of first use by a triangle; unused groups disappear.
        let mut group_map = vec![u32::MAX; self.groups.len()];
        let mut groups = Vec::new();
        let mut face_ids = Vec::with_capacity(self.triangles.len());
        for &g in &self.group_of_triangle {
            let slot = &mut group_map[g as usize];
            if *slot == u32::MAX {
                *slot = groups.len() as u32;
                groups.push(self.groups[g as usize].clone());
            }
            face_ids.push(*slot);
        }
        // Exact weld: key = bit pattern (−0 folded into +0).
        let key = |v: &[f64; 3]| v.map(|c| (c + 0.0).to_bits());
        let mut index: HashMap<[u64; 3], u32> = HashMap::new();
        let mut remap = vec![u32::MAX; self.vertices.len()];
        let mut vertices: Vec<Point3> = Vec::new();
        let mut triangles = Vec::with_capacity(self.triangles.len());
        for tri in &self.triangles {
            let mut out = [0u32; 3];
            for (k, &i) in tri.iter().enumerate() {
                let i = i as usize;
                if remap[i] == u32::MAX {
                    let v = &self.vertices[i];
                    let next = vertices.len() as u32;
                    let j = *index.entry(key(v)).or_insert(next);
                    if j == next {
                        let p = Point3::new(v[0] * scale, v[1] * scale, v[2] * scale);
                        if !p.iter().all(|c| c.is_finite()) {
                            return Err(FormatError::NonFinite {
                                path: path.to_owned(),
                                at: Position::Unknown,
                                found: format!("vertex {:?} overflows when scaled by {scale}", v),
                            });
                        }
                        vertices.push(p);
                    }
                    remap[i] = j;
                }
                out[k] = remap[i];
            }
            triangles.push(out);
        }
        Ok(LabelledMesh {
            mesh: TriMesh {
                vertices,
                triangles,
                face_ids,
            },
            groups,
            unit_scale: scale,
        })
    }
}

/// Writes `mesh` (µm) to a mesh file chosen by the extension — `.stl` (binary), `.obj`,
/// `.gltf` (JSON with the buffer embedded as a data URI) or `.glb` — with coordinates
/// divided by `unit_scale` (µm per file unit: 1000 for millimetres, 10⁶ for metres, which
/// glTF's specification requires). `names[i]` names the group of the triangles whose
/// `face_ids` is `i` (`group i` when `names` is shorter): OBJ `g` lines, one glTF node and
/// mesh per group (in order of first appearance, each group's triangles in mesh order),
/// and nothing in a binary STL (one solid). Atomic: a failed write leaves nothing.
pub fn write_mesh(path: &Path, mesh: &TriMesh, names: &[String], unit_scale: f64) -> Result<()> {
    let format = format_of(path)?;
    crate::check_scale(unit_scale, path)?;
    let unwritable = |detail: String| FormatError::Unwritable {
        path: path.to_owned(),
        detail,
    };
    if mesh.face_ids.len() != mesh.triangles.len() {
        return Err(unwritable(format!(
            "{} triangles but {} face ids",
            mesh.triangles.len(),
            mesh.face_ids.len()
        )));
    }
    if let Some(t) = mesh
        .triangles
        .iter()
        .position(|t| t.iter().any(|&i| i as usize >= mesh.vertices.len()))
    {
        return Err(unwritable(format!(
            "triangle {t} refers to a vertex beyond the {} vertices",
            mesh.vertices.len()
        )));
    }
    if let Some(i) = mesh
        .vertices
        .iter()
        .position(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(unwritable(format!("vertex {i} is not finite")));
    }
    if mesh.triangles.is_empty() {
        return Err(unwritable("the mesh has no triangles".into()));
    }
    let name_of = |id: u32| {
        names
            .get(id as usize)
            .cloned()
            .unwrap_or_else(|| format!("group {id}"))
    };
    match format {
        MeshFormat::Stl => stl::write_stl(path, mesh, unit_scale),
        MeshFormat::Obj => obj::write_obj(path, mesh, &name_of, unit_scale),
        MeshFormat::Gltf => gltf::write_gltf(path, mesh, &name_of, unit_scale, false),
        MeshFormat::Glb => gltf::write_gltf(path, mesh, &name_of, unit_scale, true),
    }
}

/// Writes a model's tessellation as a mesh file (by extension, as [`write_mesh`]) with one
/// group per feature — OBJ groups, glTF nodes — named by the feature, plus a group
/// `unlabelled` for faces without a feature (only when there are some). STL and OBJ are
/// written in millimetres, glTF in metres.
pub fn write_model_mesh(path: &Path, model: &Model) -> Result<()> {
    let format = format_of(path)?;
    let nf = model.features.len() as u32;
    let mut names: Vec<String> = model.features.iter().map(|f| f.name.clone()).collect();
    let mut any_unlabelled = false;
    let mut face_ids = Vec::with_capacity(model.mesh.face_ids.len());
    for (t, &f) in model.mesh.face_ids.iter().enumerate() {
        let face = model
            .faces
            .get(f as usize)
            .ok_or_else(|| FormatError::Unwritable {
                path: path.to_owned(),
                detail: format!(
                    "triangle {t} refers to face {f} but the model has {} faces",
                    model.faces.len()
                ),
            })?;
        let id = match face.feature {
            Some(id) if id.0 < nf => id.0,
            _ => {
                any_unlabelled = true;
                nf
            }
        };
        face_ids.push(id);
    }
    if any_unlabelled {
        names.push("unlabelled".into());
    }
    let mesh = TriMesh {
        vertices: model.mesh.vertices.clone(),
        triangles: model.mesh.triangles.clone(),
        face_ids,
    };
    let scale = match format {
        MeshFormat::Stl | MeshFormat::Obj => MM,
        MeshFormat::Gltf | MeshFormat::Glb => METRE,
    };
    write_mesh(path, &mesh, &names, scale)
}
