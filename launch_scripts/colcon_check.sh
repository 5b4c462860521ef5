#!/usr/bin/env bash
# The colcon package test: `colcon build --packages-select knr` with colcon-core, colcon-cargo
# and colcon-ros-cargo from PyPI and cargo-ament-build from crates.io (all installed by
# install_test_deps.sh), in a fresh workspace whose src/knr is this repository; then the install
# tree is checked: lib/knr/{knr,controller,plant}, share/knr/{package.xml,launch,config}, the
# ament index entry, and `lib/knr/controller --help` runs knr's controller.
#
# Offline (run it inside isolated.sh): colcon-ros-cargo builds with `--target-dir build/knr`;
# that directory is made a link to this repository's target/ so cargo reuses what
# `cargo build --release` built instead of building everything again (about 5 minutes on two
# cores). Prints the install tree.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
ws="$(mktemp -d)"
trap 'rm -rf "$ws"' EXIT
mkdir -p "$ws/src" "$ws/build"
ln -s "$repo" "$ws/src/knr"
ln -s "$repo/target" "$ws/build/knr"
cd "$ws"
export CARGO_NET_OFFLINE=true
colcon build --packages-select knr --base-paths src --cargo-args --release --features cli 2>&1 | tail -20
inst="$ws/install/knr"
fail() { echo "colcon_check: $*" >&2; exit 1; }
for f in lib/knr/knr lib/knr/controller lib/knr/plant; do
  [ -x "$inst/$f" ] || fail "no executable $f"
done
for f in share/knr/package.xml share/knr/launch/knr.launch.py share/knr/config/van_der_pol.yaml \
         share/knr/config/unicycle.yaml share/ament_index/resource_index/packages/knr; do
  [ -e "$inst/$f" ] || fail "no $f"
done
"$inst/lib/knr/controller" --help | grep -q -- "--config" || fail "lib/knr/controller --help"
"$inst/lib/knr/plant" --help | grep -q -- "--clock" || fail "lib/knr/plant --help"
echo "== install tree (install/knr)"
(cd "$inst" && find . -path ./share/knr/rust -prune -o -print | sort | grep -v '^\.$' | head -60)
echo "colcon_check: ok"
