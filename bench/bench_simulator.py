"""Reference simulator throughput: steps per second for N = 5, 20 and 100 players
(energy game, b_i = 5 i + 5, ring-with-chords digraph, under a bounded random schedule).

    python bench/bench_simulator.py [--steps 10000]

Target on a 2-core machine: N = 100 runs 10,000 steps in under 2 s."""
import argparse
import time

import nashnet


def scenario(N: int, steps: int, attack: bool = True):
    d = {
        "name": f"bench-{N}",
        "game": {"kind": "energy", "a": [1.0] * N, "b": [5.0 * i + 5 for i in range(1, N + 1)], "c": 0.1, "d": 10},
        "graph": {"kind": "ring_chords"},
        "algorithm": {"kappa": 10, "step": 0.01, "duration": steps * 0.01},
        "attack": ({"kind": "random", "seed": 1, "N0": 1, "Tf": 2.0, "T0": 0.5, "Ta": 3.0}
                   if attack else {"kind": "none"}),
    }
    return nashnet.scenario_from_dict(d)


def bench(N: int, steps: int, kind: str = "resilient") -> dict:
    sc = scenario(N, steps)
    if kind != "resilient":
        sc = sc.with_changes(kind="baseline")
    sc.x_star  # solve the NE outside the timed part
    t0 = time.perf_counter()
    res = nashnet.simulate(sc)
    dt = time.perf_counter() - t0
    return {"N": N, "kind": kind, "steps": res.steps, "seconds": dt, "steps_per_s": res.steps / dt,
            "final_error": res.relative_error}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000)
    args = ap.parse_args()
    print(f"{'N':>4} {'law':>10} {'steps':>7} {'seconds':>8} {'steps/s':>10} {'final err':>10}")
    for N in (5, 20, 100):
        for kind in ("resilient", "baseline"):
            r = bench(N, args.steps, kind)
            print(f"{r['N']:>4} {r['kind']:>10} {r['steps']:>7} {r['seconds']:>8.3f} "
                  f"{r['steps_per_s']:>10.0f} {r['final_error']:>10.2e}")


if __name__ == "__main__":
    main()
