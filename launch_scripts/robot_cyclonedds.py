#!/usr/bin/env python3
"""A robot for `knr controller` over plain Cyclone DDS, speaking a real robot's messages.

Plays one of two plants in wall time with a zero-order-held input (as plant_cyclonedds.py):

* ``--plant vdp``: Van der Pol as a joint, ``x1' = x2, x2' = mu (1 - x1^2) x2 - x1 + u``;
  publishes ``sensor_msgs/msg/JointState`` (joints ``--joints``, e.g. ``base,joint1``: the
  last is the plant, position x1 and velocity x2; the others read 0), takes the effort as
  ``std_msgs/msg/Float64MultiArray`` ``data[0]``, as ros2_control's forward_command_controller
  (``/<controller>/commands``).
* ``--plant unicycle``: a mobile base, ``x' = v cos(theta), y' = v sin(theta), theta' = w``;
  publishes ``nav_msgs/msg/Odometry`` (pose with the yaw quaternion, twist = (v, w)) or
  ``geometry_msgs/msg/PoseStamped`` (``--state pose_stamped``), takes ``geometry_msgs/msg/Twist``
  or ``TwistStamped`` (``--command twist_stamped``): v = linear.x, w = angular.z.

Every message with a header is stamped with the system clock at its sample instant;
``--publish-lag S`` sends each state S seconds after that instant (a driver that reads its
encoders, then computes and publishes odometry), so only the header stamp tells the sample
time. Endpoint
QoS: the rclpy default (reliable, volatile, keep-last 10). Topics are ROS 2 names, absolute or
relative to ``--namespace`` (DDS ``rt/...``).

``--log FILE`` writes JSON lines per published state: ``{"t": s since start, "wall": system
time (s), "x": state, "u": input held}``. Exits 0 after ``--duration`` s or on SIGINT/SIGTERM.
"""

import argparse
import collections
import json
import math
import os
import signal
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

import knr_dds  # noqa: E402
import robot_msgs_dds as rm  # noqa: E402

MAX_WAIT_S = 0.05


def rk4(f, x, u, dt, h_max):
    if dt <= 0.0:
        return x
    n = max(1, math.ceil(dt / h_max - 1e-9))
    h = dt / n
    for _ in range(n):
        k1 = f(x, u)
        k2 = f([a + 0.5 * h * b for a, b in zip(x, k1)], u)
        k3 = f([a + 0.5 * h * b for a, b in zip(x, k2)], u)
        k4 = f([a + h * b for a, b in zip(x, k3)], u)
        x = [a + h / 6.0 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
    return x


def vdp(mu):
    return lambda x, u: (x[1], mu * (1.0 - x[0] * x[0]) * x[1] - x[0] + u[0])


def unicycle(x, u):
    return (u[0] * math.cos(x[2]), u[0] * math.sin(x[2]), u[1])


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--namespace", default="knr")
    p.add_argument("--domain", type=int, default=knr_dds.default_domain_id())
    p.add_argument("--plant", choices=["vdp", "unicycle"], default="vdp")
    p.add_argument("--state", choices=["joint_state", "odometry", "pose_stamped"], default=None,
                   help="state message (default: joint_state for vdp, odometry for unicycle)")
    p.add_argument("--command", choices=["array", "twist", "twist_stamped"], default=None,
                   help="command message (default: array for vdp, twist for unicycle)")
    p.add_argument("--state-topic", default=None, help="default /joint_states or /odom (/pose)")
    p.add_argument("--command-topic", default=None,
                   help="default /effort_controller/commands or /cmd_vel")
    p.add_argument("--joints", default="base,joint1", help="JointState names; the last is the plant")
    p.add_argument("--x0", type=knr_dds.parse_floats, default=None)
    p.add_argument("--mu", type=float, default=1.0)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--substeps", type=int, default=4)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--publish-lag", type=float, default=0.0,
                   help="send each state this many s after its sample instant (its stamp)")
    p.add_argument("--log", default=None)
    a = p.parse_args(argv)
    vdp_plant = a.plant == "vdp"
    a.state = a.state or ("joint_state" if vdp_plant else "odometry")
    a.command = a.command or ("array" if vdp_plant else "twist")
    if vdp_plant != (a.state == "joint_state") or vdp_plant != (a.command == "array"):
        p.error("vdp speaks joint_state + array, unicycle odometry/pose_stamped + twist(_stamped)")
    a.state_topic = a.state_topic or {"joint_state": "/joint_states", "odometry": "/odom",
                                      "pose_stamped": "/pose"}[a.state]
    a.command_topic = a.command_topic or ("/effort_controller/commands" if vdp_plant
                                          else "/cmd_vel")
    a.x0 = a.x0 or ([0.0, 0.0] if vdp_plant else [0.0, 3.0, 0.0])
    return a


