#!/usr/bin/env bash
# Recording benchmark (not a test): the cost of `--record` on the control loop. knr plant +
# knr controller over DDS (Van der Pol, timer trigger, RATE Hz, default 1000), DURATION s per
# run (default 60), alternating runs without and with `--record` (ROUNDS pairs, default 2) so
# that drifts of the shared machine hit both alike; inside the private network namespace.
# Prints a Markdown table and the with/without ratios of the tick-time p99s.
#   launch_scripts/bench_record.sh [DURATION] [ROUNDS] [RATE] [OUTDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
DUR=${1:-60}
ROUNDS=${2:-2}
RATE=${3:-1000}
OUT=${4:-out/bench_record}
mkdir -p "$OUT"
cargo build --release --quiet
K=$PWD/target/release/knr
if [ "${KNR_ISOLATED:-}" != 1 ]; then
  exec launch_scripts/isolated.sh "$0" "$@"
fi
cfg="$OUT/vdp_${RATE}.yaml"
sed -e "s/^      rate_hz: .*/      rate_hz: ${RATE}.0/" config/van_der_pol.yaml > "$cfg"
for r in $(seq 1 "$ROUNDS"); do
  for mode in off on; do
    tag="$OUT/${mode}_${r}"
    rm -f "$tag.mcap"
    rec=()
    if [ "$mode" = on ]; then rec=(--record "$tag.mcap"); fi
    "$K" plant --config "$cfg" --duration $((DUR + 5)) 2> "$tag.plant.log" &
    P=$!
    "$K" controller --config "$cfg" --duration "$DUR" --summary "$tag.json" "${rec[@]}" \
      2> "$tag.controller.log"
    kill -TERM $P 2>/dev/null || true
    wait $P || true
  done
done
python3 - "$OUT" "$ROUNDS" "$RATE" <<'PY'
import json, os, sys
out, rounds, rate = sys.argv[1], int(sys.argv[2]), sys.argv[3]
print(f"| run ({rate} Hz, timer) | ticks | missed | compute p50 / p99 (us) | whole tick p50 / p99 (us) | jitter p99 (us) | recorded | dropped | file |")
print("|---|---|---|---|---|---|---|---|---|")
agg = {"off": [], "on": []}
for r in range(1, rounds + 1):
    for mode in ("off", "on"):
        s = json.load(open(os.path.join(out, f"{mode}_{r}.json")))
        c, w, j = s["tick_compute_us"], s["details"]["tick_total_us"], s["period_jitter_us"]
        rec = s["details"].get("recording") or {}
        n = sum(rec.get("messages", {}).values()) if rec else 0
        size = f"{rec.get('bytes', 0) / 1e6:.1f} MB" if rec else "-"
        agg[mode].append(s)
        print(f"| {mode} #{r} | {s['ticks']} | {s['missed_ticks']} | {c['p50']:.0f} / {c['p99']:.0f} | "
              f"{w['p50']:.0f} / {w['p99']:.0f} | {j['p99']:.0f} | {n if rec else '-'} | {rec.get('dropped', '-') if rec else '-'} | {size} |")
def mean(mode, f):
    v = [f(s) for s in agg[mode]]
    return sum(v) / len(v)
for name, f in (("compute p99", lambda s: s["tick_compute_us"]["p99"]),
                ("whole tick p99", lambda s: s["details"]["tick_total_us"]["p99"]),
                ("missed ticks", lambda s: s["missed_ticks"])):
    off, on = mean("off", f), mean("on", f)
    ratio = f"{on / off:.3f}" if off > 0 else "-"
    print(f"\n{name}: without {off:.1f}, with {on:.1f}, with / without {ratio}", end="")
print()
PY
