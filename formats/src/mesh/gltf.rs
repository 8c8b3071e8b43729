//! glTF 2.0: `.gltf` (JSON; buffers as data URIs or files beside it) and `.glb` (binary
//! container, the buffer in its `BIN` chunk). The document is parsed and validated by the
//! `gltf` crate; buffers, accessors and the node hierarchy are read here. Every mesh
//! instance of the scene (the default scene, else the first, else every root node) is
//! placed by its node's world transform — the product of the matrix or
//! translation·rotation·scale of each node from the root, in `f64` — and a transform
//! with a negative determinant has its triangles' winding reversed, as the
//! specification says. Only primitives of mode TRIANGLES are read; another mode, sparse
//! accessors, non-`float` positions and external `http:` URIs are refused by name.
use super::RawMesh;
use crate::atomic::{wio, write_atomically};
use crate::error::{FormatError, Position, Result};
use ::gltf::accessor::{DataType, Dimensions};
use ::gltf::buffer::Source;
use ::gltf::mesh::Mode;
use mesometry_core::TriMesh;
use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3};
use std::borrow::Cow;
use std::io::Write;
use std::path::Path;

fn malformed(path: &Path, at: Position, detail: String) -> FormatError {
    FormatError::Malformed {
        path: path.to_owned(),
        at,
        detail,
    }
}

fn gltf_error(e: ::gltf::Error, path: &Path) -> FormatError {
    match e {
        ::gltf::Error::Deserialize(j) => {
            let at = Position::LineColumn {
                line: j.line() as u64,
                column: j.column() as u64,
            };
            if j.is_eof() {
                FormatError::Truncated {
                    path: path.to_owned(),
                    at,
                    detail: format!("glTF JSON: {j}"),
                }
            } else {
                malformed(path, at, format!("glTF JSON: {j}"))
            }
        }
        ::gltf::Error::Binary(b) => match b {
            ::gltf::binary::Error::Length {
                length,
                length_read,
            } => FormatError::Truncated {
                path: path.to_owned(),
                at: Position::Byte(length_read as u64),
                detail: format!("GLB header declares {length} bytes, the file has {length_read}"),
            },
            ::gltf::binary::Error::ChunkLength {
                ty,
                length,
                length_read,
            } => FormatError::Truncated {
                path: path.to_owned(),
                at: Position::Unknown,
                detail: format!(
                    "GLB {ty:?} chunk declares {length} bytes, only {length_read} follow"
                ),
            },
            other => malformed(path, Position::Byte(0), format!("GLB container: {other}")),
        },
        ::gltf::Error::Validation(v) => {
            let list: Vec<String> = v
                .iter()
                .take(4)
                .map(|(p, e)| format!("{}: {e}", p.as_str()))
                .collect();
            malformed(
                path,
                Position::Unknown,
                format!("invalid glTF document: {}", list.join("; ")),
            )
        }
        other => malformed(path, Position::Unknown, format!("glTF: {other}")),
    }
}

fn base64_decode(s: &str) -> Option<Vec<u8>> {
    let val = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            _ => return None,
        } as u32)
    };
    let bytes: Vec<u8> = s.bytes().filter(|b| !b.is_ascii_whitespace()).collect();
    let body = bytes
        .strip_suffix(b"==")
        .or_else(|| bytes.strip_suffix(b"="))
        .unwrap_or(&bytes);
    let mut out = Vec::with_capacity(body.len() * 3 / 4 + 3);
    for chunk in body.chunks(4) {
        let mut acc = 0u32;
        for &c in chunk {
            acc = (acc << 6) | val(c)?;
        }
        match chunk.len() {
            4 => out.extend_from_slice(&[(acc >> 16) as u8, (acc >> 8) as u8, acc as u8]),
            3 => out.extend_from_slice(&[(acc >> 10) as u8, (acc >> 2) as u8]),
            2 => out.push((acc >> 4) as u8),
            _ => return None,
        }
    }
    Some(out)
}

