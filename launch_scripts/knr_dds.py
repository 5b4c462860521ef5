#!/usr/bin/env python3
"""Shared pieces for talking to `knr` over plain Cyclone DDS (no ROS 2 installation needed).

What is here:

* The IDL types of ROS 2 ``std_msgs/msg/Float64MultiArray`` with the DDS type names ROS 2
  uses (``std_msgs::msg::dds_::Float64MultiArray_`` and friends), so a Cyclone DDS reader or
  writer built from them matches ROS 2 nodes and RustDDS/ros2-client endpoints.
* :func:`topic_name`: ROS 2 topic name -> DDS topic name (``rt/<ns>/<topic>``).
* QoS helpers: :func:`rclpy_default_qos` (what ``rclpy`` / ``rclcpp`` use by default: reliable,
  volatile, keep-last 10) and :func:`topic_pub_qos` (what the reference publisher uses).
* Small conveniences: :func:`make_msg`, :func:`msg_values`, :func:`matched_count`.

Encoding. ROS 2 (rmw_cyclonedds, rmw_fastrtps, RustDDS) puts plain CDR (XCDR1, encapsulation
id CDR_LE = 0x0001 on little-endian hosts) on the wire. Every QoS made here carries
``Policy.DataRepresentation(use_cdrv0_representation=True)``, i.e. the DATA_REPRESENTATION
policy holding only XCDR1. With it the Python DataWriter serializes with
``use_version_2=False`` (XCDR1 header ``00 01 00 00``), advertises XCDR1 only in discovery,
and the DataReader accepts only XCDR1 writers, as rmw_cyclonedds does (its type support
allows XCDR1 only). For these final, keyless structs XCDR1 is also the Python binding's
native default, but the policy makes that explicit instead of depending on it.

Imported by plant_cyclonedds.py, reference_cyclonedds.py and tests/peers/selftest.py.
"""

import math
import os
from dataclasses import dataclass, field
from typing import Iterable, List, Sequence

from cyclonedds.core import Policy, Qos
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, sequence, uint32
from cyclonedds.util import duration

__all__ = [
    "MultiArrayDimension",
    "MultiArrayLayout",
    "Float64MultiArray",
    "topic_name",
    "xcdr1_policy",
    "rclpy_default_qos",
    "topic_pub_qos",
    "make_msg",
    "msg_values",
    "matched_count",
    "default_domain_id",
    "parse_floats",
    "all_finite",
    "wait_for_acks",
]


# --- IDL types (ROS 2 std_msgs, as rosidl_generator_dds_idl names them) --------------------


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs.msg.dds_.MultiArrayDimension_"):
    """std_msgs/msg/MultiArrayDimension."""

    label: str = ""
    size: uint32 = 0
    stride: uint32 = 0


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs.msg.dds_.MultiArrayLayout_"):
    """std_msgs/msg/MultiArrayLayout."""

    dim: sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs.msg.dds_.Float64MultiArray_"):
    """std_msgs/msg/Float64MultiArray (DDS type std_msgs::msg::dds_::Float64MultiArray_)."""

    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: sequence[float64] = field(default_factory=list)


DDS_TYPE_NAME = "std_msgs::msg::dds_::Float64MultiArray_"


# --- names -------------------------------------------------------------------------------


def topic_name(namespace: str, topic: str) -> str:
    """DDS topic name of ROS 2 topic ``topic`` in ``namespace``.

    ROS 2 prefixes topics with ``rt`` and joins namespace and name with ``/``:
    ``topic_name("knr", "state") == "rt/knr/state"``; leading/trailing slashes of the
    namespace are ignored (``"/knr"`` and ``"knr/"`` are ``knr``), nested namespaces work
    (``"a/b"`` -> ``rt/a/b/state``) and an empty namespace gives ``rt/state``.
    An absolute topic (``"/state"``) ignores the namespace, as in ROS 2.
    """
    if topic.startswith("/"):
        parts = [topic.strip("/")]
    else:
        ns = namespace.strip("/")
        parts = ([ns] if ns else []) + [topic.strip("/")]
    name = "/".join(parts)
    for piece in name.split("/"):
        if not piece:
            raise ValueError(f"bad topic name {topic!r} in namespace {namespace!r}")
    return "rt/" + name


