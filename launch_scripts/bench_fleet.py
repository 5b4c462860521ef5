"""Driver of launch_scripts/bench_fleet.sh (see there): runs the processes, takes each one's
CPU time from its rusage (os.wait4), reads the summaries, prints the Markdown."""
import json
import os
import subprocess
import sys
import time

KNR, DUR, NS, PROC_NS, OUT = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
NS = [int(n) for n in NS.split()]
PROC_NS = [int(n) for n in PROC_NS.split()]
CONFIG = "config/van_der_pol.yaml"
# 10 s of exploration, so a 40 s run tracks for 30 s
CTL_PARAMS = ["--ros-args", "-p", "koopman.explore_s:=10.0"]
# the real-time settings (ros2_control's thread_priority) for the loops of both processes, and
# the bare ticker with the same
RT_PARAMS = ["-p", "controller.thread_priority:=80"]
RT_TIMER = ["--thread-priority", "80"]


def start(args, log):
    return subprocess.Popen([KNR] + args, stdout=subprocess.DEVNULL, stderr=open(log, "w"))


def reap(p):
    """Wait for p; its CPU seconds (user + system)."""
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    return ru.ru_utime + ru.ru_stime


def stop(p):
    p.terminate()
    return reap(p)


def baseline(n, rt):
    path = f"{OUT}/baseline_{n}{'_rt' if rt else ''}.json"
    with open(path, "w") as f:
        subprocess.run([KNR, "bench-timer", "--rate", "100", "--duration", str(DUR)] + (RT_TIMER if rt else []),
                       stdout=f, check=True)
    return json.load(open(path))


def plants(n, tag, rt=False):
    return start(["plant", "--config", CONFIG, "--instances", str(n), "--duration", str(DUR + 30)]
                 + (["--ros-args"] + RT_PARAMS if rt else []), f"{OUT}/{tag}.plant.log")


def one_process(n, rt=False):
    tag = f"one_{n}{'_rt' if rt else ''}"
    pl = plants(n, tag, rt)
    t0 = time.monotonic()
    c = start(["controller", "--config", CONFIG, "--instances", str(n), "--duration", str(DUR),
               "--summary", f"{OUT}/{tag}.json"] + CTL_PARAMS + (RT_PARAMS if rt else []),
              f"{OUT}/{tag}.controller.log")
    ctl_cpu = reap(c)
    wall = time.monotonic() - t0
    plant_cpu = stop(pl)
    if c.returncode != 0:
        return None
    s = json.load(open(f"{OUT}/{tag}.json"))
    return {"summaries": [i["summary"] for i in s["instances"]], "ctl_cpu": ctl_cpu / wall,
            "plant_cpu": plant_cpu / wall}


def processes(n):
    tag = f"proc_{n}"
    pl = plants(n, tag)
    t0 = time.monotonic()
    cs = [start(["controller", "--config", CONFIG, "--duration", str(DUR), "--summary", f"{OUT}/{tag}_{i}.json"]
                + CTL_PARAMS + ["-r", f"__ns:=/knr_{i}"], f"{OUT}/{tag}_{i}.controller.log") for i in range(n)]
    ctl_cpu = sum(reap(c) for c in cs)
    wall = time.monotonic() - t0
    plant_cpu = stop(pl)
    if any(c.returncode != 0 for c in cs):
        return None
    return {"summaries": [json.load(open(f"{OUT}/{tag}_{i}.json")) for i in range(n)],
            "ctl_cpu": ctl_cpu / wall, "plant_cpu": plant_cpu / wall}


