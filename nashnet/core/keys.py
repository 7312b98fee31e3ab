"""Zenoh key expressions of a nashnet run (docs/protocol.md, "Key expressions").

Pure: builds and parses strings, no I/O. Every key of a run sits under
``P = nashnet/<run>``; players are numbered 1..N; an edge ``[i, j]`` means that
player i receives from player j.

=============================  =========================  ==========================
method                         key                        kind returned by ``parse``
=============================  =========================  ==========================
``out(j)``                     ``P/out/<j>``              ``"out"``     {j}
``inbox(i)``                    ``P/in/<i>``               ``"in"``      {i}
``flag(i, j)``                 ``P/flag/<i>/<j>``         ``"flag"``    {i, j}
``jam(i, j)``                  ``P/jam/<i>/<j>``          ``"jam"``     {i, j}
``alive(role)``                ``P/alive/<role>``         ``"alive"``   {role}
``ready(role)``                ``P/ready/<role>``         ``"ready"``   {role}
``status(role)``               ``P/status/<role>``        ``"status"``  {role}
``report(role)``               ``P/report/<role>``        ``"report"``  {role}
``start()``                    ``P/ctl/start``            ``"start"``   {}
``tap()``                      ``P/tap/jammer``           ``"tap"``     {role}
``all()``                      ``P/**``                   (wildcard)
=============================  =========================  ==========================

Roles are ``player/<i>``, ``jammer``, ``recorder``, ``launcher``.
"""

from __future__ import annotations

import functools
import operator
import re
import secrets
import time

__all__ = [
    "PREFIX",
    "ROLES",
    "KEY_KINDS",
    "KeyParseError",
    "Keys",
    "check_run",
    "valid_run",
    "new_run_id",
    "player_role",
    "parse_role",
    "valid_role",
    "check_role",
    "parse_key",
]

PREFIX = "nashnet"
ROLES = ("jammer", "recorder", "launcher")  # plus player/<i>
KEY_KINDS = ("out", "in", "flag", "jam", "alive", "ready", "status", "report", "start", "tap")

_RUN_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_NUM_RE = re.compile(r"[1-9][0-9]{0,8}")  # canonical decimal, no leading zero


class KeyParseError(ValueError):
    """A key expression that is not a concrete key of the nashnet layout."""


# ---------------------------------------------------------------- run ids
def valid_run(run: object) -> bool:
    """True if ``run`` is a str matching ``[A-Za-z0-9_-]{1,64}``."""
    return type(run) is str and _RUN_RE.fullmatch(run) is not None


def check_run(run: object) -> str:
    """Return ``run`` if valid, else raise ValueError."""
    if not valid_run(run):
        raise ValueError(f"invalid run id {run!r}: expected [A-Za-z0-9_-]{{1,64}}")
    return run  # type: ignore[return-value]


def new_run_id() -> str:
    """A fresh run id: UTC date-time plus 6 random hex digits, e.g. ``20250101-120000-a1b2c3``."""
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + "-" + secrets.token_hex(3)


# ---------------------------------------------------------------- roles
def _player_index(i: object, n: int | None = None, what: str = "player") -> int:
    if isinstance(i, bool):
        raise ValueError(f"{what} index must be an int, not bool")
    try:
        v = operator.index(i)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{what} index must be an int, got {i!r}") from None
    if v < 1 or (n is not None and v > n):
        rng = f"1..{n}" if n is not None else ">= 1"
        raise ValueError(f"{what} index {v} out of range ({rng})")
    return v


def player_role(i: int) -> str:
    """``player_role(3) == "player/3"``."""
    return f"player/{_player_index(i)}"


def parse_role(role: object) -> tuple[str, int | None]:
    """``"player/3" -> ("player", 3)``; ``"jammer" -> ("jammer", None)``; else ValueError."""
    if type(role) is str:
        if role in ROLES:
            return role, None
        if role.startswith("player/"):
            num = role[7:]
            if _NUM_RE.fullmatch(num):
                return "player", int(num)
    raise ValueError(f"invalid role {role!r}: expected player/<i>, jammer, recorder or launcher")


