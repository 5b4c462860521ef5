#!/usr/bin/env python3
"""A/B of two binaries on the same command line: N interleaved pairs, each child's user CPU time.

    launch_scripts/ab_time.py N A B ARGS...    e.g. ab_time.py 6 /tmp/knr_old target/release/knr \\
        sim config/overhead_crane.yaml --method knr --runs 100
    AB_PARALLEL=1 launch_scripts/ab_time.py N A B ARGS...

With AB_PARALLEL=1 each pair runs at the same time, A pinned to one CPU and B to the other
(swapped every pair), so both see the same phase of the machine; for a two-CPU VM whose speed
swings within seconds, where even interleaving leaves the pairs apart. The ratio of each pair
is taken, and their median reported.

Why: this VM's speed drifts 2-3x over minutes, so two back-to-back timings of one binary each
compare phases, not code. Interleaving A, B, A, B, ... and taking medians (and minima) of the
user time (wait4's rusage, to the microsecond) puts both in the same phases. Not a test.
"""
import os
import statistics as st
import subprocess
import sys


def start(binary, args, cpu=None):
    pin = (lambda: os.sched_setaffinity(0, {cpu})) if cpu is not None else None
    return subprocess.Popen([binary] + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=pin)


def wait_user(p, binary):
    _, status, ru = os.wait4(p.pid, 0)
    if status != 0:
        sys.exit(f"{binary} failed (wait status {status})")
    return ru.ru_utime


def user_time(binary, args):
    return wait_user(start(binary, args), binary)


def parallel_pair(a, b, args, i):
    cpus = sorted(os.sched_getaffinity(0))[:2]
    ca, cb = (cpus[0], cpus[1]) if i % 2 == 0 else (cpus[1], cpus[0])
    pa, pb = start(a, args, ca), start(b, args, cb)
    return wait_user(pa, a), wait_user(pb, b)


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    n, a, b, args = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4:]
    ta, tb = [], []
    parallel = os.environ.get("AB_PARALLEL") == "1"
    for i in range(n):
        if parallel:
            x, y = parallel_pair(a, b, args, i)
        else:
            x, y = user_time(a, args), user_time(b, args)
        ta.append(x)
        tb.append(y)
    print("A", " ".join(f"{x:.3f}" for x in ta))
    print("B", " ".join(f"{x:.3f}" for x in tb))
    ratios = [y / x for x, y in zip(ta, tb)]
    print(f"pairs' B/A: median {st.median(ratios):.3f} (range {min(ratios):.3f}-{max(ratios):.3f})")
    print(f"median A {st.median(ta):.3f} B {st.median(tb):.3f} B/A {st.median(tb) / st.median(ta):.3f}; "
          f"min A {min(ta):.3f} B {min(tb):.3f} B/A {min(tb) / min(ta):.3f}")


if __name__ == "__main__":
    main()