fn base64_encode(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k)) as usize & 63] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let h = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(h, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// A buffer's bytes, and the file offset of its first byte when it is a GLB's `BIN`
/// chunk (for byte positions in messages).
struct Buffer<'a> {
    bytes: Cow<'a, [u8]>,
    file_offset: Option<u64>,
}

fn load_buffers<'a>(
    doc: &::gltf::Document,
    blob: Option<&'a [u8]>,
    bin_offset: Option<u64>,
    path: &Path,
) -> Result<Vec<Buffer<'a>>> {
    let mut out = Vec::new();
    for b in doc.buffers() {
        let i = b.index();
        let (bytes, file_offset): (Cow<[u8]>, _) = match b.source() {
            Source::Bin => (
                Cow::Borrowed(blob.ok_or_else(|| {
                    malformed(
                        path,
                        Position::Unknown,
                        format!("buffer {i} is the GLB binary chunk, but the file has none"),
                    )
                })?),
                bin_offset,
            ),
            Source::Uri(uri) => {
                if let Some(rest) = uri.strip_prefix("data:") {
                    let (_, data) = rest.split_once(";base64,").ok_or_else(|| {
                        malformed(
                            path,
                            Position::Unknown,
                            format!("buffer {i}: data URI is not base64"),
                        )
                    })?;
                    let d = base64_decode(data).ok_or_else(|| {
                        malformed(
                            path,
                            Position::Unknown,
                            format!("buffer {i}: invalid base64 in data URI"),
                        )
                    })?;
                    (Cow::Owned(d), None)
                } else if uri.contains("://") || uri.starts_with('/') || uri.contains('\\') {
                    return Err(FormatError::UnknownFormat {
                        path: path.to_owned(),
                        detail: format!("buffer {i} refers to {uri:?}; only data URIs and files relative to the glTF file are read"),
                    });
                } else {
                    let rel = percent_decode(uri).ok_or_else(|| {
                        malformed(
                            path,
                            Position::Unknown,
                            format!("buffer {i}: bad URI {uri:?}"),
                        )
                    })?;
                    let p = path.parent().unwrap_or(Path::new("")).join(rel);
                    let d = std::fs::read(&p).map_err(|e| {
                        FormatError::io(
                            path,
                            std::io::Error::new(
                                e.kind(),
                                format!("buffer {i} file {}: {e}", p.display()),
                            ),
                        )
                    })?;
                    (Cow::Owned(d), None)
                }
            }
        };
        if bytes.len() < b.length() {
            return Err(FormatError::Truncated {
                path: path.to_owned(),
                at: file_offset
                    .map(|o| Position::Byte(o + bytes.len() as u64))
                    .unwrap_or(Position::Unknown),
                detail: format!(
                    "buffer {i} declares {} bytes but holds {}",
                    b.length(),
                    bytes.len()
                ),
            });
        }
        out.push(Buffer { bytes, file_offset });
    }
    Ok(out)
}

/// Where an accessor's elements are: `(buffer bytes, start, stride, element size, file
/// offset of the first element when the buffer is a GLB chunk)`.
type AccessorBytes<'b> = (&'b [u8], usize, usize, usize, Option<u64>);

