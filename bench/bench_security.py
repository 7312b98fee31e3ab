"""What authentication and access control cost the step rate: the same lockstep run with
per-run mTLS certificates and the ACL (the default) and with --insecure, alternated in one run
so that both see the same machine load. Prints steps/s of every round and the ratio of medians.

    python bench/bench_security.py [--players 5] [--steps 2000] [--rounds 3]
"""
from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import nashnet
from _common import import_tests_helper, parser
from nashnet.runtime.launcher import run

energy_dict = import_tests_helper("conftest").energy_dict


def scenario(players: int, steps: int):
    d = energy_dict(duration=steps * 0.01, attack=True)
    if players != 5:
        d["game"] = {"kind": "energy", "a": [1] * players, "b": [10 + 5 * i for i in range(players)], "c": 0.1, "d": 10}
        d["graph"] = {"kind": "ring_chords", "n": players}
        d["algorithm"].pop("init_own")
        d["algorithm"].pop("init_others")
    return nashnet.scenario_from_dict(d)


def main() -> None:
    ap = parser(__doc__, players=5, steps=2000, rounds=3)
    args = ap.parse_args()
    sc = scenario(args.players, args.steps)
    rates = {"mtls+acl": [], "insecure": []}
    out = Path(tempfile.mkdtemp(prefix="bench-security-"))
    for r in range(args.rounds):
        for label in (["mtls+acl", "insecure"] if r % 2 == 0 else ["insecure", "mtls+acl"]):
            t = time.perf_counter()
            res = run(sc, out_dir=out, record=False, timeout=300, insecure=label == "insecure")
            assert res.ok and res.security == label, res.problems
            rates[label].append(res.steps_per_s)
            print(f"round {r + 1} {label:9s} {res.steps_per_s:7.0f} steps/s  (wall with start-up "
                  f"{time.perf_counter() - t:.1f} s)", flush=True)
    a, b = statistics.median(rates["mtls+acl"]), statistics.median(rates["insecure"])
    print(f"N = {args.players}, {sc.steps} steps, {args.rounds} rounds: median mtls+acl {a:.0f}, insecure {b:.0f} "
          f"steps/s; ratio mtls+acl / insecure = {a / b:.2f}")


if __name__ == "__main__":
    main()
