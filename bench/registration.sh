#!/usr/bin/env bash
# Registration benchmark (BENCHMARKS.md, "Registration"): ≈ 670 000 points onto the
# ≈ 1850-face LIGA gear from a 5° / 20 µm perturbed start — model index, fine registration
# and signed deviations, 2 threads (target: registration ≤ 0.5 s, deviations ≤ 0.15 s) —
# then in the same run the Open3D peer on the same data: point-to-plane ICP against a
# 2.6 M-point dense sampling, and RaycastingScene signed distances to the tessellation.
#
# Usage: bench/registration.sh             (data in $MESOMETRY_BENCH_DIR or /tmp/mesometry-reg-bench)
#        NOISE_FREE=1 bench/registration.sh (also the same case without noise: each method's
#                                           model error alone, ours vs ICP to samples)
# Generated data never goes into the repository.
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
DATA=${MESOMETRY_BENCH_DIR:-/tmp/mesometry-reg-bench}
VENV=$ROOT/.venv-peers
THREADS=${THREADS:-2}
mkdir -p "$DATA"

(cd "$ROOT" && cargo build --release --benches)
BENCH_BIN=$(cd "$ROOT" && cargo bench --bench registration --no-run --message-format=json 2>/dev/null |
    sed -n 's/.*"executable":"\([^"]*registration-[^"]*\)".*/\1/p' | tail -1)
if [ -z "$BENCH_BIN" ] || [ ! -x "$BENCH_BIN" ]; then
    echo "could not find the registration bench executable" >&2
    exit 1
fi

if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c "import open3d, numpy" 2>/dev/null; then
    "$VENV/bin/pip" install -q open3d-cpu numpy
    if ! "$VENV/bin/python" -c "import open3d" 2>/dev/null; then
        apt-get update && apt-get install -y libusb-1.0-0 libgomp1
    fi
fi

# run LABEL NOISE — ours, then the peer, on the same files.
run() {
    local label=$1 noise=$2 dir=$DATA/$1
    mkdir -p "$dir"
    echo "== $label (σ = $noise µm), load before: $(cut -d' ' -f1-3 /proc/loadavg)"
    MESOMETRY_BENCH_DIR=$dir MESOMETRY_BENCH_NOISE=$noise MESOMETRY_BENCH_THREADS=$THREADS "$BENCH_BIN" --bench |
        tee "$dir/ours.txt"
    OMP_NUM_THREADS=$THREADS "$VENV/bin/python" "$ROOT/bench/registration_peer.py" --dir "$dir" --threads "$THREADS" |
        tee "$dir/peer.txt"
    echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
}

labels=(paper)
run paper 0.2
if [ "${NOISE_FREE:-0}" = 1 ]; then
    run noise_free 0
    labels+=(noise_free)
fi

"$VENV/bin/python" - "$DATA" "${labels[@]}" <<'EOF'
import json, sys
data, labels = sys.argv[1], sys.argv[2:]
def last(path, tag):
    line = [l for l in open(path) if l.startswith(tag + " ")][-1]
    return json.loads(line[len(tag) + 1:])
for lab in labels:
    o = last(f"{data}/{lab}/ours.txt", "REGISTRATION_BENCH")
    p = last(f"{data}/{lab}/peer.txt", "REGISTRATION_PEER")
    icp, rc = p["icp"], p["raycast"]
    print(f"\n{lab}:")
    print("| | mesometry | Open3D | Open3D / mesometry |")
    print("| --- | --- | --- | --- |")
    print(f"| registration (s) | {o['register_s']:.3f} (+ index {o['index_s']:.3f}) | {icp['seconds']:.2f} (KD-tree {icp['kdtree_s']:.2f}) "
          f"| {icp['seconds'] / o['register_s']:.1f}× ({icp['seconds'] / (o['register_s'] + o['index_s']):.1f}× incl. index) |")
    print(f"| accuracy |ω|·332+|δt| (µm) | {o['accuracy_um']:.3e} | {icp['accuracy_um']:.3e} | {icp['accuracy_um'] / o['accuracy_um']:.3g} |")
    print(f"| exact max displacement (µm) | {o['exact_max_displacement_um']:.3e} | {icp['exact_max_displacement_um']:.3e} "
          f"| {icp['exact_max_displacement_um'] / o['exact_max_displacement_um']:.3g} |")
    print(f"| signed deviations (s) | {o['deviation_s']:.3f} | {rc['seconds']:.3f} | {rc['seconds'] / o['deviation_s']:.1f}× |")
    print(f"Open3D distances off ours by > 0.05 µm: {100 * rc['fraction_off_0.05um']:.3f} %; on planar faces max |Δ| {rc['planar_max_abs_diff_um']:.3g} µm")
    threads = json.load(open(f"{data}/{lab}/truth.json"))["threads"]
    cpu = o.get("cpu_per_run_s", {})
    if cpu:
        print(f"our CPU time per run (s, both threads): index {cpu['index']:.3f}, registration {cpu['register']:.3f}, "
              f"deviations {cpu['deviation']:.3f} — CPU-time basis (÷ threads): registration {cpu['register'] / threads:.3f} s, "
              f"deviations {cpu['deviation'] / threads:.3f} s")
    print(f"targets: registration {o['register_s']:.3f} s ≤ 0.5 s {'met' if o['register_s'] <= 0.5 else 'NOT met'}; "
          f"deviations {o['deviation_s']:.3f} s ≤ 0.15 s {'met' if o['deviation_s'] <= 0.15 else 'NOT met'}")
EOF