def default_domain_id() -> int:
    """ROS_DOMAIN_ID from the environment, else 0 (the ROS 2 default)."""
    try:
        return int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    except ValueError:
        return 0


# --- QoS ---------------------------------------------------------------------------------


def xcdr1_policy() -> Policy.DataRepresentation:
    """DATA_REPRESENTATION = [XCDR1] (plain CDR), the ROS 2 wire encoding."""
    return Policy.DataRepresentation(use_cdrv0_representation=True)


def _common(depth: int, transient_local: bool) -> list:
    if depth < 1:
        raise ValueError("history depth must be >= 1")
    return [
        # rmw_cyclonedds sets an infinite max_blocking_time for reliable endpoints.
        Policy.Reliability.Reliable(max_blocking_time=duration(infinite=True)),
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        xcdr1_policy(),
    ]


def rclpy_default_qos(depth: int = 10, *, writer: bool) -> Qos:
    """rclpy/rclcpp default QoS (``qos_profile_default``): reliable, volatile, keep-last 10.

    ``writer=True`` adds what rmw_cyclonedds adds on writers: WRITER_DATA_LIFECYCLE with
    autodispose off (keyless topics make no use of it, but it keeps the QoS identical).
    """
    policies = _common(depth, False)
    if writer:
        policies.append(Policy.WriterDataLifecycle(autodispose=False))
    return Qos(*policies)


def topic_pub_qos(depth: int = 1, *, transient_local: bool = False) -> Qos:
    """Writer QoS of the reference publisher: reliable, volatile, keep-last ``depth`` (1).

    ``transient_local=True`` gives Humble's ``ros2 topic pub`` default exactly (reliable,
    transient-local, depth 1); a transient-local writer still matches volatile readers.
    """
    policies = _common(depth, transient_local)
    policies.append(Policy.WriterDataLifecycle(autodispose=False))
    if transient_local:
        policies.append(Policy.DurabilityService(
            cleanup_delay=0,
            history=Policy.History.KeepLast(depth),
            max_samples=-1,
            max_instances=-1,
            max_samples_per_instance=-1,
        ))
    return Qos(*policies)


# --- messages ----------------------------------------------------------------------------


def make_msg(values: Iterable[float]) -> Float64MultiArray:
    """A Float64MultiArray with an empty layout (no dims, data_offset 0) and ``values``."""
    return Float64MultiArray(layout=MultiArrayLayout(dim=[], data_offset=0),
                             data=[float(v) for v in values])


def msg_values(msg: Float64MultiArray) -> List[float]:
    """The data of a Float64MultiArray, honouring ``layout.data_offset``."""
    off = int(msg.layout.data_offset)
    return [float(v) for v in msg.data[off:]]


def all_finite(values: Sequence[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def parse_floats(text: str) -> List[float]:
    """``"0.5,1,-2e-3"`` -> ``[0.5, 1.0, -0.002]`` (empty pieces are errors)."""
    out = []
    for piece in text.split(","):
        piece = piece.strip()
        if not piece:
            raise ValueError(f"empty value in {text!r}")
        out.append(float(piece))
    return out


def matched_count(entity) -> int:
    """Number of currently matched remote endpoints of a DataWriter or DataReader."""
    if hasattr(entity, "get_publication_matched_status"):
        return int(entity.get_publication_matched_status().current_count)
    return int(entity.get_subscription_matched_status().current_count)


def wait_for_acks(writer, seconds: float) -> bool:
    """True once every matched reliable reader acknowledged all samples, False on timeout.

    Works around cyclonedds-python 11.0.1's ``DataWriter.wait_for_acks``, which on a timeout
    raises ``AttributeError`` (it tests ``ret == Exception.DDS_RETCODE_TIMEOUT``, an attribute
    the builtin ``Exception`` does not have) instead of returning False.
    """
    try:
        return bool(writer.wait_for_acks(int(max(0.0, seconds) * 1e9)))
    except AttributeError:
        return False
