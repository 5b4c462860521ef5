//! The DDS integration tests, one binary (one link) for all. Each runs real processes or
//! ros2-client participants, and refuses to run outside the private network namespace of
//! `launch_scripts/isolated.sh` (`common::require_isolation`). Run them one at a time
//! (`RUST_TEST_THREADS=1`): the real-time tests must not load each other on two cores. CI runs
//! the light ROS 2 behaviour tests (`ROS_SHARD` in `launch_scripts/test_all.sh`) beside the
//! others, in a second namespace: tests may share a domain ID, never a namespace at once.
//!
//! Run one part with
//! `RUST_TEST_THREADS=1 ./launch_scripts/isolated.sh cargo test --release --offline --test dds e2e::`.
//!
//! - `e2e`: each example end to end, timer and state trigger, against the offline figures;
//! - `faults`: a stopped plant, bad states, packet loss, CPU hogs; `hostile`: floods, huge
//!   arrays, another type, bad stamps and references; `fleet`: several controllers per process;
//! - `scenarios`: plants that change mid-run (`knr demo --change`), scored on the true output;
//! - `interop`: Cyclone DDS peers with rclpy's QoS; `record_bags`: recordings read by `mcap`
//!   and `rosbags`; `ros_args`, `lifecycle`, `observers`, `params`, `services`, `simtime`: the
//!   ROS 2 behaviours of the nodes; `plant_changes`: `--change`, plant parameters set at
//!   runtime, and the ground truth `true_state`; `security`: DDS Security (SROS2 keystores).

#[path = "../common/mod.rs"]
mod common;

mod adapters;
mod e2e;
mod faults;
mod first_run;
mod fleet;
mod hostile;
mod interop;
mod lifecycle;
mod observers;
mod params;
mod plant_changes;
mod record_bags;
mod ros_args;
mod scenarios;
mod security;
mod services;
mod simtime;
mod terminal;
