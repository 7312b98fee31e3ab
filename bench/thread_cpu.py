"""CPU and context switches per lockstep step, per process and per thread, from /proc: for
nashnet (the launcher in this process) or for the floor tool's processes, measured the same way.

    python bench/thread_cpu.py [--players 5] [--attack] [--record] [--insecure] [--no-jammer]
                               [--floor [per-edge|per-receiver|none]]

--no-jammer: nashnet with runtime.jammer = false; --floor none: the floor's players with no relay
(floor_direct.py; its seed peer takes the relay's line).

Each thread's line reads ``name:CPU ms/step/voluntary/nonvoluntary switches per step``. Zenoh's
threads are rx-*, tx-*, net-*, acc-*; ``python`` is a Python thread (the main thread, the jammer's
pump, the recorder's writer). A/B a setting by running this twice with it in the environment
(e.g. NASHNET_SCHED=normal), or a choice of the code with ``--patch MODULE:ATTR=VALUE`` (e.g.
nashnet.attacker.jammer:Jammer.RECEIVE=callback), interleaved: these machines drift.
The counters are sampled every 0.5 s through the run; the window is the middle 80 % of the time in
which every player was stepping (nashnet: the players' own step-0 and end clocks; the floor: its
last player's exit, less its steps at its rate), so start-up and the start barrier stay out of it.
"""
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from _common import FLOOR_TOOL, anchor, parser, patched_env  # noqa: E402
from bench_floor import floor_command  # noqa: E402
from bench_lockstep import scenario  # noqa: E402
from profile_lockstep import TICK, children_of  # noqa: E402


def threads_of(pid: int) -> dict[str, tuple[str, float, int, int]]:
    """tid -> (name, CPU seconds, voluntary, nonvoluntary context switches)."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:  # the process is gone (the run's end)
        return out
    for t in tids:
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


SAMPLE_S = 0.5


def sample(pids: dict[int, str], running) -> list[tuple[int, dict]]:
    """(wall clock ns, every thread's counters) every SAMPLE_S while ``running()``: the window is
    chosen afterwards, when the run says when it stepped (a fixed delay after spawn had, on a slow
    day, measured the start barrier's idle wait instead of the steps)."""
    out = []
    while running():
        out.append((time.time_ns(), {p: threads_of(p) for p in pids}))
        time.sleep(SAMPLE_S)
    return out


def window(samples, start_ns: int, end_ns: int):
    """The samples' first and last snapshot inside the middle 80 % of [start_ns, end_ns]."""
    span = end_ns - start_ns
    lo, hi = start_ns + span // 10, end_ns - span // 10
    inside = [(t, snap) for t, snap in samples if lo <= t <= hi]
    if len(inside) < 2 or inside[-1][0] - inside[0][0] < 1e9:
        raise SystemExit(f"the run stepped for {span / 1e9:.1f} s: too short for a window of 1 s or more "
                         "inside it, give more --steps")
    (t0, s0), (t1, s1) = inside[0], inside[-1]
    return s0, s1, (t1 - t0) / 1e9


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
    ap = parser(__doc__, players=5, steps=10000)
    ap.add_argument("--patch", metavar="MODULE:ATTR=VALUE", action="append", default=[],
                    help="patch this attribute in every process nashnet starts (bench/_ab/sitecustomize.py)")
    ap.add_argument("--attack", action="store_true")
    ap.add_argument("--record", action="store_true")
    ap.add_argument("--insecure", action="store_true")
    ap.add_argument("--no-jammer", action="store_true")
    ap.add_argument("--floor", nargs="?", const="per-receiver", choices=("per-edge", "per-receiver", "none"))
    a = ap.parse_args()
    if a.floor and anchor(FLOOR_TOOL)[0] is None:
        raise SystemExit(f"--floor skipped: {anchor(FLOOR_TOOL)[1]}")
    if a.patch:
        os.environ.update(patched_env(a.patch))  # the launcher's children inherit it
    if a.floor:
        p = subprocess.Popen(floor_command(a.players, a.steps, a.floor), stdout=subprocess.PIPE, text=True)
        for _ in range(600):
            kids = children_of_any(p.pid)
            if len(kids) == a.players + 1:
                break
            time.sleep(0.1)
        pids = {k: ("relay" if n == 0 else f"player/{n}") for n, k in enumerate(sorted(kids))}
        samples = sample(pids, lambda: all(os.path.exists(f"/proc/{k}/task") for k in kids))
        rate = json.loads(p.communicate()[0].strip().splitlines()[-1])["steps_per_s"]
        # the tool gives no clock: its players end 0.3 s after their last step
        end_ns = samples[-1][0] - int(0.3e9)
        s0, s1, dt = window(samples, end_ns - int(a.steps / rate * 1e9), end_ns)
    else:
        from nashnet.runtime.launcher import run
        box = {}
        sc = scenario(a.players, a.steps, a.attack, jammer=not a.no_jammer)
        th = threading.Thread(target=lambda: box.setdefault("res", run(
            sc, out_dir=tempfile.mkdtemp(prefix="nashnet-bench-"), record=a.record, timeout=900, insecure=a.insecure)))
        th.start()
        for _ in range(600):
            pids = children_of(os.getpid())
            if sum(r.startswith("player/") for r in pids.values()) == a.players:
                break
            time.sleep(0.1)
        samples = sample(pids, th.is_alive)
        res = box["res"]
        if not res.ok:
            raise SystemExit(f"the run failed: {res.problems}")
        players = [r for role, r in res.reports.items() if role.startswith("player/")]
        rate = min(r["steps_per_s"] for r in players)
        # every player stepping: from the last one's step 0 to the first one's end (wall clock)
        start_ns = max(r["started_ns"] for r in players)
        end_ns = min(r["started_ns"] + int(r["wall_s"] * 1e9) for r in players)
        s0, s1, dt = window(samples, start_ns, end_ns)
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
