"""Command line: a thin layer over the Python API. Every command prints a readable summary,
or exactly one JSON object on stdout with --json. Scenario errors are one line, exit 2."""
from __future__ import annotations

import argparse
import faulthandler
import importlib
import os
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass

from ..core.errors import ConvergenceError, ScenarioError
from .output import Progress, emit_json, scenario_arg as _scenario, table, _fmt


# ------------------------------------------------------------------------- commands

def cmd_simulate(args) -> int:
    from .. import api

    if args.seeds is not None:  # Monte-Carlo bands over seeds 1..K of the random schedule
        from .bands import bands_main
        return bands_main(args)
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
        for line in r.problems():
            print(f"{r.algorithm}: {line}")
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
    keys = ["switching", "epsilon", "iota", "lambda2", "kappa_min", "kappa_ok", "lambda_a", "c", "lambda_b", "mu",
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


def _scenario_args(sp) -> None:
    from ..core.scenario import bundled_names

    sp.add_argument("scenario", help=f"scenario .toml/.json, or a bundled name: {', '.join(bundled_names())}")
    sp.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")


def _simulate_args(s) -> None:
    _scenario_args(s)
    s.add_argument("--tol", type=float, default=1e-6, help="tolerance for time_to_tol (default 1e-6)")
    s.add_argument("--no-baseline", action="store_true", help="do not run the baseline beside it")
    s.add_argument("--seeds", type=int, metavar="K",
                   help="K random schedules within the scenario's bounds (seeds 1..K), every law: "
                        "decay rate and time to tol as median, p05, p95")


def _theory_args(s) -> None:
    _scenario_args(s)
    s.add_argument("--alpha", type=float, help="Lyapunov weight alpha (default 1)")
    s.add_argument("--beta", type=float, help="Lyapunov weight beta (default 1; alpha = beta gives mu = 1)")
    s.add_argument("--n0", type=float, help="N0 for the measured Tf (default: attack.N0 or 1)")
    s.add_argument("--t0", type=float, help="T0 for the measured Ta (default: attack.T0)")
    s.add_argument("--eta-star", type=float, help="eta* in (0, lambda_a) (default: chosen to satisfy both)")


def _schedule_args(s) -> None:
    _scenario_args(s)
    s.add_argument("--n0", type=float, help="N0 (default: attack.N0 or 1)")
    s.add_argument("--t0", type=float, help="T0 (default: attack.T0, else the longest attack)")
    s.add_argument("--list", action="store_true", help="also list every interval")


def _worst_args(s) -> None:
    from .worst import add_worst_args

    _scenario_args(s)
    add_worst_args(s)


def _run_args(s) -> None:
    from .run import add_run_args

    _scenario_args(s)
    add_run_args(s)


def _demo_args(s) -> None:
    from .run import add_run_args

    s.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    add_run_args(s, demo=True)


@dataclass(frozen=True)
class Command:
    """One ``nashnet`` command: its flags and its entry point, each a callable or a
    ``"module:function"`` imported when needed (so ``nashnet simulate`` does not import Rerun).
    A missing module or function is an ImportError at once, never a command without flags."""
    name: str
    help: str
    args: Callable | str   # (argparse parser) -> None: adds the command's flags
    main: Callable | str   # (argparse namespace) -> exit code

    def add_args(self, parser: argparse.ArgumentParser) -> None:
        _resolve(self.args)(parser)

    def run(self, args) -> int:
        return _resolve(self.main)(args)


def _resolve(ref: Callable | str) -> Callable:
    if callable(ref):
        return ref
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


# Adding a command is one entry here (and its module); ``nashnet.runtime.child`` reads the
# process commands' entries from this table too.
COMMANDS: tuple[Command, ...] = (
    Command("simulate", "reference simulation, in-process", _simulate_args, cmd_simulate),
    Command("theory", "the theorem's quantities and whether its conditions hold", _theory_args, cmd_theory),
    Command("schedule", "the attack schedule and its measured frequency/duration bounds", _schedule_args,
            cmd_schedule),
    Command("worst", "search the schedules within the scenario's attack bounds for the slowest decay",
            _worst_args, "nashnet.cli.worst:worst_main"),
    Command("run", "networked run: local players, jammer and recorder over Zenoh", _run_args,
            "nashnet.cli.run:run_main"),
    Command("demo", "the main job: energy game, 5 peers, jammer, recorder", _demo_args, "nashnet.cli.run:demo_main"),
    Command("reproduce", "the paper's Section V experiments (and the loss map): figures, table",
            "nashnet.cli.reproduce:add_reproduce_args", "nashnet.cli.reproduce:reproduce_main"),
    Command("replay", "MCAP log to Rerun (viewer, or --save FILE.rrd)", "nashnet.display.replay:add_replay_args",
            "nashnet.display.replay:replay_main"),
    Command("export", "an MCAP log in another encoding (json | msgpack)", "nashnet.recorder.export:add_export_args",
            "nashnet.recorder.export:export_main"),
    Command("player", "one player process", "nashnet.agents.player:add_player_args",
            "nashnet.agents.player:player_main"),
    Command("jammer", "the jammer process", "nashnet.attacker.jammer:add_jammer_args",
            "nashnet.attacker.jammer:jammer_main"),
    Command("recorder", "the recorder process", "nashnet.recorder.process:add_recorder_args",
            "nashnet.recorder.process:recorder_main"),
    Command("compose", "the docker-compose file of a scenario's run, on stdout",
            "nashnet.cli.compose:add_compose_args", "nashnet.cli.compose:compose_main"),
    Command("router", "a Zenoh router (zenoh-python, router mode), for containers",
            "nashnet.cli.compose:add_router_args", "nashnet.cli.compose:router_main"),
    Command("credentials", "a run's certificates, one file per role, for participants started elsewhere",
            "nashnet.cli.credentials:add_credentials_args", "nashnet.cli.credentials:credentials_main"),
)
COMMAND = {c.name: c for c in COMMANDS}


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    p = argparse.ArgumentParser(prog="nashnet", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"nashnet {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for c in COMMANDS:
        s = sub.add_parser(c.name, help=c.help)
        c.add_args(s)
        s.set_defaults(fn=c.run)
    return p


def _error(args, message: str, code: int) -> int:
    """A command that failed: one line on stderr, and with --json one object on stdout too."""
    print(f"nashnet: error: {message}", file=sys.stderr)
    if getattr(args, "json", False):
        emit_json({"ok": False, "problems": [message]})
    return code


def main(argv=None) -> int:
    _stack_dumps()
    try:  # the flags' defaults read the NASHNET_* settings: a bad one is a line, not a traceback
        parser = build_parser()
    except ScenarioError as exc:
        print(f"nashnet: error: {exc}", file=sys.stderr)
        return 2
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
    from . import output

    if getattr(args, "json", False) and getattr(args, "command", None) not in ("player", "jammer", "recorder"):
        # stdout is the one JSON object: whatever else prints there (a user module) goes to stderr
        output.JSON_OUT, sys.stdout = sys.stdout, sys.stderr
    try:
        return _dispatch(fn, args)
    finally:
        if output.JSON_OUT is not None:
            sys.stdout, output.JSON_OUT = output.JSON_OUT, None


def _dispatch(fn, args) -> int:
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