class Robot:
    """State, held input, and the message codecs of the chosen types."""

    def __init__(self, a):
        self.a = a
        self.f = vdp(a.mu) if a.plant == "vdp" else unicycle
        self.x = list(a.x0)
        self.u = [0.0] * (1 if a.plant == "vdp" else 2)
        self.h_max = 1.0 / a.rate / a.substeps
        self.t = time.monotonic()
        self.joints = a.joints.split(",")

    def advance_to(self, t):
        if t > self.t:
            self.x = rk4(self.f, self.x, self.u, t - self.t, self.h_max)
            self.t = t

    def state_type(self):
        return {"joint_state": rm.JointState, "odometry": rm.Odometry,
                "pose_stamped": rm.PoseStamped}[self.a.state]

    def command_type(self):
        return {"array": knr_dds.Float64MultiArray, "twist": rm.Twist,
                "twist_stamped": rm.TwistStamped}[self.a.command]

    def state_msg(self, wall):
        header = rm.Header(stamp=rm.stamp(wall), frame_id="odom")
        if self.a.state == "joint_state":
            n = len(self.joints)
            pos, vel = [0.0] * n, [0.0] * n
            pos[-1], vel[-1] = self.x[0], self.x[1]
            return rm.JointState(header=rm.Header(stamp=rm.stamp(wall)), name=self.joints,
                                 position=pos, velocity=vel, effort=[])
        pose = rm.Pose(position=rm.Point(x=self.x[0], y=self.x[1], z=0.0),
                       orientation=rm.yaw_quaternion(self.x[2]))
        if self.a.state == "pose_stamped":
            return rm.PoseStamped(header=header, pose=pose)
        twist = rm.Twist(linear=rm.Vector3(x=self.u[0]), angular=rm.Vector3(z=self.u[1]))
        return rm.Odometry(header=header, child_frame_id="base_link",
                           pose=rm.PoseWithCovariance(pose=pose),
                           twist=rm.TwistWithCovariance(twist=twist))

    def command_values(self, msg):
        """The input of a command, or None if it is not usable."""
        if self.a.command == "array":
            u = knr_dds.msg_values(msg)
        else:
            tw = msg.twist if self.a.command == "twist_stamped" else msg
            u = [tw.linear.x, tw.angular.z]
        return u if len(u) == len(self.u) and knr_dds.all_finite(u) else None


def main(argv=None):
    a = parse_args(argv)
    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(flag=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    robot = Robot(a)
    dp = DomainParticipant(a.domain)
    st = Topic(dp, knr_dds.topic_name(a.namespace, a.state_topic), robot.state_type())
    ct = Topic(dp, knr_dds.topic_name(a.namespace, a.command_topic), robot.command_type())
    writer = DataWriter(dp, st, qos=knr_dds.rclpy_default_qos(10, writer=True))
    reader = DataReader(dp, ct, qos=knr_dds.rclpy_default_qos(10, writer=False))
    fresh = ReadCondition(reader, SampleState.NotRead | ViewState.Any | InstanceState.Any)
    waitset = WaitSet(dp)
    waitset.attach(fresh)
    log = open(a.log, "w", buffering=1) if a.log else None
    period = 1.0 / a.rate
    t0 = robot.t
    wall0 = time.time() - (time.monotonic() - t0)
    k, published, accepted, rejected = 0, 0, 0, 0
    pending = collections.deque()  # (monotonic send time, state message), with --publish-lag
    print(f"robot: {a.plant}, {a.state} on {a.state_topic}, {a.command} on {a.command_topic}, "
          f"domain {a.domain}", file=sys.stderr, flush=True)

    def due(now):
        nonlocal k, published
        while t0 + k * period <= now:
            newest = int(math.floor((now - t0) / period))
            k = max(k, newest)
            t_tick = t0 + k * period
            robot.advance_to(t_tick)
            wall = wall0 + (t_tick - t0)
            pending.append((t_tick + a.publish_lag, robot.state_msg(wall)))
            published += 1
            if log is not None:
                log.write(json.dumps({"t": round(k * period, 9), "wall": wall, "x": robot.x,
                                      "u": robot.u}) + "\n")
            k += 1
        while pending and pending[0][0] <= now:
            writer.write(pending.popleft()[1])

    try:
        while not stop["flag"]:
            now = time.monotonic()
            if a.duration is not None and now - t0 > a.duration:
                break
            due(now)
            next_at = min(t0 + k * period, pending[0][0]) if pending else t0 + k * period
            remaining = next_at - time.monotonic()
            if remaining > 0:
                waitset.wait(int(min(remaining, MAX_WAIT_S) * 1e9))
            samples = reader.take(N=64, condition=fresh)
            if not samples:
                continue
            tau = time.monotonic()
            due(tau)
            for s in samples:
                info = getattr(s, "sample_info", None)
                if info is None or not info.valid_data:
                    continue
                u = robot.command_values(s)
                if u is None:
                    rejected += 1
                    continue
                robot.advance_to(max(tau, robot.t))
                robot.u = list(u)
                accepted += 1
    finally:
        knr_dds.wait_for_acks(writer, 0.5)
        if log is not None:
            log.close()
        print(f"robot: stopped: {published} states published, {accepted} commands accepted, "
              f"{rejected} rejected", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
