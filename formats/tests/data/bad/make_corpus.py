#!/usr/bin/env python3
"""Regenerates the malformed-file corpus (run from this directory). The files are
committed; this script only documents how the binary ones were made."""
import struct

def w(name, data):
    if isinstance(data, str):
        data = data.encode()
    open(name, "wb").write(data)

def ply_header(enc, n, props, extra=""):
    h = f"ply\nformat {enc} 1.0\ncomment corpus\nelement vertex {n}\n"
    h += "".join(f"property {t} {p}\n" for t, p in props)
    return h + extra + "end_header\n"

DXYZ = [("double", "x"), ("double", "y"), ("double", "z")]
FXYZ = [("float", "x"), ("float", "y"), ("float", "z")]

# --- XYZ ---
w("empty.xyz", b"")
w("comments_only.xyz", "# a header comment\n\n   \n# nothing else\n")
w("non_numeric.xyz", "# scan\n1 2 3\n4 5 6\n\n7 8 9\n# gap\n1 abc 3\n")
w("nan.xyz", "1 2 3\n4 NaN 6\n")
w("inf.xyz", "1 2 3 0 0 1\n4 5 6 0 0 1\n7 8 9 0 -inf 1\n")
w("wrong_columns.xyz", "1 2 3\n4 5 6\n7 8 9 10\n")
w("four_columns.xyz", "1 2 3 4\n")
w("empty_field.csv", "1,2,3\n4,,6\n")
w("bad_fields_header.xyz", "# fields: a b c\n1 2 3\n")
w("bad_header_row.csv", "a,b,c\n1,2,3\n")
# --- PLY ---
w("empty.ply", b"")
w("bad_magic.ply", "plx\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n")
w("binary_garbage.ply", bytes(range(256)) * 4)
w("header_only.ply", ply_header("ascii", 3, FXYZ))
w("no_end_header.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n")
w("missing_z.ply", ply_header("ascii", 1, FXYZ[:2]) + "1 2\n")
rows = "".join(f"{i}.25 {i}.5 {i}.75\n" for i in range(5))
w("truncated_ascii.ply", ply_header("ascii", 10, FXYZ) + rows)
w("cut_line_ascii.ply", ply_header("ascii", 2, FXYZ) + "1.5 2.5 3.5\n4.5 5.5")
w("non_numeric_ascii.ply", ply_header("ascii", 3, FXYZ) + "1 2 3\n4 five 6\n7 8 9\n")
w("extra_field_ascii.ply", ply_header("ascii", 2, FXYZ) + "1 2 3\n4 5 6 7\n")
h = ply_header("binary_little_endian", 10, DXYZ)
rec = b"".join(struct.pack("<3d", i, 2 * i, 3 * i) for i in range(10))
w("truncated_binary.ply", h.encode() + rec[: 5 * 24 + 11])
h = ply_header("binary_little_endian", 10**12, DXYZ)
w("huge_claim_binary.ply", h.encode() + rec[:48])
w("huge_claim_ascii.ply", ply_header("ascii", 10**12, FXYZ) + "1 2 3\n")
h = ply_header("binary_little_endian", 3, FXYZ)
recs = struct.pack("<3f", 1, 2, 3) + struct.pack("<3f", float("nan"), 5, 6) + struct.pack("<3f", 7, 8, 9)
w("nan_binary.ply", h.encode() + recs)
h = ply_header("binary_little_endian", 3, FXYZ,
               "element face 2\nproperty list uchar int vertex_indices\n")
faces = struct.pack("<B3i", 3, 0, 1, 2) + struct.pack("<B", 200) + struct.pack("<5i", 0, 1, 2, 0, 1)
w("truncated_face_list.ply", h.encode() + struct.pack("<9f", *range(9)) + faces)
# --- model JSON ---
MESH = '"mesh": {"vertices": [], "triangles": [], "face_ids": []}'
PLANE = ('{"surface": {"type": "plane", "placement": {"origin": [0.0, 0.0, 0.0], '
         '"axis": [0.0, 0.0, 1.0], "ref_direction": [1.0, 0.0, 0.0]}}, '
         '"trim": {"type": "rect", "u": [0.0, 1.0], "v": [0.0, 1.0]}, "feature": 3}')
w("empty.json", b"")
w("bad_syntax.json", '{\n  "name": "x",\n  "faces": [}\n')
w("truncated.json", '{\n  "name": "x",\n  "faces": [\n')
w("wrong_type.json", '{"name": 3}')
w("missing_feature.json", '{"name": "x", "faces": [' + PLANE + '], "features": [], ' + MESH + '}\n')
w("negative_radius.json",
  '{"name": "x", "faces": [{"surface": {"type": "cylinder", "placement": {"origin": [0.0, 0.0, 0.0], '
  '"axis": [0.0, 0.0, 1.0], "ref_direction": [1.0, 0.0, 0.0]}, "radius": -5.0}, '
  '"trim": {"type": "rect", "u": [0.0, 1.0], "v": [0.0, 1.0]}}], ' + MESH + '}\n')
w("triangle_out_of_range.json",
  '{"name": "x", "faces": [], "mesh": {"vertices": [[0.0, 0.0, 0.0]], "triangles": [[0, 1, 2]], "face_ids": [0]}}\n')
w("unknown_surface.json",
  '{"name": "x",\n "faces": [{"surface": {"type": "blob"}, "trim": {"type": "rect", "u": [0, 1], "v": [0, 1]}}],\n ' + MESH + '}\n')
w("huge_number.json", '{"name": "x", "units": "micrometre", "chordal_tolerance": 1e999, "faces": [], ' + MESH + '}')
# --- NIST .ds ---
w("count_short.ds", "5\n1 2 3\n4 5 6\n7 8 9\n")
w("count_long.ds", "2\n1\t2\t3\n4\t5\t6\n7\t8\t9\n")
w("count_not_a_number.ds", "many\n1 2 3\n")
w("huge_count.ds", "1000000000000\n1 2 3\n")
# --- dispatch ---
w("scan.docx", "1 2 3\n")
