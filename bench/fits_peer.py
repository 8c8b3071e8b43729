#!/usr/bin/env python3
"""scipy peer of the element-fit benchmark (BENCHMARKS.md, "Element fits").

Reads the XYZ files `cargo bench -p mesometry-core --bench fits` wrote into the bench
folder (the same doubles mesometry fitted) and fits each element as a metrology engineer
would script it: vectorised numpy starts (PCA plane/axis, algebraic Kåsa circle, algebraic
sphere), then `scipy.optimize.least_squares` on the orthogonal-distance residuals with
analytic Jacobians, method='lm' (MINPACK), x_scale='jac', ftol = xtol = gtol = 1e-12.
The data are centred on their centroid first (as mesometry does internally).

  plane   PCA normal, then least_squares on (tilt α, β, offset)
  line    PCA direction, then least_squares on (shift x0, y0, tilt α, β)
  circle  PCA plane, projection, Kåsa start, least_squares on the 2-D circle (a, b, r)
          (the NIST convention, as mesometry's fit_circle)
  sphere  algebraic start, least_squares on (centre, r)
  cylinder  each principal axis scored by a Kåsa circle of the points projected along it,
          the best one refined by least_squares on Forbes' local parameters
          (x0, y0, α, β, r) about that axis
  cone    the same axis start with half-angle 0, least_squares on (x0, y0, α, β, r0, ψ),
          residual (ρ − r0 − z·tanψ)·cosψ

Each fit (start + refinement, not the file reading) is timed: one warm-up, then enough
runs for ≈ 1 s (5–21, odd), median. Plane and line are also timed as PCA alone (the exact
L2 solution, no iteration). Prints a summary and a last line `FITS_PEER {json}`.
Usage: OMP_NUM_THREADS=2 fits_peer.py [--dir /tmp/mesometry-fits-bench]
"""
import argparse
import json
import os
import time

import numpy as np
from scipy.optimize import least_squares

TOL = dict(method="lm", x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12)


def basis(d):
    """Two unit vectors completing the unit vector d to a right-handed frame."""
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def principal(p):
    """Centroid, centred points, eigenvalues (ascending) and eigenvectors (columns)."""
    c = p.mean(axis=0)
    q = p - c
    w, v = np.linalg.eigh(q.T @ q)
    return c, q, w, v


def kasa(x, y):
    """Algebraic circle x² + y² = 2ax + 2by + k: centre (a, b), radius."""
    a_mat = np.column_stack([x, y, np.ones_like(x)])
    s, *_ = np.linalg.lstsq(a_mat, x * x + y * y, rcond=None)
    a, b = s[0] / 2, s[1] / 2
    return a, b, np.sqrt(s[2] + a * a + b * b)


# --- plane and line -------------------------------------------------------------------

def fit_plane_pca(p):
    c, _, _, v = principal(p)
    return c, v[:, 0]


def fit_plane(p):
    c, q, _, v = principal(p)
    n0 = v[:, 0]
    u, w = basis(n0)

    def normal(x):
        m = n0 + x[0] * u + x[1] * w
        s = np.linalg.norm(m)
        return m / s, s

    def res(x):
        n, _ = normal(x)
        return q @ n - x[2]

    def jac(x):
        n, s = normal(x)
        return np.column_stack([q @ ((u - n * (n @ u)) / s), q @ ((w - n * (n @ w)) / s), -np.ones(len(q))])

    r = least_squares(res, np.zeros(3), jac=jac, **TOL)
    n, _ = normal(r.x)
    return {"point": c + r.x[2] * n, "normal": n, "sum_sq": 2 * r.cost, "nfev": r.nfev, "status": r.status}


def fit_line_pca(p):
    c, _, _, v = principal(p)
    return c, v[:, 2]


def axis_geometry(q, x, d0, u, v):
    """For local axis parameters x = (x0, y0, α, β, …) about the frame (u, v, d0):
    the axis point a, unit direction d, the norm s of (α, β, 1), and per point
    z = w·d, ρ = |w − z d| and the unit radial vector n̂ (w = q − a)."""
    a = x[0] * u + x[1] * v
    m = d0 + x[2] * u + x[3] * v
    s = np.linalg.norm(m)
    d = m / s
    w = q - a
    z = w @ d
    rad = w - z[:, None] * d
    rho = np.linalg.norm(rad, axis=1)
    nh = rad / np.where(rho > 0, rho, 1.0)[:, None]
    return a, d, s, w, z, rho, nh


