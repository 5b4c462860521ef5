#!/usr/bin/env bash
# Offline-speed benchmark (not a test): whole `knr sim` runs (identification included) against
# launch_scripts/offline_numpy.py, the same algorithm written the straightforward numpy way,
# for every example and method, both measured here, one after the other, on this machine.
# Prints a Markdown table: mean wall time per run of each, their ratio, and both MSEs (NR's
# agree to rounding; KNR's in distribution: the two draw different random trials).
#   launch_scripts/bench_offline.sh [KNR_RUNS] [NUMPY_RUNS] [OUTDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-20}
NRUNS=${2:-1}
OUT=${3:-out/bench_offline}
mkdir -p "$OUT"
cargo build --release --quiet
# the numpy baseline's packages (not needed by the tests)
python3 -c "import numpy, yaml" 2>/dev/null || PIP_ROOT_USER_ACTION=ignore python3 -m pip install \
  --quiet --disable-pip-version-check -r launch_scripts/requirements-bench.txt
K=$PWD/target/release/knr
for ex in van_der_pol overhead_crane diff_drive; do
  "$K" sim "config/$ex.yaml" --runs "$RUNS" --json "$OUT/$ex.knr.json" > /dev/null
  python3 launch_scripts/offline_numpy.py "config/$ex.yaml" --runs "$NRUNS" --json "$OUT/$ex.numpy.json" > /dev/null
done
python3 - "$OUT" <<'PY'
import json, sys
out = sys.argv[1]
print("| example | method | knr per run | numpy per run | ratio | knr MSE | numpy MSE |")
print("|---|---|---|---|---|---|---|")
for ex in ["van_der_pol", "overhead_crane", "diff_drive"]:
    k = {r["method"]: r for r in json.load(open(f"{out}/{ex}.knr.json"))["results"]}
    p = {r["method"]: r for r in json.load(open(f"{out}/{ex}.numpy.json"))["results"]}
    for m in ["nr", "knr"]:
        a, b = k[m], p[m]
        print(f"| {ex} | {m.upper()} | {a['time_s']*1e3:.2f} ms ({a['runs']} runs) | "
              f"{b['time_s']*1e3:.0f} ms ({b['runs']}) | {b['time_s']/a['time_s']:.0f}x | "
              f"{a['mse']:.4g} | {b['mse']:.4g} |")
PY
