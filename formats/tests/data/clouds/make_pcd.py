#!/usr/bin/env python3
"""Writes gear-ascii.pcd and gear-binary.pcd with Open3D (an independent PCD writer), and
Open3D's own report of each file (<file>.json: point count, bounds, centroid, whether
normals were read back), as Open3D reads the file it wrote.

Input: the built-in gear's surface sampled every 20 um with outward normals,
    mesometry model --part liga-gear --sample 20 --out gear20.xyz
(micrometres; PCD carries no unit, so the files are in micrometres, mesometry's default
for unit-less clouds).

Run from this directory:  ../../../../.venv-peers/bin/python make_pcd.py gear20.xyz
"""
import json
import sys

import numpy as np
import open3d as o3d

src = sys.argv[1] if len(sys.argv) > 1 else "gear20.xyz"
rows = np.loadtxt(src, comments="#")
pc = o3d.geometry.PointCloud()
pc.points = o3d.utility.Vector3dVector(rows[:, :3])
pc.normals = o3d.utility.Vector3dVector(rows[:, 3:6])
for name, ascii_ in [("gear-ascii.pcd", True), ("gear-binary.pcd", False)]:
    assert o3d.io.write_point_cloud(name, pc, write_ascii=ascii_, compressed=False)
    back = o3d.io.read_point_cloud(name)
    p = np.asarray(back.points)
    report = {
        "writer": f"Open3D {o3d.__version__}",
        "units": "um",
        "points": int(len(p)),
        "normals": bool(back.has_normals()),
        "bounds_um": [back.get_min_bound().tolist(), back.get_max_bound().tolist()],
        "centroid_um": p.mean(axis=0).tolist(),
        "first_normal": np.asarray(back.normals)[0].tolist(),
        "max_abs_deviation_from_input_um": float(np.abs(p - rows[:, :3]).max()),
    }
    json.dump(report, open(name + ".json", "w"), indent=1)
    print(name, json.dumps(report))