def radial_jacobian(x, d, s, w, z, nh, u, v):
    """∂ρ/∂(x0, y0, α, β) and ∂z/∂(x0, y0, α, β) at the state (see axis_geometry)."""
    nu, nv = nh @ u, nh @ v
    drho = np.column_stack([-nu, -nv, -z * nu / s, -z * nv / s])
    du, dv = d @ u, d @ v
    dz = np.column_stack([
        np.full(len(z), -du),
        np.full(len(z), -dv),
        (w @ u - z * du) / s,
        (w @ v - z * dv) / s,
    ])
    return drho, dz


def nearest_axis_point(a, d):
    """Axis point nearest the centroid (the origin of the centred data), and its
    signed distance along d from a."""
    t = -(a @ d)
    return a + t * d, t


def fit_line(p):
    c, q, _, vec = principal(p)
    d0 = vec[:, 2]
    u, v = basis(d0)

    def res(x):
        return axis_geometry(q, x, d0, u, v)[5]

    def jac(x):
        a, d, s, w, z, rho, nh = axis_geometry(q, x, d0, u, v)
        return radial_jacobian(x, d, s, w, z, nh, u, v)[0]

    r = least_squares(res, np.zeros(4), jac=jac, **TOL)
    a, d, *_ = axis_geometry(q, r.x, d0, u, v)
    pt, _ = nearest_axis_point(a, d)
    return {"point": c + pt, "direction": d, "sum_sq": 2 * r.cost, "nfev": r.nfev, "status": r.status}


# --- circle and sphere ----------------------------------------------------------------

def fit_circle(p):
    c, q, _, vec = principal(p)
    n = vec[:, 0]
    u, v = basis(n)
    x, y = q @ u, q @ v
    a0, b0, r0 = kasa(x, y)

    def res(s):
        return np.hypot(x - s[0], y - s[1]) - s[2]

    def jac(s):
        rho = np.hypot(x - s[0], y - s[1])
        return np.column_stack([-(x - s[0]) / rho, -(y - s[1]) / rho, -np.ones_like(x)])

    r = least_squares(res, np.array([a0, b0, r0]), jac=jac, **TOL)
    a, b, rad = r.x
    return {"center": c + a * u + b * v, "normal": n, "radius": rad, "sum_sq": 2 * r.cost,
            "nfev": r.nfev, "status": r.status}


def fit_sphere(p):
    c = p.mean(axis=0)
    q = p - c
    a_mat = np.column_stack([q, np.ones(len(q))])
    s, *_ = np.linalg.lstsq(a_mat, np.einsum("ij,ij->i", q, q), rcond=None)
    x0 = s[:3] / 2
    start = np.append(x0, np.sqrt(s[3] + x0 @ x0))

    def res(x):
        return np.linalg.norm(q - x[:3], axis=1) - x[3]

    def jac(x):
        w = q - x[:3]
        rho = np.linalg.norm(w, axis=1)
        return np.column_stack([-w / rho[:, None], -np.ones(len(q))])

    r = least_squares(res, start, jac=jac, **TOL)
    return {"center": c + r.x[:3], "radius": r.x[3], "sum_sq": 2 * r.cost, "nfev": r.nfev, "status": r.status}


# --- cylinder and cone ----------------------------------------------------------------

def axis_start(q, vec):
    """The principal axis whose projection is best fitted by a Kåsa circle: direction,
    frame, circle centre (in the frame) and radius."""
    best = None
    for k in range(3):
        d0 = vec[:, k]
        u, v = basis(d0)
        x, y = q @ u, q @ v
        a, b, r = kasa(x, y)
        score = np.sum((np.hypot(x - a, y - b) - r) ** 2)
        if np.isfinite(score) and (best is None or score < best[0]):
            best = (score, d0, u, v, a, b, r)
    return best[1:]


