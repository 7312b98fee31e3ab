"""What the bench scripts share: one argument parser, the optional external anchors, scratch dirs.

``python bench/<script>.py`` puts this folder first on ``sys.path``, so every script does
``from _common import ...``; nothing here is imported by nashnet itself.

The anchors (the bare Zenoh floor ``zenoh_lockstep_floor.py`` and DISROPT's
``disropt_anchor.sh``) live outside the repository, in a shared folder beside the checkout
(``../shared/bench`` or ``../../shared/bench``) or wherever ``--anchor-dir`` or the
environment variable ``NASHNET_FLOOR_DIR`` points. Where an anchor is missing the scripts that
compare against it skip that column and print why; the ``floor_*.py`` wrappers of the floor
exit with that reason.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import json as _json
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
TESTS = os.path.join(REPO, "tests")
ANCHOR_ENV = "NASHNET_FLOOR_DIR"
PATCH_ENV = "NASHNET_BENCH_PATCH"  # read by _ab/sitecustomize.py in the processes a benchmark starts
FLOOR_TOOL = "zenoh_lockstep_floor.py"
DISROPT_TOOL = "disropt_anchor.sh"
_CANDIDATES = (os.path.join(REPO, "..", "shared", "bench"), os.path.join(REPO, "..", "..", "shared", "bench"))


def parser(doc: str | None, *, players: str | int | None = None, steps: int | None = None,
           rounds: int | None = None, json: bool = False, anchor: bool = False,
           first_paragraph: bool = False) -> argparse.ArgumentParser:
    """The parser every bench script starts from: its description is the docstring's first line
    (or paragraph), and the options the scripts share are added with the script's defaults.
    ``players`` as a string ("5,10") is a list of N (read it with :func:`player_counts`)."""
    text = (doc or "").strip()
    ap = argparse.ArgumentParser(description=text.split("\n\n")[0] if first_paragraph else text.splitlines()[0] if text else None)
    if players is not None:
        ap.add_argument("--players", type=type(players), default=players,
                        help="comma-separated N to run" if isinstance(players, str) else "N, the number of players")
    if steps is not None:
        ap.add_argument("--steps", type=int, default=steps)
    if rounds is not None:
        ap.add_argument("--rounds", type=int, default=rounds)
    if json:
        ap.add_argument("--json", action="store_true", help="print the result as JSON")
    if anchor:
        ap.add_argument("--anchor-dir", metavar="DIR",
                        help=f"where {FLOOR_TOOL} and {DISROPT_TOOL} are (default ${ANCHOR_ENV}, else ../shared/bench); "
                             "a missing anchor's column is skipped")
    return ap


def player_counts(text: str) -> list[int]:
    """``"5,10"`` -> ``[5, 10]``; a bad entry exits with a one-line error."""
    try:
        return [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"--players: {text!r} is not a comma-separated list of integers (e.g. 5,10)") from None


def anchor_dir() -> str | None:
    """The folder holding the external anchors: ``$NASHNET_FLOOR_DIR`` if set (even when it holds
    nothing: that is how a run without the anchors is asked for), else the first shared folder
    beside the checkout that has the floor tool, else None."""
    if ANCHOR_ENV in os.environ:
        return os.path.abspath(os.environ[ANCHOR_ENV])
    for d in _CANDIDATES:
        if os.path.isfile(os.path.join(d, FLOOR_TOOL)):
            return os.path.abspath(d)
    return None


def set_anchor_dir(path: str | None) -> None:
    """``--anchor-dir``: point this process and the ones it starts at ``path``."""
    if path is not None:
        os.environ[ANCHOR_ENV] = os.path.abspath(path)


def anchor(name: str) -> tuple[str | None, str]:
    """(path of the anchor ``name``, "") when present, else (None, the reason it is skipped)."""
    d = anchor_dir()
    if d is None:
        return None, (f"{name} not found (no ../shared/bench beside the checkout; set {ANCHOR_ENV} or "
                      "--anchor-dir to the folder holding it)")
    p = os.path.join(d, name)
    if not os.path.isfile(p):
        return None, f"{name} not found in {d} (from {ANCHOR_ENV} or --anchor-dir)"
    return p, ""


def import_floor():
    """The floor tool as a module (the ``floor_*.py`` wrappers reuse its player and relay), or
    exit with the reason it is missing."""
    path, why = anchor(FLOOR_TOOL)
    if path is None:
        if {"-h", "--help"} & set(sys.argv[1:]):  # the help still works in a clone without the tool
            print((sys.modules["__main__"].__doc__ or "").strip() + f"\n\n(this wrapper needs it: {why})")
            raise SystemExit(0)
        raise SystemExit(f"skipped: {why}")
    d = os.path.dirname(path)
    if d not in sys.path:
        sys.path.insert(0, d)
    import zenoh_lockstep_floor

    return zenoh_lockstep_floor


def import_tests_helper(name: str):
    """A module of tests/ (e.g. ``conftest`` for its scenario builders)."""
    if TESTS not in sys.path:
        sys.path.insert(0, TESTS)
    return __import__(name)


def scratch(prefix: str = "nashnet-bench-") -> str:
    """A fresh temporary directory for a run's outputs (left for the user to inspect)."""
    return tempfile.mkdtemp(prefix=prefix)


