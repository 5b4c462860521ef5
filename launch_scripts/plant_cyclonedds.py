#!/usr/bin/env python3
"""Van der Pol plant peer for `knr controller`, over plain Cyclone DDS (no ROS 2 needed).

    x1' = x2
    x2' = mu (1 - x1^2) x2 - x1 + u1          (mu = 1.0, x(0) = [0, 0] by default)

Topics (ROS 2 naming, domain ROS_DOMAIN_ID or 0, type std_msgs/msg/Float64MultiArray, DDS
type std_msgs::msg::dds_::Float64MultiArray_, plain CDR / XCDR1 on the wire):

* publishes   ``rt/<ns>/state``   = [x1, x2] at ``--rate`` Hz,
* subscribes  ``rt/<ns>/command`` = [u1] (the input is 0 until the first valid command).

Both endpoints use the rclpy default QoS: reliable, volatile, keep-last 10 (see knr_dds.py).

Timing and zero-order hold. The state lives in wall time (time.monotonic). Tick k is due at
t0 + k/rate (absolute deadlines, so no drift); at a tick the state is integrated up to the
tick time and published (tick 0 publishes x0). A command that arrives at wall time tau is
held exactly from tau on: the state is first integrated with the old input up to tau, then
the input switches. Integration is RK4 with ``--substeps`` equal steps per period (an interval
shorter than a period gets proportionally fewer, at least one). If the process falls more than
one period behind, the missed ticks are skipped (the state is still integrated through them)
and counted. A command with the wrong length (must be 1) or a non-finite value is rejected
with a warning on stderr and the old input is kept.

``--log FILE`` writes JSON lines, one per published state:
    {"t": <tick time in seconds since start>, "x": [x1, x2], "u": [u1]}
where ``u`` is the input held at the tick instant (the one in effect at the end of the
interval that ended there).

``--latency FILE`` writes, at exit, JSON with the state -> command latency: for each state
published, the time from just after its write to the take of the first command after it
(monotonic clock; a state answered by no command before the next one is counted in
``unanswered``): ``{"count", "unanswered", "p50_us", "p99_us", "max_us", "mean_us"}``.
``launch_scripts/bench_latency.sh`` uses it against ``knr bench-echo`` and ``knr controller``.

Exits 0 after ``--duration`` seconds (the last tick published is the one at t <= duration),
or on SIGINT / SIGTERM.

Example:
    launch_scripts/plant_cyclonedds.py --namespace knr --rate 100 --duration 30 --log out/p.jsonl
"""

import argparse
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

N_STATES = 2
N_INPUTS = 1
# longest single wait, so a signal is noticed quickly even at low rates
MAX_WAIT_S = 0.05


class VanDerPol:
    """The plant: x1' = x2, x2' = mu (1 - x1^2) x2 - x1 + u1, RK4 under a held input."""

    def __init__(self, mu, x0, period, substeps):
        self.mu = float(mu)
        self.x = [float(v) for v in x0]
        self.u = [0.0] * N_INPUTS
        self.h_max = period / substeps

    def f(self, x, u):
        x1, x2 = x
        return (x2, self.mu * (1.0 - x1 * x1) * x2 - x1 + u[0])

    def advance(self, dt):
        """Integrate the state over dt seconds with the current (held) input."""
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


class ZohPlant:
    """A plant whose state is tracked in wall time, with a zero-order-held input."""

    def __init__(self, model, t_start):
        self.model = model
        self.t = t_start  # wall time the state refers to

    def advance_to(self, t):
        if t > self.t:
            self.model.advance(t - self.t)
            self.t = t

    def set_input(self, tau, u):
        """Input u from wall time tau on (the old input is integrated up to tau first)."""
        self.advance_to(tau)
        self.model.u = list(u)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--namespace", default="knr", help="ROS 2 namespace (default knr)")
    p.add_argument("--domain", type=int, default=knr_dds.default_domain_id(),
                   help="DDS domain id (default: $ROS_DOMAIN_ID or 0)")
    p.add_argument("--rate", type=float, default=100.0, help="state publish rate, Hz (100)")
    p.add_argument("--substeps", type=int, default=4, help="RK4 steps per period (4)")
    p.add_argument("--duration", type=float, default=None,
                   help="exit 0 after this many seconds (default: run until signalled)")
    p.add_argument("--mu", type=float, default=1.0, help="Van der Pol mu (1.0)")
    p.add_argument("--x0", type=knr_dds.parse_floats, default=[0.0, 0.0],
                   help="initial state a,b (default 0,0)")
    p.add_argument("--log", default=None, help="write JSON lines {t, x, u} per published state")
    p.add_argument("--latency", default=None,
                   help="write the state -> command latency percentiles (JSON) here at exit")
    p.add_argument("--quiet", action="store_true", help="no start/stop messages on stderr")
    p.add_argument("--stamp-faults", type=int, default=0, metavar="EVERY",
                   help="a faulty clock: of every EVERY states one is stamped (DDS source "
                        "timestamp) 0.3 s in the past and one 10 s in the future (default 0: off)")
    a = p.parse_args(argv)
    if not (a.rate > 0 and math.isfinite(a.rate)):
        p.error("--rate must be positive")
    if a.stamp_faults < 0 or a.stamp_faults == 1:
        p.error("--stamp-faults must be 0 or at least 2")
    if a.substeps < 1:
        p.error("--substeps must be >= 1")
    if len(a.x0) != N_STATES or not knr_dds.all_finite(a.x0):
        p.error(f"--x0 needs {N_STATES} finite values")
    if not math.isfinite(a.mu):
        p.error("--mu must be finite")
    if a.duration is not None and not a.duration >= 0:
        p.error("--duration must be >= 0")
    return a


