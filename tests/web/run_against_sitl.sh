#!/usr/bin/env bash
# Runs the browser test and the schemathesis fuzzing against a real
# `usv sitl` (simulated boat, autopilot, REST API on a free port).
#
#   tests/web/run_against_sitl.sh USV_BIN [PYTHON]
#
# The screenshot and reports go to the SITL session's run folder
# ($run/web/), next to its .tlog and truth CSV.
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=${1:?usage: run_against_sitl.sh USV_BIN [PYTHON]}
py=${2:-.venv/bin/python}
run=$(mktemp -d "${TMPDIR:-/tmp}/usv-web-XXXXXX")
out="$run/web"
mkdir -p "$out"
token=web-test-$$-$RANDOM
log="$run/sitl.log"
# Real time (speedup 1) so the dashboard sees the boat move as a person would;
# no ground station is needed, so the GCS link goes to a port nobody uses.
USV_API_TOKEN=$token USV_RUN_DIR="$run" "$bin" sitl --http 127.0.0.1:0 --speedup 1 \
  --gcs udpout:127.0.0.1:9 >"$log" 2>&1 &
pid=$!
trap 'kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true' EXIT
base=
for _ in $(seq 300); do
  base=$(sed -n 's|^usv sitl: REST API \(http://[^/]*\)/.*|\1|p' "$log" | head -1)
  [ -n "$base" ] && break
  kill -0 "$pid" 2>/dev/null || break
  sleep 0.1
done
[ -n "$base" ] || { echo "usv sitl did not start its REST API:"; cat "$log"; exit 1; }
echo "usv sitl REST API at $base (run folder $run)"
status=0
"$py" tests/web/browser_test.py "$base" "$token" --out "$out" --timeout 60 || status=1
SCHEMATHESIS="$(dirname "$py")/schemathesis" USV_WEB_OUT="$out" \
  tests/web/run_schemathesis.sh "$base" "$token" "${USV_ST_SECONDS:-60}" || status=1
[ -f "$out/dashboard.png" ] && echo "dashboard screenshot: $out/dashboard.png"
exit $status