/// The bytes of an accessor's elements: (data, start, stride, element size), after checking
/// that `count` elements at that stride fit in the buffer view and the view in its buffer.
fn accessor_bytes<'b>(
    acc: &::gltf::Accessor,
    buffers: &'b [Buffer],
    path: &Path,
    what: &str,
) -> Result<AccessorBytes<'b>> {
    let ai = acc.index();
    if acc.sparse().is_some() {
        return Err(FormatError::UnknownFormat {
            path: path.to_owned(),
            detail: format!("{what} accessor {ai} is sparse; sparse accessors are not supported"),
        });
    }
    let view = acc.view().ok_or_else(|| {
        malformed(
            path,
            Position::Unknown,
            format!("{what} accessor {ai} has no buffer view"),
        )
    })?;
    let buf = &buffers[view.buffer().index()];
    let comp = match acc.data_type() {
        DataType::I8 | DataType::U8 => 1,
        DataType::I16 | DataType::U16 => 2,
        DataType::U32 | DataType::F32 => 4,
    };
    let elem = comp * acc.dimensions().multiplicity();
    let stride = view.stride().unwrap_or(elem);
    let vi = view.index();
    if stride < elem {
        return Err(malformed(
            path,
            Position::Unknown,
            format!("buffer view {vi}: byte stride {stride} < element size {elem}"),
        ));
    }
    // A claim of the view (or the accessor in it) beyond what holds it, placed at the
    // view's first byte in the file when the buffer is the GLB's own.
    let exceeds = |element: String, declared: u64, needed_bytes: u128, available_bytes: u64| {
        FormatError::HeaderClaimExceedsFile {
            path: path.to_owned(),
            at: buf
                .file_offset
                .map(|o| Position::Byte(o + view.offset() as u64))
                .unwrap_or(Position::Unknown),
            element,
            declared,
            needed_bytes,
            available_bytes,
        }
    };
    let view_end = view.offset() as u128 + view.length() as u128;
    if view_end > buf.bytes.len() as u128 {
        return Err(exceeds(
            format!("buffer view {vi} byte"),
            view.length() as u64,
            view_end,
            buf.bytes.len() as u64,
        ));
    }
    let n = acc.count() as u128;
    let need = if n == 0 {
        0
    } else {
        (n - 1) * stride as u128 + elem as u128
    } + acc.offset() as u128;
    if need > view.length() as u128 {
        return Err(exceeds(
            format!("{what} accessor {ai} element"),
            acc.count() as u64,
            need,
            view.length() as u64,
        ));
    }
    let start = view.offset() + acc.offset();
    Ok((
        &buf.bytes[..],
        start,
        stride,
        elem,
        buf.file_offset.map(|o| o + start as u64),
    ))
}

fn node_matrix(t: ::gltf::scene::Transform, path: &Path, node: usize) -> Result<Matrix4<f64>> {
    let m = match t {
        ::gltf::scene::Transform::Matrix { matrix } => {
            // Column-major: matrix[col][row].
            Matrix4::from_fn(|r, c| matrix[c][r] as f64)
        }
        ::gltf::scene::Transform::Decomposed {
            translation: t,
            rotation: q,
            scale: s,
        } => {
            let q = Quaternion::new(q[3] as f64, q[0] as f64, q[1] as f64, q[2] as f64);
            if q.norm().is_nan() || q.norm() <= 0.0 {
                return Err(malformed(
                    path,
                    Position::Unknown,
                    format!("node {node}: zero rotation quaternion"),
                ));
            }
            let r = UnitQuaternion::from_quaternion(q).to_homogeneous();
            let tm = Matrix4::new_translation(&Vector3::new(t[0] as f64, t[1] as f64, t[2] as f64));
            let sm = Matrix4::new_nonuniform_scaling(&Vector3::new(
                s[0] as f64,
                s[1] as f64,
                s[2] as f64,
            ));
            tm * r * sm
        }
    };
    if !m.iter().all(|x| x.is_finite()) {
        return Err(FormatError::NonFinite {
            path: path.to_owned(),
            at: Position::Unknown,
            found: format!("node {node} transform"),
        });
    }
    Ok(m)
}

