#!/usr/bin/env python3
"""Open3D peer of the registration benchmark (BENCHMARKS.md, "Registration").

Reads what `cargo bench --bench registration` wrote into the bench folder:
  cloud.ply       the perturbed cloud (float64), T_true maps it onto the model
  dense.ply       ≈ 2.6 M exact samples of the gear with normals (the ICP target)
  gear_mesh.ply   the gear's tessellation (closed)
  registered.ply  the cloud registered by mesometry, with mesometry's exact signed deviations
  truth.json      T_true and mesometry's figures

and runs, as one would with Open3D:
  1. legacy point-to-plane ICP (`registration_icp`, identity start,
     ICPConvergenceCriteria(1e-9, 1e-9, 60)) of the cloud against the dense sampling; the
     time includes the KD-tree build Open3D makes inside, which is also timed on its own;
     accuracy with the same metric as ours: |ω|·332 µm + |δt| of the left error
     T_est·T_true⁻¹, and the exact largest displacement over the cloud;
  2. `RaycastingScene.compute_signed_distance` (float32, nthreads) of mesometry's registered
     cloud against the tessellation, timed (best of --runs), and its disagreement with
     mesometry's exact signed deviations (fraction off by more than 0.05 µm — the gear's
     chordal tolerance, so the tessellation itself explains up to that much).

Prints a human summary and a last line `REGISTRATION_PEER {json}`.
Usage: OMP_NUM_THREADS=2 registration_peer.py [--dir /tmp/mesometry-reg-bench] [--threads 2]
       [--max-corr 50] [--runs 3] [--icp-runs 1]
"""
import argparse
import json
import os
import sys
import time

import numpy as np
import open3d as o3d


def left_error(est: np.ndarray, truth: np.ndarray):
    """Rotation angle (rad) and translation (µm) of est · truth⁻¹."""
    d = est @ np.linalg.inv(truth)
    c = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    # arccos loses precision near 0: use the skew part for the angle instead.
    s = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / 2.0
    angle = np.arctan2(np.linalg.norm(s), c)
    return angle, np.linalg.norm(d[:3, 3])


