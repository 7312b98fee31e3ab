"""Where a lockstep step goes, per process: CPU per step (from /proc) and, from py-spy samples,
the share of each process's samples in decode, encode, the step, counting/bookkeeping, Zenoh
puts, and the rest of the Python-side callback. Needs py-spy (``pip install py-spy``).

    python bench/profile_lockstep.py [--players 5] [--attack] [--record] [--no-jammer] [--seconds 6]

It runs ``nashnet.run`` (the launcher in this process) on a scenario long enough to outlast the
windows, measures every process's CPU over a window (no profiler attached), then samples each
with py-spy over a second window. CPU per step = CPU seconds in the window / (the run's
steps/s x the window).
"""
import collections
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from _common import parser  # noqa: E402
from bench_lockstep import scenario  # noqa: E402
from nashnet.runtime.launcher import run  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
# the first matching (frame substring -> category), searched from the leaf up
CATEGORIES = [
    ("CountingPublisher.put (", "zenoh put"), ("_unpackb", "decode"), ("decode (", "decode"),
    ("Reader.", "decode"), ("_est_ok (", "decode"), ("EstimateWriter.", "encode"), ("BundleWriter.", "encode"), ("assemble (", "encode"),
    ("_envelope (", "decode"), ("_check_key (", "decode"), ("decode_bundle", "decode"),
    ("packb", "encode"), ("encode (", "encode"), ("encode_bundle", "encode"),
    ("PlayerRule.step (", "step"), ("FloatStep.", "step"), ("numpy_sum (", "step"), ("coefficients (", "step"), ("advance (", "step"),
    ("relay (", "counting"), ("_deliver (", "counting"), ("_place (", "counting"), ("handshake (", "counting"),
    ("Node.status (", "status"), ("ErrorTracker.add (", "error curve"),
    ("MCAP", "mcap write"), ("mcap", "mcap write"),
    ("on_sample", "callback"), ("handler (", "callback"), ("on_estimate", "callback"), ("on_out", "callback"),
    ("_finish_step", "callback"),
]


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / TICK


def children_of(pid: int) -> dict[int, str]:
    out = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
                if ppid == pid:
                    with open(f"/proc/{d}/cmdline", "rb") as fh:
                        argv = fh.read().split(b"\0")
                    a = [x.decode() for x in argv]
                    role = a[a.index("-m") + 2] if "-m" in a else "?"
                    if role == "player":
                        role = "player/" + a[a.index("--id") + 1]
                    out[int(d)] = role
            except (OSError, ValueError, IndexError):
                pass
    return out


def categorise(raw: str) -> collections.Counter:
    c = collections.Counter()
    for line in raw.splitlines():
        stack, _, n = line.rpartition(" ")
        frames = stack.split(";")
        cat = "idle/other"
        for fr in reversed(frames):
            hit = next((name for sub, name in CATEGORIES if sub in fr), None)
            if hit:
                cat = hit
                break
        c[cat] += int(n)
    return c


def main():
    ap = parser(__doc__, players=5)
    ap.add_argument("--attack", action="store_true")
    ap.add_argument("--record", action="store_true")
    ap.add_argument("--no-jammer", action="store_true", help="runtime.jammer = false: the players hear each other directly")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--settle", type=float, default=4.0, help="seconds after the players appear")
    ap.add_argument("--steps", type=int, default=12000)
    ap.add_argument("--rate", type=int, default=100, help="py-spy samples per second")
    a = ap.parse_args()
    spy = shutil.which("py-spy") or shutil.which("py-spy", path=os.path.dirname(sys.executable))
    if spy is None:  # before any run starts: nothing to stop half-way
        sys.exit("profile_lockstep: py-spy not found on PATH or beside this Python: pip install py-spy")
    tmp = tempfile.mkdtemp(prefix="nashnet-prof-")
    sc = scenario(a.players, a.steps, a.attack, jammer=not a.no_jammer)
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("res", run(sc, out_dir=tmp, record=a.record, timeout=900)))
    th.start()
    kids = {}
    for _ in range(600):
        kids = children_of(os.getpid())
        if sum(r.startswith("player/") for r in kids.values()) == a.players:
            break
        time.sleep(0.1)
    time.sleep(a.settle)  # past start-up, stepping
    pids = {os.getpid(): "launcher", **kids}
    c0 = {p: cpu_s(p) for p in pids}
    w0_ns = time.time_ns()
    t0 = time.perf_counter()
    time.sleep(a.seconds)
    c1 = {p: cpu_s(p) for p in pids}
    dt = time.perf_counter() - t0
    spies, logs = {}, {}
    for p, role in pids.items():
        out = os.path.join(tmp, f"{role.replace('/', '-')}.raw")
        spies[p] = (subprocess.Popen([spy, "record", "-r", str(a.rate), "-d", str(int(a.seconds)),
                                      "-f", "raw", "-o", out, "--pid", str(p), "--nonblocking"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL), out)
    for p, (sp, out) in spies.items():
        sp.wait(a.seconds + 60)
    w1_ns = time.time_ns()
    for p, (sp, out) in spies.items():
        try:
            logs[p] = categorise(open(out).read())
        except OSError:
            logs[p] = collections.Counter()
    th.join()
    res = box.get("res")
    if res is None or not res.ok:
        raise SystemExit(f"the run failed: {res and res.problems}")
    # the run's rate (slowest player, step 0 to last) stands in for the rate in the window
    players = [r for role, r in res.reports.items() if role.startswith("player/")]
    rate = min(r["steps_per_s"] for r in players)
    # both windows must lie where every player was stepping, by the players' own clocks: a fixed
    # --settle can fall in start-up (or the start barrier's idle wait) on a slow day
    first_ns = max(r["started_ns"] for r in players)
    last_ns = min(r["started_ns"] + int(r["wall_s"] * 1e9) for r in players)
    if w0_ns < first_ns:
        raise SystemExit(f"profile_lockstep: the windows began {(first_ns - w0_ns) / 1e9:.1f} s before the last "
                         f"player's step 0: raise --settle (now {a.settle:g} s)")
    if w1_ns > last_ns:
        raise SystemExit(f"profile_lockstep: the windows ended {(w1_ns - last_ns) / 1e9:.1f} s after the first "
                         f"player's last step: raise --steps (now {a.steps})")
    cats = ["decode", "encode", "step", "counting", "status", "zenoh put", "callback", "error curve",
            "mcap write", "idle/other"]
    steps_in = rate * dt if rate else None
    print(f"N = {a.players}, attacks {a.attack}, recorder {a.record}: ~{rate:.0f} steps/s in the window "
          f"(CPU window {dt:.1f} s; py-spy shares of busy samples)")
    print(f"{'process':<10} {'CPU ms/step':>11} " + " ".join(f"{c[:10]:>10}" for c in cats[:-1]))
    total = 0.0
    for p, role in sorted(pids.items(), key=lambda kv: kv[1]):
        ms = (c1[p] - c0[p]) * 1e3 / steps_in if steps_in else float("nan")
        total += ms
        cnt = logs.get(p, {})
        busy = sum(v for k, v in cnt.items() if k != "idle/other") or 1
        print(f"{role:<10} {ms:>11.3f} " + " ".join(f"{100 * cnt.get(c, 0) / busy:>9.0f}%" for c in cats[:-1]))
    print(f"{'total':<10} {total:>11.3f}  (a step takes {1e3 / rate:.2f} ms of wall time on 2 cores)")


if __name__ == "__main__":
    main()
