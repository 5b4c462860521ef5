<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>knr</name>
  <version>0.1.0</version>
  <description>Data-driven Newton-Raphson tracking controller on a learned Koopman (EDMD) model, as a ROS 2 node (pure Rust: ros2-client on RustDDS)</description>
  <maintainer email="dev@knr.local">knr developers</maintainer>
  <license>Apache-2.0</license>

  <!-- run time: the messages it speaks (ros2 topic echo and rosbag2 decode them) -->
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>knr_msgs</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <export>
    <!-- colcon-ros-cargo builds it with cargo-ament-build -->
    <build_type>ament_cargo</build_type>
  </export>
</package>
