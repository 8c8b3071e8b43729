//! STL: ASCII (`solid … endsolid`, several solids allowed, one group each) and binary
//! (80-byte header, `u32` count, 50 bytes per triangle). Binary is told from ASCII by
//! its size first — exactly `84 + 50·n` bytes with `n` the count at byte 80 — because
//! binary files whose header begins with `solid` exist in the wild; otherwise a file
//! beginning with `solid` is ASCII.
use super::RawMesh;
use crate::atomic::{wio, write_atomically};
use crate::error::{excerpt, FormatError, Position, Result};
use mesometry_core::TriMesh;
use std::path::Path;

pub(crate) fn parse_stl(data: &[u8], path: &Path) -> Result<RawMesh> {
    if data.len() >= 84 {
        let n = u32::from_le_bytes([data[80], data[81], data[82], data[83]]) as u64;
        if 84 + 50 * n == data.len() as u64 {
            return parse_binary(data, path);
        }
    }
    let start = data
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(data.len());
    let head = &data[start..data.len().min(start + 5)];
    if head.eq_ignore_ascii_case(b"solid") {
        parse_ascii(data, path)
    } else {
        parse_binary(data, path)
    }
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "stl".into())
}

fn parse_binary(data: &[u8], path: &Path) -> Result<RawMesh> {
    if data.len() < 84 {
        return Err(FormatError::Truncated {
            path: path.to_owned(),
            at: Position::Byte(data.len() as u64),
            detail: format!(
                "binary STL needs an 84-byte header and count, the file has {} bytes",
                data.len()
            ),
        });
    }
    let n = u32::from_le_bytes([data[80], data[81], data[82], data[83]]) as u64;
    let available = data.len() as u64 - 84;
    let needed = 50 * n;
    if needed > available {
        return Err(FormatError::HeaderClaimExceedsFile {
            path: path.to_owned(),
            at: Position::Byte(84),
            element: "triangle".into(),
            declared: n,
            needed_bytes: needed as u128,
            available_bytes: available,
        });
    }
    if needed < available {
        return Err(FormatError::Malformed {
            path: path.to_owned(),
            at: Position::Byte(84 + needed),
            detail: format!(
                "binary STL declares {n} triangles ({needed} bytes) but {} bytes more follow \
                 (not a binary STL, or an ASCII STL that does not begin with 'solid')",
                available - needed
            ),
        });
    }
    if n == 0 {
        return Err(FormatError::Empty {
            path: path.to_owned(),
        });
    }
    let n = n as usize;
    let mut raw = RawMesh {
        vertices: Vec::with_capacity(3 * n),
        ..Default::default()
    };
    let g = raw.group(&stem(path));
    for t in 0..n {
        let rec = 84 + 50 * t;
        for k in 0..3 {
            let mut v = [0f64; 3];
            for (c, vc) in v.iter_mut().enumerate() {
                let o = rec + 12 + 12 * k + 4 * c;
                let x = f32::from_le_bytes([data[o], data[o + 1], data[o + 2], data[o + 3]]);
                if !x.is_finite() {
                    return Err(FormatError::NonFinite {
                        path: path.to_owned(),
                        at: Position::Byte(o as u64),
                        found: format!("{x} (triangle {t}, vertex {k})"),
                    });
                }
                *vc = x as f64;
            }
            raw.vertices.push(v);
        }
        let b = (3 * t) as u32;
        raw.triangles.push([b, b + 1, b + 2]);
        raw.group_of_triangle.push(g);
    }
    Ok(raw)
}

