"""Many players, one process each: steps per second and memory per player process.

    python bench/bench_scale.py [--players 20,50] [--steps 200]

Each N runs the energy game on a ring-with-chords digraph through the jammer, under a bounded
random attack schedule, with no recorder. "other s" is the wall time outside the steps:
spawning, the start barrier, reports and shutdown. Memory is the largest resident set of any child
process (getrusage RUSAGE_CHILDREN: the players, the jammer), read after the run; it is mostly
the interpreter, numpy and the Zenoh runtime, which every player process carries."""
import os
import resource
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))

from _common import parser, player_counts  # noqa: E402
from bench_lockstep import scenario  # noqa: E402
from nashnet.runtime.launcher import run  # noqa: E402


def main():
    ap = parser(__doc__, players="20,50", steps=200)
    args = ap.parse_args()
    out = tempfile.mkdtemp(prefix="nashnet-scale-")
    print(f"{'N':>3} {'steps':>6} {'steps/s':>8} {'wall s':>7} {'other s':>10} {'max RSS MB':>10} {'ok':>3}")
    for N in player_counts(args.players):
        t0 = time.monotonic()
        res = run(scenario(N, args.steps, True), out_dir=out, record=False, timeout=900, progress=False)
        wall = time.monotonic() - t0
        rss_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # kB on Linux
        print(f"{N:>3} {res.steps:>6} {res.steps_per_s:>8.1f} {wall:>7.1f} {wall - res.wall_s:>10.1f} "
              f"{rss_mb:>10.0f} {'yes' if res.ok else 'NO':>3}", flush=True)


if __name__ == "__main__":
    main()
