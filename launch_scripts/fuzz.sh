#!/usr/bin/env bash
# Fuzz every decoder knr exposes, with cargo fuzz (libFuzzer; nightly toolchain):
#   launch_scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]
# Default 300 s per target, targets expr params message mcap (fuzz/fuzz_targets, entry points
# in src/fuzz.rs). Seeds are (re)written into fuzz/corpus/TARGET first; the corpus grows in
# place (commit what it adds). A crash leaves fuzz/artifacts/TARGET/crash-*: copy it into
# fuzz/regressions/TARGET/ so the unit test `fuzz::tests` replays it on every CI run (one that
# still aborts the process goes to fuzz/known_crashes/TARGET/ until it is fixed). Minimise a
# grown corpus before committing it: cargo +nightly fuzz cmin TARGET fuzz/corpus/TARGET.
# Sort crash files on the stable toolchain:
#   KNR_FUZZ=mcap:FILE cargo test --release --lib fuzz::tests::replay_one -- --ignored
# Prints one line per target: executions, corpus size, crashes; exits 1 if one crashed.
# On a fresh machine it first installs cargo-fuzz and builds the targets (crates from the
# registry), then runs itself again inside isolated.sh's namespace: the fuzzing needs no network.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${KNR_ISOLATED:-}" != 1 ]; then
  command -v cargo-fuzz >/dev/null || cargo install --locked cargo-fuzz@0.13.2
  cargo +nightly fuzz build
  cargo test --release --quiet --lib --no-run
  exec launch_scripts/isolated.sh "$0" "$@"
fi
export CARGO_NET_OFFLINE=true
SECS=${1:-300}
shift || true
TARGETS=("$@")
[ ${#TARGETS[@]} -gt 0 ] || TARGETS=(expr params message mcap)
cargo test --release --offline --quiet --lib fuzz::tests::write_fuzz_seeds -- --ignored >/dev/null
# the recordings that seed the mcap target (kept apart: `cargo fuzz cmin` renames corpus files)
mkdir -p fuzz/corpus/mcap && cp fuzz/seeds/mcap/*.mcap fuzz/corpus/mcap/
status=0
for t in "${TARGETS[@]}"; do
  mkdir -p "fuzz/corpus/$t" "fuzz/artifacts/$t"
  max_len=4096 malloc=1024
  # mcap 0.26 reserves what a string's length field claims (up to 4 GiB) before it reads it:
  # untouched virtual memory on Linux, so it is let through by malloc size (RSS still capped)
  [ "$t" = mcap ] && max_len=65536 malloc=4200
  log=$(mktemp)
  # -rss_limit_mb: a decoder that allocates what a length field claims fails here
  if cargo +nightly fuzz run "$t" "fuzz/corpus/$t" -- -max_total_time="$SECS" \
      -max_len=$max_len -rss_limit_mb=1024 -malloc_limit_mb=$malloc -timeout=10 -print_final_stats=1 >"$log" 2>&1; then
    crashed=0
  else
    crashed=1; status=1
  fi
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
  rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
  files=$(ls "fuzz/corpus/$t" | wc -l)
  echo "fuzz $t: ${SECS}s, $execs executions ($rate/s), corpus $files files, crashed=$crashed"
  [ $crashed = 0 ] || { tail -n 40 "$log"; ls "fuzz/artifacts/$t"; }
  rm -f "$log"
done
exit $status
