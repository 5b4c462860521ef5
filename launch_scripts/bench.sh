#!/usr/bin/env bash
# Every benchmark comparison in one command (not a test; about 19 minutes with the defaults):
# 1. the control loop over DDS against the bare ticker (`knr bench-timer`) run just before it,
#    at 100 Hz and 1 kHz, timer and state trigger, and 1 kHz with the real-time settings
#    (launch_scripts/bench_loop.sh, inside the private network namespace);
# 2. whole offline runs against the numpy implementation of the same algorithm
#    (launch_scripts/bench_offline.sh);
# 3. many controllers per process (`--instances N`, N of FLEET_NS, default "1 50 100") against
#    the bare ticker and against N processes (N of FLEET_PROC_NS, default "1 25")
#    (launch_scripts/bench_fleet.sh; about 8 more minutes with the defaults);
# 4. state -> command latency with a Cyclone DDS plant peer: `knr controller` (state trigger)
#    against `knr bench-echo`, ros2-client alone (launch_scripts/bench_latency.sh);
# 5. one `publish` of each per-tick message against its serialization, in bursts and once every
#    10 ms (launch_scripts/bench_publish.sh, criterion's benches/publish.rs; about 1 minute).
# Each ratio is to a baseline measured in this same run. The tables replace the section between
# the `bench.sh` markers at the top of BENCHMARKS.md, headed with the date, commit and command.
#   launch_scripts/bench.sh [LOOP_S (30)] [KNR_RUNS (20)] [NUMPY_RUNS (1)] [OUTDIR (out/bench)]
set -euo pipefail
cd "$(dirname "$0")/.."
DUR=${1:-30}
RUNS=${2:-20}
NRUNS=${3:-1}
OUT=${4:-out/bench}
mkdir -p "$OUT"
echo "== the control loop over DDS against the bare ticker (${DUR} s per row)" >&2
launch_scripts/bench_loop.sh "$DUR" "$OUT/loop" > "$OUT/loop.md"
echo "== offline runs against numpy (${RUNS} knr runs, ${NRUNS} numpy runs per row)" >&2
launch_scripts/bench_offline.sh "$RUNS" "$NRUNS" "$OUT/offline" > "$OUT/offline.md"
echo "== many controllers per process (${DUR} s per row)" >&2
launch_scripts/bench_fleet.sh "$DUR" "${FLEET_NS:-1 50 100}" "${FLEET_PROC_NS:-1 25}" "$OUT/fleet" > "$OUT/fleet.md"
echo "== state -> command latency against ros2-client alone (${DUR} s per row)" >&2
launch_scripts/bench_latency.sh "$DUR" 100 "$OUT/latency" > "$OUT/latency.md"
echo "== one publish of each message against its serialization (criterion)" >&2
launch_scripts/bench_publish.sh > "$OUT/publish.md"
python3 - "$OUT" "$DUR $RUNS $NRUNS" "$(git rev-parse --short HEAD)$(git diff --quiet || echo '+changes')" <<'PY'
import datetime, sys
out, args, commit = sys.argv[1:4]
begin, end = "<!-- bench.sh: begin -->", "<!-- bench.sh: end -->"
when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
body = f"""{begin}
## Latest `launch_scripts/bench.sh {args}` ({when}, commit {commit})

Written by the command itself; every ratio is to a baseline of this same run. The sections
below it are earlier runs, kept with their analysis.

### The control loop over DDS against the bare ticker (`bench_loop.sh`)

{open(f"{out}/loop.md").read().strip()}

### Whole offline runs against numpy (`bench_offline.sh`)

{open(f"{out}/offline.md").read().strip()}

### Many controllers per process against the bare ticker and N processes (`bench_fleet.sh`)

{open(f"{out}/fleet.md").read().strip()}

### State -> command latency against ros2-client alone (`bench_latency.sh`)

{open(f"{out}/latency.md").read().strip()}

### One `publish` of each message against its serialization (`bench_publish.sh`)

{open(f"{out}/publish.md").read().strip()}
{end}"""
text = open("BENCHMARKS.md").read()
if begin in text and end in text:
    text = text[: text.index(begin)] + body + text[text.index(end) + len(end):]
else:
    cut = text.index("\n## ")  # after the introduction, before the first section
    text = text[:cut] + "\n\n" + body + "\n" + text[cut:]
open("BENCHMARKS.md", "w").write(text)
print(f"BENCHMARKS.md: the bench.sh section rewritten ({when}, commit {commit})", file=sys.stderr)
PY
