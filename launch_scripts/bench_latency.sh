#!/usr/bin/env bash
# State -> command latency (benchmark, not a test): a Cyclone DDS plant peer
# (plant_cyclonedds.py --latency, Van der Pol at RATE Hz) timestamps each state it writes and
# the first command it takes after it, against (1) `knr bench-echo` (ros2-client alone
# answering each state on the controller's topics and QoS: the baseline) and (2) `knr
# controller` with `trigger: state` (default settings, then the real-time settings), then the
# baseline again, DURATION s each, one after the other in the same run, inside the private
# network namespace. Prints a Markdown table with the ratios to the first baseline
# ("unanswered": states the peer wrote before the answerer matched it or after it stopped).
#   launch_scripts/bench_latency.sh [DURATION (30)] [RATE (100)] [OUTDIR (out/bench_latency)]
set -euo pipefail
cd "$(dirname "$0")/.."
DUR=${1:-30}
RATE=${2:-100}
OUT=${3:-out/bench_latency}
mkdir -p "$OUT"
cargo build --release --quiet
K=$PWD/target/release/knr
if [ "${KNR_ISOLATED:-}" != 1 ]; then
  exec launch_scripts/isolated.sh "$0" "$@"
fi
CFG="$OUT/vdp_state.yaml"
sed -e "s/^      rate_hz: .*/      rate_hz: ${RATE}.0/" \
    -e "s/^    controller:/    controller:\n      trigger: state/" config/van_der_pol.yaml > "$CFG"
# one row: TAG COMMAND...; the peer starts first and runs 3 s longer than the answerer
row() {
  local tag=$1; shift
  python3 launch_scripts/plant_cyclonedds.py --rate "$RATE" --duration $((DUR + 3)) --quiet \
    --latency "$OUT/$tag.json" 2> "$OUT/$tag.peer.log" &
  local P=$!
  "$@" > "$OUT/$tag.out" 2> "$OUT/$tag.log" || true
  wait $P || true
}
row echo "$K" bench-echo --duration "$DUR"
row knr "$K" controller --config "$CFG" --duration "$DUR" --summary "$OUT/knr.summary.json"
row knr_rt "$K" controller --config "$CFG" --duration "$DUR" --summary "$OUT/knr_rt.summary.json" \
  --ros-args -p controller.thread_priority:=80
# the baseline again, last: how much the same thing moves within the run
row echo2 "$K" bench-echo --duration "$DUR"
python3 - "$OUT" "$RATE" <<'PY'
import json, os, sys
out, rate = sys.argv[1], sys.argv[2]
load = lambda t: json.load(open(os.path.join(out, f"{t}.json")))
b = load("echo")
print(f"| answering the states ({rate} Hz, Cyclone DDS peer) | answered | unanswered | p50 (us) | p99 (us) | max (us) | p50 / p99 x baseline |")
print("|---|---|---|---|---|---|---|")
for tag, label in (("echo", "baseline: `knr bench-echo` (ros2-client alone)"),
                   ("knr", "`knr controller`, trigger: state"),
                   ("knr_rt", "`knr controller`, trigger: state, SCHED_FIFO 80"),
                   ("echo2", "`knr bench-echo` again, last")):
    r = load(tag)
    ratio = "-" if tag == "echo" else f"{r['p50_us'] / b['p50_us']:.2f}x / {r['p99_us'] / b['p99_us']:.2f}x"
    print(f"| {label} | {r['count']} | {r['unanswered']} | {r['p50_us']:.0f} | {r['p99_us']:.0f} | {r['max_us']:.0f} | {ratio} |")
PY
