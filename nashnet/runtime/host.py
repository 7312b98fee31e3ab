"""A player host: several players in one OS process, one asyncio loop, each player still its
own Zenoh participant -- its own session, certificate, ACL identity and liveliness token.

``python -m nashnet.runtime.child host --spec FILE``, started by the launcher when
``runtime.players_per_process`` puts more than one player in a process. At N = 50 the start-up
of one process per player was dominated by 52 interpreters each importing numpy, zenoh and
nashnet (~0.3 s of CPU each) on the same two cores, and each held its own interpreter, numpy
and Zenoh runtime (docs/performance.md, "Scale"). In a host the imports are paid once, and
Zenoh's runtime threads are per process, so the sessions share them.

The spec (JSON, written by the launcher) lists, per player: its role, the ``nashnet player``
arguments it would have had as a process of its own (``--credentials`` names its own file: the
identities are never merged), and the files that process would have written: its report
(stdout, ``player-<i>.out``), its log (stderr, ``player-<i>.log``) and ``player-<i>.rc``, its
exit code, written as it ends. ``sys.stdout`` and ``sys.stderr`` follow the player whose task
is printing (a context variable, which asyncio copies into each task and its callbacks);
what prints outside any player (Zenoh's threads, the host itself) goes to the host's own log.

The host exits 0 if every player did, else with the first non-zero code; a host that dies
leaves its players' rc files missing, and the launcher names every player it held.
"""
from __future__ import annotations

import argparse
import asyncio
import contextvars
import json
import os
import signal
import sys
import traceback
from pathlib import Path

_OUT: contextvars.ContextVar = contextvars.ContextVar("nashnet_host_out", default=None)
_ERR: contextvars.ContextVar = contextvars.ContextVar("nashnet_host_err", default=None)


class _Follow:
    """A text stream that writes to the current player's file, else to ``default``."""

    def __init__(self, var: contextvars.ContextVar, default):
        self._var, self._default = var, default

    def _target(self):
        return self._var.get() or self._default

    def write(self, s: str) -> int:
        t = self._target()
        n = t.write(s)
        t.flush()
        return n

    def flush(self) -> None:
        self._target().flush()

    def isatty(self) -> bool:
        return False

    def __getattr__(self, name):  # encoding, fileno, ...: the host's own stream's
        return getattr(self._default, name)


def _shared_load():
    """``load(path)`` that parses each scenario file once for all the host's players: they only
    read the Scenario, and at N = 200 loading it (the graph's checks) took 0.4 s, per player."""
    from ..core.scenario import load

    seen: dict[str, object] = {}

    def shared(path):
        key = os.path.realpath(path)
        if key not in seen:
            seen[key] = load(path)  # a bad file raises, for each player, and is not kept
        return seen[key]
    return shared


async def _one(entry: dict, parse, load) -> int:
    """One player, in its own task (so its own context): its _amain, as ``nashnet player``
    would run it, with the exit code ``nashnet player`` would have had."""
    from ..core.errors import ScenarioError

    out = open(entry["out"], "w", buffering=1)
    err = open(entry["log"], "w", buffering=1)
    _OUT.set(out)
    _ERR.set(err)
    try:
        try:
            args = parse(entry["argv"])
            from ..agents.player import _amain

            rc = int(await _amain(args, load) or 0)
        except SystemExit as exc:  # argparse, or a bad flag or credentials file (node.open_session)
            rc = exc.code if isinstance(exc.code, int) else 2
        except ScenarioError as exc:
            print(f"nashnet: error: {exc}", file=sys.stderr)
            rc = 2
        except (RuntimeError, TimeoutError) as exc:
            print(f"nashnet player: error: {exc}", file=sys.stderr)
            rc = 1
        except asyncio.CancelledError as exc:  # Node._abandon: the coordinator went away
            why = exc.args[0] if exc.args else "cancelled"
            print(f"nashnet player: error: stopped: {why}", file=sys.stderr)
            rc = 1
        except Exception as exc:  # noqa: BLE001 - one player's failure: in its log, the others go on
            if type(exc).__name__ == "ZError":  # a port in use, a bad endpoint: one line, as nashnet player says it
                msg = str(exc).split(" at /")[0].rstrip(".")
                print(f"nashnet: error: Zenoh: {msg} (check -e/--connect, -l/--listen, -c/--config and --cfg)",
                      file=sys.stderr)
                rc = 2
            else:  # a bug: its traceback
                traceback.print_exc(file=err)
                rc = 1
        rc_file = Path(entry["rc"])
        tmp = rc_file.with_suffix(".rc.tmp")
        tmp.write_text(f"{rc}\n")
        os.replace(tmp, rc_file)  # whole or absent: the launcher never reads half a code
        return rc
    finally:
        _OUT.set(None)
        _ERR.set(None)
        out.close()
        err.close()


