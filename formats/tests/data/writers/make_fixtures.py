#!/usr/bin/env python3
"""Mesh fixtures written by OTHER software (trimesh, numpy-stl, pygltflib), with each
writer's own report of the geometry, for formats/tests/mesh_formats.rs.

Run from anywhere with the peers' interpreter (the files are committed; rerun only to
regenerate them):

    /work/main/.venv-peers/bin/pip install trimesh numpy-stl pygltflib
    /work/main/.venv-peers/bin/python formats/tests/data/writers/make_fixtures.py

Each <file> gets <file>.report.json: the writer library, the file's unit, and the
volume, area, triangle count and bounds that trimesh computes on the float64 source mesh
(before the writer rounds coordinates to float32), in the file's units. For a glTF file
with node transforms the report is of the transformed (world-frame) geometry. The Rust
test derives its tolerance from the float32 rounding of the stored coordinates.
"""
import base64
import json
import os
import struct

import numpy as np
import trimesh
import pygltflib
from stl import mesh as npstl
from stl import Mode

HERE = os.path.dirname(os.path.abspath(__file__))


def out(name):
    return os.path.join(HERE, name)


def report(name, m, units, writer, extra=None):
    r = {
        "file": name,
        "writer": writer,
        "units": units,
        "triangles": int(len(m.faces)),
        "volume": float(m.volume),
        "area": float(m.area),
        "bounds": [list(map(float, m.bounds[0])), list(map(float, m.bounds[1]))],
        "watertight": bool(m.is_watertight),
    }
    if extra:
        r.update(extra)
    with open(out(name + ".report.json"), "w") as f:
        json.dump(r, f, indent=1, sort_keys=True)
        f.write("\n")


def numpy_stl_mesh(m):
    data = np.zeros(len(m.faces), dtype=npstl.Mesh.dtype)
    data["vectors"] = m.vertices[m.faces]
    return npstl.Mesh(data, remove_empty_areas=False)


# --- geometry, in millimetres (STL/OBJ) ---
box = trimesh.creation.box(extents=[2.0, 3.0, 4.0])
box.apply_translation([1.0, 1.5, -0.25])
cyl = trimesh.creation.cylinder(radius=1.5, height=2.0, sections=24)
cyl.apply_translation([0.3, -0.2, 1.0])
ico = trimesh.creation.icosphere(subdivisions=2, radius=1.25)
ico.apply_translation([-2.0, 0.5, 0.125])
ann = trimesh.creation.annulus(r_min=0.5, r_max=1.2, height=0.6, sections=32)
for m in (box, cyl, ico, ann):
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0

# ASCII STL by numpy-stl (writes float32 values with 9 significant digits).
numpy_stl_mesh(box).save(out("box_numpy-stl_ascii.stl"), mode=Mode.ASCII)
report("box_numpy-stl_ascii.stl", box, "mm", "numpy-stl ASCII")
# Binary STL by numpy-stl.
numpy_stl_mesh(cyl).save(out("cylinder_numpy-stl_binary.stl"), mode=Mode.BINARY)
report("cylinder_numpy-stl_binary.stl", cyl, "mm", "numpy-stl binary")
# Binary STL by trimesh.
ann.export(out("annulus_trimesh_binary.stl"))
report("annulus_trimesh_binary.stl", ann, "mm", "trimesh binary STL")
# Binary STL whose 80-byte header starts with "solid" (as some CAD systems write):
# numpy-stl's binary writer with the header text replaced. Only a size check tells it
# from ASCII.
with open(out("icosphere_solid_header_binary.stl"), "wb") as f:
    numpy_stl_mesh(ico).save("x.stl", fh=f, mode=Mode.BINARY)
with open(out("icosphere_solid_header_binary.stl"), "r+b") as f:
    f.write(b"solid icosphere written as BINARY STL".ljust(80, b" "))
report("icosphere_solid_header_binary.stl", ico, "mm", "numpy-stl binary, header 'solid ...'")
# OBJ by trimesh.
with open(out("icosphere_trimesh.obj"), "w") as f:
    f.write(trimesh.exchange.obj.export_obj(ico, include_normals=False, include_texture=False))
