#!/usr/bin/env python3
"""Open3D peer of the global-registration benchmark (BENCHMARKS.md, "Global registration").

Reads what `partial_scan_export` (tests/register_partial_gear.rs) wrote into the bench folder:
  model.ply       the gear's exact samples every 1 µm, with outward normals (the target)
  scan_*.ply      partial, cluttered scans in unknown poses
  truth.json      for each scan the 4×4 transform cloud → model
  ours.json       mesometry's outcome on each scan (time, errors, right, trusted)

and, per scan, runs Open3D's global registration as its documentation suggests
(pipelines/global_registration tutorial): voxel downsampling, normals with radius 2·voxel,
FPFH with radius 5·voxel, then either
  ransac: registration_ransac_based_on_feature_matching (mutual filter off, distance
          1.5·voxel, point-to-point, 3 points, edge-length 0.9 and distance checkers,
          RANSACConvergenceCriteria(100000, 0.999)),
  fgr:    registration_fgr_based_on_feature_matching (maximum correspondence 0.5·voxel),
each followed by point-to-plane ICP of the full scan against the model samples (max
correspondence 2·voxel, then 0.2·voxel; ICPConvergenceCriteria(1e-9, 1e-9, 60)).
A result is right as for mesometry: rotation within 50 µrad and translation within 0.1 µm
of the truth; "basin" counts those within 2° and 10 µm (right up to the ICP's accuracy).

Prints one line per scan and method and a last line `GLOBAL_PEER {json}`.
Usage: OMP_NUM_THREADS=2 global_registration_peer.py [--dir D] [--voxel 19]
"""
import argparse
import glob
import json
import os
import time

import numpy as np
import open3d as o3d

reg = o3d.pipelines.registration


def left_error(est, truth):
    d = est @ np.linalg.inv(truth)
    c = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    s = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / 2.0
    return np.arctan2(np.linalg.norm(s), c), np.linalg.norm(d[:3, 3])


def prepare(pcd, voxel):
    down = pcd.voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    fpfh = reg.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
    return down, fpfh


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="/tmp/mesometry-global-bench")
    ap.add_argument("--voxel", type=float, default=19.0, help="µm; mesometry's cell is 2 % of the diagonal, 19 µm")
    a = ap.parse_args()
    truth = json.load(open(os.path.join(a.dir, "truth.json")))
    ours = json.load(open(os.path.join(a.dir, "ours.json")))
    model = o3d.io.read_point_cloud(os.path.join(a.dir, "model.ply"))
    if not model.has_normals():
        model.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * a.voxel, max_nn=30))
    t0 = time.perf_counter()
    model_down, model_fpfh = prepare(model, a.voxel)
    model_prep = time.perf_counter() - t0
    summary = {"model_prep_seconds": model_prep, "scans": len(truth), "methods": {}}
    for method in ["ransac", "fgr"]:
        right = basin = 0
        ratios = []
        for name in sorted(truth):
            T = np.array(truth[name])
            scan = o3d.io.read_point_cloud(os.path.join(a.dir, name))
            t = time.perf_counter()
            down, fpfh = prepare(scan, a.voxel)
            if method == "ransac":
                g = reg.registration_ransac_based_on_feature_matching(
                    down, model_down, fpfh, model_fpfh, False, 1.5 * a.voxel,
                    reg.TransformationEstimationPointToPoint(False), 3,
                    [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * a.voxel)],
                    reg.RANSACConvergenceCriteria(100000, 0.999))
            else:
                g = reg.registration_fgr_based_on_feature_matching(
                    down, model_down, fpfh, model_fpfh, reg.FastGlobalRegistrationOption(maximum_correspondence_distance=0.5 * a.voxel))
            est = g.transformation
            crit = reg.ICPConvergenceCriteria(1e-9, 1e-9, 60)
            for corr in [2 * a.voxel, 0.2 * a.voxel]:
                est = reg.registration_icp(scan, model, corr, est, reg.TransformationEstimationPointToPlane(), crit).transformation
            secs = time.perf_counter() - t
            rot, tr = left_error(est, T)
            ok = rot < 50e-6 and tr < 0.1
            near = rot < np.radians(2) and tr < 10
            right += ok
            basin += near
            ratios.append(secs / max(ours[name]["seconds"], 1e-9))
            print(f"{method} {name}: {secs:.2f} s ({ratios[-1]:.1f}× ours), rotation {rot * 1e6:.1f} µrad, translation {tr:.4f} µm, "
                  f"right {ok}, basin {near}; ours right {ours[name]['right']} trusted {ours[name]['trusted']}", flush=True)
        summary["methods"][method] = {"right": int(right), "basin": int(basin), "time_ratio_median": float(np.median(ratios))}
    summary["ours_right"] = sum(1 for v in ours.values() if v["right"])
    summary["ours_trusted"] = sum(1 for v in ours.values() if v["trusted"])
    print("GLOBAL_PEER " + json.dumps(summary))


if __name__ == "__main__":
    main()