def max_displacement(points: np.ndarray, est: np.ndarray, truth: np.ndarray) -> float:
    delta = est - truth
    return float(np.max(np.linalg.norm(points @ delta[:3, :3].T + delta[:3, 3], axis=1)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dir", default=os.environ.get("MESOMETRY_BENCH_DIR", "/tmp/mesometry-reg-bench"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--max-corr",
        type=float,
        default=50.0,
        help="ICP correspondence distance (µm); the 5° / 20 µm start moves points by up to ≈ 45 µm",
    )
    ap.add_argument("--runs", type=int, default=3, help="runs of the signed-distance query (best taken)")
    ap.add_argument("--icp-runs", type=int, default=1, help="ICP runs (best taken); each takes seconds")
    a = ap.parse_args()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

    meta = json.load(open(os.path.join(a.dir, "truth.json")))
    truth = np.array(meta["truth_cloud_to_model"], dtype=np.float64)
    lever = meta["lever_um"]
    src = o3d.io.read_point_cloud(os.path.join(a.dir, "cloud.ply"))
    tgt = o3d.io.read_point_cloud(os.path.join(a.dir, "dense.ply"))
    if not tgt.has_normals():
        print("dense.ply has no normals", file=sys.stderr)
        return 2
    src_pts = np.asarray(src.points)

    # 1. ICP. registration_icp builds the target KD-tree itself; time one build alone too.
    t = time.perf_counter()
    o3d.geometry.KDTreeFlann(tgt)
    t_kdtree = time.perf_counter() - t
    t_icp = float("inf")
    for _ in range(max(1, a.icp_runs)):
        t = time.perf_counter()
        res = o3d.pipelines.registration.registration_icp(
            src,
            tgt,
            a.max_corr,
            np.eye(4),
            o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(1e-9, 1e-9, 60),
        )
        t_icp = min(t_icp, time.perf_counter() - t)
    est = np.asarray(res.transformation)
    angle, trans = left_error(est, truth)
    icp = {
        "seconds": t_icp,
        "kdtree_s": t_kdtree,
        "max_corr_um": a.max_corr,
        "fitness": res.fitness,
        "inlier_rmse_um": res.inlier_rmse,
        "rotation_error_urad": angle * 1e6,
        "translation_error_um": trans,
        "accuracy_um": angle * lever + trans,
        "exact_max_displacement_um": max_displacement(src_pts, est, truth),
        "transform_cloud_to_model": est.tolist(),
    }

    # 2. Signed distances of mesometry's registered cloud to the tessellation.
    reg = o3d.t.io.read_point_cloud(os.path.join(a.dir, "registered.ply"))
    ours_dev = reg.point["deviation"].numpy().reshape(-1)
    query = o3d.core.Tensor(reg.point.positions.numpy().astype(np.float32))
    mesh = o3d.io.read_triangle_mesh(os.path.join(a.dir, "gear_mesh.ply"))
    t = time.perf_counter()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    # The BVH is built lazily by the first query: build it on a one-point query.
    scene.compute_distance(query[:1], nthreads=a.threads)
    t_scene = time.perf_counter() - t
    t_sd = float("inf")
    for _ in range(max(1, a.runs)):
        t = time.perf_counter()
        sd = scene.compute_signed_distance(query, nthreads=a.threads).numpy().astype(np.float64)
        t_sd = min(t_sd, time.perf_counter() - t)
    diff = np.abs(sd - ours_dev)
    planar = reg.point["planar"].numpy().reshape(-1) > 0.5
    # A sign disagreement matters only where the deviation exceeds the chordal tolerance.
    sign_flips = int(np.count_nonzero((np.sign(sd) != np.sign(ours_dev)) & (np.abs(ours_dev) > 0.05)))
    raycast = {
        "seconds": t_sd,
        "scene_build_s": t_scene,
        "fraction_off_0.05um": float(np.mean(diff > 0.05)),
        "count_off_0.05um": int(np.count_nonzero(diff > 0.05)),
        "fraction_off_0.01um": float(np.mean(diff > 0.01)),
        "max_abs_diff_um": float(diff.max()),
        "median_abs_diff_um": float(np.median(diff)),
        "sign_disagreements_beyond_0.05um": sign_flips,
        # On planar faces the tessellation is the exact surface: disagreement there is
        # Open3D's (float32 rounding is ~1e-4 µm at these coordinates).
        "planar_points": int(planar.sum()),
        "planar_count_off_0.01um": int(np.count_nonzero(diff[planar] > 0.01)),
        "planar_max_abs_diff_um": float(diff[planar].max()) if planar.any() else 0.0,
        "curved_max_abs_diff_um": float(diff[~planar].max()) if (~planar).any() else 0.0,
    }

    print(f"Open3D {o3d.__version__}, {len(src_pts)} points, target {len(tgt.points)} samples, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")
    print(f"  point-to-plane ICP   {t_icp:8.3f} s  (KD-tree build alone {t_kdtree:.3f} s; fitness {res.fitness:.4f}, "
          f"inlier rmse {res.inlier_rmse:.4f} µm)")
    print(f"  accuracy: |ω|·{lever:g} + |δt| = {icp['accuracy_um']:.3e} µm (|ω| = {angle * 1e6:.3e} µrad, "
          f"|δt| = {trans:.3e} µm); exact max displacement {icp['exact_max_displacement_um']:.3e} µm")
    print(f"  RaycastingScene signed distance {t_sd:8.4f} s  (scene build {t_scene:.4f} s); vs mesometry: "
          f"{100 * raycast['fraction_off_0.05um']:.2f} % off by > 0.05 µm, max |Δ| {raycast['max_abs_diff_um']:.3g} µm, "
          f"{sign_flips} sign disagreements beyond 0.05 µm")
    print(f"    planar faces (tessellation exact): max |Δ| {raycast['planar_max_abs_diff_um']:.3g} µm, "
          f"{raycast['planar_count_off_0.01um']} of {raycast['planar_points']} off by > 0.01 µm; "
          f"curved faces: max |Δ| {raycast['curved_max_abs_diff_um']:.3g} µm")
    print("REGISTRATION_PEER " + json.dumps({"open3d": o3d.__version__, "icp": icp, "raycast": raycast}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