report("icosphere_trimesh.obj", ico, "mm", "trimesh OBJ")

# --- glTF, in metres (the spec's unit): the same solids scaled by 1e-3 ---
def metres(m):
    m = m.copy()
    m.apply_scale(1e-3)
    return m

cyl_m, ann_m = metres(cyl), metres(ann)
# trimesh glTF: JSON + external .bin buffer.
files = trimesh.Scene(cyl_m).export(file_type="gltf")
for k, v in files.items():
    k = "cylinder_trimesh.gltf" if k.endswith(".gltf") else k
    with open(out(k), "wb") as f:
        f.write(v)
report("cylinder_trimesh.gltf", cyl_m, "m", "trimesh glTF (external .bin)")
# trimesh GLB of a scene with two meshes, one placed by a node transform.
T = trimesh.transformations.compose_matrix(
    scale=[1.5, 1.5, 1.5],
    angles=[0.3, -0.5, 1.1],
    translate=[0.004, -0.002, 0.001],
)
scene = trimesh.Scene()
scene.add_geometry(ann_m, node_name="annulus", geom_name="annulus_mesh")
scene.add_geometry(metres(box), node_name="box_placed", geom_name="box_mesh", transform=T)
with open(out("scene_trimesh.glb"), "wb") as f:
    f.write(scene.export(file_type="glb"))
world = scene.to_geometry()
placed = metres(box)
placed.apply_transform(T)
report("scene_trimesh.glb", world, "m", "trimesh GLB scene (node matrix)",
       {"groups": ["annulus", "box_placed"],
        "group_triangles": [int(len(ann_m.faces)), int(len(placed.faces))],
        "group_volumes": [float(ann_m.volume), float(placed.volume)]})


