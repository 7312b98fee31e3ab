"""Where a lockstep step goes, per process: CPU per step (from /proc) and, from py-spy samples,
the share of each process's samples in decode, encode, the step, counting/bookkeeping, Zenoh
puts, and the rest of the Python-side callback. Needs py-spy (``pip install py-spy``).

    python bench/profile_lockstep.py [--players 5] [--attack] [--record] [--seconds 6]

It starts ``nashnet run`` on a long scenario, waits until the players step, measures every
child's CPU over a window (no profiler attached), then samples each child with py-spy over a
second window, and stops the run. CPU per step = CPU seconds in the window / steps taken in it.
"""
import argparse
import collections
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_lockstep import scenario  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
# the first matching (frame substring -> category), searched from the leaf up
CATEGORIES = [
    ("CountingPublisher.put (", "zenoh put"), ("_unpackb", "decode"), ("decode (", "decode"),
    ("_envelope (", "decode"), ("_check_key (", "decode"), ("decode_bundle", "decode"),
    ("packb", "encode"), ("encode (", "encode"), ("encode_bundle", "encode"),
    ("PlayerRule.step (", "step"), ("coefficients (", "step"), ("advance (", "step"),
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
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--players", type=int, default=5)
    ap.add_argument("--attack", action="store_true")
    ap.add_argument("--record", action="store_true")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--rate", type=int, default=100, help="py-spy samples per second")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="nashnet-prof-")
    sc = scenario(a.players, 200_000, a.attack)
    path = os.path.join(tmp, "scenario.json")
    with open(path, "w") as fh:
        fh.write(sc.to_json())
    argv = [sys.executable, "-m", "nashnet", "run", path, "--out", tmp, "--json", "--timeout", "900"]
    if not a.record:
        argv.append("--no-record")
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        time.sleep(1.0)
        kids = {}
        for _ in range(200):
            kids = children_of(proc.pid)
            if sum(r.startswith("player/") for r in kids.values()) == a.players:
                break
            time.sleep(0.1)
        time.sleep(6.0)  # past start-up, stepping
        pids = {proc.pid: "launcher", **kids}
        logs = {}
        c0 = {p: cpu_s(p) for p in pids}
        t0 = time.perf_counter()
        time.sleep(a.seconds)
        c1 = {p: cpu_s(p) for p in pids}
        dt = time.perf_counter() - t0
        rate = probe_rate(tmp)
        spies = {}
        for p, role in pids.items():
            out = os.path.join(tmp, f"{role.replace('/', '-')}.raw")
            spies[p] = (subprocess.Popen(["py-spy", "record", "-r", str(a.rate), "-d", str(int(a.seconds)),
                                          "-f", "raw", "-o", out, "--pid", str(p), "--nonblocking"],
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL), out)
        for p, (sp, out) in spies.items():
            sp.wait(a.seconds + 60)
            try:
                logs[p] = categorise(open(out).read())
            except OSError:
                logs[p] = collections.Counter()
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(30)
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


def probe_rate(tmp) -> float:
    """Steps/s now: count player 1's estimates on out/1 for 2 s through the launcher's seed
    port (after the CPU window, so this extra subscriber does not load it)."""
    import zenoh

    run_id = next(d for d in os.listdir(tmp) if os.path.isdir(os.path.join(tmp, d)))
    port = None
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                a = [x.decode(errors="replace") for x in open(f"/proc/{d}/cmdline", "rb").read().split(b"\0")]
            except OSError:
                continue
            if "--run" in a and a[a.index("--run") + 1] == run_id and "-e" in a:
                port = int(a[a.index("-e") + 1].rsplit(":", 1)[1])
                break
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    s = zenoh.open(c)
    n = [0]

    def on(sample):
        n[0] += 1
    sub = s.declare_subscriber(f"nashnet/{run_id}/out/1", zenoh.handlers.Callback(on, indirect=False))
    time.sleep(1.0)
    n0, t0 = n[0], time.perf_counter()
    time.sleep(2.0)
    rate = (n[0] - n0) / (time.perf_counter() - t0)
    sub.undeclare()
    s.close()
    return rate


if __name__ == "__main__":
    main()
