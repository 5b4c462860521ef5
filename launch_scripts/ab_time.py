#!/usr/bin/env python3
"""A/B of two binaries on the same command line: N interleaved pairs, each child's user CPU time.

    launch_scripts/ab_time.py N A B ARGS...    e.g. ab_time.py 6 /tmp/knr_old target/release/knr \\
        sim config/overhead_crane.yaml --method knr --runs 100

Why: this VM's speed drifts 2-3x over minutes, so two back-to-back timings of one binary each
compare phases, not code. Interleaving A, B, A, B, ... and taking medians (and minima) of the
user time (wait4's rusage, to the microsecond) puts both in the same phases. Not a test.
"""
import os
import statistics as st
import subprocess
import sys


def user_time(binary, args):
    p = subprocess.Popen([binary] + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, ru = os.wait4(p.pid, 0)
    if status != 0:
        sys.exit(f"{binary} failed (wait status {status})")
    return ru.ru_utime


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    n, a, b, args = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4:]
    ta, tb = [], []
    for _ in range(n):
        ta.append(user_time(a, args))
        tb.append(user_time(b, args))
    print("A", " ".join(f"{x:.3f}" for x in ta))
    print("B", " ".join(f"{x:.3f}" for x in tb))
    print(f"median A {st.median(ta):.3f} B {st.median(tb):.3f} B/A {st.median(tb) / st.median(ta):.3f}; "
          f"min A {min(ta):.3f} B {min(tb):.3f} B/A {min(tb) / min(ta):.3f}")


if __name__ == "__main__":
    main()
