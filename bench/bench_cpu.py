"""Where a lockstep step's time goes: CPU seconds summed over every process of a run, per step,
against the wall time per step, and the context switches per step.

    python bench/bench_cpu.py [--players 5,10] [--steps 4000]

With 2 cores, a run is CPU-bound when CPU per step approaches 2 x wall per step. The CPU is
read with getrusage (children: players, jammer; self: the launcher); it includes each
process's start-up (imports, Zenoh session), which "start-up CPU" estimates from a run of
10 steps and subtracts."""
import argparse
import os
import resource
import sys
import tempfile

sys.path.insert(0, os.path.dirname(__file__))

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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--players", default="5,10")
    ap.add_argument("--steps", type=int, default=4000)
    args = ap.parse_args()
    out = tempfile.mkdtemp(prefix="nashnet-cpu-")
    cores = os.cpu_count() or 1
    print(f"{cores} cores")
    print(f"{'N':>3} {'steps/s':>8} {'wall/step us':>13} {'CPU/step us':>12} {'CPU/(cores x wall)':>19} {'switches/step':>14}")
    for N in (int(x) for x in args.players.split(",")):
        warm = measured(N, 10, out)  # start-up and shutdown only, nearly
        m = measured(N, args.steps, out)
        cpu = m["cpu"] - warm["cpu"]
        per = 1e6 * cpu / args.steps
        wall = 1e6 * m["wall"] / args.steps
        print(f"{N:>3} {m['rate']:>8.0f} {wall:>13.0f} {per:>12.0f} {per / (cores * wall):>19.2f} "
              f"{(m['switches'] - warm['switches']) / args.steps:>14.0f}", flush=True)


if __name__ == "__main__":
    main()
