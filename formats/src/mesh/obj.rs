//! Wavefront OBJ: `v x y z [w | r g b]` vertices, `f` faces with `v`, `v/vt`, `v//vn` or
//! `v/vt/vn` references (1-based, negative = relative to the end), polygons
//! fan-triangulated from their first vertex (exact for convex planar polygons, which is
//! what CAD exporters write), `o` and `g` naming the group of the faces that follow (the
//! rest of the line is the name). Other statements (`vn`, `vt`, `usemtl`, `mtllib`, `s`,
//! `l`, `p`, curves) do not describe the triangle surface and are skipped.
use super::RawMesh;
use crate::atomic::{wio, write_atomically};
use crate::error::{excerpt, FormatError, Position, Result};
use mesometry_core::TriMesh;
use std::io::Write;
use std::path::Path;

pub(crate) fn parse_obj(data: &[u8], path: &Path) -> Result<RawMesh> {
    let mut raw = RawMesh::default();
    let mut group: Option<u32> = None;
    let mut poly: Vec<u32> = Vec::new();
    let at = |ln: usize| Position::Line(ln as u64 + 1);
    for (ln, line) in data.split(|&b| b == b'\n').enumerate() {
        let line = std::str::from_utf8(line).map_err(|_| FormatError::Malformed {
            path: path.to_owned(),
            at: at(ln),
            detail: "line is not UTF-8 text (not an OBJ file?)".into(),
        })?;
        let line = line.split('#').next().unwrap_or("");
        let mut tok = line.split_whitespace();
        let Some(kw) = tok.next() else { continue };
        match kw {
            "v" => {
                let fields: Vec<&str> = tok.collect();
                if fields.len() < 3 {
                    return Err(FormatError::FieldCount {
                        path: path.to_owned(),
                        at: at(ln),
                        expected: "3 or more".into(),
                        found: fields.len(),
                    });
                }
                let mut v = [0f64; 3];
                for (c, f) in v.iter_mut().zip(&fields) {
                    *c = f.parse().map_err(|_| FormatError::NotANumber {
                        path: path.to_owned(),
                        at: at(ln),
                        found: excerpt(f),
                    })?;
                    if !c.is_finite() {
                        return Err(FormatError::NonFinite {
                            path: path.to_owned(),
                            at: at(ln),
                            found: excerpt(line.trim()),
                        });
                    }
                }
                raw.vertices.push(v);
            }
            "f" => {
                poly.clear();
                let nv = raw.vertices.len() as i64;
                for t in tok {
                    let first = t.split('/').next().unwrap_or("");
                    let i: i64 = first.parse().map_err(|_| FormatError::NotANumber {
                        path: path.to_owned(),
                        at: at(ln),
                        found: excerpt(t),
                    })?;
                    let idx = if i > 0 { i - 1 } else { nv + i };
                    if i == 0 || idx < 0 || idx >= nv {
                        return Err(FormatError::Malformed {
                            path: path.to_owned(),
                            at: at(ln),
                            detail: format!(
                                "face refers to vertex {i}, but {nv} vertices are defined so far"
                            ),
                        });
                    }
                    poly.push(idx as u32);
                }
                if poly.len() < 3 {
                    return Err(FormatError::FieldCount {
                        path: path.to_owned(),
                        at: at(ln),
                        expected: "3 or more".into(),
                        found: poly.len(),
                    });
                }
                let g = match group {
                    Some(g) => g,
                    None => {
                        let g = raw.group("default");
                        group = Some(g);
                        g
                    }
                };
                for k in 1..poly.len() - 1 {
                    raw.triangles.push([poly[0], poly[k], poly[k + 1]]);
                    raw.group_of_triangle.push(g);
                }
            }
            "o" | "g" => {
                let name = line.trim_start()[kw.len()..].trim();
                let name = if name.is_empty() { "default" } else { name };
                group = Some(raw.group(name));
            }
            _ => {}
        }
    }
    Ok(raw)
}

/// Vertices once each, then the triangles in mesh order, a `g` line wherever the group
/// changes. Coordinates are the shortest decimals that round-trip `f64` (Rust's `{}`).
pub(crate) fn write_obj(
    path: &Path,
    mesh: &TriMesh,
    name_of: &dyn Fn(u32) -> String,
    scale: f64,
) -> Result<()> {
    for &id in &mesh.face_ids {
        let n = name_of(id);
        if n.chars().any(|c| c.is_control() || c == '#') || n.trim().is_empty() || n.trim() != n {
            return Err(FormatError::Unwritable {
                path: path.to_owned(),
                detail: format!("group name {n:?} cannot be an OBJ group name (empty, padded, or with a control character or #)"),
            });
        }
    }
    write_atomically(path, |w| {
        let e = wio(path);
        writeln!(w, "# written by mesometry; units: {} µm per unit", scale).map_err(&e)?;
        for p in &mesh.vertices {
            writeln!(w, "v {} {} {}", p.x / scale, p.y / scale, p.z / scale).map_err(&e)?;
        }
        let mut current = None;
        for (t, &id) in mesh.triangles.iter().zip(&mesh.face_ids) {
            if current != Some(id) {
                writeln!(w, "g {}", name_of(id)).map_err(&e)?;
                current = Some(id);
            }
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1).map_err(&e)?;
        }
        Ok(())
    })
}