pub(crate) fn parse_gltf(data: &[u8], path: &Path) -> Result<RawMesh> {
    let is_glb = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("glb"));
    if is_glb && !data.starts_with(b"glTF") {
        return Err(FormatError::BadHeader {
            path: path.to_owned(),
            at: Position::Byte(0),
            detail: format!(
                "a GLB file begins with the magic 'glTF', this one with {:?}",
                String::from_utf8_lossy(&data[..data.len().min(4)])
            ),
        });
    }
    let g = ::gltf::Gltf::from_slice_without_validation(data).map_err(|e| gltf_error(e, path))?;
    // gltf-json 1.4's validator indexes `accessors` with a primitive's POSITION index
    // unchecked (a panic on a dangling index): check those references first.
    let root = g.document.as_json();
    for (mi, m) in root.meshes.iter().enumerate() {
        for (pi, prim) in m.primitives.iter().enumerate() {
            for idx in prim.attributes.values() {
                if idx.value() >= root.accessors.len() {
                    return Err(malformed(
                        path,
                        Position::Unknown,
                        format!("mesh {mi} primitive {pi}: attribute accessor {} does not exist ({} accessors)", idx.value(), root.accessors.len()),
                    ));
                }
            }
        }
    }
    let ::gltf::Gltf { document, blob } = g;
    let document =
        ::gltf::Document::from_json(document.into_json()).map_err(|e| gltf_error(e, path))?;
    let g = ::gltf::Gltf { document, blob };
    let bin_offset = if data.starts_with(b"glTF") && data.len() >= 20 {
        let json_len = u32::from_le_bytes([data[12], data[13], data[14], data[15]]) as u64;
        Some(20 + json_len + 8)
    } else {
        None
    };
    let doc = &g.document;
    let buffers = load_buffers(doc, g.blob.as_deref(), bin_offset, path)?;
    let nn = doc.nodes().len();
    let roots: Vec<usize> = match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(s) => s.nodes().map(|n| n.index()).collect(),
        None => {
            let mut is_child = vec![false; nn];
            for n in doc.nodes() {
                for c in n.children() {
                    is_child[c.index()] = true;
                }
            }
            (0..nn).filter(|&i| !is_child[i]).collect()
        }
    };
    let nodes: Vec<::gltf::Node> = doc.nodes().collect();
    let mut visited = vec![false; nn];
    let mut raw = RawMesh::default();
    // Depth-first, children in order, each node once (glTF nodes form a strict tree).
    let mut stack: Vec<(usize, Matrix4<f64>)> = roots
        .iter()
        .rev()
        .map(|&r| (r, Matrix4::identity()))
        .collect();
    while let Some((ni, parent)) = stack.pop() {
        if std::mem::replace(&mut visited[ni], true) {
            return Err(malformed(
                path,
                Position::Unknown,
                format!("node {ni} is reached twice (the node hierarchy must be a tree)"),
            ));
        }
        let node = &nodes[ni];
        let world = parent * node_matrix(node.transform(), path, ni)?;
        if let Some(mesh) = node.mesh() {
            let name = node
                .name()
                .or(mesh.name())
                .map(str::to_owned)
                .unwrap_or_else(|| format!("node {ni}"));
            let gid = raw.group(&name);
            let flip = world.fixed_view::<3, 3>(0, 0).determinant() < 0.0;
            for (pi, prim) in mesh.primitives().enumerate() {
                read_primitive(
                    &prim,
                    &buffers,
                    &world,
                    flip,
                    gid,
                    &mut raw,
                    path,
                    mesh.index(),
                    pi,
                )?;
            }
        }
        for c in node.children().collect::<Vec<_>>().into_iter().rev() {
            stack.push((c.index(), world));
        }
    }
    Ok(raw)
}