async def _all(spec: list[dict], parse) -> int:
    load = _shared_load()
    tasks = [asyncio.create_task(_one(e, parse, load), name=e["role"]) for e in spec]
    _say_where_on_term(tasks, {e["role"]: e["log"] for e in spec})
    codes = await asyncio.gather(*tasks)
    return next((c for c in codes if c), 0)


def _awaiting(coro) -> list[str]:
    """The chain of coroutines ``coro`` is suspended in, outermost first."""
    out = []
    while coro is not None and len(out) < 30:
        f = getattr(coro, "cr_frame", None) or getattr(coro, "gi_frame", None)
        if f is None:
            break
        out.append(f"{f.f_code.co_name} ({Path(f.f_code.co_filename).name}:{f.f_lineno})")
        if f.f_code.co_name == "wait_for_roles":  # a start barrier: whose token it still lacks
            want, present = f.f_locals.get("want", {}), f.f_locals.get("present", set())
            out[-1] += f" [no token yet from {sorted(set(want.values()) - set(present))}]"
        coro = getattr(coro, "cr_await", None) or getattr(coro, "gi_yieldfrom", None)
    return out


def _say_where_on_term(tasks, logs: dict[str, str]) -> None:
    """On SIGTERM (the launcher stopping a failed run), each player still running writes to its
    log where it was waiting, then the host ends as SIGTERM ends a process: a player that hangs
    in a host has no process of its own to ask."""
    def on_term(signum, frame):
        for t in tasks:
            if not t.done():
                where = " -> ".join(_awaiting(t.get_coro()))
                try:
                    with open(logs[t.get_name()], "a") as fh:
                        fh.write(f"nashnet player: stopped (SIGTERM) while in {where or 'nothing'}\n")
                except OSError:
                    pass
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
    signal.signal(signal.SIGTERM, on_term)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="nashnet.runtime.child host")
    ap.add_argument("--spec", required=True, help="the host's players (JSON, written by the launcher)")
    ap.add_argument("--name", default="host", help="this host's name in messages")
    a = ap.parse_args(argv)
    try:
        spec = json.loads(Path(a.spec).read_text())
    except (OSError, ValueError) as exc:
        print(f"nashnet player host: error: --spec {a.spec}: {exc}", file=sys.stderr)
        return 2
    from ..agents.player import add_player_args
    from . import orphan

    def parse(player_argv):
        p = argparse.ArgumentParser(prog="nashnet player")
        add_player_args(p)
        args = p.parse_args(player_argv)
        args.command = "player"
        if not args.scenario:
            from ..core.errors import ScenarioError

            raise ScenarioError("--scenario", "required (or set NASHNET_SCENARIO)")
        return args

    sys.stdout, sys.stderr = _Follow(_OUT, sys.stdout), _Follow(_ERR, sys.stderr)
    orphan.watch(f"player host {a.name}")  # stops when the launcher is gone, as a player does
    return asyncio.run(_all(spec, parse))
