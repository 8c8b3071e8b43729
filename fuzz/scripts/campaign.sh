#!/usr/bin/env bash
# A fuzz campaign in chunks: `fuzz/scripts/campaign.sh <target> <chunks> <runs-per-chunk> [first-seed] [extra args]`.
# Each chunk is one `mesometry-fuzz` run with its own seed, so that a watchdog ending one
# chunk (an endless input is saved, then the process exits) does not end the campaign.
# Summaries go to target/fuzz-campaign/<target>/chunk-<seed>.json; the totals are printed.
set -euo pipefail
target=${1:?target}; chunks=${2:?chunks}; runs=${3:?runs per chunk}; seed0=${4:-1}; shift $(( $# < 4 ? $# : 4 ))
cd "$(dirname "$0")/../.."
cargo build --release -q -p mesometry-fuzz
out=target/fuzz-campaign/$target
mkdir -p "$out"
for ((i = 0; i < chunks; i++)); do
  seed=$((seed0 + i))
  ./target/release/mesometry-fuzz "$target" --runs "$runs" --seed "$seed" --quiet "$@" >"$out/chunk-$seed.json" 2>"$out/chunk-$seed.err" || true
  # An aborting input (stack overflow, native abort) was written by the SIGABRT handler.
  if [ -s "target/fuzz-crashes/$target/abort-current" ]; then
    h=$(sha256sum "target/fuzz-crashes/$target/abort-current" | cut -c1-16)
    mv "target/fuzz-crashes/$target/abort-current" "target/fuzz-crashes/$target/crash-abort-$h"
    tail -3 "$out/chunk-$seed.err" >"target/fuzz-crashes/$target/crash-abort-$h.txt"
  fi
done
python3 - "$out" <<'PY'
import json, pathlib, sys
rows = []
for p in sorted(pathlib.Path(sys.argv[1]).glob("chunk-*.json")):
    try:
        rows.append(json.loads(p.read_text()))
    except ValueError:
        rows.append({"file": p.name, "ended": "no summary (watchdog or abort)"})
ok = [r for r in rows if "executions" in r]
tot = {k: sum(r[k] for r in ok) for k in ("executions", "crashes", "hangs", "big_allocations", "accepted")}
tot["chunks"] = len(rows)
tot["chunks_without_summary"] = len(rows) - len(ok)
tot["seconds"] = round(sum(r["seconds"] for r in ok), 1)
tot["exec_per_s"] = round(tot["executions"] / max(tot["seconds"], 1e-9), 1)
tot["max_alloc_bytes"] = max((r["max_alloc_bytes"] for r in ok), default=0)
tot["max_peak_live_bytes"] = max((r["max_peak_live_bytes"] for r in ok), default=0)
tot["slowest_ms"] = max((r["slowest_ms"] for r in ok), default=0)
print(json.dumps(tot, indent=2))
PY
