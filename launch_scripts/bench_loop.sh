#!/usr/bin/env bash
# Loop benchmark (not a test): knr plant + knr controller over DDS (Van der Pol) at 100 Hz and
# 1 kHz, timer and state trigger, DURATION s each (default 60), one pair at a time, inside the
# private network namespace. Prints a Markdown table from each run's summary.json.
#   launch_scripts/bench_loop.sh [DURATION] [OUTDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
DUR=${1:-60}
OUT=${2:-out/bench_loop}
mkdir -p "$OUT"
cargo build --release --quiet
K=$PWD/target/release/knr
if [ "${KNR_ISOLATED:-}" != 1 ]; then
  exec launch_scripts/isolated.sh "$0" "$@"
fi
for rate in 100 1000; do
  # baseline: the steady ticker alone on this machine, same rate and duration
  "$K" bench-timer --rate "$rate" --duration "$DUR" > "$OUT/baseline_${rate}.json"
  for trig in timer state; do
    cfg="$OUT/vdp_${rate}_${trig}.yaml"
    sed -e "s/^      rate_hz: .*/      rate_hz: ${rate}.0/" \
        -e "s/^    controller:/    controller:\n      trigger: ${trig}/" config/van_der_pol.yaml > "$cfg"
    "$K" plant --config "$cfg" --duration $((DUR + 5)) 2> "$OUT/vdp_${rate}_${trig}.plant.log" &
    P=$!
    "$K" controller --config "$cfg" --duration "$DUR" --summary "$OUT/vdp_${rate}_${trig}.json" \
      2> "$OUT/vdp_${rate}_${trig}.controller.log"
    kill -TERM $P 2>/dev/null || true
    wait $P || true
  done
done
python3 - "$OUT" <<'PY'
import json, sys, os
out = sys.argv[1]
print("| rate | trigger | ticks | missed | period jitter p50 / p99 / max (us) | tick compute p50 / p99 (us) | state age p50 / p99 (us) | settled MSE |")
print("|---|---|---|---|---|---|---|---|")
for rate in (100, 1000):
    b = json.load(open(os.path.join(out, f"baseline_{rate}.json")))
    j = b["period_jitter_us"]
    print(f"| {rate} Hz | baseline: ticker alone | {b['ticks']} | {b['missed_ticks']} | {j['p50']:.0f} / {j['p99']:.0f} / {j['max']:.0f} | - | - | - |")
    for trig in ("timer", "state"):
        s = json.load(open(os.path.join(out, f"vdp_{rate}_{trig}.json")))
        j, c, a = s["period_jitter_us"], s["tick_compute_us"], s["state_age_us"]
        mse = s["tracking_mse_settled"]
        print(f"| {rate} Hz | {trig} | {s['ticks']} | {s['missed_ticks']} | {j['p50']:.0f} / {j['p99']:.0f} / {j['max']:.0f} | "
              f"{c['p50']:.0f} / {c['p99']:.0f} | {a['p50']:.0f} / {a['p99']:.0f} | {mse:.2e} |")
PY