# pygltflib: a parent node with TRS, a child node with TRS holding the icosphere mesh;
# uint16 indices; buffer embedded as a data URI.
def quat_xyzw(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    s = np.sin(angle / 2)
    return [float(axis[0] * s), float(axis[1] * s), float(axis[2] * s), float(np.cos(angle / 2))]


ico_m = metres(ico)
pos = ico_m.vertices.astype(np.float32)
idx = ico_m.faces.astype(np.uint16)
blob = idx.tobytes()
pad = (4 - len(blob) % 4) % 4
blob += b"\0" * pad
pos_off = len(blob)
blob += pos.tobytes()
parent_trs = dict(translation=[0.01, 0.0, -0.003], rotation=quat_xyzw([0, 0, 1], 0.7), scale=[2.0, 2.0, 2.0])
child_trs = dict(translation=[0.0, 0.002, 0.0], rotation=quat_xyzw([1, 1, 0], -0.4), scale=[1.0, 0.5, 1.25])
g = pygltflib.GLTF2(
    scene=0,
    scenes=[pygltflib.Scene(nodes=[0])],
    nodes=[pygltflib.Node(name="holder", children=[1], **parent_trs),
           pygltflib.Node(name="sphere_feature", mesh=0, **child_trs)],
    meshes=[pygltflib.Mesh(name="ico", primitives=[pygltflib.Primitive(
        attributes=pygltflib.Attributes(POSITION=1), indices=0, mode=pygltflib.TRIANGLES)])],
    accessors=[
        pygltflib.Accessor(bufferView=0, componentType=pygltflib.UNSIGNED_SHORT, count=idx.size,
                           type=pygltflib.SCALAR),
        pygltflib.Accessor(bufferView=1, componentType=pygltflib.FLOAT, count=len(pos),
                           type=pygltflib.VEC3, min=pos.min(axis=0).tolist(), max=pos.max(axis=0).tolist()),
    ],
    bufferViews=[
        pygltflib.BufferView(buffer=0, byteOffset=0, byteLength=idx.nbytes, target=pygltflib.ELEMENT_ARRAY_BUFFER),
        pygltflib.BufferView(buffer=0, byteOffset=pos_off, byteLength=pos.nbytes, target=pygltflib.ARRAY_BUFFER),
    ],
    buffers=[pygltflib.Buffer(byteLength=len(blob),
                              uri="data:application/octet-stream;base64," + base64.b64encode(blob).decode())],
)
g.save_json(out("icosphere_pygltflib_trs.gltf"))


def trs_matrix(t, q, s):
    x, y, z, w = q
    R = trimesh.transformations.quaternion_matrix([w, x, y, z])
    S = np.diag([s[0], s[1], s[2], 1.0])
    Tm = trimesh.transformations.translation_matrix(t)
    return Tm @ R @ S


W = trs_matrix(parent_trs["translation"], parent_trs["rotation"], parent_trs["scale"]) @ trs_matrix(
    child_trs["translation"], child_trs["rotation"], child_trs["scale"])
ico_world = ico_m.copy()
ico_world.apply_transform(W)
report("icosphere_pygltflib_trs.gltf", ico_world, "m", "pygltflib (TRS hierarchy, data URI, u16 indices)",
       {"groups": ["sphere_feature"]})
# The same document as GLB (binary chunk).
g2 = pygltflib.GLTF2().load(out("icosphere_pygltflib_trs.gltf"))
g2.convert_buffers(pygltflib.BufferFormat.BINARYBLOB)
g2.save_binary(out("icosphere_pygltflib_trs.glb"))
report("icosphere_pygltflib_trs.glb", ico_world, "m", "pygltflib GLB (TRS hierarchy)",
       {"groups": ["sphere_feature"]})


# --- malformed mesh files for the bad-file corpus (../bad/mesh-*, listed in its
# EXPECTED.txt). Hand-made: they are what a broken writer or a cut download looks like.
BAD = os.path.join(HERE, "..", "bad")


def bad(name, data):
    if isinstance(data, str):
        data = data.encode()
    with open(os.path.join(BAD, name), "wb") as f:
        f.write(data)


def stl_rec(v):
    return struct.pack("<12fH", 0, 0, 1, *v, 0)


TRI = [0, 0, 0, 1, 0, 0, 0, 1, 0]
bad("mesh-empty.stl", b"")
bad("mesh-short_header.stl", b"\x00" * 40)
bad("mesh-truncated_binary.stl", b"\x00" * 80 + struct.pack("<I", 10) + stl_rec(TRI) * 3)
bad("mesh-huge_count_binary.stl", b"\x00" * 80 + struct.pack("<I", 0xFFFFFFFF) + stl_rec(TRI) * 2)
# NaN in triangle 1, vertex 0, y: byte 84 + 50 + 12 + 4 = 150.
bad("mesh-nan_binary.stl", b"\x00" * 80 + struct.pack("<I", 2) + stl_rec(TRI) + stl_rec([0, float("nan")] + TRI[2:]))
bad("mesh-trailing_bytes_binary.stl", b"\x00" * 80 + struct.pack("<I", 1) + stl_rec(TRI) + b"\x00" * 10)
FACET = "facet normal 0 0 1\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex 0 1 0\n endloop\nendfacet\n"
bad("mesh-ascii_no_endloop.stl", "solid s\nfacet normal 0 0 1\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex 0 1 0\nendfacet\nendsolid s\n")
bad("mesh-ascii_four_vertices.stl", "solid s\n" + FACET.replace("  vertex 0 1 0\n", "  vertex 0 1 0\n  vertex 1 1 0\n") + "endsolid s\n")
bad("mesh-ascii_not_a_number.stl", "solid s\n" + FACET + FACET.replace("vertex 1 0 0", "vertex 1 O 0") + "endsolid s\n")
bad("mesh-ascii_two_coordinates.stl", "solid s\n" + FACET.replace("vertex 1 0 0", "vertex 1 0") + "endsolid s\n")
bad("mesh-ascii_inf.stl", "solid s\n" + FACET.replace("vertex 0 1 0", "vertex 0 1 inf") + "endsolid s\n")
bad("mesh-ascii_no_endsolid.stl", "solid s\n" + FACET + FACET)
bad("mesh-ascii_binary_bytes.stl", b"solid s\n" + b"facet normal 0 0 1\n\xff\xfe\x00\x01" + b"\x00" * 30)
bad("mesh-ascii_no_facets.stl", "solid s\nendsolid s\n")
bad("mesh-index_out_of_range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n")
bad("mesh-zero_index.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")
bad("mesh-not_a_number.obj", "# part\nv 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n")
bad("mesh-short_vertex.obj", "v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n")
bad("mesh-two_vertex_face.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\ng a\nf 1 2\n")
bad("mesh-nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
bad("mesh-no_faces.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n")
bad("mesh-bad_face_token.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x/3\n")


def gltf_doc(positions, indices, mode=4, count=None, idx_count=None, extra_acc=None, buf_len=None, uri=None):
    pos = struct.pack(f"<{len(positions)}f", *positions)
    idx = struct.pack(f"<{len(indices)}H", *indices)
    idx += b"\0" * ((4 - len(idx) % 4) % 4)
    blob = idx + pos
    acc_p = {"bufferView": 1, "componentType": 5126, "count": count or len(positions) // 3, "type": "VEC3",
             "min": [0, 0, 0], "max": [1, 1, 1]}
    if extra_acc:
        acc_p.update(extra_acc)
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "part", "mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 1}, "indices": 0, "mode": mode}]}],
        "accessors": [{"bufferView": 0, "componentType": 5123, "count": idx_count or len(indices), "type": "SCALAR"}, acc_p],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(idx)},
                        {"buffer": 0, "byteOffset": len(idx), "byteLength": len(pos)}],
        "buffers": [{"byteLength": buf_len or len(blob),
                     "uri": uri if uri is not None else "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
    }
    return doc, blob


def glb(doc, blob):
    doc = json.loads(json.dumps(doc))
    del doc["buffers"][0]["uri"]
    j = json.dumps(doc).encode()
    j += b" " * ((4 - len(j) % 4) % 4)
    blob += b"\0" * ((4 - len(blob) % 4) % 4)
    body = struct.pack("<I4s", len(j), b"JSON") + j + struct.pack("<I4s", len(blob), b"BIN\0") + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


TET = [0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1]
TET_IDX = [0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3]
d, _ = gltf_doc(TET, TET_IDX, mode=1)
bad("mesh-lines_mode.gltf", json.dumps(d))
d, _ = gltf_doc(TET, TET_IDX, count=400)
bad("mesh-accessor_overrun.gltf", json.dumps(d))
d, _ = gltf_doc(TET, TET_IDX, extra_acc={"sparse": {"count": 1, "indices": {"bufferView": 0, "componentType": 5123},
                                                   "values": {"bufferView": 1}}})
bad("mesh-sparse.gltf", json.dumps(d))
d, _ = gltf_doc(TET, TET_IDX, buf_len=4096)
bad("mesh-buffer_short.gltf", json.dumps(d))
d, _ = gltf_doc(TET, TET_IDX, uri="https://example.invalid/part.bin")
bad("mesh-remote_uri.gltf", json.dumps(d))
d, _ = gltf_doc(TET, TET_IDX, uri="mesh-missing-buffer.bin")
bad("mesh-missing_bin.gltf", json.dumps(d))
d, _ = gltf_doc(TET, TET_IDX)
d["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = 7
bad("mesh-dangling_accessor.gltf", json.dumps(d))
d, _ = gltf_doc(TET, TET_IDX)
d["nodes"] = [{"name": "a", "mesh": 0, "children": [1]}, {"name": "b", "children": [0]}]
bad("mesh-node_cycle.gltf", json.dumps(d))
bad("mesh-bad_json.gltf", '{\n "asset": {"version": "2.0"},\n "nodes": [}\n')
bad("mesh-truncated.gltf", '{\n "asset": {"version": "2.0"},\n "nodes": [\n')
# GLB: index 9 (of 4 positions) as the 5th index: the BIN chunk starts at 20 + len(JSON) + 8.
d, blob = gltf_doc(TET, TET_IDX[:4] + [9] + TET_IDX[5:])
bad("mesh-index_out_of_range.glb", glb(d, blob))
d, blob = gltf_doc(TET, TET_IDX)
bad("mesh-truncated.glb", glb(d, blob)[:-30])
bad("mesh-bad_magic.glb", b"glTX" + glb(d, blob)[4:])
