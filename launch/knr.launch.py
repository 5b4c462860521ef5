#!/usr/bin/env python3
"""ROS 2 launch file: the simulated plant and the controller of `knr`, as two launch_ros nodes.

After `colcon build --packages-select knr` (colcon-ros-cargo) and `source install/setup.bash`:

    ros2 launch knr knr.launch.py
    ros2 launch knr knr.launch.py config:=/path/to/params.yaml namespace:=robot1 duration:=30

Starts `ros2 run knr plant` and `ros2 run knr controller` (the installed `lib/knr/plant` and
`lib/knr/controller`, which run `knr plant` / `knr controller`) with `--config <config>` and
launch_ros's own `--ros-args -r __ns:=/<namespace> -r __node:=<name>`.

Launch arguments:
    config     ROS 2 params file read by both (default: the installed share/knr/config/van_der_pol.yaml)
    namespace  ROS 2 namespace of both nodes (default knr)
    duration   seconds to run, passed on as --duration; empty (default) = run until stopped
    foxglove   the controller's live view: empty (default) = off, `true` = 127.0.0.1:8765,
               or IP:PORT (passed on as --foxglove=IP:PORT)

When either node exits (for instance after --duration) the whole launch shuts down.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context, *args, **kwargs):
    config = LaunchConfiguration("config").perform(context)
    if not config:
        config = os.path.join(get_package_share_directory("knr"), "config", "van_der_pol.yaml")
    namespace = LaunchConfiguration("namespace").perform(context).strip().strip("/")
    duration = LaunchConfiguration("duration").perform(context).strip()
    extra = ["--duration", duration] if duration else []
    foxglove = LaunchConfiguration("foxglove").perform(context).strip()
    live = [] if foxglove in ("", "false") else (
        ["--foxglove"] if foxglove == "true" else [f"--foxglove={foxglove}"])
    return [
        Node(
            package="knr",
            executable=role,
            name=role,
            namespace=namespace,
            arguments=["--config", config] + extra + (live if role == "controller" else []),
            output="screen",
            emulate_tty=True,
            on_exit=[Shutdown(reason=f"knr {role} exited")],
        )
        for role in ("plant", "controller")
    ]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("config", default_value="",
                              description="ROS 2 params file for knr plant and knr controller"),
        DeclareLaunchArgument("namespace", default_value="knr",
                              description="ROS 2 namespace of both nodes"),
        DeclareLaunchArgument("duration", default_value="",
                              description="seconds to run (--duration); empty: until stopped"),
        DeclareLaunchArgument("foxglove", default_value="",
                              description="controller live view: empty/false off, true, or IP:PORT"),
        OpaqueFunction(function=_nodes),
    ])
