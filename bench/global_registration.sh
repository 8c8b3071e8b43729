#!/usr/bin/env bash
# Global registration benchmark (BENCHMARKS.md, "Global registration of partial scans"):
# partial, cluttered scans of the LIGA gear in random poses (a quarter cut away + 10 %
# outliers, a single optical view, suspended particles, half cut away + 20 % outliers),
# mesometry's coarse + fine registration and verification on each, then in the same run
# Open3D's FPFH + RANSAC and FGR, each followed by ICP, on the same files.
#
# Usage: TRIALS=5 SPACING=3 bench/global_registration.sh   (data in $BENCH_DIR or /tmp/mesometry-global-bench)
# Generated data never goes into the repository.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
export BENCH_DIR=${BENCH_DIR:-/tmp/mesometry-global-bench}
VENV=$ROOT/.venv-peers
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c "import open3d, numpy" 2>/dev/null; then
    "$VENV/bin/pip" install -q open3d-cpu numpy
    if ! "$VENV/bin/python" -c "import open3d" 2>/dev/null; then
        apt-get update && apt-get install -y libusb-1.0-0 libgomp1
    fi
fi
(cd "$ROOT" && cargo test --release --test register_partial_gear partial_scan_export -- --ignored --nocapture)
OMP_NUM_THREADS=${THREADS:-2} "$VENV/bin/python" "$ROOT/bench/global_registration_peer.py" --dir "$BENCH_DIR"
