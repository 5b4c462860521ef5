#!/usr/bin/env bash
# Offline-speed benchmark (not a test): whole `knr sim` runs (identification included) against
# launch_scripts/offline_numpy.py, the same algorithm written the straightforward numpy way,
# for every example and method, both measured here, one after the other, on this machine.
# Prints a Markdown table: mean wall time per run of each, their ratio, and both MSEs (NR's
# agree to rounding; KNR's in distribution: the two draw different random trials).
#
# Why rounds: this VM's speed drifts by up to 2-3x over minutes (another tenant), and a knr row
# takes seconds where its numpy row takes up to half a minute, so one knr-then-numpy pair can
# land in different phases. Each round runs knr, then numpy, for one example; the ratio of each
# round is its own numpy time over its own knr time, and the table gives the median of the
# rounds' ratios with their range.
#   launch_scripts/bench_offline.sh [KNR_RUNS] [NUMPY_RUNS] [OUTDIR] [ROUNDS]
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-20}
NRUNS=${2:-1}
OUT=${3:-out/bench_offline}
ROUNDS=${4:-3}
mkdir -p "$OUT"
cargo build --release --quiet
# the numpy baseline's packages (not needed by the tests)
python3 -c "import numpy, yaml" 2>/dev/null || PIP_ROOT_USER_ACTION=ignore python3 -m pip install \
  --quiet --disable-pip-version-check -r launch_scripts/requirements-bench.txt
K=$PWD/target/release/knr
for ex in van_der_pol overhead_crane diff_drive; do
  for r in $(seq "$ROUNDS"); do
    "$K" sim "config/$ex.yaml" --runs "$RUNS" --json "$OUT/$ex.knr.$r.json" > /dev/null
    python3 launch_scripts/offline_numpy.py "config/$ex.yaml" --runs "$NRUNS" --json "$OUT/$ex.numpy.$r.json" > /dev/null
  done
done
python3 - "$OUT" "$ROUNDS" <<'PY'
import json, statistics, sys
out, rounds = sys.argv[1], int(sys.argv[2])
def rows(ex, who, r):
    return {x["method"]: x for x in json.load(open(f"{out}/{ex}.{who}.{r}.json"))["results"]}
print(f"| example | method | knr per run | numpy per run | ratio, median of {rounds} rounds (range) | knr MSE | numpy MSE |")
print("|---|---|---|---|---|---|---|")
for ex in ["van_der_pol", "overhead_crane", "diff_drive"]:
    k = [rows(ex, "knr", r) for r in range(1, rounds + 1)]
    p = [rows(ex, "numpy", r) for r in range(1, rounds + 1)]
    for m in ["nr", "knr"]:
        kt = [x[m]["time_s"] for x in k]
        pt = [x[m]["time_s"] for x in p]
        ratios = [b / a for a, b in zip(kt, pt)]
        med = statistics.median
        print(f"| {ex} | {m.upper()} | {med(kt)*1e3:.2f} ms ({k[0][m]['runs']} runs) | "
              f"{med(pt)*1e3:.0f} ms ({p[0][m]['runs']}) | {med(ratios):.0f}x "
              f"({min(ratios):.0f}-{max(ratios):.0f}x) | {k[0][m]['mse']:.4g} | {p[0][m]['mse']:.4g} |")
PY
