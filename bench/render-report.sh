#!/usr/bin/env bash
# Renders a compare report in headless Chromium and saves a screenshot, to check that
# report.html opens offline and shows its tables and error maps.
#   bench/render-report.sh [REPORT_DIR]   (default: mesometry-demo, made by `mesometry demo`)
set -euo pipefail
dir=${1:-mesometry-demo}
html=$(realpath "$dir/report.html")
if ! command -v chromium >/dev/null; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
profile=$(mktemp -d)
# The flags keep Chromium off the network (the report must need none) and out of the
# user's profile.
chromium --headless --no-sandbox --disable-gpu --disable-background-networking \
  --disable-component-update --disable-sync --no-first-run --user-data-dir="$profile" \
  --window-size=1200,4000 --screenshot="$dir/report-screenshot.png" "file://$html" 2>/dev/null
rm -rf "$profile"
echo "screenshot: $dir/report-screenshot.png"