#[allow(clippy::too_many_arguments)]
fn read_primitive(
    prim: &::gltf::Primitive,
    buffers: &[Buffer],
    world: &Matrix4<f64>,
    flip: bool,
    gid: u32,
    raw: &mut RawMesh,
    path: &Path,
    mi: usize,
    pi: usize,
) -> Result<()> {
    let here = format!("mesh {mi} primitive {pi}");
    if prim.mode() != Mode::Triangles {
        return Err(FormatError::UnknownFormat {
            path: path.to_owned(),
            detail: format!(
                "{here} has mode {:?} ({}); only TRIANGLES (4) is read",
                prim.mode(),
                prim.mode().as_gl_enum()
            ),
        });
    }
    let pos = prim.get(&::gltf::Semantic::Positions).ok_or_else(|| {
        malformed(
            path,
            Position::Unknown,
            format!("{here} has no POSITION attribute"),
        )
    })?;
    if pos.data_type() != DataType::F32 || pos.dimensions() != Dimensions::Vec3 || pos.normalized()
    {
        return Err(FormatError::UnknownFormat {
            path: path.to_owned(),
            detail: format!(
                "{here}: POSITION is {:?} {:?}, only float VEC3 is read",
                pos.data_type(),
                pos.dimensions()
            ),
        });
    }
    let (pbytes, pstart, pstride, _, pfile) = accessor_bytes(&pos, buffers, path, "POSITION")?;
    let npos = pos.count();
    // Corner list (indices into the POSITION accessor), bounded by the buffer's size.
    let corners: Vec<u32> = match prim.indices() {
        None => (0..npos as u32).collect(),
        Some(ia) => {
            if ia.dimensions() != Dimensions::Scalar {
                return Err(malformed(
                    path,
                    Position::Unknown,
                    format!("{here}: indices are not SCALAR"),
                ));
            }
            let (b, s, st, _, ifile) = accessor_bytes(&ia, buffers, path, "index")?;
            let mut v = Vec::with_capacity(ia.count());
            for k in 0..ia.count() {
                let o = s + k * st;
                let i = match ia.data_type() {
                    DataType::U8 => b[o] as u32,
                    DataType::U16 => u16::from_le_bytes([b[o], b[o + 1]]) as u32,
                    DataType::U32 => u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]),
                    t => {
                        return Err(malformed(
                            path,
                            Position::Unknown,
                            format!("{here}: index type {t:?} (u8, u16 or u32 needed)"),
                        ))
                    }
                };
                if i as usize >= npos {
                    return Err(malformed(
                        path,
                        ifile
                            .map(|f| Position::Byte(f + (k * st) as u64))
                            .unwrap_or(Position::Unknown),
                        format!("{here}: index {k} is {i}, but POSITION has {npos} elements"),
                    ));
                }
                v.push(i);
            }
            v
        }
    };
    if !corners.len().is_multiple_of(3) {
        return Err(malformed(
            path,
            Position::Unknown,
            format!("{here}: {} corners is not a multiple of 3", corners.len()),
        ));
    }
    // Only referenced vertices are transformed and kept.
    let mut local = vec![u32::MAX; npos];
    let mut tri = [0u32; 3];
    for (c, &i) in corners.iter().enumerate() {
        let slot = &mut local[i as usize];
        if *slot == u32::MAX {
            let o = pstart + i as usize * pstride;
            let f = |k: usize| {
                f32::from_le_bytes([
                    pbytes[o + k],
                    pbytes[o + k + 1],
                    pbytes[o + k + 2],
                    pbytes[o + k + 3],
                ])
            };
            let p = [f(0), f(4), f(8)];
            if !p.iter().all(|x| x.is_finite()) {
                return Err(FormatError::NonFinite {
                    path: path.to_owned(),
                    at: pfile
                        .map(|b| Position::Byte(b + (i as usize * pstride) as u64))
                        .unwrap_or(Position::Unknown),
                    found: format!("{here}: POSITION {i} = {p:?}"),
                });
            }
            let w = world * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            *slot = raw.vertices.len() as u32;
            raw.vertices.push([w.x, w.y, w.z]);
        }
        tri[c % 3] = *slot;
        if c % 3 == 2 {
            raw.triangles
                .push(if flip { [tri[0], tri[2], tri[1]] } else { tri });
            raw.group_of_triangle.push(gid);
        }
    }
    Ok(())
}

