#!/usr/bin/env bash
# Every check and test of knr, as CI runs it (.ci/run calls exactly this script).
# 1. formatting and lints; 2. build everything while the package registry is reachable;
# 3. run all tests offline inside a private network namespace (launch_scripts/isolated.sh),
#    so no test can send a packet anywhere but loopback.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy --all-targets -- -D warnings"
cargo clippy --all-targets -- -D warnings
echo "== build (release, all targets)"
cargo build --release --all-targets
echo "== tests (isolated network namespace, offline)"
launch_scripts/isolated.sh cargo test --release --offline --all-targets
launch_scripts/isolated.sh cargo test --release --offline --doc
