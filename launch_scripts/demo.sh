#!/usr/bin/env bash
# The closed loop as two separate processes, the way you would start them by hand:
#   launch_scripts/demo.sh [EXAMPLE] [DURATION] [OUTDIR]
# EXAMPLE: van_der_pol (default), overhead_crane, diff_drive (config/EXAMPLE.yaml).
# Runs inside the private network namespace of isolated.sh (loopback only) unless
# KNR_USE_HOST_NETWORK=1, which runs on the host's network (real robots, other machines).
# Writes OUTDIR/summary.json and OUTDIR/{plant,controller}.log; prints the summary.
set -euo pipefail
cd "$(dirname "$0")/.."
EXAMPLE=${1:-van_der_pol}
DUR=${2:-60}
OUT=${3:-out/demo_sh}
CFG=config/$EXAMPLE.yaml
[ -f "$CFG" ] || { echo "no config $CFG" >&2; exit 2; }
if [ "${KNR_ISOLATED:-}" != 1 ] && [ "${KNR_USE_HOST_NETWORK:-}" != 1 ]; then
  cargo build --release --quiet
  exec launch_scripts/isolated.sh "$0" "$@"
fi
K=$PWD/target/release/knr
[ -x "$K" ] || cargo build --release --quiet
mkdir -p "$OUT"
"$K" plant --config "$CFG" --duration $((DUR + 5)) 2> "$OUT/plant.log" &
PLANT=$!
trap 'kill -TERM $PLANT 2>/dev/null || true' EXIT
"$K" controller --config "$CFG" --duration "$DUR" --progress --summary "$OUT/summary.json" \
  2> "$OUT/controller.log"
kill -TERM $PLANT 2>/dev/null || true
wait $PLANT || true
trap - EXIT
echo "summary: $OUT/summary.json; logs: $OUT/plant.log, $OUT/controller.log"
