#!/usr/bin/env python3
"""A Cyclone DDS peer that changes a knr node's parameter the way `ros2 param get/set` does
under rmw_cyclonedds_cpp, and watches `/parameter_events` as rqt_reconfigure does.

Services use rmw_cyclonedds's request/reply mapping, written here from its definition (not
from our code): topics `rq/<service>Request` and `rr/<service>Reply`, types
`<pkg>::srv::dds_::<Srv>_Request_` / `_Response_`, and every sample starts with the
`cdds_request_header_t` {uint64 guid; int64 seq} that the server copies into its reply. A
client keeps only the replies with its own guid and the sequence number it sent.

    params_cyclone.py --node /knr/controller --name controller.alpha \
        --values 15,15.5,16 --refuse -1 --final 12 [--domain D] [--timeout 30]

Steps: get the value; set each of --values in turn until a ParameterEvent of the node reports
the change (a volatile event published before our reader was matched is lost, as with rclcpp);
set --refuse (must be refused); set --final; collect the events that come after the refused
set; get the value again; then set --name and --atomic-name together atomically (values
--atomic) and collect that event. Prints one JSON line; exits 1 if a call got no reply.
"""
import argparse
import json
import os
import random
import sys
import time
from dataclasses import dataclass, field

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "launch_scripts"))
import knr_dds  # noqa: E402
from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import float64, int32, int64, sequence, uint8, uint32, uint64  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

DOUBLE = 3  # rcl_interfaces/msg/ParameterType PARAMETER_DOUBLE


@dataclass
class Time(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class ParameterValue(IdlStruct, typename="rcl_interfaces.msg.dds_.ParameterValue_"):
    type: uint8 = 0
    bool_value: bool = False
    integer_value: int64 = 0
    double_value: float64 = 0.0
    string_value: str = ""
    byte_array_value: sequence[uint8] = field(default_factory=list)
    bool_array_value: sequence[bool] = field(default_factory=list)
    integer_array_value: sequence[int64] = field(default_factory=list)
    double_array_value: sequence[float64] = field(default_factory=list)
    string_array_value: sequence[str] = field(default_factory=list)


@dataclass
class Parameter(IdlStruct, typename="rcl_interfaces.msg.dds_.Parameter_"):
    name: str = ""
    value: ParameterValue = field(default_factory=ParameterValue)


@dataclass
class ParameterEvent(IdlStruct, typename="rcl_interfaces.msg.dds_.ParameterEvent_"):
    stamp: Time = field(default_factory=Time)
    node: str = ""
    new_parameters: sequence[Parameter] = field(default_factory=list)
    changed_parameters: sequence[Parameter] = field(default_factory=list)
    deleted_parameters: sequence[Parameter] = field(default_factory=list)


@dataclass
class SetParametersResult(IdlStruct, typename="rcl_interfaces.msg.dds_.SetParametersResult_"):
    successful: bool = False
    reason: str = ""


# request/reply samples: the cdds_request_header_t, then the fields of the request/response
@dataclass
class SetRequest(IdlStruct, typename="rcl_interfaces.srv.dds_.SetParameters_Request_"):
    guid: uint64 = 0
    seq: int64 = 0
    parameters: sequence[Parameter] = field(default_factory=list)


@dataclass
class SetReply(IdlStruct, typename="rcl_interfaces.srv.dds_.SetParameters_Response_"):
    guid: uint64 = 0
    seq: int64 = 0
    results: sequence[SetParametersResult] = field(default_factory=list)


@dataclass
class SetAtomicReply(IdlStruct, typename="rcl_interfaces.srv.dds_.SetParametersAtomically_Response_"):
    guid: uint64 = 0
    seq: int64 = 0
    result: SetParametersResult = field(default_factory=SetParametersResult)


@dataclass
class SetAtomicRequest(IdlStruct, typename="rcl_interfaces.srv.dds_.SetParametersAtomically_Request_"):
    guid: uint64 = 0
    seq: int64 = 0
    parameters: sequence[Parameter] = field(default_factory=list)


@dataclass
class GetRequest(IdlStruct, typename="rcl_interfaces.srv.dds_.GetParameters_Request_"):
    guid: uint64 = 0
    seq: int64 = 0
    names: sequence[str] = field(default_factory=list)


@dataclass
class GetReply(IdlStruct, typename="rcl_interfaces.srv.dds_.GetParameters_Response_"):
    guid: uint64 = 0
    seq: int64 = 0
    values: sequence[ParameterValue] = field(default_factory=list)


def qos(depth):
    # rmw's service and parameter-event profiles: reliable, volatile
    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=duration(seconds=1)),
        Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        knr_dds.xcdr1_policy(),
    )


