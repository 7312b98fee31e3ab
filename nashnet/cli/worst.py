"""``nashnet worst SCENARIO``: flags and printing; the search is in nashnet.reproduce.worst."""
from __future__ import annotations

import argparse

from .output import Progress, emit_json, scenario_arg, table, _fmt


def add_worst_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--law", default="resilient", choices=["resilient", "hold", "zero", "pavel"],
                   help="the law whose decay is to be slowed: resilient (the scenario's switching), or the "
                        "baseline with on_loss = hold or zero (default resilient)")
    p.add_argument("--budget", type=float, default=60.0, help="wall-clock seconds for the search (default 60)")
    p.add_argument("--seed", type=int, default=0, help="seed of the search's own random choices (default 0)")
    p.add_argument("--list", action="store_true", help="also list every interval of the worst schedule")


def worst_main(args) -> int:
    from ..reproduce.worst import worst

    sc = scenario_arg(args.scenario)
    prog = Progress(f"worst {sc.name} ({args.law}, {args.budget:g} s)", not args.json)
    d = worst(sc, args.law, budget=args.budget, seed=args.seed)
    prog.done()
    if args.json:
        emit_json(d)
        return 0 if d["bounds_ok"] else 1
    b = d["bounds"]
    print(f"scenario {sc.name}: the slowest decay found for {d['law']} (switching = {d['switching']}) among "
          f"schedules with N0 = {b['N0']:g}, Tf = {b['Tf']:g}, T0 = {b['T0']:g}, Ta = {b['Ta']:g}")
    print(table([["worst found", d["decay_rate"]], ["bundled schedule", d["bundled_decay_rate"]]],
                ["schedule", "decay rate (1/s)"]))
    print(f"worst schedule: {d['attacks']} network attacks, {d['attacked_time']:.3g} s attacked of {d['horizon']:g} s; "
          f"measured Tf = {_fmt(d['Tf'])} (>= {b['Tf']:g}), Ta = {_fmt(d['Ta'])} (>= {b['Ta']:g}): "
          f"{'within the bounds' if d['bounds_ok'] else 'OUTSIDE THE BOUNDS (a bug)'}")
    t = d["tried"]
    print(f"search: {d['seconds']:.1f} s of a {d['budget_s']:g} s budget; simulated {t['periodic']} periodic, "
          f"{t['random']} random, {t['local']} local-move schedules ({t['infeasible']} candidates outside the "
          f"bounds skipped)")
    print(f"method: {d['method']}")
    if args.list:
        print(table([[f"[{i['edge'][0]}, {i['edge'][1]}]", i["start"], i["duration"]] for i in d["intervals"]],
                    ["edge", "start", "duration"]))
    return 0 if d["bounds_ok"] else 1
