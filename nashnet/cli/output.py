"""What the commands print: one JSON object (``--json``), aligned tables, a progress bar, and
the scenario argument (a path or a bundled name). No command logic lives here."""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from ..core.jsonable import jsonable


def scenario_arg(arg: str):
    """A path, or the name of a bundled scenario (``core.scenario.bundled_names()``)."""
    from ..core import scenario as sc

    p = Path(arg)
    if not p.exists() and "/" not in arg and not arg.endswith((".toml", ".json")):
        p = sc.bundled(arg)
    return sc.load(p)


JSON_OUT = None  # under --json: the real stdout, while sys.stdout is stderr (cli.dispatch)


def json_stdout():
    """Where one JSON object goes: the real stdout, also while ``--json`` points sys.stdout at
    stderr so that nothing else lands in the JSON."""
    return JSON_OUT or sys.stdout


def emit_json(obj) -> None:
    json_stdout().write(json.dumps(jsonable(obj)) + "\n")


def _fmt(v, digits=6) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "inf" if v > 0 else "-inf"
        return f"{v:.{digits}g}"
    return str(v)


def table(rows, headers=None) -> str:
    """Plain aligned columns, for summaries."""
    rows = [[_fmt(c) for c in r] for r in rows]
    if headers:
        rows = [list(headers)] + rows
    widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
    out = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip() for r in rows]
    if headers:
        out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)


class Progress:
    """A one-line progress bar on stderr; silent unless stderr is a terminal."""

    def __init__(self, label: str, enabled: bool):
        self.label, self.enabled, self.last = label, enabled and sys.stderr.isatty(), 0.0

    def __call__(self, k, total, err=None, extra=""):
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.last < 0.1 and k < total:
            return
        self.last = now
        frac = k / total if total else 1.0
        bar = "#" * int(30 * frac)
        e = f" err {err:.2e}" if err is not None else ""
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}% step {k}/{total}{e}{extra}\x1b[K")
        sys.stderr.flush()

    def done(self):
        if self.enabled:
            sys.stderr.write("\r\x1b[K")
            sys.stderr.flush()
