#!/usr/bin/env bash
# Soak run (not a test): knr plant + knr controller over DDS (Van der Pol) at 1 kHz for MINUTES
# (default 10), the controller recording (MCAP, split at 512 MB), status every tick and
# /diagnostics once a second, inside the private network namespace. The resident set size of
# both processes is sampled every 10 s (/proc/PID/status VmRSS) into OUTDIR/rss.csv.
#   launch_scripts/soak.sh [MINUTES] [OUTDIR]
# At the end: RSS at 1, 5, 10, 30 and 60 min (those the run reached), the growth of each
# process from 1 min (after warm-up: explore, first fits, the buffer full) to the end, panics
# in the logs, the controller's exit status, and every recorded file validated by the `mcap`
# and `rosbags` readers (tests/peers/check_bag.py). Exit 1 if the controller's RSS grew by
# 1 MiB or more after warm-up, a process panicked or failed, or a file does not validate.
set -euo pipefail
cd "$(dirname "$0")/.."
MIN=${1:-10}
OUT=${2:-out/soak}
# KNR_BIN: another knr binary (e.g. a copy, so a rebuild during a long soak cannot touch it)
if [ "${KNR_ISOLATED:-}" != 1 ]; then
  [ -n "${KNR_BIN:-}" ] || cargo build --release --quiet
  exec launch_scripts/isolated.sh "$0" "$@"
fi
K=${KNR_BIN:-$PWD/target/release/knr}
DUR=$((MIN * 60))
rm -rf "$OUT" && mkdir -p "$OUT"
cfg="$OUT/vdp_1khz.yaml"
sed -e "s/^      rate_hz: .*/      rate_hz: 1000.0/" config/van_der_pol.yaml > "$cfg"
"$K" plant --config "$cfg" --duration $((DUR + 15)) 2> "$OUT/plant.log" &
P=$!
"$K" controller --config "$cfg" --duration "$DUR" --record "$OUT/run.mcap" --record-split-mb 512 \
  --summary "$OUT/summary.json" 2> "$OUT/controller.log" &
C=$!
rss() { awk '/^VmRSS:/ {print $2}' "/proc/$1/status" 2>/dev/null || echo ""; }
echo "t_s,controller_rss_kib,plant_rss_kib" > "$OUT/rss.csv"
start=$(date +%s)
while kill -0 $C 2>/dev/null; do
  c=$(rss $C); p=$(rss $P)
  [ -n "$c" ] && echo "$(( $(date +%s) - start )),$c,$p" >> "$OUT/rss.csv"
  sleep 10
done
crc=0; wait $C || crc=$?
kill -TERM $P 2>/dev/null || true
prc=0; wait $P || prc=$?
python3 - "$OUT" "$crc" "$prc" <<'PY'
import csv, glob, json, os, subprocess, sys
out, crc, prc = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
rows = [(int(r["t_s"]), int(r["controller_rss_kib"]), int(r["plant_rss_kib"] or 0))
        for r in csv.DictReader(open(os.path.join(out, "rss.csv")))]
def at(minute):
    best = min(rows, key=lambda r: abs(r[0] - 60 * minute))
    return best if abs(best[0] - 60 * minute) <= 15 else None
ok = True
print("| time | controller RSS (KiB) | plant RSS (KiB) |")
print("|---|---|---|")
for m in (1, 5, 10, 30, 60):
    r = at(m)
    if r:
        print(f"| {m} min | {r[1]} | {r[2]} |")
warm, end = at(1), rows[-1]
if warm is None:
    sys.exit("soak: the run did not reach 1 min")
grow_c, grow_p = end[1] - warm[1], end[2] - warm[2]
print(f"| end ({end[0]} s) | {end[1]} | {end[2]} |")
print(f"\ngrowth after warm-up (1 min to {end[0]} s): controller {grow_c} KiB, plant {grow_p} KiB")
peak = max(r[1] for r in rows[6:]) - warm[1] if len(rows) > 6 else 0
print(f"controller peak above its 1-min RSS: {peak} KiB")
if grow_c >= 1024:
    print("FAIL: the controller grew by 1 MiB or more"); ok = False
for name in ("controller.log", "plant.log"):
    text = open(os.path.join(out, name), errors="replace").read()
    if "panicked" in text:
        print(f"FAIL: a panic in {name}"); ok = False
if crc != 0 or prc not in (0, 143):
    print(f"FAIL: exit status controller {crc}, plant {prc}"); ok = False
s = json.load(open(os.path.join(out, "summary.json")))
print(f"controller: {s['ticks']} ticks, {s['missed_ticks']} missed, settled MSE {s['tracking_mse_settled']:.2e}, "
      f"rejected {s['rejected_messages']}, state timeouts {s['state_timeouts']}, tick compute p50/p99 {s['tick_compute_us']['p50']:.0f}/{s['tick_compute_us']['p99']:.0f} us")
rec = s["details"]["recording"]
print(f"recording: {sum(rec['messages'].values())} messages, {rec['dropped']} dropped, {len(rec['files'])} files, error {rec['error']}")
if rec["dropped"] or rec["error"]:
    print("FAIL: the recorder dropped messages or failed"); ok = False
files = sorted(glob.glob(os.path.join(out, "run*.mcap")))
for f in files:
    r = subprocess.run([sys.executable, "tests/peers/check_bag.py", f], capture_output=True, text=True)
    if r.returncode != 0:
        print(f"FAIL: {f}: {r.stderr.strip()}"); ok = False
        continue
    mc = json.loads(r.stdout)["mcap"]
    n = sum(c["count"] for c in mc["channels"].values())
    print(f"{os.path.basename(f)}: valid ({n} messages, {os.path.getsize(f) / 1e6:.0f} MB; mcap and rosbags readers)")
if not files:
    print("FAIL: no recording"); ok = False
print("soak: " + ("ok" if ok else "FAILED"))
sys.exit(0 if ok else 1)
PY
