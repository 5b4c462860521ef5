#!/usr/bin/env python3
"""Self-test of the Python DDS peers in launch_scripts/ (no ROS 2, no Rust build needed).

    launch_scripts/isolated.sh python3 tests/peers/selftest.py

Run outside the private network namespace it re-executes itself through
launch_scripts/isolated.sh, so DDS traffic never leaves loopback.

Checks:
1. encoding: Float64MultiArray serializes as plain CDR (XCDR1, header 00 01 00 00, float64
   aligned to 8), our writers run with use_version_2=False and advertise only XCDR1, and on
   the wire (raw capture on lo while the plant runs) every user DATA payload carries the
   CDR_LE encapsulation id 0x0001;
2. plant_cyclonedds.py: a Cyclone reliable reader on rt/knr/state gets the states, a writer on
   rt/knr/command holds u1 = 1; the state stays at the equilibrium [0, 0] before the first
   command, x2 turns positive after it, the switch happens between ticks (zero-order hold from
   the arrival time), every logged step matches an independent RK4 of the Van der Pol
   equations, bad commands are rejected with warnings while the old input is kept, and the
   plant exits 0 after --duration and on SIGINT / SIGTERM;
3. reference_cyclonedds.py: --once delivers exactly one message to a reliable volatile reader
   that was already running, --once waits for a reader that appears later, --rate repeats.

Exit status 0 if everything passed, 1 otherwise (each failure is printed).
"""

import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
SCRIPTS = os.path.join(ROOT, "launch_scripts")

if os.environ.get("KNR_ISOLATED") != "1":
    os.execv(os.path.join(SCRIPTS, "isolated.sh"),
             [os.path.join(SCRIPTS, "isolated.sh"), sys.executable, os.path.abspath(__file__)]
             + sys.argv[1:])

sys.path.insert(0, SCRIPTS)

from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.qos import Policy  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

import knr_dds  # noqa: E402

PLANT = os.path.join(SCRIPTS, "plant_cyclonedds.py")
REFERENCE = os.path.join(SCRIPTS, "reference_cyclonedds.py")
RATE = 100.0
PERIOD = 1.0 / RATE

failures = []


def check(ok, what):
    print(("PASS  " if ok else "FAIL  ") + what, flush=True)
    if not ok:
        failures.append(what)
    return ok


def wait_matched(entity, n=1, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if knr_dds.matched_count(entity) >= n:
            return True
        time.sleep(0.01)
    return False


def drain(reader, out, seconds=0.0):
    """Take everything from reader for `seconds` (at least once); append (t, values)."""
    end = time.monotonic() + seconds
    while True:
        for s in reader.take(N=256):
            info = getattr(s, "sample_info", None)
            if info is not None and info.valid_data:
                out.append((time.monotonic(), knr_dds.msg_values(s)))
        if time.monotonic() >= end:
            return out
        time.sleep(0.005)


# --- an independent model of the plant (not the plant script's code) ---------------------


def vdp_flow(x, u, dt, mu=1.0, steps=64):
    """x(dt) of x1' = x2, x2' = mu (1 - x1^2) x2 - x1 + u under constant u, fine RK4."""
    def f(y):
        return (y[1], mu * (1.0 - y[0] ** 2) * y[1] - y[0] + u)
    h = dt / steps
    y = tuple(x)
    for _ in range(steps):
        a = f(y)
        b = f((y[0] + h / 2 * a[0], y[1] + h / 2 * a[1]))
        c = f((y[0] + h / 2 * b[0], y[1] + h / 2 * b[1]))
        d = f((y[0] + h * c[0], y[1] + h * c[1]))
        y = (y[0] + h / 6 * (a[0] + 2 * b[0] + 2 * c[0] + d[0]),
             y[1] + h / 6 * (a[1] + 2 * b[1] + 2 * c[1] + d[1]))
    return y


# --- raw capture of RTPS DATA encapsulation ids on lo ------------------------------------


class RtpsSniffer(threading.Thread):
    """Counts encapsulation ids of user-writer DATA payloads seen on lo (needs CAP_NET_RAW,
    which root inside the namespace of isolated.sh has)."""

    def __init__(self):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0003))
        self.sock.bind(("lo", 0))
        self.sock.settimeout(0.1)
        self.stop = threading.Event()
        self.encaps = {}  # (encapsulation id, payload length) -> count

    def run(self):
        while not self.stop.is_set():
            try:
                frame = self.sock.recv(65535)
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                self.parse(frame)
            except (struct.error, IndexError):
                pass

    def parse(self, frame):
        if len(frame) < 14 or frame[12:14] != b"\x08\x00":
            return
        ip = frame[14:]
        if ip[9] != 17:
            return
        udp = ip[(ip[0] & 0x0F) * 4:]
        msg = udp[8:]
        if msg[:4] != b"RTPS":
            return
        pos = 20
        while pos + 4 <= len(msg):
            sid, flags = msg[pos], msg[pos + 1]
            end = "<" if flags & 1 else ">"
            (length,) = struct.unpack(end + "H", msg[pos + 2:pos + 4])
            body = pos + 4
            nxt = len(msg) if length == 0 else body + length
            if sid == 0x15:  # DATA
                (to_qos,) = struct.unpack(end + "H", msg[body + 2:body + 4])
                writer_kind = msg[body + 11]
                p = body + 4 + to_qos
                if flags & 0x02:  # inline QoS: skip the parameter list
                    while True:
                        pid, plen = struct.unpack(end + "HH", msg[p:p + 4])
                        p += 4 + plen
                        if pid == 1:
                            break
                if flags & 0x04 and writer_kind in (0x02, 0x03):  # data, user writer
                    enc = struct.unpack(">H", msg[p:p + 2])[0]
                    key = (enc, nxt - p)
                    self.encaps[key] = self.encaps.get(key, 0) + 1
            pos = nxt

    def close(self):
        self.stop.set()
        self.join(1.0)
        self.sock.close()


