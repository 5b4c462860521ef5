#!/usr/bin/env python3
"""A hostile Cyclone DDS participant on the knr nodes' domain: one kind of bad traffic for
--seconds, then one JSON line with what it published.

Cases (--case):
  state_flood      Float64MultiArray [50, -50] on rt/<ns>/state, as fast as --rate allows
                   (a second writer of the state: the plant is the first)
  reference_flood  Float64MultiArray [--value] on rt/<ns>/reference at --rate
  big_arrays       Float64MultiArray of --size values on rt/<ns>/state and rt/<ns>/reference,
                   at --rate
  wrong_type       std_msgs/String on rt/<ns>/state and rt/<ns>/reference (DDS type
                   std_msgs::msg::dds_::String_), at --rate
  nan_reference    reference [NaN] at --rate
  far_reference    reference [--value] at --rate (e.g. 1e6: far outside any data)

Writers use the rclpy default QoS (reliable, volatile, keep-last 10), as `ros2 topic pub`
would; a reliable keep-last writer never blocks. Pacing is by absolute deadlines; when Python
cannot keep up it publishes as fast as it can, and `rate_hz` in the output says what it got.
"""
import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "launch_scripts"))
import knr_dds  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402


@dataclass
class String(IdlStruct, typename="std_msgs.msg.dds_.String_"):
    """std_msgs/msg/String."""

    data: str = ""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", required=True)
    ap.add_argument("--namespace", default="knr")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=10000.0)
    ap.add_argument("--value", type=float, default=0.5)
    ap.add_argument("--size", type=int, default=1_000_000)
    ap.add_argument("--domain", type=int, default=knr_dds.default_domain_id())
    a = ap.parse_args()

    dp = DomainParticipant(a.domain)
    qos = knr_dds.rclpy_default_qos(writer=True)

    def writer(topic, typ):
        return DataWriter(dp, Topic(dp, knr_dds.topic_name(a.namespace, topic), typ), qos=qos)

    F = knr_dds.Float64MultiArray
    if a.case == "state_flood":
        plan = [(writer("state", F), knr_dds.make_msg([50.0, -50.0]))]
    elif a.case == "reference_flood":
        plan = [(writer("reference", F), knr_dds.make_msg([a.value]))]
    elif a.case == "big_arrays":
        big = knr_dds.make_msg([50.0] * a.size)
        plan = [(writer("state", F), big), (writer("reference", F), big)]
    elif a.case == "wrong_type":
        s = String(data="not a state " * 4)
        plan = [(writer("state", String), s), (writer("reference", String), s)]
    elif a.case == "nan_reference":
        plan = [(writer("reference", F), knr_dds.make_msg([math.nan]))]
    elif a.case == "far_reference":
        plan = [(writer("reference", F), knr_dds.make_msg([a.value]))]
    else:
        sys.exit(f"unknown case {a.case}")

    # discovery: wait (at most 5 s) until every writer matched a reader
    t0 = time.monotonic()
    while time.monotonic() - t0 < 5.0 and not all(knr_dds.matched_count(w) for w, _ in plan):
        time.sleep(0.05)
    matched = [knr_dds.matched_count(w) for w, _ in plan]
    published = 0
    period = 1.0 / a.rate
    start = time.monotonic()
    k = 0
    while True:
        now = time.monotonic()
        if now - start >= a.seconds:
            break
        due = start + k * period
        if due > now:
            time.sleep(due - now)
        for w, msg in plan:
            w.write(msg)
            published += 1
        k += 1
    took = time.monotonic() - start
    print(json.dumps({"case": a.case, "published": published, "seconds": round(took, 3),
                      "rate_hz": round(k / took, 1), "matched": matched}), flush=True)


if __name__ == "__main__":
    main()