/// One buffer: positions (f32 VEC3, file units), then per group its u32 indices. One mesh
/// and one node per group, in order of first appearance.
pub(crate) fn write_gltf(
    path: &Path,
    mesh: &TriMesh,
    name_of: &dyn Fn(u32) -> String,
    scale: f64,
    glb: bool,
) -> Result<()> {
    let mut order: Vec<u32> = Vec::new();
    let mut tris_of: std::collections::HashMap<u32, Vec<usize>> = std::collections::HashMap::new();
    for (t, &id) in mesh.face_ids.iter().enumerate() {
        tris_of.entry(id).or_insert_with(|| {
            order.push(id);
            Vec::new()
        });
        tris_of.get_mut(&id).expect("inserted above").push(t);
    }
    if mesh.vertices.len() > u32::MAX as usize {
        return Err(FormatError::Unwritable {
            path: path.to_owned(),
            detail: "more than 2³² vertices".into(),
        });
    }
    let mut bin: Vec<u8> = Vec::with_capacity(mesh.vertices.len() * 12 + mesh.triangles.len() * 12);
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for (i, p) in mesh.vertices.iter().enumerate() {
        for k in 0..3 {
            let x = p[k] / scale;
            if x.abs() > f32::MAX as f64 {
                return Err(FormatError::Unwritable {
                    path: path.to_owned(),
                    detail: format!("vertex {i} is beyond float32's range"),
                });
            }
            let x = x as f32;
            lo[k] = lo[k].min(x);
            hi[k] = hi[k].max(x);
            bin.extend_from_slice(&x.to_le_bytes());
        }
    }
    let pos_len = bin.len();
    let mut views = vec![
        serde_json::json!({"buffer": 0, "byteOffset": 0, "byteLength": pos_len, "target": 34962}),
    ];
    let mut accessors = vec![serde_json::json!({
        "bufferView": 0, "componentType": 5126, "count": mesh.vertices.len(), "type": "VEC3",
        "min": lo, "max": hi})];
    let (mut meshes, mut nodes) = (Vec::new(), Vec::new());
    for (k, id) in order.iter().enumerate() {
        let off = bin.len();
        let tris = &tris_of[id];
        for &t in tris {
            for i in mesh.triangles[t] {
                bin.extend_from_slice(&i.to_le_bytes());
            }
        }
        views.push(serde_json::json!({"buffer": 0, "byteOffset": off, "byteLength": tris.len() * 12, "target": 34963}));
        accessors.push(serde_json::json!({"bufferView": k + 1, "componentType": 5125, "count": tris.len() * 3, "type": "SCALAR"}));
        let name = name_of(*id);
        meshes.push(serde_json::json!({"name": name, "primitives": [{"attributes": {"POSITION": 0}, "indices": k + 1, "mode": 4}]}));
        nodes.push(serde_json::json!({"name": name, "mesh": k}));
    }
    let mut buffer = serde_json::json!({"byteLength": bin.len()});
    if !glb {
        buffer["uri"] = format!(
            "data:application/octet-stream;base64,{}",
            base64_encode(&bin)
        )
        .into();
    }
    let doc = serde_json::json!({
        "asset": {"version": "2.0", "generator": "mesometry"},
        "scene": 0,
        "scenes": [{"nodes": (0..order.len()).collect::<Vec<_>>()}],
        "nodes": nodes, "meshes": meshes, "accessors": accessors, "bufferViews": views,
        "buffers": [buffer],
    });
    let json = serde_json::to_vec(&doc).map_err(|e| FormatError::Unwritable {
        path: path.to_owned(),
        detail: e.to_string(),
    })?;
    write_atomically(path, |w| {
        let e = wio(path);
        if !glb {
            return w.write_all(&json).map_err(&e);
        }
        let jpad = (4 - json.len() % 4) % 4;
        let bpad = (4 - bin.len() % 4) % 4;
        let total = 12 + 8 + json.len() + jpad + 8 + bin.len() + bpad;
        if total > u32::MAX as usize {
            return Err(FormatError::Unwritable {
                path: path.to_owned(),
                detail: "GLB larger than 4 GiB".into(),
            });
        }
        w.write_all(b"glTF").map_err(&e)?;
        w.write_all(&2u32.to_le_bytes()).map_err(&e)?;
        w.write_all(&(total as u32).to_le_bytes()).map_err(&e)?;
        w.write_all(&((json.len() + jpad) as u32).to_le_bytes())
            .map_err(&e)?;
        w.write_all(b"JSON").map_err(&e)?;
        w.write_all(&json).map_err(&e)?;
        w.write_all(&b"   "[..jpad]).map_err(&e)?;
        w.write_all(&((bin.len() + bpad) as u32).to_le_bytes())
            .map_err(&e)?;
        w.write_all(b"BIN\0").map_err(&e)?;
        w.write_all(&bin).map_err(&e)?;
        w.write_all(&[0u8; 3][..bpad]).map_err(&e)
    })
}
