"""Where a lockstep step's time goes: CPU seconds summed over every process of a run, per step,
against the wall time per step, and the context switches per step.

    python bench/bench_cpu.py [--players 5,10] [--steps 4000]

Beside it, the CPU one message costs Zenoh itself here: two processes play ping-pong with
150-byte messages (each receive answered by one put, nothing else), and the CPU each spends per
message received and sent, halved, is the cost of one message event (a put or a delivery).
Times the events a lockstep step needs (N puts on out/*, each delivered to the jammer and the
launcher; E forwards by the jammer, each delivered), that gives a ceiling on steps/s from CPU
alone, before any of nashnet's own work.

With 2 cores, a run is CPU-bound when CPU per step approaches 2 x wall per step. The CPU is
read with getrusage (children: players, jammer; self: the launcher); it includes each
process's start-up (imports, Zenoh session), which "start-up CPU" estimates from a run of
10 steps and subtracts."""
import argparse
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(__file__))

from _common import parser, player_counts  # noqa: E402
from bench_lockstep import scenario  # noqa: E402
from nashnet.runtime.launcher import run  # noqa: E402


def measured(N: int, steps: int, out: str) -> dict:
    c0, s0 = resource.getrusage(resource.RUSAGE_CHILDREN), resource.getrusage(resource.RUSAGE_SELF)
    res = run(scenario(N, steps, True), out_dir=out, record=False, timeout=900, progress=False)
    c1, s1 = resource.getrusage(resource.RUSAGE_CHILDREN), resource.getrusage(resource.RUSAGE_SELF)
    if not res.ok:
        raise SystemExit(f"N = {N}: run failed: {res.problems}")
    cpu = sum(getattr(b, f) - getattr(a, f) for a, b in ((c0, c1), (s0, s1)) for f in ("ru_utime", "ru_stime"))
    vcs = c1.ru_nvcsw - c0.ru_nvcsw + s1.ru_nvcsw - s0.ru_nvcsw
    ics = c1.ru_nivcsw - c0.ru_nivcsw + s1.ru_nivcsw - s0.ru_nivcsw
    return {"cpu": cpu, "wall": res.wall_s, "rate": res.steps_per_s, "switches": vcs + ics}


def _pingpong_role(role: str, port: int, peer: int, count: int) -> None:
    """One side of the ping-pong; prints its CPU microseconds per message received and sent."""
    import zenoh

    from nashnet.runtime.zconf import loopback_config

    s = zenoh.open(loopback_config(port, [peer] if role == "ping" else []))
    pub = s.declare_publisher(f"pingpong/{role}", congestion_control=zenoh.CongestionControl.BLOCK)
    got, done, payload = [0], threading.Event(), b"x" * 150

    def on_sample(_sample):
        got[0] += 1
        if got[0] >= count:
            done.set()
        if role == "pong" or got[0] < count:
            pub.put(payload)

    s.declare_subscriber("pingpong/pong" if role == "ping" else "pingpong/ping",
                         zenoh.handlers.Callback(on_sample, indirect=False))
    time.sleep(2.0)  # both sides up and matched
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    if role == "ping":
        pub.put(payload)
    ok = done.wait(120)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime
    print(f"{1e6 * cpu / count:.1f}" if ok else "nan", flush=True)
    time.sleep(0.5)
    s.close()


def pingpong_cpu_us(count: int = 20000) -> float:
    """CPU microseconds one side spends per message received and sent (mean of both sides)."""
    from nashnet.runtime.zconf import free_ports

    a, b = free_ports(2)
    me = [sys.executable, os.path.abspath(__file__), "--pingpong-role"]
    pong = subprocess.Popen([*me, "pong", str(a), "0", str(count)], stdout=subprocess.PIPE, text=True)
    time.sleep(0.5)
    ping = subprocess.run([*me, "ping", str(b), str(a), str(count)], capture_output=True, text=True, timeout=300)
    out, _ = pong.communicate(timeout=60)
    return (float(ping.stdout) + float(out)) / 2


def main():
    ap = parser(__doc__, players="5,10", steps=4000)
    ap.add_argument("--pingpong-role", nargs=4, metavar=("ROLE", "PORT", "PEER", "COUNT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.pingpong_role:
        role, port, peer, count = args.pingpong_role
        return _pingpong_role(role, int(port), int(peer), int(count))
    pair = pingpong_cpu_us()
    event = pair / 2
    print(f"Zenoh ping-pong: {pair:.0f} us of CPU per message received and sent, so ~{event:.0f} us a message event")
    out = tempfile.mkdtemp(prefix="nashnet-cpu-")
    cores = os.cpu_count() or 1
    print(f"{cores} cores")
    print(f"{'N':>3} {'steps/s':>8} {'wall/step us':>13} {'CPU/step us':>12} {'CPU/(cores x wall)':>19} "
          f"{'switches/step':>14} {'events/step':>12} {'CPU ceiling steps/s':>20}")
    for N in player_counts(args.players):
        E = len(scenario(N, 10, True).graph.edge_list())
        events = N + 2 * N + 2 * E  # out puts, their deliveries (jammer, launcher), forwards and theirs
        ceiling = cores * 1e6 / (events * event)
        warm = measured(N, 10, out)  # start-up and shutdown only, nearly
        m = measured(N, args.steps, out)
        cpu = m["cpu"] - warm["cpu"]
        per = 1e6 * cpu / args.steps
        wall = 1e6 * m["wall"] / args.steps
        print(f"{N:>3} {m['rate']:>8.0f} {wall:>13.0f} {per:>12.0f} {per / (cores * wall):>19.2f} "
              f"{(m['switches'] - warm['switches']) / args.steps:>14.0f} {events:>12} {ceiling:>20.0f}", flush=True)


if __name__ == "__main__":
    main()