/// The ASCII grammar, one keyword group per line (whitespace-separated tokens; keywords
/// case-insensitive): `solid [name]`, then per facet `facet normal nx ny nz`,
/// `outer loop`, three `vertex x y z`, `endloop`, `endfacet`; `endsolid [name]`. The
/// normal is ignored (orientation is the vertex order, as STL specifies).
fn parse_ascii(data: &[u8], path: &Path) -> Result<RawMesh> {
    let text = std::str::from_utf8(data).map_err(|e| {
        let line = data[..e.valid_up_to()].iter().filter(|&&b| b == b'\n').count() as u64 + 1;
        FormatError::Malformed {
            path: path.to_owned(),
            at: Position::Line(line),
            detail: "ASCII STL holds a byte that is not text (a binary STL whose size does not match its triangle count?)".into(),
        }
    })?;
    let mut raw = RawMesh::default();
    #[derive(PartialEq, Clone, Copy)]
    enum State {
        Outside,
        InSolid,
        Facet,
        Loop(u8),
        LoopDone,
        FacetDone,
    }
    let mut state = State::Outside;
    let mut group = 0u32;
    let mut nsolid = 0usize;
    let mut last_line = 0u64;
    let bad = |line: u64, detail: String| FormatError::Malformed {
        path: path.to_owned(),
        at: Position::Line(line),
        detail,
    };
    for (i, l) in text.lines().enumerate() {
        let ln = i as u64 + 1;
        let mut tok = l.split_whitespace();
        let Some(kw) = tok.next() else { continue };
        last_line = ln;
        let kw_l = kw.to_ascii_lowercase();
        let expect = |what: &str| {
            bad(
                ln,
                format!("expected {what}, found {:?}", excerpt(l.trim())),
            )
        };
        match (state, kw_l.as_str()) {
            (State::Outside, "solid") => {
                nsolid += 1;
                let name = l.trim_start()[kw.len()..].trim();
                let name = if name.is_empty() {
                    format!("solid {nsolid}")
                } else {
                    name.to_owned()
                };
                group = raw.group(&name);
                state = State::InSolid;
            }
            (State::Outside, _) => return Err(expect("'solid'")),
            (State::InSolid, "facet") => {
                if tok.next().map(|t| t.eq_ignore_ascii_case("normal")) != Some(true) {
                    return Err(expect("'facet normal nx ny nz'"));
                }
                numbers(&mut tok, ln, path, l)?; // validated, not used
                state = State::Facet;
            }
            (State::InSolid, "endsolid") => state = State::Outside,
            (State::InSolid, _) => return Err(expect("'facet' or 'endsolid'")),
            (State::Facet, "outer") => {
                if tok.next().map(|t| t.eq_ignore_ascii_case("loop")) != Some(true)
                    || tok.next().is_some()
                {
                    return Err(expect("'outer loop'"));
                }
                state = State::Loop(0);
            }
            (State::Facet, _) => return Err(expect("'outer loop'")),
            (State::Loop(k), "vertex") => {
                let v = numbers(&mut tok, ln, path, l)?;
                raw.vertices.push(v);
                state = if k == 2 {
                    State::LoopDone
                } else {
                    State::Loop(k + 1)
                };
            }
            (State::Loop(k), _) => {
                return Err(expect(&format!("'vertex x y z' (vertex {} of 3)", k + 1)));
            }
            (State::LoopDone, "endloop") => state = State::FacetDone,
            (State::LoopDone, _) => {
                return Err(expect("'endloop' (a facet has exactly 3 vertices)"))
            }
            (State::FacetDone, "endfacet") => {
                let b = raw.vertices.len() as u32 - 3;
                raw.triangles.push([b, b + 1, b + 2]);
                raw.group_of_triangle.push(group);
                state = State::InSolid;
            }
            (State::FacetDone, _) => return Err(expect("'endfacet'")),
        }
    }
    if state != State::Outside {
        return Err(FormatError::Truncated {
            path: path.to_owned(),
            at: Position::Line(last_line),
            detail: "ASCII STL ends inside a solid (no 'endsolid')".into(),
        });
    }
    Ok(raw)
}

fn numbers<'a>(
    tok: &mut impl Iterator<Item = &'a str>,
    ln: u64,
    path: &Path,
    line: &str,
) -> Result<[f64; 3]> {
    let mut v = [0f64; 3];
    let mut n = 0;
    for t in tok {
        if n == 3 {
            return Err(FormatError::FieldCount {
                path: path.to_owned(),
                at: Position::Line(ln),
                expected: "3".into(),
                found: 4,
            });
        }
        let x: f64 = t.parse().map_err(|_| FormatError::NotANumber {
            path: path.to_owned(),
            at: Position::Line(ln),
            found: excerpt(t),
        })?;
        if !x.is_finite() {
            return Err(FormatError::NonFinite {
                path: path.to_owned(),
                at: Position::Line(ln),
                found: excerpt(line.trim()),
            });
        }
        v[n] = x;
        n += 1;
    }
    if n < 3 {
        return Err(FormatError::FieldCount {
            path: path.to_owned(),
            at: Position::Line(ln),
            expected: "3".into(),
            found: n,
        });
    }
    Ok(v)
}

/// Binary STL through `stl_io`'s writer, coordinates divided by `scale` and rounded to
/// `f32`; the facet normal is the unit normal of the rounded triangle (zero when it is
/// degenerate). Refuses a coordinate beyond `f32`'s range.
pub(crate) fn write_stl(path: &Path, mesh: &TriMesh, scale: f64) -> Result<()> {
    if mesh.triangles.len() > u32::MAX as usize {
        return Err(FormatError::Unwritable {
            path: path.to_owned(),
            detail: format!(
                "{} triangles exceed binary STL's u32 count",
                mesh.triangles.len()
            ),
        });
    }
    let mut tris = Vec::with_capacity(mesh.triangles.len());
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let mut vs = [stl_io::Vertex::new([0.0; 3]); 3];
        for (k, &i) in tri.iter().enumerate() {
            let p = mesh.vertices[i as usize];
            let c = [p.x / scale, p.y / scale, p.z / scale];
            if c.iter().any(|x| x.abs() > f32::MAX as f64) {
                return Err(FormatError::Unwritable {
                    path: path.to_owned(),
                    detail: format!("vertex {i} of triangle {t} is beyond float32's range"),
                });
            }
            vs[k] = stl_io::Vertex::new(c.map(|x| x as f32));
        }
        let a = nalgebra::Vector3::from(vs[0].0.map(|x| x as f64));
        let b = nalgebra::Vector3::from(vs[1].0.map(|x| x as f64));
        let c = nalgebra::Vector3::from(vs[2].0.map(|x| x as f64));
        let n = (b - a).cross(&(c - a));
        let n = if n.norm() > 0.0 { n / n.norm() } else { n };
        tris.push(stl_io::Triangle {
            normal: stl_io::Normal::new([n.x as f32, n.y as f32, n.z as f32]),
            vertices: vs,
        });
    }
    write_atomically(path, |w| {
        stl_io::write_stl(w, tris.iter()).map_err(wio(path))
    })
}
