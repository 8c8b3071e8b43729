#!/usr/bin/env python3
"""Writes the mask layouts of mesometry-mask's tests with independent writers.

    cargo run --release -p mesometry-mask --example gear_profile > /tmp/gear_profile.json
    python3 -m venv .venv && .venv/bin/pip install ezdxf gdstk
    .venv/bin/python mask/tests/data/make_masks.py /tmp/gear_profile.json mask/tests/data

* gear.dxf (ezdxf): the built-in gear's mask profile, one closed LWPOLYLINE per loop on
  layer GEAR, arcs as bulges (tan(sweep/4)), $INSUNITS = 13 (µm).
* gear.gds (gdstk): the same profile as ONE keyhole BOUNDARY on layer 1/0 (GDSII has no
  holes: each hole is entered by a zero-width cut from a vertex of its parent loop to one
  of its own vertices), arcs as vertex runs (chords of sagitta <= 0.01 µm and <= 5°), on a
  1 pm database grid (unit 1 µm, precision 1e-12 m).
* hierarchy.gds + hierarchy.expected.json (gdstk): a cell placed by an SREF rotated 90°,
  reflected and magnified 2, and by a 3 x 2 AREF; the expected polygons are gdstk's own
  flattening, in database units (1 nm).
* shapes.gds: layer 1/0 a keyhole square with a square hole; layer 2/0 two overlapping
  rectangles; layer 3/0 a self-intersecting bow-tie.
* open_loop.dxf: three LINEs of a square and a fourth that stops 2 µm short.
"""
import json
import math
import sys

import ezdxf
import gdstk

profile_json, out = sys.argv[1], sys.argv[2]
profile = json.load(open(profile_json))


def arc_points(seg):
    """Vertices of an arc from its start to its end (both included)."""
    c, r, a0, sw = seg["center"], seg["radius"], seg["start_angle"], seg["sweep"]
    step = min(2 * math.acos(1 - 0.01 / r), math.radians(5))
    m = max(2, math.ceil(abs(sw) / step))
    return [(c[0] + r * math.cos(a0 + sw * k / m), c[1] + r * math.sin(a0 + sw * k / m)) for k in range(m + 1)]


def seg_start(seg):
    if seg["type"] == "line":
        return tuple(seg["from"])
    return arc_points(seg)[0]


# ---- DXF: bulges.
doc = ezdxf.new("R2010")
doc.header["$INSUNITS"] = 13
msp = doc.modelspace()
for lp in profile["loops"]:
    pts = []
    for e in lp["edges"]:
        s = e["segment"]
        x, y = seg_start(s)
        bulge = 0.0 if s["type"] == "line" else math.tan(s["sweep"] / 4)
        pts.append((x, y, bulge))
    msp.add_lwpolyline(pts, format="xyb", close=True, dxfattribs={"layer": "GEAR"})
doc.saveas(f"{out}/gear.dxf")

# ---- GDSII: vertex runs, keyholes.
loops = []
for lp in profile["loops"]:
    pts = []
    for e in lp["edges"]:
        s = e["segment"]
        if s["type"] == "line":
            pts.append(tuple(s["from"]))
        else:
            pts.extend(arc_points(s)[:-1])
    loops.append(pts)


def area(p):
    return sum(p[i][0] * p[(i + 1) % len(p)][1] - p[(i + 1) % len(p)][0] * p[i][1] for i in range(len(p))) / 2


def crosses(a, b, c, d):
    def o(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    return o(a, b, c) * o(a, b, d) < 0 and o(c, d, a) * o(c, d, b) < 0


def cut_ok(p, q, all_loops):
    for lp in all_loops:
        for i in range(len(lp)):
            if crosses(p, q, lp[i], lp[(i + 1) % len(lp)]):
                return False
    return True


outer, holes = loops[0], loops[1:]
outer = outer if area(outer) > 0 else outer[::-1]
holes = [h if area(h) < 0 else h[::-1] for h in holes]  # holes clockwise
# Attach each hole to the loop nearest it (the outline or an attached hole) by a cut
# between vertices that crosses nothing.
attached = [outer]
poly = list(outer)
for h in sorted(holes, key=lambda h: -max(math.hypot(*p) for p in h)):
    best = None
    for j, hp in enumerate(h[:: max(1, len(h) // 64)]):
        for i, pp in enumerate(poly):
            d = math.dist(hp, pp)
            if best is None or d < best[0]:
                best = (d, i, h.index(hp))
    _, i, j = best
    assert cut_ok(poly[i], h[j], loops), "cut crosses the profile"
    ring = h[j:] + h[:j]
    poly = poly[: i + 1] + ring + [ring[0]] + poly[i:]
lib = gdstk.Library(unit=1e-6, precision=1e-12)
cell = lib.new_cell("GEAR")
cell.add(gdstk.Polygon(poly, layer=1, datatype=0))
lib.write_gds(f"{out}/gear.gds", max_points=8190)

# ---- Hierarchy.
lib = gdstk.Library(unit=1e-6, precision=1e-9)
unit = lib.new_cell("UNIT")
unit.add(gdstk.Polygon([(0, 0), (40, 0), (40, 10), (10, 10), (10, 30), (0, 30)], layer=5))
top = lib.new_cell("TOP")
top.add(gdstk.Reference(unit, origin=(-200, 50), rotation=math.pi / 2, magnification=2, x_reflection=True))
top.add(gdstk.Reference(unit, origin=(100, -300), columns=3, rows=2, spacing=(60, 45)))
lib.write_gds(f"{out}/hierarchy.gds")
flat = top.copy("FLAT").flatten()
expected = [[[round(x * 1000), round(y * 1000)] for x, y in p.points] for p in flat.polygons]
json.dump({"unit_um": 1e-3, "polygons": expected}, open(f"{out}/hierarchy.expected.json", "w"))

# ---- Keyhole, overlap, bow-tie.
lib = gdstk.Library(unit=1e-6, precision=1e-9)
c = lib.new_cell("SHAPES")
c.add(gdstk.Polygon([(0, 0), (100, 0), (100, 100), (0, 100), (0, 0), (30, 30), (30, 70), (70, 70), (70, 30), (30, 30)], layer=1))
c.add(gdstk.Polygon([(200, 0), (300, 0), (300, 50), (200, 50)], layer=2))
c.add(gdstk.Polygon([(250, 25), (350, 25), (350, 100), (250, 100)], layer=2))
c.add(gdstk.Polygon([(400, 0), (500, 100), (500, 0), (400, 100)], layer=3))
lib.write_gds(f"{out}/shapes.gds")

# ---- Open loop.
doc = ezdxf.new("R2010")
doc.header["$INSUNITS"] = 13
msp = doc.modelspace()
for a, b in [((0, 0), (100, 0)), ((100, 0), (100, 100)), ((100, 100), (0, 100)), ((0, 100), (0, 2))]:
    msp.add_line(a, b, dxfattribs={"layer": "OPEN"})
doc.saveas(f"{out}/open_loop.dxf")