def write_latency(path, latencies_ns, unanswered):
    """The latency percentiles (us) of `latencies_ns` into `path` as JSON."""
    v = sorted(x / 1000.0 for x in latencies_ns)
    q = lambda p: v[min(len(v) - 1, int(p * len(v)))] if v else None
    out = {"count": len(v), "unanswered": unanswered, "p50_us": q(0.5), "p99_us": q(0.99),
           "max_us": v[-1] if v else None, "mean_us": sum(v) / len(v) if v else None}
    with open(path, "w") as f:
        json.dump(out, f)


def main(argv=None):
    args = parse_args(argv)
    stop = {"flag": False}

    def on_signal(signum, _frame):
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    state_name = knr_dds.topic_name(args.namespace, "state")
    command_name = knr_dds.topic_name(args.namespace, "command")

    dp = DomainParticipant(args.domain)
    state_topic = Topic(dp, state_name, knr_dds.Float64MultiArray)
    command_topic = Topic(dp, command_name, knr_dds.Float64MultiArray)
    writer = DataWriter(dp, state_topic, qos=knr_dds.rclpy_default_qos(10, writer=True))
    reader = DataReader(dp, command_topic, qos=knr_dds.rclpy_default_qos(10, writer=False))
    fresh = ReadCondition(reader, SampleState.NotRead | ViewState.Any | InstanceState.Any)
    waitset = WaitSet(dp)
    waitset.attach(fresh)

    log = open(args.log, "w", buffering=1) if args.log else None
    # the newest state's write time (monotonic ns) while no command has answered it
    waiting = {"sent_ns": None}
    latencies_ns = []
    unanswered = 0
    period = 1.0 / args.rate
    model = VanDerPol(args.mu, args.x0, period, args.substeps)
    t0 = time.monotonic()
    plant = ZohPlant(model, t0)
    k = 0  # index of the next tick
    published = skipped = rejected = accepted = stamped_back = stamped_ahead = 0
    last_k = None if args.duration is None else int(math.floor(args.duration * args.rate + 1e-9))

    if not args.quiet:
        print(f"plant: {state_name} at {args.rate:g} Hz, {command_name} in, mu={args.mu:g}, "
              f"x0={args.x0}, domain {args.domain}", file=sys.stderr, flush=True)

    def warn(msg):
        # first 10 rejections each, then every 100th, so a bad peer cannot flood stderr
        if rejected <= 10 or rejected % 100 == 0:
            print(f"plant: warning: {msg} (rejected so far: {rejected})", file=sys.stderr,
                  flush=True)

    def tick(kk):
        nonlocal published, stamped_back, stamped_ahead, unanswered
        t_tick = t0 + kk * period
        plant.advance_to(t_tick)
        every = args.stamp_faults
        if every and kk > 0 and kk % every == 0:
            writer.write(knr_dds.make_msg(model.x), timestamp=time.time_ns() + 10_000_000_000)
            stamped_ahead += 1
        elif every and kk % every == every // 2:
            writer.write(knr_dds.make_msg(model.x), timestamp=time.time_ns() - 300_000_000)
            stamped_back += 1
        else:
            writer.write(knr_dds.make_msg(model.x))
        if args.latency:
            if waiting["sent_ns"] is not None:
                unanswered += 1
            waiting["sent_ns"] = time.monotonic_ns()
        published += 1
        if log is not None:
            log.write(json.dumps({"t": round(kk * period, 9), "x": model.x, "u": model.u}) + "\n")

    def due_ticks(now):
        """Publish every tick due by `now` (skipping all but the newest if far behind)."""
        nonlocal k, skipped
        while k <= (last_k if last_k is not None else k) and t0 + k * period <= now:
            newest = int(math.floor((now - t0) / period))
            if last_k is not None:
                newest = min(newest, last_k)
            if newest > k:
                skipped += newest - k
                k = newest
            tick(k)
            k += 1

    try:
        while not stop["flag"]:
            now = time.monotonic()
            due_ticks(now)
            if last_k is not None and k > last_k:
                break
            remaining = t0 + k * period - time.monotonic()
            if remaining > 0:
                waitset.wait(int(min(remaining, MAX_WAIT_S) * 1e9))
            samples = reader.take(N=64, condition=fresh)
            if not samples:
                continue
            if waiting["sent_ns"] is not None:
                latencies_ns.append(time.monotonic_ns() - waiting["sent_ns"])
                waiting["sent_ns"] = None
            tau = time.monotonic()
            # ticks due before the arrival come first, with the old input
            due_ticks(tau)
            tau = max(tau, plant.t)
            for s in samples:
                info = getattr(s, "sample_info", None)
                if info is None or not info.valid_data:
                    continue  # a writer went away etc.: no data
                u = knr_dds.msg_values(s)
                if len(u) != N_INPUTS:
                    rejected += 1
                    warn(f"command with {len(u)} values, expected {N_INPUTS}; keeping u={model.u}")
                    continue
                if not knr_dds.all_finite(u):
                    rejected += 1
                    warn(f"non-finite command {u}; keeping u={model.u}")
                    continue
                plant.set_input(tau, u)
                accepted += 1
    finally:
        # let reliable delivery of the last states complete before the writer goes away
        knr_dds.wait_for_acks(writer, 0.5)
        if log is not None:
            log.close()
        if args.latency:
            write_latency(args.latency, latencies_ns, unanswered)
        if not args.quiet:
            print(f"plant: stopped after {time.monotonic() - t0:.3f} s: {published} states "
                  f"published, {skipped} ticks skipped, {accepted} commands accepted, "
                  f"{rejected} rejected, {stamped_back} stamped in the past, {stamped_ahead} "
                  f"stamped ahead", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
