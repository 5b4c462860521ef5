#!/usr/bin/env python3
"""ROS 2 launch file: the simulated plant and the controller of `knr`, as two processes.

    ros2 launch launch_scripts/knr.launch.py
    ros2 launch launch_scripts/knr.launch.py config:=config/van_der_pol.yaml namespace:=knr duration:=30

Starts

    <knr> plant      --config <config> [--duration <duration>] --ros-args -r __ns:=/<namespace>
    <knr> controller --config <config> [--duration <duration>] --ros-args -r __ns:=/<namespace>

Launch arguments:
    config     ROS 2 params file read by both (default config/van_der_pol.yaml)
    namespace  ROS 2 namespace of both nodes (default knr; a leading '/' is optional)
    duration   seconds to run, passed on as --duration; empty (default) = run until stopped
    knr        the knr executable (default: knr on PATH, e.g. knr:=target/release/knr)

When either process exits (for instance after --duration) the whole launch shuts down.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration


def _processes(context, *args, **kwargs):
    exe = LaunchConfiguration("knr").perform(context)
    config = LaunchConfiguration("config").perform(context)
    namespace = LaunchConfiguration("namespace").perform(context).strip().strip("/")
    duration = LaunchConfiguration("duration").perform(context).strip()

    extra = ["--duration", duration] if duration else []
    ros_args = ["--ros-args", "-r", "__ns:=/" + namespace] if namespace else ["--ros-args"]

    actions = []
    for role in ("plant", "controller"):
        actions.append(ExecuteProcess(
            name=f"knr_{role}",
            cmd=[exe, role, "--config", config] + extra + ros_args,
            output="screen",
            emulate_tty=True,
            on_exit=[Shutdown(reason=f"knr {role} exited")],
        ))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("config", default_value="config/van_der_pol.yaml",
                              description="ROS 2 params file for knr plant and knr controller"),
        DeclareLaunchArgument("namespace", default_value="knr",
                              description="ROS 2 namespace of both nodes"),
        DeclareLaunchArgument("duration", default_value="",
                              description="seconds to run (--duration); empty: until stopped"),
        DeclareLaunchArgument("knr", default_value="knr",
                              description="path of the knr executable"),
        OpaqueFunction(function=_processes),
    ])
