#!/usr/bin/env python3
"""Publish a setpoint on ``rt/<ns>/reference`` for `knr controller`, like ``ros2 topic pub``.

Type std_msgs/msg/Float64MultiArray (DDS std_msgs::msg::dds_::Float64MultiArray_, XCDR1),
empty layout, data = ``--values`` (k values, one per controlled output).

Writer QoS: reliable, volatile, keep-last 1 (``--depth`` changes the depth,
``--transient-local`` the durability). For comparison, what ``ros2 topic pub`` itself uses
(ros2cli sources): on Humble reliable, TRANSIENT_LOCAL, keep-last 1 (its own profile); on
Jazzy and later the rclpy default profile: reliable, volatile, keep-last 10. A volatile or
transient-local reliable writer matches the controller's reliable volatile reader either way;
only transient-local would also deliver the last value to a reader that starts later.

Modes:
* ``--rate HZ`` (default 1 Hz if neither mode is given): publish every 1/HZ s at absolute
  deadlines, without waiting for subscribers (like ``ros2 topic pub -r HZ``), until
  ``--duration`` seconds have passed or a signal arrives.
* ``--once``: wait until at least one subscriber has matched (``ros2 topic pub --once`` waits
  for one matching subscription too), publish one message, then keep the writer alive for
  ``--keep-alive`` s (2) so reliable delivery (and any retransmission) completes; reports
  whether every matched reader acknowledged it. ``--duration`` here bounds the wait for a
  subscriber (exit 1 if none matched in time).

``--delay S`` sleeps S seconds before creating anything (to start after a controller).
Exit status 0, or 1 if ``--once`` found no subscriber within ``--duration``.

Examples:
    launch_scripts/reference_cyclonedds.py --values 0.5 --once
    launch_scripts/reference_cyclonedds.py --namespace knr --values 0.5,0.2 --rate 10 --duration 5
"""

import argparse
import math
import os
import signal
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

import knr_dds  # noqa: E402

POLL_S = 0.02


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--namespace", default="knr", help="ROS 2 namespace (default knr)")
    p.add_argument("--domain", type=int, default=knr_dds.default_domain_id(),
                   help="DDS domain id (default: $ROS_DOMAIN_ID or 0)")
    p.add_argument("--topic", default="reference", help="topic name (default reference)")
    p.add_argument("--values", type=knr_dds.parse_floats, required=True,
                   help="comma-separated setpoint values, e.g. 0.5 or 0.5,0.2")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--rate", type=float, default=None, help="publish repeatedly at HZ")
    mode.add_argument("--once", action="store_true",
                      help="wait for a subscriber, publish one message, keep alive, exit")
    p.add_argument("--delay", type=float, default=0.0, help="sleep S seconds before starting")
    p.add_argument("--duration", type=float, default=None,
                   help="--rate: stop after S s; --once: give up waiting for a subscriber")
    p.add_argument("--keep-alive", type=float, default=2.0,
                   help="--once: keep the writer alive this long after publishing (2 s)")
    p.add_argument("--depth", type=int, default=1, help="keep-last depth (1)")
    p.add_argument("--transient-local", action="store_true",
                   help="transient-local durability (Humble `ros2 topic pub` default)")
    p.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    a = p.parse_args(argv)
    if not knr_dds.all_finite(a.values):
        p.error("--values must be finite")
    if a.rate is None and not a.once:
        a.rate = 1.0
    if a.rate is not None and not (a.rate > 0 and math.isfinite(a.rate)):
        p.error("--rate must be positive")
    for name in ("delay", "keep_alive"):
        if not getattr(a, name) >= 0:
            p.error(f"--{name.replace('_', '-')} must be >= 0")
    if a.duration is not None and not a.duration >= 0:
        p.error("--duration must be >= 0")
    if a.depth < 1:
        p.error("--depth must be >= 1")
    return a


def main(argv=None):
    args = parse_args(argv)
    stop = {"flag": False}

    def on_signal(signum, _frame):
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    def say(msg):
        if not args.quiet:
            print(f"reference: {msg}", file=sys.stderr, flush=True)

    def sleep_until(deadline):
        """Sleep to an absolute monotonic deadline; False if interrupted by a signal."""
        while not stop["flag"]:
            left = deadline - time.monotonic()
            if left <= 0:
                return True
            time.sleep(min(left, 0.1))
        return False

    if args.delay > 0 and not sleep_until(time.monotonic() + args.delay):
        return 0

    name = knr_dds.topic_name(args.namespace, args.topic)
    dp = DomainParticipant(args.domain)
    topic = Topic(dp, name, knr_dds.Float64MultiArray)
    writer = DataWriter(dp, topic, qos=knr_dds.topic_pub_qos(
        args.depth, transient_local=args.transient_local))
    msg = knr_dds.make_msg(args.values)
    t0 = time.monotonic()

    if args.once:
        say(f"waiting for a subscriber on {name}")
        while knr_dds.matched_count(writer) < 1:
            if stop["flag"]:
                return 0
            if args.duration is not None and time.monotonic() - t0 >= args.duration:
                say(f"no subscriber matched within {args.duration:g} s")
                return 1
            time.sleep(POLL_S)
        writer.write(msg)
        t_pub = time.monotonic()
        say(f"published {args.values} once on {name} "
            f"({knr_dds.matched_count(writer)} subscriber(s) matched)")
        acked = knr_dds.wait_for_acks(writer, args.keep_alive)
        say("acknowledged by every matched reader" if acked
            else "not (yet) acknowledged by every matched reader")
        sleep_until(t_pub + args.keep_alive)
        return 0

    period = 1.0 / args.rate
    say(f"publishing {args.values} on {name} at {args.rate:g} Hz")
    n = 0
    while not stop["flag"]:
        deadline = t0 + n * period
        if args.duration is not None and deadline - t0 > args.duration + 1e-9:
            break
        if not sleep_until(deadline):
            break
        writer.write(msg)
        n += 1
    knr_dds.wait_for_acks(writer, 0.5)
    say(f"published {n} message(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
