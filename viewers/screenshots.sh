#!/usr/bin/env bash
# Screenshots of a swarm run with a cut and a trip, as README shows them:
#
#   viewers/screenshots.sh [OUT_DIR]     (default viewers/screenshots/)
#
# Runs scenarios/ring5_cut23_trip.toml through the swarm, serves its run.rrd with the Rerun
# web viewer that rerun-sdk ships, and photographs it in headless Chromium (the Debian
# `chromium` package; software rendering, so the viewer takes a minute to draw). Needs the
# project's .venv (make venv), node and chromium. Ends every process it started.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-viewers/screenshots}
WAIT_S=${WAIT_S:-90}
mkdir -p "$OUT"
WORK=$(mktemp -d)
SERVER=""
cleanup() {
  if [ -n "$SERVER" ]; then kill "$SERVER" 2>/dev/null || true; wait "$SERVER" 2>/dev/null || true; fi
  rm -rf "$WORK"
}
trap cleanup EXIT

.venv/bin/gridswarm run scenarios/ring5_cut23_trip.toml --out "$WORK/run" --no-progress >/dev/null
RERUN=$(.venv/bin/python -c "import os, rerun_cli; print(os.path.join(os.path.dirname(rerun_cli.__file__), 'rerun'))")
"$RERUN" --serve-web --bind 127.0.0.1 --web-viewer-port 0 --port 0 "$WORK/run/run.rrd" \
  >"$WORK/serve.log" 2>&1 &
SERVER=$!
URL=""
for _ in $(seq 200); do  # the viewer prints its address once it serves
  URL=$(sed 's/\x1b\[[0-9;]*m//g' "$WORK/serve.log" | grep -o 'connect at http[^ ]*' | cut -d' ' -f3 || true)
  [ -n "$URL" ] && break
  kill -0 "$SERVER" 2>/dev/null || { cat "$WORK/serve.log" >&2; exit 1; }
  sleep 0.1
done
[ -n "$URL" ] || { echo "screenshots.sh: the Rerun web viewer did not start" >&2; exit 1; }
URL=${URL//localhost/127.0.0.1}
node --no-warnings --experimental-websocket viewers/screenshot.mjs "$URL" "$OUT/rerun.png" \
  "$WAIT_S" 1400x860
echo "wrote $OUT/rerun.png"
