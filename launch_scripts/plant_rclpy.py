#!/usr/bin/env python3
"""Van der Pol plant for `knr controller` as an rclpy node (ROS 2 Humble / Jazzy).

The same plant as plant_cyclonedds.py, for machines with ROS 2 installed:

    x1' = x2
    x2' = mu (1 - x1^2) x2 - x1 + u1          (mu = 1.0, x(0) = [0, 0] by default)

Node ``plant``; its namespace comes from the ROS arguments, e.g.

    python3 launch_scripts/plant_rclpy.py --rate 100 --ros-args -r __ns:=/knr

* publishes   ``state``   (std_msgs/msg/Float64MultiArray, [x1, x2]) at ``--rate`` Hz,
* subscribes  ``command`` (std_msgs/msg/Float64MultiArray, [u1]); the input is 0 until the
  first valid command,

both with the default QoS (reliable, volatile, keep-last 10). rmw_cyclonedds and
rmw_fastrtps put plain CDR (XCDR1) on the wire, which is what RustDDS expects.

Zero-order hold in wall time (time.monotonic): a command that arrives at tau is held from tau
on (the state is integrated with the old input up to tau first). A steady-clock timer fires
every period; at tick k (due at t0 + k/rate) the state is integrated to the tick time and
published. If a command was applied after the tick time but before the late timer callback
ran, the state is published as of that command's arrival instead (never integrated
backwards). RK4 with ``--substeps`` steps per period. Commands with the wrong length (must be
1) or non-finite values are rejected with a warning (ROS logger, stderr) and the old input is
kept.

``--log FILE``: JSON lines {"t": tick time in s since start, "x": [x1, x2], "u": [u1]}.
``--duration S``: exit 0 after S seconds. SIGINT / SIGTERM: clean exit (status 0).
Other options as in plant_cyclonedds.py: --rate, --substeps, --mu, --x0 a,b.
"""

import argparse
import json
import math
import sys
import time

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from std_msgs.msg import Float64MultiArray

try:  # Humble and later
    from rclpy.executors import ExternalShutdownException
except ImportError:  # pragma: no cover - older distributions
    class ExternalShutdownException(Exception):
        pass

N_STATES = 2
N_INPUTS = 1


class VanDerPol:
    """x1' = x2, x2' = mu (1 - x1^2) x2 - x1 + u1, RK4 under a held input."""

    def __init__(self, mu, x0, period, substeps):
        self.mu = float(mu)
        self.x = [float(v) for v in x0]
        self.u = [0.0] * N_INPUTS
        self.h_max = period / substeps

    def f(self, x, u):
        x1, x2 = x
        return (x2, self.mu * (1.0 - x1 * x1) * x2 - x1 + u[0])

    def advance(self, dt):
        if dt <= 0.0:
            return
        n = max(1, math.ceil(dt / self.h_max - 1e-9))
        h = dt / n
        x, u, f = self.x, self.u, self.f
        for _ in range(n):
            k1 = f(x, u)
            k2 = f([x[i] + 0.5 * h * k1[i] for i in range(N_STATES)], u)
            k3 = f([x[i] + 0.5 * h * k2[i] for i in range(N_STATES)], u)
            k4 = f([x[i] + h * k3[i] for i in range(N_STATES)], u)
            x = [x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
                 for i in range(N_STATES)]
        self.x = x


def parse_floats(text):
    out = []
    for piece in text.split(","):
        piece = piece.strip()
        if not piece:
            raise ValueError(f"empty value in {text!r}")
        out.append(float(piece))
    return out


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rate", type=float, default=100.0, help="state publish rate, Hz (100)")
    p.add_argument("--substeps", type=int, default=4, help="RK4 steps per period (4)")
    p.add_argument("--duration", type=float, default=None, help="exit 0 after S seconds")
    p.add_argument("--mu", type=float, default=1.0, help="Van der Pol mu (1.0)")
    p.add_argument("--x0", type=parse_floats, default=[0.0, 0.0], help="initial state a,b")
    p.add_argument("--log", default=None, help="write JSON lines {t, x, u} per published state")
    a = p.parse_args(argv)
    if not (a.rate > 0 and math.isfinite(a.rate)):
        p.error("--rate must be positive")
    if a.substeps < 1:
        p.error("--substeps must be >= 1")
    if len(a.x0) != N_STATES or not all(math.isfinite(v) for v in a.x0):
        p.error(f"--x0 needs {N_STATES} finite values")
    if a.duration is not None and not a.duration >= 0:
        p.error("--duration must be >= 0")
    return a


class PlantNode(Node):
    def __init__(self, args):
        super().__init__("plant")
        self.period = 1.0 / args.rate
        self.model = VanDerPol(args.mu, args.x0, self.period, args.substeps)
        self.last_k = (None if args.duration is None
                       else int(math.floor(args.duration * args.rate + 1e-9)))
        self.log = open(args.log, "w", buffering=1) if args.log else None
        self.done = False
        self.rejected = 0

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.pub = self.create_publisher(Float64MultiArray, "state", qos)
        self.sub = self.create_subscription(Float64MultiArray, "command", self.on_command, qos)

        self.t0 = time.monotonic()
        self.t_state = self.t0  # wall time the state refers to
        self.k = 0  # next tick
        self.publish_tick()  # tick 0: x0
        self.timer = self.create_timer(self.period, self.on_timer,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"plant: {self.pub.topic_name} at {args.rate:g} Hz, {self.sub.topic_name} in, "
            f"mu={args.mu:g}, x0={args.x0}")

    def advance_to(self, t):
        if t > self.t_state:
            self.model.advance(t - self.t_state)
            self.t_state = t

    def publish_tick(self):
        self.advance_to(self.t0 + self.k * self.period)
        msg = Float64MultiArray()
        msg.data = [float(v) for v in self.model.x]
        self.pub.publish(msg)
        if self.log is not None:
            self.log.write(json.dumps({"t": round(self.k * self.period, 9),
                                       "x": self.model.x, "u": self.model.u}) + "\n")
        self.k += 1

    def on_timer(self):
        if self.done:
            return
        now = time.monotonic()
        newest = int(math.floor((now - self.t0) / self.period + 1e-6))
        if self.last_k is not None:
            newest = min(newest, self.last_k)
        if newest >= self.k:
            self.k = newest  # skip ticks missed by more than one period
            self.publish_tick()
        if self.last_k is not None and self.k > self.last_k:
            self.done = True

    def on_command(self, msg):
        tau = time.monotonic()
        off = int(msg.layout.data_offset)
        u = [float(v) for v in msg.data[off:]]
        if len(u) != N_INPUTS or not all(math.isfinite(v) for v in u):
            self.rejected += 1
            why = (f"{len(u)} values, expected {N_INPUTS}" if len(u) != N_INPUTS
                   else f"non-finite values {u}")
            # first 10 rejections each, then every 100th, so a bad peer cannot flood stderr
            if self.rejected <= 10 or self.rejected % 100 == 0:
                self.get_logger().warning(
                    f"rejected command ({why}); keeping u={self.model.u} "
                    f"(rejected so far: {self.rejected})")
            return
        self.advance_to(tau)  # old input up to the arrival
        self.model.u = u

    def close(self):
        if self.log is not None:
            self.log.close()
            self.log = None


def main(argv=None):
    argv = sys.argv if argv is None else argv
    args = parse_args(remove_ros_args(args=argv)[1:])
    rclpy.init(args=argv)
    node = PlantNode(args)
    try:
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