# --- 1. encoding -------------------------------------------------------------------------


def test_encoding(dp):
    print("== encoding (XCDR1)")
    ser = knr_dds.make_msg([1.5, 2.5]).serialize()
    want = (b"\x00\x01\x00\x00"          # CDR_LE, options 0
            + struct.pack("<I", 0)        # layout.dim: empty sequence
            + struct.pack("<I", 0)        # layout.data_offset
            + struct.pack("<I", 2)        # data: 2 elements
            + b"\x00" * 4                 # pad to 8 (XCDR1 aligns float64 to 8)
            + struct.pack("<dd", 1.5, 2.5))
    check(ser == want, f"Float64MultiArray([1.5, 2.5]) serializes as XCDR1: {ser.hex(' ')}")
    back = knr_dds.Float64MultiArray.deserialize(want)
    check(knr_dds.msg_values(back) == [1.5, 2.5], "hand-made XCDR1 bytes deserialize")
    check(Topic(dp, "rt/knr/state", knr_dds.Float64MultiArray).typename
          == "std_msgs::msg::dds_::Float64MultiArray_", "DDS type name is ROS 2's")
    check(knr_dds.topic_name("knr", "state") == "rt/knr/state"
          and knr_dds.topic_name("/a/b/", "command") == "rt/a/b/command"
          and knr_dds.topic_name("", "reference") == "rt/reference", "topic names")
    topic = Topic(dp, "rt/selftest/encoding", knr_dds.Float64MultiArray)
    for label, qos in (("rclpy default writer", knr_dds.rclpy_default_qos(writer=True)),
                       ("reference writer", knr_dds.topic_pub_qos())):
        w = DataWriter(dp, topic, qos=qos)
        rep = w.get_qos()[Policy.DataRepresentation]
        check(w._use_version_2 is False and rep.use_cdrv0_representation
              and not rep.use_xcdrv2_representation,
              f"{label}: serializes XCDR1 and offers only XCDR1 ({rep})")
    r = DataReader(dp, topic, qos=knr_dds.rclpy_default_qos(writer=False))
    rep = r.get_qos()[Policy.DataRepresentation]
    check(rep.use_cdrv0_representation and not rep.use_xcdrv2_representation,
          f"reader accepts only XCDR1 ({rep})")


# --- 2. plant ----------------------------------------------------------------------------


