#!/usr/bin/env bash
# Install what the tests need beyond the Rust toolchain: the Python packages of the peer tests
# (cyclonedds: Eclipse Cyclone DDS, the DDS of rmw_cyclonedds; rosbags and mcap: bag checks)
# and system tools (below), and the npm packages of the Foxglove client
# (tests/peers/foxglove). Idempotent; needs the package registries, so it runs
# before the tests enter the network namespace.
set -euo pipefail
cd "$(dirname "$0")/.."
# system tools: ip and unshare (isolated.sh), iptables (the packet-loss tests), openssl
# (make_keystore.sh), OpenSSL's headers and pkg-config (RustDDS's DDS Security links OpenSSL)
need=()
command -v ip >/dev/null 2>&1 || need+=(iproute2)
command -v unshare >/dev/null 2>&1 || need+=(util-linux)
command -v iptables >/dev/null 2>&1 || need+=(iptables)
command -v openssl >/dev/null 2>&1 || need+=(openssl)
command -v pkg-config >/dev/null 2>&1 || need+=(pkg-config)
pkg-config --exists openssl 2>/dev/null || need+=(libssl-dev)
if [ ${#need[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq && $SUDO apt-get install -y -qq "${need[@]}"
  else
    echo "install: ${need[*]}" >&2
    exit 1
  fi
fi
PIP_ROOT_USER_ACTION=ignore python3 -m pip install --quiet --disable-pip-version-check -r launch_scripts/requirements-test.txt
python3 -c "import cyclonedds, rosbags, mcap, colcon_ros_cargo" && echo 'python test deps: ok'
# cargo-ament-build: the cargo subcommand colcon-ros-cargo builds with (launch_scripts/colcon_check.sh);
# its PyPI wheel (a colcon-ros-cargo dependency) carries the binary, crates.io is the fallback
if ! cargo ament-build --help >/dev/null 2>&1; then
  cargo install --quiet --locked cargo-ament-build@0.1.11
fi
cargo ament-build --help >/dev/null && echo 'cargo-ament-build: ok'
# the Foxglove WebSocket client of the live-view test (tests/peers/foxglove): Foxglove's own npm
# packages, at the versions package-lock.json pins; needs Node.js and npm
if ! command -v npm >/dev/null 2>&1; then
  echo "install Node.js (18 or later) and npm: the live-view test's Foxglove client runs on it" >&2
  exit 1
fi
(cd tests/peers/foxglove && npm ci --silent --no-audit --no-fund)
node -e "require('./tests/peers/foxglove/node_modules/@foxglove/ws-protocol')" && echo 'foxglove client: ok'