def row(n, mode, r, b):
    if r is None:
        return {"n": n, "mode": mode, "failed": True}
    ss = r["summaries"]
    settled = sorted(s["tracking_mse_settled"] for s in ss if s["tracking_mse_settled"] is not None)
    return {
        "n": n, "mode": mode, "failed": False,
        "ctl_cpu": r["ctl_cpu"], "plant_cpu": r["plant_cpu"],
        "missed_max": max(s["missed_ticks"] for s in ss), "missed_sum": sum(s["missed_ticks"] for s in ss),
        "base_missed": b["missed_ticks"], "base_p99": b["period_jitter_us"]["p99"],
        "jitter_p99_max": max(s["period_jitter_us"]["p99"] for s in ss),
        "compute_p99_max": max(s["tick_compute_us"]["p99"] for s in ss),
        "tracking": len(settled),
        "settled": settled,
        "mse_median": settled[len(settled) // 2] if settled else None,
        "mse_max": settled[-1] if settled else None,
        "timeouts": sum(s["state_timeouts"] for s in ss),
    }


rows = []
for n in NS:
    b = baseline(n, False)
    print(f"bench_fleet: N={n}, one process", file=sys.stderr)
    rows.append(row(n, "one process", one_process(n), b))
    b_rt = baseline(n, True)
    print(f"bench_fleet: N={n}, one process, real-time settings", file=sys.stderr)
    rows.append(row(n, "one process, SCHED_FIFO 80", one_process(n, True), b_rt))
    if n in PROC_NS:
        print(f"bench_fleet: N={n}, {n} processes", file=sys.stderr)
        rows.append(row(n, "N processes", processes(n), b))
json.dump(rows, open(f"{OUT}/rows.json", "w"), indent=1)

e = lambda x: "-" if x is None else f"{x:.2e}"
# tracking: a settled MSE within 10x that of one loop alone (the N = 1 one-process row of this
# run; without it, the smallest N's median); "in track" counts the loops that reached the
# track phase at all
ref_rows = [r for r in rows if not r["failed"] and r["mode"] == "one process" and r["mse_median"]]
ref = min(ref_rows, key=lambda r: r["n"])["mse_median"] if ref_rows else None
for r in rows:
    if not r["failed"]:
        r["tracking_within"] = None if ref is None else sum(v < 10 * ref for v in r["settled"])
print(f"Tracking: settled MSE below 10x one loop's ({e(ref)} x 10); in track: reached the track phase.\n")
print("| N | controllers as | tracking (in track) | controller CPU (cores) | plants CPU (cores) | missed ticks: worst instance / all (bare ticker) | p99 jitter: worst instance (bare ticker) (us) | tick compute p99, worst (us) | settled MSE median / worst | state timeouts |")
print("|---|---|---|---|---|---|---|---|---|---|")
for r in rows:
    if r["failed"]:
        print(f"| {r['n']} | {r['mode']} | failed (see {OUT}) | | | | | | | |")
        continue
    print(f"| {r['n']} | {r['mode']} | {'-' if r['tracking_within'] is None else r['tracking_within']} of {r['n']} ({r['tracking']}) | {r['ctl_cpu']:.2f} | {r['plant_cpu']:.2f} | "
          f"{r['missed_max']} / {r['missed_sum']} ({r['base_missed']}) | {r['jitter_p99_max']:.0f} ({r['base_p99']:.0f}) | "
          f"{r['compute_p99_max']:.0f} | {e(r['mse_median'])} / {e(r['mse_max'])} | {r['timeouts']} |")


def chart(title, key, unit, mode="one process"):
    ok = [r for r in rows if not r["failed"] and r["mode"] == mode and r.get(key) is not None]
    if not ok:
        return
    xs = ", ".join(str(r["n"]) for r in ok)
    ys = ", ".join(f"{r[key]:.4g}" for r in ok)
    print(f"\n```mermaid\nxychart-beta\n  title \"{title} ({mode})\"\n  x-axis \"N controllers\" [{xs}]\n"
          f"  y-axis \"{unit}\"\n  line [{ys}]\n```")


chart("Controller CPU against N", "ctl_cpu", "cores")
chart("Worst instance's p99 period jitter against N", "jitter_p99_max", "us")
chart("Worst instance's p99 period jitter against N", "jitter_p99_max", "us", "one process, SCHED_FIFO 80")
chart("Median settled MSE against N", "mse_median", "MSE")