@contextlib.contextmanager
def env(*kvs: str, **named: str):
    """``with env("KEY=VALUE", ...):`` environment variables set, restored after (children started
    inside inherit them: how a benchmark A/Bs a setting or a patch of the processes it runs)."""
    items = dict(kv.partition("=")[::2] for kv in kvs) | named
    old = {k: os.environ.get(k) for k in items}
    os.environ.update(items)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def parse_patch(spec: str) -> tuple[str, list[str], object]:
    """``"nashnet.attacker.jammer:Jammer.RECEIVE=callback"`` -> (module, attribute path, value);
    the value is JSON when it parses as JSON (1, 0.02, true), else the text itself."""
    target, sep, raw = spec.partition("=")
    module, colon, path = target.partition(":")
    if not (sep and colon and module and path):
        raise SystemExit(f"--ab-patch: {spec!r} is not MODULE:ATTR[.ATTR]=VALUE "
                         "(e.g. nashnet.attacker.jammer:Jammer.RECEIVE=callback)")
    try:
        value = _json.loads(raw)
    except ValueError:
        value = raw
    return module, path.split("."), value


def _target(spec: str):
    """(object, attribute name, value) of one patch; SystemExit if the attribute does not exist
    (a patch that silently misses measures nothing)."""
    module, path, value = parse_patch(spec)
    try:
        obj = importlib.import_module(module)
        for name in path[:-1]:
            obj = getattr(obj, name)
    except (ImportError, AttributeError):
        obj = None
    if obj is None or not hasattr(obj, path[-1]):
        raise SystemExit(f"--ab-patch: {module}:{'.'.join(path)} does not exist")
    return obj, path[-1], value


def apply_patches(specs: str) -> None:
    """Set every ``MODULE:ATTR=VALUE`` of ``specs`` (separated by ``;``) in this process."""
    for spec in filter(None, specs.split(";")):
        obj, name, value = _target(spec)
        setattr(obj, name, value)


def patched_env(specs: list[str]) -> dict[str, str]:
    """Environment entries that make the processes started with them apply ``specs`` at start
    (``_ab/sitecustomize.py`` on PYTHONPATH); use with :func:`env` around a launch."""
    for spec in specs:
        _target(spec)  # a malformed or missing one fails here, before anything runs
    path = os.pathsep.join(filter(None, [os.path.join(HERE, "_ab"), os.environ.get("PYTHONPATH")]))
    return {"PYTHONPATH": path, PATCH_ENV: ";".join(specs)}