def valid_role(role: object) -> bool:
    try:
        parse_role(role)
    except ValueError:
        return False
    return True


def check_role(role: object, n: int | None = None) -> str:
    """Return ``role`` if valid (and its player index <= n when given), else ValueError."""
    name, i = parse_role(role)
    if i is not None and n is not None and i > n:
        raise ValueError(f"invalid role {role!r}: player index out of range 1..{n}")
    return role  # type: ignore[return-value]


# ---------------------------------------------------------------- parsing
@functools.lru_cache(maxsize=4096)
def _parse_cached(key: str) -> tuple[str, str, int, int, str | None]:
    """(run, kind, i, j, role) with 0 for absent indices; raises KeyParseError.

    For ``out/<j>`` the index is returned as j (i = 0).
    """
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX or not _RUN_RE.fullmatch(parts[1]):
        raise KeyParseError(f"not a nashnet key: {key!r}")
    run, kind, rest = parts[1], parts[2], parts[3:]
    if kind == "out" and len(rest) == 1 and _NUM_RE.fullmatch(rest[0]):
        return run, "out", 0, int(rest[0]), None
    if kind == "in" and len(rest) == 1 and _NUM_RE.fullmatch(rest[0]):
        return run, "in", int(rest[0]), 0, None
    if kind in ("flag", "jam") and len(rest) == 2 and all(_NUM_RE.fullmatch(p) for p in rest):
        i, j = int(rest[0]), int(rest[1])
        if i != j:
            return run, kind, i, j, None
    elif kind in ("alive", "ready", "status", "report") and rest:
        role = "/".join(rest)
        if valid_role(role):
            return run, kind, 0, 0, role
    elif kind == "ctl" and rest == ["start"]:
        return run, "start", 0, 0, None
    elif kind == "tap" and rest == ["jammer"]:  # only the relay of the hot traffic mirrors it
        return run, "tap", 0, 0, "jammer"
    raise KeyParseError(f"not a nashnet key: {key!r}")


def parse_key(key: str) -> tuple[str, str, dict]:
    """Map a concrete key back to ``(run, kind, fields)``.

    ``fields`` is ``{"j": j}`` for ``out``, ``{"i": i}`` for ``in``, ``{"i": i, "j": j}`` for ``flag``/``jam``,
    ``{"role": role}`` for ``alive``/``ready``/``status``/``report`` and ``{}`` for ``start``.
    Raises :class:`KeyParseError` (a ValueError) for anything else, wildcards included.
    """
    if type(key) is not str:
        key = str(key)  # accept zenoh.KeyExpr
    run, kind, i, j, role = _parse_cached(key)
    if kind == "out":
        return run, kind, {"j": j}
    if kind == "in":
        return run, kind, {"i": i}
    if role is not None:
        return run, kind, {"role": role}
    if kind == "start":
        return run, kind, {}
    return run, kind, {"i": i, "j": j}


