#!/usr/bin/env python3
"""Peer of `mesometry extract` for the volume benchmark (BENCHMARKS.md, "Volume pipeline"):
the same steps with numpy / scipy.ndimage / tifffile, the way one would write them there.

Steps, each timed: read a folder of TIFF sections (natural order = the zero-padded names'
order) into one array; average 3 consecutive sections (rounded mean, trailing sections that
do not fill a group dropped); threshold (>= T); label the 6-connected components and keep
the largest (object isolation); binary edge of the part above the edge threshold
(mask & ~binary_erosion, 6-connectivity, outside = background); voids (the enclosed
background components — by default the background labelled and the components touching the
border dropped, or with --voids-method fill_holes binary_fill_holes minus the part,
labelled — with volume and centroid); edge-voxel centres in µm written as a
binary little-endian PLY (x, y, z doubles) with numpy's tofile.

What it does not do, unlike mesometry: stuck-pixel screening, section-shift correction,
normals, void depths below the surface. Single-threaded (scipy.ndimage is).

Usage: volume_peer.py --stack DIR --pixel 1.77 --slice 0.55 --threshold 150 --edge 203
       --out edge.ply [--json]
"""
import argparse
import json
import os
import sys
import time

import numpy as np
import tifffile
from scipy import ndimage


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stack", required=True, help="folder of TIFF sections")
    ap.add_argument("--pixel", type=float, default=1.77)
    ap.add_argument("--slice", type=float, default=0.55)
    ap.add_argument("--average", type=int, default=3)
    ap.add_argument("--threshold", type=int, default=150)
    ap.add_argument("--edge", type=int, default=203)
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--voids-method",
        choices=["label", "fill_holes"],
        default="label",
        help="label: label the background and keep the components not touching the border "
        "(the faster idiom); fill_holes: binary_fill_holes(part) & ~part, then label",
    )
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    t_all = time.perf_counter()
    times = {}

    t = time.perf_counter()
    files = sorted(f for f in os.listdir(a.stack) if f.lower().endswith((".tif", ".tiff")))
    if not files:
        print(f"{a.stack}: no TIFF sections", file=sys.stderr)
        return 2
    first = tifffile.imread(os.path.join(a.stack, files[0]))
    stack = np.empty((len(files),) + first.shape, dtype=first.dtype)
    stack[0] = first
    for k, f in enumerate(files[1:], start=1):
        stack[k] = tifffile.imread(os.path.join(a.stack, f))
    times["read"] = time.perf_counter() - t

    t = time.perf_counter()
    n = a.average
    nz = stack.shape[0] // n
    grouped = stack[: nz * n].reshape(nz, n, *stack.shape[1:])
    # Rounded mean, halves up, as mesometry: (sum + n // 2) // n.
    vol = ((grouped.sum(axis=1, dtype=np.uint32) + n // 2) // n).astype(stack.dtype)
    del stack, grouped
    times["average"] = time.perf_counter() - t
    sx, sy, sz = a.pixel, a.pixel, n * a.slice

    six = ndimage.generate_binary_structure(3, 1)

    t = time.perf_counter()
    bright = vol >= a.threshold
    labels, count = ndimage.label(bright, structure=six)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    part_label = int(sizes.argmax())
    part = labels == part_label
    removed = int(count - 1)
    del labels, bright
    times["segment"] = time.perf_counter() - t

    t = time.perf_counter()
    surf = part & (vol >= a.edge)
    edge = surf & ~ndimage.binary_erosion(surf, structure=six, border_value=0)
    kk, jj, ii = np.nonzero(edge)
    times["edge"] = time.perf_counter() - t

    t = time.perf_counter()
    if a.voids_method == "fill_holes":
        holes = ndimage.binary_fill_holes(part, structure=six) & ~part
        void_labels, nvoids = ndimage.label(holes, structure=six)
        void_ids = list(range(1, nvoids + 1))
        del holes
    else:
        void_labels, nbg = ndimage.label(~part, structure=six)
        border = np.zeros(nbg + 1, dtype=bool)
        for face in (void_labels[0], void_labels[-1], void_labels[:, 0], void_labels[:, -1],
                     void_labels[:, :, 0], void_labels[:, :, -1]):
            border[np.unique(face)] = True
        void_ids = [int(c) for c in np.nonzero(~border)[0] if c > 0]
    # Per-void statistics on each void's bounding box only (find_objects), not over the
    # whole volume per label.
    boxes = ndimage.find_objects(void_labels)
    voids = []
    for c in void_ids:
        box = boxes[c - 1]
        kk_, jj_, ii_ = np.nonzero(void_labels[box] == c)
        v = len(ii_)
        voids.append({
            "voxels": int(v),
            "volume_um3": float(v * sx * sy * sz),
            "centroid_um": [
                float((ii_.mean() + box[2].start + 0.5) * sx),
                float((jj_.mean() + box[1].start + 0.5) * sy),
                float((kk_.mean() + box[0].start + 0.5) * sz),
            ],
        })
    voids.sort(key=lambda v: -v["voxels"])
    del void_labels
    times["voids"] = time.perf_counter() - t

    t = time.perf_counter()
    pts = np.empty((len(ii), 3), dtype="<f8")
    pts[:, 0] = (ii + 0.5) * sx
    pts[:, 1] = (jj + 0.5) * sy
    pts[:, 2] = (kk + 0.5) * sz
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(pts)}\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
    )
    with open(a.out, "wb") as f:
        f.write(header.encode("ascii"))
        pts.tofile(f)
    times["write"] = time.perf_counter() - t

    summary = {
        "points": int(len(pts)),
        "dims": [int(vol.shape[2]), int(vol.shape[1]), int(vol.shape[0])],
        "segmented_voxels": int(part.sum()),
        "removed_components": removed,
        "voids": voids,
        "timings_s": times,
        "seconds": time.perf_counter() - t_all,
    }
    if a.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"{a.stack}: {summary['points']} edge points, {len(voids)} voids, {summary['seconds']:.2f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
