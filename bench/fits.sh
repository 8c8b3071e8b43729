#!/usr/bin/env bash
# Element-fit benchmark (BENCHMARKS.md, "Element fits"): mesometry_core::fit against
# scipy.optimize.least_squares on the same seeded point sets (sphere cap 10⁵, short
# partial-arc bore 2·10⁴, long cylinder 10⁵, 0.4° cone wall 2·10⁴, plane 10⁵, circle 10⁴,
# line 10⁴; σ = 0.2 µm), in the same run. Ours and the peer run alternately ROUNDS times
# (default 3) so a change of machine load hits both; per side the least-disturbed round
# (smallest median) is kept, and the per-round ratio range is printed too.
#
# Usage: bench/fits.sh              (data in $MESOMETRY_BENCH_DIR or /tmp/mesometry-fits-bench)
#        ROUNDS=5 bench/fits.sh
# Generated data never goes into the repository. Takes ≈ 1 min.
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
DATA=${MESOMETRY_BENCH_DIR:-/tmp/mesometry-fits-bench}
VENV=$ROOT/.venv-peers
ROUNDS=${ROUNDS:-3}
THREADS=${THREADS:-2}
mkdir -p "$DATA"

(cd "$ROOT" && cargo bench -p mesometry-core --bench fits --no-run)
BENCH_BIN=$(cd "$ROOT" && cargo bench -p mesometry-core --bench fits --no-run --message-format=json 2>/dev/null |
    sed -n 's/.*"executable":"\([^"]*fits-[^"]*\)".*/\1/p' | tail -1)
if [ -z "$BENCH_BIN" ] || [ ! -x "$BENCH_BIN" ]; then
    echo "could not find the fits bench executable" >&2
    exit 1
fi

if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c "import numpy, scipy" 2>/dev/null; then
    "$VENV/bin/pip" install -q numpy scipy
fi

for r in $(seq 1 "$ROUNDS"); do
    echo "== round $r, load before: $(cut -d' ' -f1-3 /proc/loadavg)"
    MESOMETRY_BENCH_DIR=$DATA "$BENCH_BIN" --bench | grep -v '^FITS_BENCH '
    cp "$DATA/ours.json" "$DATA/ours_$r.json"
    OMP_NUM_THREADS=$THREADS OPENBLAS_NUM_THREADS=$THREADS MKL_NUM_THREADS=$THREADS \
        "$VENV/bin/python" "$ROOT/bench/fits_peer.py" --dir "$DATA" | grep -v '^FITS_PEER '
    cp "$DATA/peer.json" "$DATA/peer_$r.json"
done
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"

"$VENV/bin/python" - "$DATA" "$ROUNDS" <<'EOF'
import json, sys
import numpy as np
data, rounds = sys.argv[1], int(sys.argv[2])
ours = [json.load(open(f"{data}/ours_{r}.json")) for r in range(1, rounds + 1)]
peer = [json.load(open(f"{data}/peer_{r}.json")) for r in range(1, rounds + 1)]
truth = json.load(open(f"{data}/truth.json"))["sets"]

def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)

def angle(a, b, signed=False):
    """Angle between two directions (sign ignored unless `signed`), robust near 0."""
    a, b = unit(a), unit(b)
    c = a @ b
    if not signed:
        c = abs(c)
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), c))

def ratio(x):
    return f"{x:.2f}" if x < 1 else f"{x:.1f}"

def perp(dp, d):
    d = unit(d)
    dp = np.asarray(dp, float)
    return float(np.linalg.norm(dp - (dp @ d) * d))

print(f"\n{rounds} rounds; times = smallest per-round median; numpy {peer[0]['numpy']}, scipy {peer[0]['scipy']}")
print("| element | points | mesometry (ms) | scipy (ms) | scipy / mesometry (rounds) | size Δ (µm) | axis angle (rad) | position Δ (µm) | (S_scipy − S_ours)/S |")
print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
anomalies, truth_rows = [], []
for name in peer[0]["results"]:  # the peer keeps the generation order
    to = min(o["results"][name]["median_s"] for o in ours)
    tp = min(p["results"][name]["median_s"] for p in peer)
    per = [p["results"][name]["median_s"] / o["results"][name]["median_s"] for o, p in zip(ours, peer)]
    o, p = ours[-1]["results"][name]["fit"], peer[-1]["results"][name]["fit"]
    t = truth[name]["truth"]
    n = ours[-1]["results"][name]["n"]
    size, ang, pos, rel_size = "–", "–", "–", 0.0
    if "radius" in o:
        dr = abs(o["radius"] - p["radius"])
        size, rel_size = f"{dr:.1e} (r)", dr / o["radius"]
        truth_rows.append(f"{name}: radius − truth {o['radius'] - t['radius']:+.2e} µm")
    if "half_angle" in o:
        dr = abs(o["radius_at_point"] - p["radius_at_point"])
        dpsi = abs(o["half_angle"] - p["half_angle"])
        size = f"{dr:.1e} (r), {dpsi:.1e} rad (ψ)"
        rel_size = max(dr / o["radius_at_point"], dpsi / o["half_angle"])
        truth_rows.append(f"{name}: half-angle − truth {o['half_angle'] - t['half_angle']:+.2e} rad")
    for key in ("direction", "normal"):
        if key in o:
            ang_v = angle(o[key], p[key], signed=(name.startswith("cone")))
            ang = f"{ang_v:.1e}"
            truth_rows.append(f"{name}: {key} − truth {angle(o[key], t[key]):.2e} rad")
            if ang_v > 1e-6:
                anomalies.append(f"{name}: axes differ by {ang_v:.2e} rad")
    if "center" in o:
        pos = f"{np.linalg.norm(np.subtract(o['center'], p['center'])):.1e}"
    elif "direction" in o:  # axis points, both nearest the centroid: their distance ⟂ the axis
        pos = f"{perp(np.subtract(o['point'], p['point']), o['direction']):.1e}"
    elif "normal" in o:  # plane offset along the normal
        pos = f"{abs(np.subtract(o['point'], p['point']) @ unit(o['normal'])):.1e}"
    ds = (p["sum_sq"] - o["sum_sq"]) / o["sum_sq"]
    if rel_size > 1e-6:
        anomalies.append(f"{name}: size parameters differ by {rel_size:.2e} relative")
    extra = ""
    if "pca_only_median_s" in peer[0]["results"][name]:
        tpca = min(pp["results"][name]["pca_only_median_s"] for pp in peer)
        extra = f"; numpy PCA alone {tpca * 1e3:.2f} ms = {ratio(tpca / to)}×"
    print(f"| {name} | {n} | {to * 1e3:.3f} | {tp * 1e3:.2f} | **{ratio(tp / to)}×** ({ratio(min(per))}–{ratio(max(per))}){extra} "
          f"| {size} | {ang} | {pos} | {ds:+.1e} |")
print("\nagainst the truth (ours; noise-limited):")
for row in truth_rows:
    print("  " + row)
print("loads (1 min) during our runs:", [o["load_before"] for o in ours], "peer:", [round(p["load"], 2) for p in peer])
print("anomalies (> 1e-6 relative in size or 1e-6 rad in axis):", anomalies if anomalies else "none")
EOF
