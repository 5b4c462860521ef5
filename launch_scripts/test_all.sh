#!/usr/bin/env bash
# Every check and test of knr, as CI runs it (.ci/run calls exactly this script).
# 0. test dependencies (launch_scripts/install_test_deps.sh); 1. formatting and lints, and the core
#    without the I/O crates; 2. build everything while the package registry is reachable;
# 3. run all tests offline inside a private network namespace (launch_scripts/isolated.sh),
#    so no test can send a packet anywhere but loopback.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "== test dependencies (Python DDS peers)"
launch_scripts/install_test_deps.sh
echo "== cargo fmt --check"
cargo fmt --all -- --check
# clippy and the core check in the release profile: their build scripts and proc macros are then
# the ones `cargo build --release` uses, built once
echo "== cargo clippy --release --all-targets -- -D warnings"
cargo clippy --release --all-targets -- -D warnings
echo "== the numeric core builds without the I/O crates (cargo check --lib --no-default-features)"
cargo check --release --lib --no-default-features
cargo clippy --release --lib --no-default-features -- -D warnings
echo "== build (release, all targets)"
cargo build --release --all-targets
echo "== tests (isolated network namespace, offline)"
# one test at a time: the real-time DDS tests must not load each other on two cores
RUST_TEST_THREADS=1 launch_scripts/isolated.sh cargo test --release --offline --all-targets
launch_scripts/isolated.sh cargo test --release --offline --doc
echo "== colcon package (colcon-ros-cargo): build and install tree"
launch_scripts/isolated.sh launch_scripts/colcon_check.sh
echo "== Python peer self-test and syntax of the ROS 2 scripts"
launch_scripts/isolated.sh python3 tests/peers/selftest.py
python3 -m py_compile launch_scripts/plant_rclpy.py launch/knr.launch.py launch_scripts/robot_cyclonedds.py launch_scripts/trajectory_cyclonedds.py launch_scripts/robot_msgs_dds.py
