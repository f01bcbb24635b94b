#!/usr/bin/env bash
# Runs the browser test and the schemathesis fuzzing against the web API
# over the real autopilot Vehicle with a kinematic boat for a plant
# (`cargo run -p web-api --example fake_server`), to check the scripts
# themselves without a `usv sitl`.
#
#   tests/web/run_against_fake.sh [PYTHON]
#
# PYTHON defaults to .venv/bin/python; it needs tests/web/requirements.txt.
# USV_FAKE_ARGS passes more arguments to fake_server (e.g. --demo).
# Results (screenshot, JUnit report) go to runs/web-fake/.
set -euo pipefail
cd "$(dirname "$0")/../.."
py=${1:-.venv/bin/python}
out=runs/web-fake
mkdir -p "$out"
cargo build -q -p web-api --example fake_server
token=fake-$(date +%s)-$$
log=$(mktemp)
USV_API_TOKEN=$token target/debug/examples/fake_server --addr 127.0.0.1:0 ${USV_FAKE_ARGS:-} >"$log" 2>&1 &
pid=$!
trap 'kill "$pid" 2>/dev/null || true; rm -f "$log"' EXIT
for _ in $(seq 100); do
  grep -q '^listening on ' "$log" && break
  sleep 0.1
done
base=$(sed -n 's/^listening on //p' "$log" | head -1)
[ -n "$base" ] || { echo "fake_server did not start:"; cat "$log"; exit 1; }
echo "fake server at $base"
status=0
"$py" tests/web/browser_test.py "$base" "$token" --out "$out" --timeout 30 || status=1
SCHEMATHESIS="$(dirname "$py")/schemathesis" USV_WEB_OUT="$out" \
  tests/web/run_schemathesis.sh "$base" "$token" "${USV_ST_SECONDS:-60}" || status=1
exit $status
