#!/usr/bin/env python3
"""Writes gear-two-scans.e57 with pye57 (libE57Format), an E57 writer independent of
mesometry, and pye57's own report of what it wrote (gear-two-scans.e57.json).

Input: the built-in gear's surface sampled every 20 um, made with
    mesometry model --part liga-gear --sample 20 --out gear20.xyz
(micrometres, model frame). The points are split into two scans (x < 0, x >= 0), each
stored in its own scanner frame with a pose (rotation quaternion + translation, metres)
that maps it back to the common frame, so a reader that applies the poses gets the gear
back in the model frame. Scan 1 also holds 5 records flagged cartesianInvalidState = 2
(no return), which readers must drop (pye57's read_scan drops them too). Intensity and colour are stored per point.

The report is pye57 reading back its own file (read_scan with transform=True): point
counts, bounds and centroid of the valid points in metres. pye57 stores coordinates as
single-precision floats, so the read-back coordinates differ from the input by up to
half an ulp of float32 of the local coordinates (~2e-10 m here).

Run from this directory:  ../../../../.venv-peers/bin/python make_e57.py gear20.xyz
"""
import json
import sys

import numpy as np
import pye57
from pyquaternion import Quaternion

src = sys.argv[1] if len(sys.argv) > 1 else "gear20.xyz"
rows = np.loadtxt(src, comments="#")
world = rows[:, :3] * 1e-6  # um -> m
face = rows[:, 6]

poses = [
    (Quaternion(axis=[0, 0, 1], degrees=30.0), np.array([0.002, -0.001, 0.0005])),
    (Quaternion(axis=[1, 1, 0], degrees=10.0), np.array([-0.001, 0.0015, 0.003])),
]
parts = [world[:, 0] < 0, world[:, 0] >= 0]
out = "gear-two-scans.e57"
e = pye57.E57(out, mode="w")
for k, ((q, t), sel) in enumerate(zip(poses, parts)):
    w = world[sel]
    local = (q.rotation_matrix.T @ (w - t).T).T  # world = R local + t
    n = len(local)
    data = {
        "cartesianX": local[:, 0].copy(),
        "cartesianY": local[:, 1].copy(),
        "cartesianZ": local[:, 2].copy(),
        "intensity": (face[sel] / 100.0).astype(np.float64),
        "colorRed": (face[sel] % 256).astype(np.uint8),
        "colorGreen": np.full(n, 7, dtype=np.uint8),
        "colorBlue": np.full(n, 200, dtype=np.uint8),
    }
    if k == 1:
        bad = 5
        for key in data:
            pad = np.zeros(bad, dtype=data[key].dtype)
            data[key] = np.concatenate([data[key], pad])
        data["cartesianInvalidState"] = np.concatenate([np.zeros(n, np.uint8), np.full(bad, 2, np.uint8)])
    rot = np.array([q.w, q.x, q.y, q.z])
    e.write_scan_raw(data, name=f"gear scan {k}", rotation=rot, translation=t)
e.close()

# pye57's own report: read the file back, poses applied.
r = pye57.E57(out)
valid = []
scans = []
for k in range(r.scan_count):
    d = r.read_scan(k, transform=True, intensity=True, colors=True, ignore_missing_fields=True)
    xyz = np.column_stack([d["cartesianX"], d["cartesianY"], d["cartesianZ"]])
    raw = r.read_scan_raw(k)  # every record; read_scan drops the invalid ones itself
    valid.append(xyz)
    scans.append({"records": int(len(raw["cartesianX"])), "valid": int(len(xyz)),
                  "intensity_first": float(d["intensity"][0]),
                  "red_first": int(d["colorRed"][0])})
allp = np.vstack(valid)
dev = np.abs(allp - np.vstack([world[s] for s in parts])).max()
report = {
    "writer": f"pye57 {pye57.__version__.__version__} (libE57Format)",
    "units": "m",
    "scans": scans,
    "points": int(len(allp)),
    "bounds_m": [allp.min(axis=0).tolist(), allp.max(axis=0).tolist()],
    "centroid_m": allp.mean(axis=0).tolist(),
    "max_abs_deviation_from_input_m": float(dev),
}
json.dump(report, open(out + ".json", "w"), indent=1)
print(json.dumps(report, indent=1))