# ---------------------------------------------------------------- Keys
class Keys:
    """Key builder/parser bound to one run (and optionally to N players for range checks)."""

    __slots__ = ("run", "n", "prefix")

    def __init__(self, run: str, n: int | None = None):
        self.run = check_run(run)
        self.n = None if n is None else _player_index(n, what="N")
        self.prefix = f"{PREFIX}/{run}"

    def __repr__(self) -> str:
        return f"Keys(run={self.run!r}, n={self.n!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Keys) and (self.run, self.n) == (other.run, other.n)

    def __hash__(self) -> int:
        return hash((self.run, self.n))

    # -- helpers
    def _p(self, i: int) -> int:
        return _player_index(i, self.n)

    def _edge(self, i: int, j: int) -> tuple[int, int]:
        a, b = self._p(i), self._p(j)
        if a == b:
            raise ValueError(f"edge [{a}, {b}] is a self-loop")
        return a, b

    def _role(self, role: str) -> str:
        return check_role(role, self.n)

    # -- concrete keys
    def out(self, j: int) -> str:
        """``P/out/<j>``: player j publishes its estimate here."""
        return f"{self.prefix}/out/{self._p(j)}"

    def inbox(self, i: int) -> str:
        """``P/in/<i>``: what player i receives through the jammer, one bundle a step."""
        return f"{self.prefix}/in/{self._p(i)}"

    def flag(self, i: int, j: int) -> str:
        """``P/flag/<i>/<j>``: receiver i tells sender j about channel (i, j)."""
        a, b = self._edge(i, j)
        return f"{self.prefix}/flag/{a}/{b}"

    def jam(self, i: int, j: int) -> str:
        """``P/jam/<i>/<j>``: the jammer's on/off attack events for edge (i, j)."""
        a, b = self._edge(i, j)
        return f"{self.prefix}/jam/{a}/{b}"

    def alive(self, role: str) -> str:
        """``P/alive/<role>``: liveliness token of a participant."""
        return f"{self.prefix}/alive/{self._role(role)}"

    def ready(self, role: str) -> str:
        """``P/ready/<role>``: liveliness token of a participant that has seen its peers' (the
        second phase of the start barrier: the coordinator starts the run once every one is up)."""
        return f"{self.prefix}/ready/{self._role(role)}"

    def status(self, role: str) -> str:
        return f"{self.prefix}/status/{self._role(role)}"

    def report(self, role: str) -> str:
        return f"{self.prefix}/report/{self._role(role)}"

    def start(self) -> str:
        return f"{self.prefix}/ctl/start"

    def tap(self) -> str:
        """``P/tap/jammer``: the jammer's mirror of the hot traffic (``out/*``, ``in/*``) for the
        recorder, many messages in one (docs/protocol.md, "Why a tap")."""
        return f"{self.prefix}/tap/jammer"

    # -- wildcards (for subscribers)
    def all(self) -> str:
        """``P/**``: everything of this run (the recorder's subscription)."""
        return f"{self.prefix}/**"

    def out_any(self) -> str:
        """``P/out/*``: every player's estimate (the jammer's subscription)."""
        return f"{self.prefix}/out/*"

    def flags_to(self, j: int) -> str:
        """``P/flag/*/<j>``: every flag addressed to sender j."""
        return f"{self.prefix}/flag/*/{self._p(j)}"

    def cold(self) -> list[str]:
        """What a recorder fed by the tap subscribes to: every key kind but ``out`` and ``in``
        (whose messages reach it inside ``tap``), so that no hot put has it as a second
        destination."""
        return [f"{self.prefix}/{k}/**" for k in ("flag", "jam", "status", "report", "ctl", "tap")]

    def alive_any(self) -> str:
        return f"{self.prefix}/alive/**"

    def ready_any(self) -> str:
        return f"{self.prefix}/ready/**"

    def status_any(self) -> str:
        return f"{self.prefix}/status/**"

    def report_any(self) -> str:
        return f"{self.prefix}/report/**"

    # -- parsing
    def parse(self, key: str) -> tuple[str, dict]:
        """Map a received concrete key of this run back to ``(kind, fields)``.

        >>> Keys("r1").parse("nashnet/r1/flag/2/1")
        ('flag', {'i': 2, 'j': 1})

        Raises :class:`KeyParseError` for keys of another run, out-of-range players or
        anything not in the layout.
        """
        run, kind, fields = parse_key(key)
        if run != self.run:
            raise KeyParseError(f"key {key!s} belongs to run {run!r}, not {self.run!r}")
        if self.n is not None:
            for name in ("i", "j"):
                if fields.get(name, 0) > self.n:
                    raise KeyParseError(f"key {key!s}: player {fields[name]} out of range 1..{self.n}")
            role = fields.get("role")
            if role is not None and parse_role(role)[1] is not None and parse_role(role)[1] > self.n:
                raise KeyParseError(f"key {key!s}: role {role} out of range 1..{self.n}")
        return kind, fields