def start_plant(*extra):
    return subprocess.Popen([sys.executable, PLANT, "--rate", str(RATE)] + list(extra),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_plant(dp, sniffer):
    print("== plant_cyclonedds.py")
    duration = 4.0
    state_r = DataReader(dp, Topic(dp, "rt/knr/state", knr_dds.Float64MultiArray),
                         qos=knr_dds.rclpy_default_qos(writer=False))
    cmd_w = DataWriter(dp, Topic(dp, "rt/knr/command", knr_dds.Float64MultiArray),
                       qos=knr_dds.rclpy_default_qos(writer=True))
    log_path = os.path.join(tempfile.mkdtemp(prefix="knr_selftest_"), "plant.jsonl")
    plant = start_plant("--duration", str(duration), "--log", log_path)
    t_start = time.monotonic()
    ok = check(wait_matched(state_r) and wait_matched(cmd_w),
               "plant's state writer and command reader matched ours")
    if not ok:
        plant.kill()
        print(plant.communicate()[1])
        return

    before = drain(state_r, [], 0.5)  # no command yet
    during = []
    t_cmd = time.monotonic()
    while time.monotonic() - t_cmd < 1.0:  # hold u1 = 1 at 20 Hz
        cmd_w.write(knr_dds.make_msg([1.0]))
        drain(state_r, during, 0.05)
    cmd_w.write(knr_dds.make_msg([1.0, 2.0]))   # wrong length
    cmd_w.write(knr_dds.make_msg([float("nan")]))  # non-finite
    after = []
    while plant.poll() is None and time.monotonic() - t_start < duration + 10:
        drain(state_r, after, 0.02)
    if plant.poll() is None:
        plant.kill()
        check(False, "plant exits by itself after --duration")
    _, err = plant.communicate()
    drain(state_r, after, 0.2)
    check(plant.returncode == 0, f"plant exit status 0 after --duration (got {plant.returncode})")
    received = before + during + after
    check(all(len(v) == 2 for _, v in received), "every state has 2 values")
    check(before and all(v == [0.0, 0.0] for _, v in before),
          f"state stays [0, 0] before any command ({len(before)} states)")
    check(any(v[1] > 0.1 for _, v in during + after),
          "x2 becomes positive under u1 = 1 (max x2 received "
          f"{max((v[1] for _, v in during + after), default=float('nan')):.3f})")

    with open(log_path) as fh:
        log = [json.loads(line) for line in fh]
    n_expect = int(round(duration * RATE)) + 1
    m = re.search(r"(\d+) ticks skipped", err)
    skipped = int(m.group(1)) if m else -1
    check(len(log) + skipped == n_expect and log[-1]["t"] == duration,
          f"log has one line per published tick: {len(log)} + {skipped} skipped (overload) "
          f"= {n_expect}, the last at t = {log[-1]['t']}")
    ks = [e["t"] / PERIOD for e in log]
    check(all(abs(k - round(k)) < 1e-6 for k in ks)
          and all(round(b) > round(a) for a, b in zip(ks, ks[1:])),
          "logged tick times are k/rate (absolute deadlines, no drift)")
    # reliable, and drained all along: what arrived must be exactly the end of the log, in
    # order, bit for bit (only states published before our reader matched may be absent)
    xs = [e["x"] for e in log]
    vals = [v for _, v in received]
    check(vals == xs[len(xs) - len(vals):] and len(vals) >= 0.75 * len(xs),
          f"states arrive reliably: the {len(vals)} received are the last {len(vals)} of "
          f"{len(xs)} published, in order, bit-identical")

    # dynamics: wherever the held input was the same at both ends of a period, the step must
    # be the flow of the Van der Pol equations under that input
    worst = 0.0
    steps = 0
    switch = None
    for a, b in zip(log, log[1:]):
        if a["u"] == b["u"]:
            y = vdp_flow(a["x"], a["u"][0], b["t"] - a["t"])
            worst = max(worst, abs(y[0] - b["x"][0]), abs(y[1] - b["x"][1]))
            steps += 1
        elif switch is None:
            switch = (a, b)
    check(steps > 250 and worst < 1e-9,
          f"{steps} logged steps match an independent RK4 (max error {worst:.1e})")
    ok = check(switch is not None and switch[0]["u"] == [0.0] and switch[1]["u"] == [1.0]
               and switch[0]["x"] == [0.0, 0.0], "exactly one input switch, 0 -> 1, from rest")
    if ok:
        # x(t_b) = flow_{u=1}([0,0], s): find s (time held before the tick) from x2, check x1
        x1, x2 = switch[1]["x"]
        gap = switch[1]["t"] - switch[0]["t"]  # one period unless ticks were skipped
        lo_s, hi_s = 0.0, gap
        for _ in range(60):
            mid = 0.5 * (lo_s + hi_s)
            if vdp_flow((0.0, 0.0), 1.0, mid, steps=8)[1] < x2:
                lo_s = mid
            else:
                hi_s = mid
        s = 0.5 * (lo_s + hi_s)
        x1_want = vdp_flow((0.0, 0.0), 1.0, s, steps=8)[0]
        check(0.0 < x2 and s < gap * (1 - 1e-6) and abs(x1 - x1_want) < 1e-12,
              f"zero-order hold from the arrival: input switched {s * 1e3:.3f} ms before "
              f"the tick at t={switch[1]['t']:.2f} s (mid-period, consistent x1)")
    check(log[-1]["u"] == [1.0], f"bad commands did not change the input (last u {log[-1]['u']})")
    warnings = [line for line in err.splitlines() if "warning" in line]
    check(len(warnings) == 2 and "2 values" in warnings[0] and "non-finite" in warnings[1],
          f"two rejected commands warned on stderr: {warnings}")

    for sig in (signal.SIGINT, signal.SIGTERM):
        p = start_plant("--quiet")
        matched = wait_matched(state_r)
        time.sleep(0.3)
        p.send_signal(sig)
        try:
            p.communicate(timeout=3)
            rc = p.returncode
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            rc = "timeout"
        check(matched and rc == 0, f"plant exits 0 on {signal.Signals(sig).name} (got {rc})")
        drain(state_r, [])

    encaps = dict(sniffer.encaps)
    check(encaps and all(enc == 0x0001 for enc, _ in encaps),
          "on the wire every user DATA payload is CDR_LE (0x0001): "
          + ", ".join(f"id 0x{enc:04x} len {ln}: {c}" for (enc, ln), c in sorted(encaps.items())))


# --- 3. reference ------------------------------------------------------------------------


def run_reference(*args, timeout=15):
    return subprocess.Popen([sys.executable, REFERENCE] + list(args),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(p, timeout):
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        _, err = p.communicate()
        return "timeout", err
    return p.returncode, err


def test_reference(dp):
    print("== reference_cyclonedds.py")
    topic = Topic(dp, "rt/knr/reference", knr_dds.Float64MultiArray)
    qos = knr_dds.rclpy_default_qos(writer=False)  # reliable, volatile (as the controller)

    # a) reader already running
    reader = DataReader(dp, topic, qos=qos)
    p = run_reference("--once", "--values", "0.5,-0.25")
    t0 = time.monotonic()
    got = []
    while p.poll() is None and time.monotonic() - t0 < 15:
        drain(reader, got, 0.05)
    rc, err = finish(p, 5)
    elapsed = time.monotonic() - t0
    drain(reader, got, 0.5)
    check(rc == 0, f"--once exits 0 (got {rc}) after {elapsed:.1f} s (keep-alive 2 s)")
    check(len(got) == 1 and got[0][1] == [0.5, -0.25],
          f"--once delivered exactly one message to a running reader: {[v for _, v in got]}")
    check("acknowledged by every matched reader" in err, "--once reports reliable delivery acked")
    del reader

    # b) reader appears 1.5 s after the publisher started: --once must wait for it
    p = run_reference("--once", "--values", "0.75", "--keep-alive", "1")
    time.sleep(1.5)
    late_reader = DataReader(dp, topic, qos=qos)
    got = []
    t0 = time.monotonic()
    while p.poll() is None and time.monotonic() - t0 < 15:
        drain(late_reader, got, 0.05)
    rc, err = finish(p, 5)
    drain(late_reader, got, 0.3)
    check(rc == 0 and len(got) == 1 and got[0][1] == [0.75],
          f"--once waited for a late reader and delivered one message: "
          f"rc={rc} {[v for _, v in got]}")
    del late_reader

    # c) --rate repeats until --duration
    reader = DataReader(dp, topic, qos=qos)
    p = run_reference("--values", "1.0", "--rate", "20", "--duration", "1.5", "--delay", "0.2")
    got = []
    t0 = time.monotonic()
    while p.poll() is None and time.monotonic() - t0 < 15:
        drain(reader, got, 0.05)
    rc, err = finish(p, 5)
    drain(reader, got, 0.3)
    check(rc == 0 and 15 <= len(got) <= 31 and all(v == [1.0] for _, v in got),
          f"--rate 20 --duration 1.5: {len(got)} messages (31 sent; early ones may precede "
          f"matching), rc={rc}")

    # d) --once gives up after --duration without a subscriber (exit 1)
    p = run_reference("--once", "--values", "1", "--topic", "nobody_listens", "--duration", "0.5")
    rc, _ = finish(p, 10)
    check(rc == 1, f"--once --duration 0.5 with no subscriber exits 1 (got {rc})")


def main():
    t0 = time.monotonic()
    dp = DomainParticipant(knr_dds.default_domain_id())
    try:
        sniffer = RtpsSniffer()
    except OSError as e:
        print(f"cannot capture on lo ({e}); run inside launch_scripts/isolated.sh", flush=True)
        return 1
    sniffer.start()
    try:
        test_encoding(dp)
        test_plant(dp, sniffer)
    finally:
        sniffer.close()
    test_reference(dp)
    print(f"== {len(failures)} failure(s), {time.monotonic() - t0:.1f} s")
    for f in failures:
        print(f"FAILED: {f}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
