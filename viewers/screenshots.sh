#!/usr/bin/env bash
# Screenshots of a swarm run with a cut and a trip, as README shows them:
#
#   viewers/screenshots.sh [OUT_DIR]     (default viewers/screenshots/)
#
# Runs scenarios/ring5_cut23_trip.toml through the swarm, serves its run.rrd with the Rerun
# web viewer that rerun-sdk ships, and photographs it in headless Chromium (the Debian
# `chromium` package; software rendering, so the viewer takes a minute to draw): rerun.png.
# Then serves its run.mcap with Foxglove Studio's web app and viewers/foxglove-layout.json
# (viewers/studio/serve.py; the app comes with `make foxglove-check`), seeks to the trip's
# aftermath and photographs that: foxglove.png. Needs the project's .venv (make venv), node,
# npm and chromium. Ends every process it started.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-viewers/screenshots}
WAIT_S=${WAIT_S:-90}
mkdir -p "$OUT"
WORK=$(mktemp -d)
SERVER=""
STUDIO=""
cleanup() {
  for pid in $SERVER $STUDIO; do kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; done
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
kill "$SERVER" 2>/dev/null || true; wait "$SERVER" 2>/dev/null || true; SERVER=""

make -s foxglove-check
.venv/bin/python viewers/studio/serve.py "$WORK/run/run.mcap" >"$WORK/studio.log" 2>&1 &
STUDIO=$!
URL=""
for _ in $(seq 100); do  # serve.py prints the page's address once it listens
  URL=$(head -n1 "$WORK/studio.log" | grep -o '^http[^ ]*' || true)
  [ -n "$URL" ] && break
  kill -0 "$STUDIO" 2>/dev/null || { cat "$WORK/studio.log" >&2; exit 1; }
  sleep 0.1
done
[ -n "$URL" ] || { echo "screenshots.sh: viewers/studio/serve.py did not start" >&2; exit 1; }
# the playhead 0.2 s before the recording's end: the event panel shows the last event, the
# Log panel the last records
AT=$(.venv/bin/gridswarm info --json "$WORK/run/run.mcap" | .venv/bin/python -c "
import datetime as d, json, sys
end = json.load(sys.stdin)['end_ns'] / 1e9 - 0.2
print(d.datetime.fromtimestamp(end, d.timezone.utc).isoformat(timespec='milliseconds').replace('+00:00', 'Z'))")
node --no-warnings --experimental-websocket viewers/screenshot.mjs "$URL&time=$AT" \
  "$OUT/foxglove.png" "$WAIT_S" 1600x1000
echo "wrote $OUT/foxglove.png"
