#!/usr/bin/env python3
"""Send `knr controller` a timed reference over plain Cyclone DDS, as a planner would.

* ``--type joint_trajectory``: ``trajectory_msgs/msg/JointTrajectory`` (what ros2_control's
  joint_trajectory_controller takes): joints ``--joints``, one point every ``--step`` s for
  ``--span`` s, ``positions`` from ``--expr`` (Python expressions of ``t``, one per joint,
  ``;``-separated), ``time_from_start`` = t. The header stamp is 0 (start on receipt), or the
  system time ``--start-in`` s after sending.
* ``--type path``: ``nav_msgs/msg/Path``: poses at x, y = ``--expr`` (two expressions), the
  yaw along the path's direction, each pose stamped with its time (system clock, from
  ``--start-in`` s after sending, default 0).

Waits up to 10 s for a subscriber (``--delay`` s after start first), sends one message with
the reliable, volatile, depth-1 QoS (as ``ros2 topic pub --once``), keeps the writer 2 s for
reliable delivery, and writes ``--log FILE`` (JSON): ``{"sent_wall": s, "start_wall": s or
null (on receipt), "times": [...], "values": [[...], ...]}``. Exit 1 if no subscriber matched.
"""

import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

import knr_dds  # noqa: E402
import robot_msgs_dds as rm  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--namespace", default="knr")
    p.add_argument("--domain", type=int, default=knr_dds.default_domain_id())
    p.add_argument("--type", choices=["joint_trajectory", "path"], required=True)
    p.add_argument("--topic", default="reference")
    p.add_argument("--joints", default="joint1")
    p.add_argument("--expr", required=True, help="expressions of t, ';'-separated")
    p.add_argument("--span", type=float, default=20.0)
    p.add_argument("--step", type=float, default=0.5)
    p.add_argument("--start-in", type=float, default=None)
    p.add_argument("--delay", type=float, default=0.0)
    p.add_argument("--log", default=None)
    return p.parse_args(argv)


def samples(a):
    exprs = [e.strip() for e in a.expr.split(";")]
    env = {k: getattr(math, k) for k in dir(math) if not k.startswith("_")}
    n = int(round(a.span / a.step))
    times = [i * a.step for i in range(n + 1)]
    values = [[float(eval(e, env, {"t": t})) for e in exprs] for t in times]
    return times, values


def message(a, times, values, sent_wall):
    if a.type == "joint_trajectory":
        start = 0.0 if a.start_in is None else sent_wall + a.start_in
        points = [rm.JointTrajectoryPoint(positions=v, velocities=[], accelerations=[], effort=[],
                                          time_from_start=rm.duration(t))
                  for t, v in zip(times, values)]
        header = rm.Header(stamp=rm.stamp(start) if start else rm.Time())
        return rm.JointTrajectory(header=header, joint_names=a.joints.split(","),
                                  points=points), (start or None)
    start = sent_wall + (a.start_in or 0.0)
    poses = []
    for i, (t, v) in enumerate(zip(times, values)):
        j = min(i + 1, len(values) - 1)
        k = j - 1 if j == i else i
        yaw = math.atan2(values[j][1] - values[k][1], values[j][0] - values[k][0])
        poses.append(rm.PoseStamped(header=rm.Header(stamp=rm.stamp(start + t), frame_id="map"),
                                    pose=rm.Pose(position=rm.Point(x=v[0], y=v[1], z=0.0),
                                                 orientation=rm.yaw_quaternion(yaw))))
    return rm.Path(header=rm.Header(stamp=rm.stamp(sent_wall), frame_id="map"), poses=poses), start


def main(argv=None):
    a = parse_args(argv)
    time.sleep(a.delay)
    times, values = samples(a)
    dp = DomainParticipant(a.domain)
    ty = rm.JointTrajectory if a.type == "joint_trajectory" else rm.Path
    topic = Topic(dp, knr_dds.topic_name(a.namespace, a.topic), ty)
    writer = DataWriter(dp, topic, qos=knr_dds.topic_pub_qos(1))
    deadline = time.monotonic() + 10.0
    while knr_dds.matched_count(writer) < 1:
        if time.monotonic() > deadline:
            print("trajectory: no subscriber matched", file=sys.stderr)
            return 1
        time.sleep(0.02)
    sent_wall = time.time()
    msg, start = message(a, times, values, sent_wall)
    writer.write(msg)
    acked = knr_dds.wait_for_acks(writer, 2.0)
    print(f"trajectory: sent {a.type} of {len(times)} points on {a.topic}, acked {acked}",
          file=sys.stderr, flush=True)
    if a.log:
        with open(a.log, "w") as f:
            json.dump({"sent_wall": sent_wall, "start_wall": start, "times": times,
                       "values": values}, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
