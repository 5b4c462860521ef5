#!/usr/bin/env bash
# Many controllers per process (benchmark, not a test): for each N, `knr plant --instances N`
# and `knr controller --instances N` (one process, one DDS participant, one fit pool) at 100 Hz
# (Van der Pol, 10 s of exploration), against the bare ticker (`knr bench-timer --rate 100`)
# run just before; for the N of PROC_NS also N separate `knr controller` processes against the
# same one-process plants (what a user does otherwise). Inside the private network namespace.
# Prints a Markdown table (CPU from each process's rusage, worst instance's missed ticks and
# p99 jitter, settled MSE) and Mermaid charts of N against CPU, jitter and MSE. Each N runs twice
# in one process: default scheduling, and the loops at SCHED_FIFO 80 (controller.thread_priority,
# both processes) against the bare ticker with the same.
#   launch_scripts/bench_fleet.sh [DURATION (40)] [NS ("1 10 25 50 100")] [PROC_NS ("1 10 25")] [OUTDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
DUR=${1:-40}
NS=${2:-1 10 25 50 100}
PROC_NS=${3:-1 10 25}
OUT=${4:-out/bench_fleet}
mkdir -p "$OUT"
cargo build --release --quiet
if [ "${KNR_ISOLATED:-}" != 1 ]; then
  exec launch_scripts/isolated.sh "$0" "$@"
fi
exec python3 launch_scripts/bench_fleet.py "$PWD/target/release/knr" "$DUR" "$NS" "$PROC_NS" "$OUT"