def fit_cylinder(p):
    c, q, _, vec = principal(p)
    d0, u, v, a0, b0, r0 = axis_start(q, vec)

    def res(x):
        return axis_geometry(q, x, d0, u, v)[5] - x[4]

    def jac(x):
        a, d, s, w, z, rho, nh = axis_geometry(q, x, d0, u, v)
        drho, _ = radial_jacobian(x, d, s, w, z, nh, u, v)
        return np.column_stack([drho, -np.ones(len(q))])

    r = least_squares(res, np.array([a0, b0, 0.0, 0.0, r0]), jac=jac, **TOL)
    a, d, *_ = axis_geometry(q, r.x, d0, u, v)
    pt, _ = nearest_axis_point(a, d)
    return {"point": c + pt, "direction": d, "radius": r.x[4], "sum_sq": 2 * r.cost, "nfev": r.nfev,
            "status": r.status}


def fit_cone(p):
    c, q, _, vec = principal(p)
    d0, u, v, a0, b0, r0 = axis_start(q, vec)

    def res(x):
        _, _, _, _, z, rho, _ = axis_geometry(q, x, d0, u, v)
        cs, sn = np.cos(x[5]), np.sin(x[5])
        return rho * cs - z * sn - x[4] * cs

    def jac(x):
        a, d, s, w, z, rho, nh = axis_geometry(q, x, d0, u, v)
        drho, dz = radial_jacobian(x, d, s, w, z, nh, u, v)
        cs, sn = np.cos(x[5]), np.sin(x[5])
        return np.column_stack([drho * cs - dz * sn, np.full(len(q), -cs), -(rho - x[4]) * sn - z * cs])

    r = least_squares(res, np.array([a0, b0, 0.0, 0.0, r0, 0.0]), jac=jac, **TOL)
    a, d, *_ = axis_geometry(q, r.x, d0, u, v)
    r_a, psi = r.x[4], r.x[5]
    if psi < 0:  # direction towards increasing radius
        d, psi = -d, -psi
    pt, t = nearest_axis_point(a, d)
    return {"point": c + pt, "direction": d, "radius_at_point": r_a + t * np.tan(psi), "half_angle": psi,
            "sum_sq": 2 * r.cost, "nfev": r.nfev, "status": r.status}


FITS = {
    "sphere_cap": fit_sphere,
    "bore_short_arcs": fit_cylinder,
    "cylinder_long": fit_cylinder,
    "cone_0.4deg": fit_cone,
    "plane": fit_plane,
    "circle": fit_circle,
    "line": fit_line,
}
PCA_ONLY = {"plane": fit_plane_pca, "line": fit_line_pca}


def time_median(f, p):
    """One warm-up, then runs for ≈ 1 s (5–21, odd): median, all times, last result."""
    t0 = time.perf_counter()
    out = f(p)
    warm = time.perf_counter() - t0
    runs = min(21, max(5, int(np.ceil(1.0 / max(warm, 1e-6)))))
    runs += 1 - runs % 2
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        out = f(p)
        times.append(time.perf_counter() - t)
    return float(np.median(times)), times, out


def jsonable(d):
    return {k: (v.tolist() if isinstance(v, np.ndarray) else float(v) if isinstance(v, np.floating) else v)
            for k, v in d.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dir", default=os.environ.get("MESOMETRY_BENCH_DIR", "/tmp/mesometry-fits-bench"))
    args = ap.parse_args()
    results = {}
    for name, fit in FITS.items():
        p = np.loadtxt(os.path.join(args.dir, f"{name}.xyz"), dtype=np.float64)
        median, times, out = time_median(fit, p)
        entry = {"n": len(p), "median_s": median, "times_s": times, "fit": jsonable(out)}
        if name in PCA_ONLY:
            entry["pca_only_median_s"] = time_median(PCA_ONLY[name], p)[0]
        results[name] = entry
        print(f"{name:<16} n {len(p):>6}  median {median * 1e3:9.3f} ms over {len(times):>2} runs"
              f"  (nfev {out['nfev']}, status {out['status']})")
    out = {"numpy": np.__version__, "scipy": __import__("scipy").__version__, "load": os.getloadavg()[0],
           "results": results}
    with open(os.path.join(args.dir, "peer.json"), "w") as f:
        json.dump(out, f, indent=1)
    print("FITS_PEER " + json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
