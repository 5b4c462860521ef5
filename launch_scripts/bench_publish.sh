#!/usr/bin/env bash
# One `publish` of each per-tick message against its CDR serialization, in bursts and once every
# 10 ms (as a 100 Hz tick publishes), inside the private network namespace: benches/publish.rs
# (criterion), then its median estimates as a Markdown table with the ratios, on stdout.
#   launch_scripts/bench_publish.sh
set -euo pipefail
cd "$(dirname "$0")/.."
launch_scripts/isolated.sh cargo bench --offline --bench publish >&2
python3 - <<'PY'
import json, os

def median_us(*path):
    f = os.path.join("target", "criterion", *path, "new", "estimates.json")
    return json.load(open(f))["median"]["point_estimate"] / 1000.0

print("| message | publish, bursts of 32 (us) | its CDR serialization (us) | publish x serialization | publish once every 10 ms (us) | x bursts |")
print("|---|---|---|---|---|---|")
for msg, note in [("command", ""), ("status", ""), ("diagnostics", " (with building it: its clone alone %.2f us)"), ("state", " (the plant's)")]:
    pub, ser = median_us(f"publish_{msg}"), median_us(f"serialize_{msg}")
    idle = os.path.isdir(os.path.join("target", "criterion", "after_10ms_idle", f"publish_{msg}"))
    cold = f"{median_us('after_10ms_idle', f'publish_{msg}'):.2f} | {median_us('after_10ms_idle', f'publish_{msg}') / pub:.1f}x" if idle else "- | -"
    if "%" in note:
        note = note % median_us("clone_diagnostics")
    print(f"| {msg}{note} | {pub:.2f} | {ser:.3f} | {pub / ser:.1f}x | {cold} |")
ser_cold = median_us("after_10ms_idle", "serialize_command")
print(f"\nThe command's serialization alone once every 10 ms: {ser_cold:.3f} us ({ser_cold / median_us('serialize_command'):.1f}x its bursts).")
PY
