#!/usr/bin/env bash
# What the live view (--foxglove) costs the controller's tick: the same 100 Hz Van der Pol run
# (plant + controller over DDS, 40 s, the controller recording) three ways, in one run of this
# script on one machine: without the live view, with it and no client, and with Foxglove's
# client (tests/peers/foxglove) subscribed to every topic for the last 25 s. Prints each run's
# tick compute p50/p99/max (us) and missed ticks from its summary.json. Run inside
# ./launch_scripts/isolated.sh (loopback only); needs launch_scripts/install_test_deps.sh.
#   ./launch_scripts/isolated.sh ./launch_scripts/bench_live.sh [ROUNDS]
set -euo pipefail
cd "$(dirname "$0")/.."
KNR=./target/release/knr
ROUNDS=${1:-1}
OUT=$(mktemp -d)
run() { # name, client?, controller args...
  local name=$1 client=$2; shift 2
  $KNR plant --config config/van_der_pol.yaml --duration 45 >"$OUT/$name.plant.log" 2>&1 &
  local plant=$!
  $KNR controller --config config/van_der_pol.yaml --duration 40 --summary "$OUT/$name.json" \
    --record "$OUT/$name.mcap" "$@" >"$OUT/$name.log" 2>&1 &
  local ctl=$!
  if [ "$client" = yes ]; then
    sleep 15
    node tests/peers/foxglove/client.mjs "$OUT/$name.client.json" 25 ws://127.0.0.1:8765 >/dev/null
  fi
  wait $ctl; kill $plant 2>/dev/null || true; wait $plant 2>/dev/null || true
  python3 - "$OUT/$name.json" "$name" <<'PY'
import json, sys
s = json.load(open(sys.argv[1])); c = s["tick_compute_us"]
print(f"{sys.argv[2]:>22}: tick compute p50 {c['p50']:.0f} us, p99 {c['p99']:.0f} us, max {c['max']:.0f} us; missed ticks {s['missed_ticks']}")
PY
}
for r in $(seq "$ROUNDS"); do
  run "off_$r" no
  run "on_no_client_$r" no --foxglove
  run "on_client_$r" yes --foxglove
done
rm -rf "$OUT"
