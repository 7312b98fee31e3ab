"""Command line: a thin layer over the Python API. Every command prints a readable summary,
or exactly one JSON object on stdout with --json. Scenario errors are one line, exit 2."""
from __future__ import annotations

import argparse
import faulthandler
import os
import signal
import sys

from ..core.errors import ConvergenceError, ScenarioError
from .output import Progress, emit_json, scenario_arg as _scenario, table, _fmt


# ------------------------------------------------------------------------- commands

def cmd_simulate(args) -> int:
    from .. import api

    sc = _scenario(args.scenario)
    prog = Progress(f"simulate {sc.name}", not args.json)
    res = api.simulate(sc, tol=args.tol, progress=prog, compare_baseline=not args.no_baseline)
    prog.done()
    code = 0 if res.diverged_at is None else 3  # did not converge: the exit code says so
    if args.json:
        emit_json(res.to_dict())
        return code
    print(f"scenario {sc.name}: {sc.game.kind} game, N = {sc.N}, {len(sc.graph.edges)} edges, "
          f"{res.steps} steps of h = {sc.law.h}, {res.denied_pairs} denied (edge, step) pairs")
    print("NE x* = " + ", ".join(f"{v:.4f}" for v in res.ne))
    rows = [[res.algorithm, res.relative_error, res.time_to_tol]]
    for k, b in res.baseline.items():
        rows.append([b.algorithm, b.relative_error, b.time_to_tol])
    print(table(rows, ["algorithm", "final relative error", f"time to {args.tol:g}"]))
    for r in [res, *res.baseline.values()]:
        if r.diverged_at is not None:
            print(f"{r.algorithm}: diverged at step {r.diverged_at} (t = {r.diverged_at * sc.law.h:g}): "
                  f"estimates are no longer finite")
    return code


def cmd_theory(args) -> int:
    from .. import api

    sc = _scenario(args.scenario)
    th = api.theory(sc, alpha=args.alpha, beta=args.beta, N0=args.n0, T0=args.t0, eta_star=args.eta_star)
    d = th.to_dict()
    if args.json:
        emit_json(d)
        return 0
    print(f"scenario {sc.name}: theorem quantities (Feng & Hu, Theorem 1)")
    keys = ["epsilon", "iota", "lambda2", "kappa_min", "kappa_ok", "lambda_a", "lambda_b", "mu",
            "eta_star", "Tf", "Tf_min", "frequency_ok", "Ta", "Ta_min", "duration_ok", "eta", "conditions_hold"]
    print(table([[k, d.get(k)] for k in keys if k in d], ["quantity", "value"]))
    for line in d.get("messages", []):
        print("- " + line)
    return 0


def cmd_schedule(args) -> int:
    from .. import api

    sc = _scenario(args.scenario)
    d = api.schedule(sc, N0=args.n0, T0=args.t0)
    if args.json:
        emit_json(d)
        return 0
    iv = d["intervals"]
    print(f"scenario {sc.name}: {len(iv)} attack intervals on {len({tuple(i['edge']) for i in iv})} "
          f"edges over {d['horizon']:g} s; network: {d['attacks']} attacks, "
          f"{d['attacked_time']:.3g} s attacked")
    print(f"measured for N0 = {d['N0']:g}: Tf = {_fmt(d['Tf'])};  for T0 = {d['T0']:g}: Ta = {_fmt(d['Ta'])}")
    rows = [[f"[{e['edge'][0]}, {e['edge'][1]}]", e["attacks"], e["attacked_time"], e["Tf"], e["Ta"]]
            for e in d["per_edge"]]
    print(table(rows, ["edge", "attacks", "attacked s", "Tf", "Ta"]))
    if args.list:
        print(table([[f"[{i['edge'][0]}, {i['edge'][1]}]", i["start"], i["duration"]] for i in iv],
                    ["edge", "start", "duration"]))
    return 0


def cmd_run(args) -> int:
    from .run import run_main

    return run_main(args)


def cmd_demo(args) -> int:
    from .run import demo_main

    return demo_main(args)


def cmd_reproduce(args) -> int:
    from .reproduce import reproduce_main

    return reproduce_main(args)


def cmd_replay(args) -> int:
    from ..recorder import replay

    return replay.replay_main(args)


def cmd_export(args) -> int:
    from ..recorder import export

    return export.export_main(args)


def cmd_player(args) -> int:
    from ..agents import player

    return player.player_main(args)


def cmd_jammer(args) -> int:
    from ..attacker import jammer

    return jammer.jammer_main(args)


