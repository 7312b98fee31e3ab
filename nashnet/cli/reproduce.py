"""``nashnet reproduce``: flags and printing; the work is in nashnet.reproduce."""
from __future__ import annotations

import argparse
import sys

from .output import emit_json

def add_reproduce_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("names", nargs="*", metavar="NAME", help="experiments to run, or 'all' (see --list)")
    p.add_argument("--list", action="store_true", help="name the experiments and exit")
    p.add_argument("--out", default="reproduce", help="directory for figures, tables and logs (default ./reproduce)")
    p.add_argument("--network", action="store_true",
                   help="also run each experiment's runs lockstep over Zenoh through the jammer (not the loss map); "
                        "they must equal the simulator to 1e-9; MCAP and .rrd land in OUT/network")
    p.add_argument("--quick", action="store_true",
                   help="reduced versions: a coarser, shorter loss map; 10 s networked runs")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")


def reproduce_main(args) -> int:
    from ..reproduce.experiments import EXPERIMENTS

    if args.list:
        if args.json:
            emit_json({"experiments": [{"name": e.name, "description": e.description} for e in EXPERIMENTS.values()]})
        else:
            for e in EXPERIMENTS.values():
                print(f"{e.name:13s} {e.description}")
        return 0
    names = list(args.names)
    if not names:
        print("nashnet reproduce: error: name an experiment or 'all' (nashnet reproduce --list names them)",
              file=sys.stderr)
        return 2
    if "all" in names:
        names = list(EXPERIMENTS)
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad:
        print(f"nashnet reproduce: error: unknown experiment {bad[0]!r}; allowed: all, {', '.join(EXPERIMENTS)}",
              file=sys.stderr)
        return 2
    from ..reproduce import runner
    from ..reproduce.figures import MissingPlotExtra

    try:
        runner.check_plot_extra()
    except MissingPlotExtra as exc:
        print(f"nashnet reproduce: error: {exc}", file=sys.stderr)
        return 2
    log = (lambda s: print(s, file=sys.stderr)) if not args.json else (lambda s: None)
    try:
        outcomes = runner.reproduce(names, args.out, network=args.network, quick=args.quick, log=log)
    except (RuntimeError, TimeoutError) as exc:
        print(f"nashnet reproduce: error: {exc}", file=sys.stderr)
        return 1
    problems = [p for oc in outcomes for p in oc.problems]
    if args.json:
        emit_json({"out": args.out, "quick": args.quick, "network": args.network,
                   "experiments": [oc.to_dict() for oc in outcomes], "problems": problems})
    else:
        for oc in outcomes:
            e = oc.experiment
            print(f"{e.name} ({e.figure}): {e.title}  [{oc.seconds:.1f} s]")
            for line in e.findings:
                print(f"  - {line}")
            for r in e.runs:
                if r.net_diff is not None:
                    print(f"  - network ({r.label}): {r.network.steps} lockstep steps, max relative difference "
                          f"from the simulator {r.net_diff:.2g}; MCAP {r.network.mcap}" + (f", {r.rrd}" if r.rrd else ""))
        print(f"figures, {args.out}/results.md and results.json written to {args.out}/")
        for p in problems:
            print(f"problem: {p}")
    return 0 if not problems else 1
