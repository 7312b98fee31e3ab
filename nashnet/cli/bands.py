"""``nashnet simulate SCENARIO --seeds K``: printing; the work is in nashnet.reproduce.bands."""
from __future__ import annotations

from .output import Progress, emit_json, scenario_arg, table


def _band(b, fmt):
    if b is None:
        return "--"
    def f(v):
        return "not reached" if v is None else fmt.format(v)
    return f"{f(b['median'])} [{f(b['p05'])}, {f(b['p95'])}]"


def bands_main(args) -> int:
    from ..reproduce.bands import bands

    sc = scenario_arg(args.scenario)
    prog = Progress(f"simulate {sc.name} --seeds {args.seeds}", not args.json)
    d = bands(sc, args.seeds, tol=args.tol)
    prog.done()
    if args.json:
        emit_json({k: v for k, v in d.items()})
        return 0
    b = d["bounds"]
    print(f"scenario {sc.name}: {d['seeds']} random schedules (seeds 1..{d['seeds']}) within N0 = {b['N0']}, "
          f"Tf = {b['Tf']}, T0 = {b['T0']}, Ta = {b['Ta']}; {d['steps']} steps each; resilient law: "
          f"switching = {d['switching']}")
    rows = [[law, _band(v["decay_rate"], "{:.4f}"), _band(v["time_to_tol"], "{:.2f}"),
             f"{v['reached']}/{v['runs']}"] for law, v in d["laws"].items()]
    print(table(rows, ["law", "decay rate 1/s: median [p05, p95]", f"time to {d['tol']:g} s: median [p05, p95]",
                       "reached"]))
    print("decay rate: reproduce's fit of ln(error); quantiles over the seeds (an unreached tolerance counts "
          "as never)")
    return 0