class Client:
    """One rmw_cyclonedds service client."""

    def __init__(self, dp, service, req_type, reply_type):
        self.writer = DataWriter(dp, Topic(dp, f"rq{service}Request", req_type), qos=qos(10))
        self.reader = DataReader(dp, Topic(dp, f"rr{service}Reply", reply_type), qos=qos(10))
        self.req_type = req_type
        self.guid = random.getrandbits(64)
        self.seq = 0

    def call(self, timeout, **fields):
        """Send until a reply comes (a request sent before the server's reader matched is
        lost on a volatile topic); returns the reply or None."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.seq += 1
            self.writer.write(self.req_type(guid=self.guid, seq=self.seq, **fields))
            wait = time.monotonic() + 1.0
            while time.monotonic() < min(wait, end):
                for s in self.reader.take(N=16):
                    if getattr(s, "guid", None) == self.guid and s.seq == self.seq:
                        return s
                time.sleep(0.01)
        return None


def double(name, v):
    return Parameter(name=name, value=ParameterValue(type=DOUBLE, double_value=float(v)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--node", default="/knr/controller")
    ap.add_argument("--name", default="controller.alpha")
    ap.add_argument("--values", default="15,15.5,16,16.5,17")
    ap.add_argument("--refuse", type=float, default=-1.0)
    ap.add_argument("--final", type=float, default=12.0)
    ap.add_argument("--atomic-name", default="controller.damping")
    ap.add_argument("--atomic", default="13,0.002")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--domain", type=int, default=knr_dds.default_domain_id())
    a = ap.parse_args()
    dp = DomainParticipant(a.domain)
    node = "/" + a.node.strip("/")
    get = Client(dp, f"{node}/get_parameters", GetRequest, GetReply)
    set_ = Client(dp, f"{node}/set_parameters", SetRequest, SetReply)
    atomic = Client(dp, f"{node}/set_parameters_atomically", SetAtomicRequest, SetAtomicReply)
    events = DataReader(dp, Topic(dp, "rt/parameter_events", ParameterEvent), qos=qos(1000))
    out = {}

    def take_events():
        got = []
        for s in events.take(N=256):
            if getattr(s, "node", None) == node:
                got.append({
                    "new": [(p.name, p.value.double_value) for p in s.new_parameters],
                    "changed": [(p.name, p.value.type, p.value.double_value) for p in s.changed_parameters],
                    "deleted": len(s.deleted_parameters),
                    "stamp": s.stamp.sec + 1e-9 * s.stamp.nanosec,
                })
        return got

    def fail(what):
        out["error"] = what
        print(json.dumps(out))
        sys.exit(1)

    r = get.call(a.timeout, names=[a.name])
    if r is None:
        fail("get_parameters: no reply")
    out["initial"] = [v.double_value for v in r.values]
    out["initial_type"] = [v.type for v in r.values]
    # the first change that an event reports
    out["attempts"] = []
    for v in [float(x) for x in a.values.split(",")]:
        r = set_.call(a.timeout, parameters=[double(a.name, v)])
        if r is None:
            fail("set_parameters: no reply")
        out["attempts"].append({"value": v, "successful": [x.successful for x in r.results]})
        end = time.monotonic() + 3.0
        seen = []
        while time.monotonic() < end and not seen:
            seen = [e for e in take_events() if e["changed"]]
            time.sleep(0.02)
        if seen:
            out["first_event"] = seen[0]
            out["first_event_for"] = v
            break
    # a refused set publishes nothing; the next event is the final value's
    r = set_.call(a.timeout, parameters=[double(a.name, a.refuse)])
    if r is None:
        fail("set_parameters (refused): no reply")
    out["refused"] = [{"successful": x.successful, "reason": x.reason} for x in r.results]
    take_events_before = take_events()
    r = set_.call(a.timeout, parameters=[double(a.name, a.final)])
    if r is None:
        fail("set_parameters (final): no reply")
    out["final_set"] = [x.successful for x in r.results]
    after = take_events_before
    end = time.monotonic() + 5.0
    while time.monotonic() < end and not any(e["changed"] for e in after):
        after += take_events()
        time.sleep(0.02)
    time.sleep(0.5)
    after += take_events()
    out["events_after_refused"] = after
    r = get.call(a.timeout, names=[a.name])
    if r is None:
        fail("get_parameters (final): no reply")
    out["final"] = [v.double_value for v in r.values]
    # both in one request: one event with both
    va, vb = [float(x) for x in a.atomic.split(",")]
    r = atomic.call(a.timeout, parameters=[double(a.name, va), double(a.atomic_name, vb)])
    if r is None:
        fail("set_parameters_atomically: no reply")
    out["atomic_set"] = r.result.successful
    got = []
    end = time.monotonic() + 5.0
    while time.monotonic() < end and not got:
        got = [e for e in take_events() if e["changed"]]
        time.sleep(0.02)
    time.sleep(0.5)
    got += take_events()
    out["atomic_events"] = got
    print(json.dumps(out))


if __name__ == "__main__":
    main()