def cmd_recorder(args) -> int:
    from ..recorder import process

    return process.recorder_main(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nashnet", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version="nashnet 0.1.0")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def scen(sp):
        sp.add_argument("scenario", help="scenario .toml/.json, or a bundled name: energy, cournot, nonquadratic")
        sp.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")

    s = sub.add_parser("simulate", help="reference simulation, in-process")
    scen(s)
    s.add_argument("--tol", type=float, default=1e-6, help="tolerance for time_to_tol (default 1e-6)")
    s.add_argument("--no-baseline", action="store_true", help="do not run the baseline beside it")
    s.set_defaults(fn=cmd_simulate)

    s = sub.add_parser("theory", help="the theorem's quantities and whether its conditions hold")
    scen(s)
    s.add_argument("--alpha", type=float, help="Lyapunov weight alpha (default 1)")
    s.add_argument("--beta", type=float, help="Lyapunov weight beta (default 1; alpha = beta gives mu = 1)")
    s.add_argument("--n0", type=float, help="N0 for the measured Tf (default: attack.N0 or 1)")
    s.add_argument("--t0", type=float, help="T0 for the measured Ta (default: attack.T0)")
    s.add_argument("--eta-star", type=float, help="eta* in (0, lambda_a) (default: chosen to satisfy both)")
    s.set_defaults(fn=cmd_theory)

    s = sub.add_parser("schedule", help="the attack schedule and its measured frequency/duration bounds")
    scen(s)
    s.add_argument("--n0", type=float, help="N0 (default: attack.N0 or 1)")
    s.add_argument("--t0", type=float, help="T0 (default: attack.T0, else the longest attack)")
    s.add_argument("--list", action="store_true", help="also list every interval")
    s.set_defaults(fn=cmd_schedule)

    from . import run as run_cli
    s = sub.add_parser("run", help="networked run: local players, jammer and recorder over Zenoh")
    scen(s)
    run_cli.add_run_args(s)
    s.set_defaults(fn=cmd_run)
    s = sub.add_parser("demo", help="the main job: energy game, 5 peers, jammer, recorder")
    s.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    run_cli.add_run_args(s, demo=True)
    s.set_defaults(fn=cmd_demo)

    from . import reproduce as reproduce_cli
    s = sub.add_parser("reproduce", help="the paper's Section V experiments (and the loss map): figures, table")
    reproduce_cli.add_reproduce_args(s)
    s.set_defaults(fn=cmd_reproduce)

    for name, mod, attr, helptext, fn in [
        ("replay", "recorder.replay", "add_replay_args", "MCAP log to Rerun (viewer, or --save FILE.rrd)", cmd_replay),
        ("export", "recorder.export", "add_export_args", "an MCAP log in another encoding (json | msgpack)", cmd_export),
        ("player", "agents.player", "add_player_args", "one player process", cmd_player),
        ("jammer", "attacker.jammer", "add_jammer_args", "the jammer process", cmd_jammer),
        ("recorder", "recorder.process", "add_recorder_args", "the recorder process", cmd_recorder),
    ]:
        s = sub.add_parser(name, help=helptext)
        try:
            module = __import__(f"nashnet.{mod}", fromlist=[attr])
            getattr(module, attr)(s)
        except (ImportError, AttributeError):  # pragma: no cover
            pass
        s.set_defaults(fn=fn)

    from . import compose as compose_cli  # the container deployment: a compose file, a router
    s = sub.add_parser("compose", help="the docker-compose file of a scenario's run, on stdout")
    compose_cli.add_compose_args(s)
    s.set_defaults(fn=compose_cli.compose_main)
    s = sub.add_parser("router", help="a Zenoh router (zenoh-python, router mode), for containers")
    compose_cli.add_router_args(s)
    s.set_defaults(fn=compose_cli.router_main)
    return p


def _error(args, message: str, code: int) -> int:
    """A command that failed: one line on stderr, and with --json one object on stdout too."""
    print(f"nashnet: error: {message}", file=sys.stderr)
    if getattr(args, "json", False):
        emit_json({"ok": False, "problems": [message]})
    return code


def main(argv=None) -> int:
    _stack_dumps()
    parser = build_parser()
    args = parser.parse_args(argv)
    return dispatch(args.fn, args)


def _stack_dumps() -> None:
    """``kill -USR1 <pid>`` prints every thread's Python stack to stderr and carries on: what a
    process that does not exit is waiting on (the tests ask a launcher that way before they
    kill it)."""
    if hasattr(signal, "SIGUSR1"):
        try:
            faulthandler.register(signal.SIGUSR1, all_threads=True)
        except (ValueError, RuntimeError, OSError):  # no usable stderr: nothing to print to
            pass


def dispatch(fn, args) -> int:
    """Run one command; what the user can fix is one line (and one JSON object under --json),
    with the exit code that says what went wrong. ``nashnet.runtime.child`` runs through here too."""
    try:
        return int(fn(args) or 0)
    except ScenarioError as exc:
        return _error(args, str(exc), 2)
    except ConvergenceError as exc:
        return _error(args, str(exc), 3)
    except KeyboardInterrupt:
        print("nashnet: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `nashnet ... | head`: the reader left; not an error of ours
        sys.stderr.close()  # and no second complaint when Python flushes stdout at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:
        if type(exc).__name__ != "ZError":  # only Zenoh's own errors are the user's to fix
            raise
        # a bad endpoint or config, a port in use: one line, without Zenoh's source location
        msg = str(exc).split(" at /")[0].rstrip(".")
        return _error(args, f"Zenoh: {msg} (check -e/--connect, -l/--listen, -c/--config and --cfg)", 2)


if __name__ == "__main__":
    sys.exit(main())
