#!/usr/bin/env python3
"""A Cyclone DDS participant that watches a running knr controller the way ROS 2 tools do:
/rosout (rcl_interfaces/msg/Log), /diagnostics (diagnostic_msgs/msg/DiagnosticArray),
<ns>/status (knr_msgs/msg/ControllerStatus), and <ns>/model (knr_msgs/msg/KoopmanModel) as a
late joiner with a transient-local reader. Prints one JSON line of what it saw.

    listen_knr.py [--namespace knr] [--seconds 4] [--min-rosout N] [--min-diagnostics N]
                  [--min-status N]

It reads until every topic has its minimum (the model: one) or --seconds have passed.
"""
import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "launch_scripts"))
import knr_dds  # noqa: E402
from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import float64, int32, sequence, uint8, uint32, uint64  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


@dataclass
class Time(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs.msg.dds_.Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Log(IdlStruct, typename="rcl_interfaces.msg.dds_.Log_"):
    stamp: Time = field(default_factory=Time)
    level: uint8 = 0
    name: str = ""
    msg: str = ""
    file: str = ""
    function: str = ""
    line: uint32 = 0


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs.msg.dds_.KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticStatus_"):
    level: uint8 = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


@dataclass
class ControllerStatus(IdlStruct, typename="knr_msgs.msg.dds_.ControllerStatus_"):
    header: Header = field(default_factory=Header)
    phase: uint8 = 0
    step_status: uint8 = 0
    t_track: float64 = 0.0
    state: sequence[float64] = field(default_factory=list)
    output: sequence[float64] = field(default_factory=list)
    setpoint: sequence[float64] = field(default_factory=list)
    reference: sequence[float64] = field(default_factory=list)
    prediction: sequence[float64] = field(default_factory=list)
    command: sequence[float64] = field(default_factory=list)
    state_age_s: float64 = 0.0
    ticks: uint64 = 0
    missed_ticks: uint64 = 0
    rejected_messages: uint64 = 0
    state_timeouts: uint64 = 0
    model_version: uint32 = 0
    model_condition_number: float64 = 0.0
    model_spectral_radius: float64 = 0.0
    tick_compute_us: float64 = 0.0
    changes_detected: uint32 = 0
    change_statistic: float64 = 0.0
    message: str = ""


@dataclass
class KoopmanModel(IdlStruct, typename="knr_msgs.msg.dds_.KoopmanModel_"):
    header: Header = field(default_factory=Header)
    version: uint32 = 0
    dt: float64 = 0.0
    states: sequence[str] = field(default_factory=list)
    inputs: sequence[str] = field(default_factory=list)
    basis: sequence[str] = field(default_factory=list)
    a: sequence[float64] = field(default_factory=list)
    b: sequence[float64] = field(default_factory=list)
    c: sequence[float64] = field(default_factory=list)
    snapshots: uint64 = 0
    condition_number: float64 = 0.0
    rank: uint32 = 0
    spectral_radius: float64 = 0.0
    residual_rms: sequence[float64] = field(default_factory=list)


def qos(reliable, transient_local, depth):
    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=duration(infinite=True))
        if reliable
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        knr_dds.xcdr1_policy(),
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--namespace", default="knr")
    ap.add_argument("--seconds", type=float, default=4.0, help="at most this long")
    ap.add_argument("--min-rosout", type=int, default=0)
    ap.add_argument("--min-diagnostics", type=int, default=0)
    ap.add_argument("--min-status", type=int, default=0)
    ap.add_argument("--domain", type=int, default=knr_dds.default_domain_id())
    a = ap.parse_args()
    dp = DomainParticipant(a.domain)
    ns = a.namespace.strip("/")
    readers = {
        "rosout": DataReader(dp, Topic(dp, "rt/rosout", Log), qos=qos(True, True, 100)),  # as rosout is: reliable, transient local
        "diagnostics": DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=qos(False, False, 10)),
        "status": DataReader(dp, Topic(dp, f"rt/{ns}/status", ControllerStatus), qos=qos(False, False, 10)),
        # a late joiner: transient local + reliable gets the latched model
        "model": DataReader(dp, Topic(dp, f"rt/{ns}/model", KoopmanModel), qos=qos(True, True, 1)),
    }
    seen = {k: [] for k in readers}
    need = {"rosout": a.min_rosout, "diagnostics": a.min_diagnostics, "status": a.min_status, "model": 1}
    t0 = time.time()
    # until each topic has its minimum (the readers match at their own pace), or --seconds
    while time.time() - t0 < a.seconds and any(len(seen[k]) < n for k, n in need.items()):
        for k, r in readers.items():
            for s in r.take(N=100):
                if hasattr(s, "header") or hasattr(s, "msg") or hasattr(s, "version"):
                    seen[k].append(s)
        time.sleep(0.02)
    out = {
        "rosout": len(seen["rosout"]),
        "rosout_names": sorted({s.name for s in seen["rosout"]}),
        "rosout_sample": seen["rosout"][-1].msg if seen["rosout"] else None,
        "diagnostics": len(seen["diagnostics"]),
        "diagnostic_keys": [kv.key for kv in seen["diagnostics"][-1].status[0].values] if seen["diagnostics"] else [],
        "status": len(seen["status"]),
        "status_phase": seen["status"][-1].phase if seen["status"] else None,
        "model_version": seen["model"][-1].version if seen["model"] else None,
        "model_dims": [len(seen["model"][-1].basis), len(seen["model"][-1].a)] if seen["model"] else None,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
