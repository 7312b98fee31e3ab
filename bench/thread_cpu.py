"""CPU and context switches per lockstep step, per process and per thread, from /proc: for
nashnet (the launcher in this process) or for the floor tool's processes, measured the same way.

    python bench/thread_cpu.py [--players 5] [--attack] [--record] [--insecure] [--floor [per-edge|per-receiver]]

Each thread's line reads ``name:CPU ms/step/voluntary/nonvoluntary switches per step``. Zenoh's
threads are rx-*, tx-*, net-*, acc-*; ``python`` is a Python thread (the main thread, the jammer's
pump, the recorder's writer). A/B a setting by running this twice with it in the environment
(e.g. NASHNET_SCHED=normal, NASHNET_JAMMER_RECEIVE=callback), interleaved: these machines drift.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_floor import FLOOR_DIR  # noqa: E402
from bench_lockstep import scenario  # noqa: E402
from profile_lockstep import TICK, children_of  # noqa: E402


def threads_of(pid: int) -> dict[str, tuple[str, float, int, int]]:
    """tid -> (name, CPU seconds, voluntary, nonvoluntary context switches)."""
    out = {}
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{t}/stat") as fh:
                s = fh.read()
            with open(f"/proc/{pid}/task/{t}/status") as fh:
                st = dict(line.split(":", 1) for line in fh if ":" in line)
        except OSError:
            continue
        f = s.rsplit(")", 1)[1].split()
        out[t] = (s[s.index("(") + 1:s.rindex(")")], (int(f[11]) + int(f[12])) / TICK,
                  int(st["voluntary_ctxt_switches"]), int(st["nonvoluntary_ctxt_switches"]))
    return out


def window(pids: dict[int, str], seconds: float):
    s0 = {p: threads_of(p) for p in pids}
    t0 = time.perf_counter()
    time.sleep(seconds)
    return s0, {p: threads_of(p) for p in pids}, time.perf_counter() - t0


def report(pids, s0, s1, dt, rate) -> None:
    total = 0.0
    for p, role in sorted(pids.items(), key=lambda kv: kv[1]):
        cells = []
        for t, (name, c, v, nv) in s1[p].items():
            if t not in s0[p]:
                continue
            _, c0, v0, nv0 = s0[p][t]
            ms = (c - c0) / dt / rate * 1e3
            total += ms
            if ms > 0.005 or v - v0 > 10:
                cells.append(f"{name}:{ms:.3f}/{(v - v0) / dt / rate:.2f}/{(nv - nv0) / dt / rate:.2f}")
        print(f"{role:<12} {' '.join(cells)}")
    print(f"rate {rate:.0f} steps/s, total CPU {total:.3f} ms a step")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--players", type=int, default=5)
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--attack", action="store_true")
    ap.add_argument("--record", action="store_true")
    ap.add_argument("--insecure", action="store_true")
    ap.add_argument("--floor", nargs="?", const="per-receiver", choices=("per-edge", "per-receiver"))
    ap.add_argument("--settle", type=float, default=2.0)
    ap.add_argument("--seconds", type=float, default=4.0)
    a = ap.parse_args()
    if a.floor:
        p = subprocess.Popen([sys.executable, os.path.join(FLOOR_DIR, "zenoh_lockstep_floor.py"), "--players",
                              str(a.players), "--steps", str(a.steps), "--relay", a.floor, "--json"],
                             stdout=subprocess.PIPE, text=True)
        time.sleep(a.settle + 1.5)  # the floor tool waits 1.5 s before its step 0
        pids = {k: ("relay" if n == 0 else f"player/{n}") for n, k in enumerate(sorted(children_of_any(p.pid)))}
        s0, s1, dt = window(pids, a.seconds)
        rate = json.loads(p.communicate()[0].strip().splitlines()[-1])["steps_per_s"]
    else:
        from nashnet.runtime.launcher import run
        box = {}
        sc = scenario(a.players, a.steps, a.attack)
        th = threading.Thread(target=lambda: box.setdefault("res", run(
            sc, out_dir=tempfile.mkdtemp(prefix="nashnet-bench-"), record=a.record, timeout=900, insecure=a.insecure)))
        th.start()
        for _ in range(600):
            pids = children_of(os.getpid())
            if sum(r.startswith("player/") for r in pids.values()) == a.players:
                break
            time.sleep(0.1)
        time.sleep(a.settle)
        s0, s1, dt = window(pids, a.seconds)
        th.join()
        res = box["res"]
        if not res.ok:
            raise SystemExit(f"the run failed: {res.problems}")
        rate = min(r["steps_per_s"] for role, r in res.reports.items() if role.startswith("player/"))
    report(pids, s0, s1, dt, rate)


def children_of_any(pid: int) -> list[int]:
    """The floor tool's processes (multiprocessing children: the relay starts first)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
                with open(f"/proc/{d}/cmdline", "rb") as fh:
                    tracker = b"resource_tracker" in fh.read()
                if ppid == pid and not tracker:
                    out.append(int(d))
            except (OSError, ValueError):
                pass
    return out


if __name__ == "__main__":
    main()
