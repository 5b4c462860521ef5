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
# Two shards at once, each in its own network namespace (so neither sees the other's DDS
# traffic, domains or iptables rules), one test at a time within each. The first holds the
# tests whose figures depend on timing (tracking against offline bounds, faults, floods,
# changing plants, the demo, tracking under DDS Security's crypto) and every non-DDS test; the
# second the ROS 2 behaviour tests (names, QoS, parameters, lifecycle, bags, keystore refusals,
# interop), whose processes are light. A name pattern below picks the second shard in every
# test binary (lib, bins, tests); the first skips exactly those, then runs the criterion benches
# once each (they take no test filters). The DDS `hostile::` floods run last, alone: beside the
# second shard, decoding 1e6-element arrays cost the controller a state timeout (a CI run), as
# the secured tracking test in the second shard had 5 states refused as out of order.
ROS_SHARD=(adapters:: fleet:: interop:: lifecycle:: observers:: params:: plant_changes::
  record_bags::a_plant_side record_bags::identify_reproduces record_bags::record_dir
  record_bags::sigint ros_args:: security::a_ services:: simtime:: terminal::)
skips=()
for p in "${ROS_SHARD[@]}" hostile::; do skips+=(--skip "$p"); done
RUST_TEST_THREADS=1 launch_scripts/isolated.sh cargo test --release --offline --lib --bins --tests \
  -- "${ROS_SHARD[@]}" > target/test_ros_shard.log 2>&1 &
ros_shard=$!
rt_status=0
RUST_TEST_THREADS=1 launch_scripts/isolated.sh cargo test --release --offline --lib --bins --tests \
  -- "${skips[@]}" || rt_status=$?
[ "$rt_status" != 0 ] || launch_scripts/isolated.sh cargo test --release --offline --benches || rt_status=$?
ros_status=0
wait "$ros_shard" || ros_status=$?
echo "== tests, ROS 2 behaviour shard (ran beside the above; target/test_ros_shard.log)"
cat target/test_ros_shard.log
echo "== tests, DDS hostile traffic (alone)"
RUST_TEST_THREADS=1 launch_scripts/isolated.sh cargo test --release --offline --test dds hostile:: \
  || rt_status=$?
if [ "$rt_status" != 0 ] || [ "$ros_status" != 0 ]; then
  echo "tests failed: timing shard exit $rt_status, ROS 2 behaviour shard exit $ros_status" >&2
  exit 1
fi
launch_scripts/isolated.sh cargo test --release --offline --doc
echo "== colcon package (colcon-ros-cargo): build and install tree"
launch_scripts/isolated.sh launch_scripts/colcon_check.sh
echo "== Python peer self-test and syntax of the ROS 2 scripts"
launch_scripts/isolated.sh python3 tests/peers/selftest.py
python3 -m py_compile launch_scripts/plant_rclpy.py launch/knr.launch.py launch_scripts/robot_cyclonedds.py launch_scripts/trajectory_cyclonedds.py launch_scripts/robot_msgs_dds.py
