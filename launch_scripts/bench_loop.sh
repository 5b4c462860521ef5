#!/usr/bin/env bash
# Loop benchmark (not a test): knr plant + knr controller over DDS (Van der Pol) at 100 Hz and
# 1 kHz, timer and state trigger and timer with `controller.phase_lock`, DURATION s each
# (default 60), one pair at a time, inside the private network namespace; then 1 kHz timer
# with the real-time settings (SCHED_FIFO 80, controller pinned to CPU 1 and plant to CPU 0,
# memory locked) against the bare ticker with the same settings. Each rate's baseline is
# `knr bench-timer` run just before it. Prints a Markdown table from each run's summary.json,
# with the ratios to the baseline.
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
RT_CTL=(-p controller.thread_priority:=80 -p "controller.cpu_affinity:=[1]" -p controller.lock_memory:=true)
RT_PLANT=(-p controller.thread_priority:=80 -p "controller.cpu_affinity:=[0]" -p controller.lock_memory:=true)
# one pair: TAG RATE TRIGGER [rt|lock]
pair() {
  local tag=$1 rate=$2 trig=$3 mode=${4:-}
  local cfg="$OUT/vdp_${rate}_${trig}.yaml"
  sed -e "s/^      rate_hz: .*/      rate_hz: ${rate}.0/" \
      -e "s/^    controller:/    controller:\n      trigger: ${trig}/" config/van_der_pol.yaml > "$cfg"
  local pargs=() cargs=()
  if [ "$mode" = rt ]; then pargs=(--ros-args "${RT_PLANT[@]}"); cargs=(--ros-args "${RT_CTL[@]}"); fi
  if [ "$mode" = lock ]; then cargs=(--ros-args -p controller.phase_lock:=true); fi
  "$K" plant --config "$cfg" --duration $((DUR + 5)) "${pargs[@]}" 2> "$OUT/$tag.plant.log" &
  local P=$!
  "$K" controller --config "$cfg" --duration "$DUR" --summary "$OUT/$tag.json" "${cargs[@]}" \
    2> "$OUT/$tag.controller.log"
  kill -TERM $P 2>/dev/null || true
  wait $P || true
}
for rate in 100 1000; do
  # baseline: the steady ticker alone on this machine, same rate and duration
  "$K" bench-timer --rate "$rate" --duration "$DUR" > "$OUT/baseline_${rate}.json"
  for trig in timer state; do
    pair "vdp_${rate}_${trig}" "$rate" "$trig"
  done
  pair "vdp_${rate}_timer_lock" "$rate" timer lock
done
"$K" bench-timer --rate 1000 --duration "$DUR" --thread-priority 80 --cpu-affinity 1 --lock-memory \
  > "$OUT/baseline_1000_rt.json"
pair vdp_1000_timer_rt 1000 timer rt
python3 - "$OUT" <<'PY'
import json, sys, os
out = sys.argv[1]
load = lambda name: json.load(open(os.path.join(out, name)))
print("| rate | trigger | ticks | missed (x baseline) | period jitter p50 / p99 / p99.9 / max (us) | p99 x baseline | tick compute p50 / p99 (us) | state age p50 / p99 (us) | settled MSE |")
print("|---|---|---|---|---|---|---|---|---|")
def jit(j):
    return f"{j['p50']:.0f} / {j['p99']:.0f} / {j.get('p999', float('nan')):.0f} / {j['max']:.0f}"
def ratio(a, b):
    return f"{a / b:.2f}x" if b else ("1.00x" if a == b else "inf")
for rate, suffix, label in ((100, "", ""), (1000, "", ""), (1000, "_rt", " real-time settings")):
    b = load(f"baseline_{rate}{suffix}.json")
    bj = b["period_jitter_us"]
    print(f"| {rate} Hz | baseline: ticker alone{label} | {b['ticks']} | {b['missed_ticks']} | {jit(bj)} | - | - | - | - |")
    trigs = ("timer", "state", "timer_lock") if not suffix else ("timer",)
    for trig in trigs:
        s = load(f"vdp_{rate}_{trig}{suffix}.json")
        if trig == "timer_lock":
            trig = f"timer, phase lock (locked {s.get('phase_locked_ticks', 0)} ticks)"
        j, c, a = s["period_jitter_us"], s["tick_compute_us"], s["state_age_us"]
        mse = s["tracking_mse_settled"]
        mse = "-" if mse is None else f"{mse:.2e}"  # none when the run never settled (too short)
        rt = s["details"].get("realtime") or {}
        note = f" ({', '.join(f'{k} {v}' for k, v in rt.items() if v != 'off')})" if suffix else ""
        print(f"| {rate} Hz | {trig}{label}{note} | {s['ticks']} | {s['missed_ticks']} ({ratio(s['missed_ticks'], b['missed_ticks'])}) | {jit(j)} | "
              f"{ratio(j['p99'], bj['p99'])} | {c['p50']:.0f} / {c['p99']:.0f} | {a['p50']:.0f} / {a['p99']:.0f} | {mse} |")
PY
