"""Networked lockstep throughput: steps per second for N = 5, 10 and 20 players through the
jammer, with and without attacks (energy game, ring-with-chords digraph, carrier detection),
and beside it the floor Zenoh itself sets on this machine, measured in the same run
(bench_zenoh_floor: publish -> relay process -> subscribe), as a ratio.

Then what recording and live Rerun streaming cost the step rate: N = 5 with attacks, run without
the recorder, with it (MCAP only) and with it streaming to Rerun (``--rerun save``), as ratios.

    python bench/bench_lockstep.py [--steps 3000] [--players 5,10,20] [--record] [--no-live-cost]

Targets on a 2-core machine: N = 5 at 2,000 steps/s or more, N = 10 at 800 or more."""
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(__file__))

from _common import parser, player_counts  # noqa: E402
import nashnet  # noqa: E402
from nashnet.runtime.launcher import run  # noqa: E402


def scenario(N: int, steps: int, attack: bool, jammer: bool = True):
    """jammer=False: runtime.jammer = false, the players hearing their in-neighbours directly
    (one hop a message, as DISROPT's agents); such a scenario has no attack."""
    b = [5.0 * i + 5 for i in range(1, N + 1)]
    return nashnet.scenario_from_dict({
        "name": f"bench-{N}",
        "game": {"kind": "energy", "a": [1.0] * N, "b": b, "c": 0.1, "d": 10},
        "graph": {"kind": "ring_chords"} if N > 3 else {"kind": "cycle"},
        "algorithm": {"kappa": 10, "step": 0.01, "duration": steps * 0.01},
        "attack": ({"kind": "random", "seed": 1, "N0": 1, "Tf": 2.0, "T0": 0.5, "Ta": 3.0}
                   if attack else {"kind": "none"}),
        **({} if jammer else {"runtime": {"jammer": False}}),
    })


def main():
    ap = parser(__doc__, players="5,10,20", steps=3000)
    ap.add_argument("--record", action="store_true", help="with the recorder running")
    ap.add_argument("--no-floor", action="store_true")
    ap.add_argument("--no-live-cost", action="store_true", help="skip the recorder / live Rerun comparison")
    args = ap.parse_args()
    floor = None
    if not args.no_floor:
        from bench_zenoh_floor import measure_floor

        floor = measure_floor(rounds=1000, warmup=100, stream=2000, express=(False,))["floor"]
        print(f"Zenoh floor: one-way {floor['relay_one_way_us']} us through a relay process "
              f"-> ceiling ~{floor['steps_per_s_ceiling']} lockstep steps/s")
    out = tempfile.mkdtemp(prefix="nashnet-bench-")
    print(f"{'N':>3} {'attacks':>8} {'steps':>6} {'steps/s':>8} {'vs floor':>9} {'dropped':>8} {'ok':>3}")
    for N in player_counts(args.players):
        for attack in (False, True):
            sc = scenario(N, args.steps, attack)
            res = run(sc, out_dir=out, record=args.record, timeout=600)
            ratio = f"{res.steps_per_s / floor['steps_per_s_ceiling']:.2f}" if floor else "-"
            print(f"{N:>3} {str(attack):>8} {res.steps:>6} {res.steps_per_s:>8.0f} {ratio:>9} "
                  f"{res.messages['dropped']:>8} {'yes' if res.ok else 'NO':>3}", flush=True)
    if not args.no_live_cost:
        live_cost(out, args.steps)


def live_cost(out: str, steps: int, N: int = 5) -> None:
    """Step rate with no recorder, with the MCAP recorder, and with it streaming live to Rerun.
    Interleaved twice so that drift in the machine's load hits every variant alike."""
    variants = (("no recorder", dict(record=False)), ("MCAP", dict(record=True, rerun="none")),
                ("MCAP + live Rerun", dict(record=True, rerun="save")))
    rates: dict[str, list[float]] = {name: [] for name, _ in variants}
    for _ in range(2):
        for name, kw in variants:
            res = run(scenario(N, steps, True), out_dir=out, timeout=600, **kw)
            if not res.ok:
                raise SystemExit(f"{name}: run failed: {res.problems}")
            rates[name].append(res.steps_per_s)
    base = max(rates["no recorder"])
    print(f"\nrecording cost, N = {N} with attacks, best of 2 interleaved runs:")
    for name, _ in variants:
        r = max(rates[name])
        print(f"  {name:<18} {r:>7.0f} steps/s  ({r / base:.2f} x no recorder)")


if __name__ == "__main__":
    main()
