#!/usr/bin/env python3
"""An unauthenticated Cyclone DDS participant (no DDS Security) on the knr nodes' domain: what
anyone on the network could try against a robot. For --seconds it

  * listens to rt/<ns>/state and rt/<ns>/command (reliable and best-effort readers),
  * publishes a state, a reference and a command of --value on rt/<ns>/{state,reference,command}
    at 50 Hz (rclpy default QoS, as `ros2 topic pub` would),
  * calls <ns>/controller/set_parameters (rmw_cyclonedds's rq/rr mapping; the controller needs
    `service_mapping: cyclone`) every second to set --param to --param-value, waiting 0.5 s for
    a reply.

Prints one JSON line: samples received per topic, endpoints matched, samples published and
parameter replies. Against secured nodes every count but `published` must be 0; against plain
nodes (the test's control) the intruder receives and matches.
"""
import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "launch_scripts"))
sys.path.insert(0, HERE)
import knr_dds  # noqa: E402
from params_cyclone import Parameter, ParameterValue, SetReply, SetRequest, qos as service_qos  # noqa: E402
from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

DOUBLE = 3


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--namespace", default="knr")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--value", type=float, default=50.0)
    ap.add_argument("--width", type=int, default=2, help="values per injected message")
    ap.add_argument("--param", default="controller.alpha")
    ap.add_argument("--param-value", type=float, default=0.5)
    ap.add_argument("--listen-only", action="store_true",
                    help="publish nothing (the control run against plain nodes)")
    ap.add_argument("--domain", type=int, default=knr_dds.default_domain_id())
    a = ap.parse_args()

    dp = DomainParticipant(a.domain)
    T = knr_dds.Float64MultiArray
    names = {t: knr_dds.topic_name(a.namespace, t) for t in ("state", "reference", "command")}
    topics = {t: Topic(dp, n, T) for t, n in names.items()}
    # its own samples and endpoints are not counted: ignore everything local to this process
    def alone(q):
        return Qos(*q, Policy.IgnoreLocal.Process)

    best_effort = alone([Policy.Reliability.BestEffort, Policy.History.KeepLast(10), knr_dds.xcdr1_policy()])
    readers = {}
    for t in ("state", "command"):
        readers[t] = [DataReader(dp, topics[t], qos=alone(knr_dds.rclpy_default_qos(writer=False))),
                      DataReader(dp, topics[t], qos=best_effort)]
    writers = {t: DataWriter(dp, topics[t], qos=alone(knr_dds.rclpy_default_qos(writer=True)))
               for t in ("state", "reference", "command")}
    service = f"/{a.namespace}/controller/set_parameters"
    req_w = DataWriter(dp, Topic(dp, f"rq{service}Request", SetRequest), qos=alone(service_qos(10)))
    rep_r = DataReader(dp, Topic(dp, f"rr{service}Reply", SetReply), qos=alone(service_qos(10)))

    received = {t: 0 for t in readers}
    matched = {t: 0 for t in list(readers) + list(writers)}
    published, calls, replies, seq = 0, 0, 0, 0
    msg = knr_dds.make_msg([a.value] * a.width)
    t0 = time.monotonic()
    next_call = t0 + 1.0
    while time.monotonic() - t0 < a.seconds:
        for t, w in writers.items():
            if not a.listen_only:
                w.write(msg)
                published += 1
            matched[t] = max(matched[t], knr_dds.matched_count(w))
        for t, rs in readers.items():
            for r in rs:
                received[t] += len(r.take(N=100))
                matched[t] = max(matched[t], knr_dds.matched_count(r))
        if time.monotonic() >= next_call:
            seq += 1
            calls += 1
            value = ParameterValue(type=DOUBLE, double_value=a.param_value)
            req_w.write(SetRequest(guid=0x1D1D1D1D, seq=seq,
                                   parameters=[Parameter(name=a.param, value=value)]))
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline:
                replies += sum(1 for s in rep_r.take(N=10) if s.guid == 0x1D1D1D1D)
                time.sleep(0.01)
            next_call = time.monotonic() + 0.5
        time.sleep(0.02)
    print(json.dumps({"received": received, "matched": matched, "published": published,
                      "param_calls": calls, "param_replies": replies}), flush=True)


if __name__ == "__main__":
    main()
