"""nashnet wire format, version 1 (docs/protocol.md).

Pure, no I/O. Every message on the network is one msgpack map with string keys and the
envelope ``v`` (1), ``kind``, ``run``, ``stamp`` (sender's ``time.time_ns()``) plus the
fields of its kind. One small frozen dataclass per kind, whose ``encode`` and ``decode``
sit side by side and mirror each other (as python-mcap's records do):

==============  ========  ==========================================================
class           kind      wire fields beyond the envelope (python attribute)
==============  ========  ==========================================================
Estimate        est       from (src), k, t, x, psi_in, psi_out
Bundle          bundle    to (dst = i), k, est (list of est maps), jam (list of senders j),
                          optional atk (some channel denied at step k)
Flag            flag      from (src = i, the receiver), to (dst = j, the sender), k, psi
AttackEvent     attack    edge [i, j], on, k, t
Status          status    from (role), k, t, data
Report          report    from (role), data
Start           start     epoch_ns, data
Tap             tap       seq, items (list of [key suffix, log time ns, message bytes])
==============  ========  ==========================================================

Decoding is strict and raises :class:`WireError` whose ``reason`` is a short code from
:data:`REASONS` (at most one ``:field`` suffix from a fixed set, so counters keyed by
reason stay bounded whatever arrives). Use :func:`safe_decode` with a
:class:`RejectCounter` in process loops: it never raises.
"""

from __future__ import annotations

import json
import math
import operator
import re
import struct
import time
from collections import Counter
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Union

import msgpack
import numpy as np

from .keys import KeyParseError, _parse_cached, _RUN_RE, parse_role

__all__ = [
    "VERSION",
    "SCHEMA_NAME",
    "SCHEMA",
    "SCHEMA_ENCODING",
    "MESSAGE_ENCODING",
    "REASONS",
    "WireError",
    "Estimate",
    "Bundle",
    "Flag",
    "AttackEvent",
    "Status",
    "Report",
    "Start",
    "Tap",
    "Record",
    "KINDS",
    "encode",
    "decode",
    "safe_decode",
    "RejectCounter",
    "schema_json",
]

VERSION = 1
SCHEMA_NAME = "nashnet.wire.v1"
SCHEMA_ENCODING = "jsonschema"  # for the MCAP schema record
MESSAGE_ENCODING = "msgpack"  # for the MCAP channel record

_ENVELOPE = ("v", "kind", "run", "stamp")
_MAX_DATA_DEPTH = 32
_F8 = np.dtype("<f8")
_I8 = np.dtype("i1")

_packb = msgpack.packb
_unpackb = msgpack.unpackb
_isfinite = math.isfinite
_index = operator.index


class WireError(ValueError):
    """A message that is not exactly right. ``reason`` is a machine-friendly code."""

    def __init__(self, reason: str, detail: str | None = None):
        super().__init__(reason if detail is None else f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


_RUNS_OK: set = set()  # run ids already checked against the pattern (bounded)


# --------------------------------------------------------------------- helpers
def _envelope(obj: Any, cls: type) -> tuple[str, int]:
    """Check the envelope and the exact key set of ``obj`` for ``cls``; return (run, stamp)."""
    if type(obj) is not dict:
        raise WireError("not_map")
    v = obj.get("v")
    if type(v) is not int or v != VERSION:
        raise WireError("bad_version", repr(v)[:40])
    kind = obj.get("kind")
    if kind != cls.KIND:
        if "kind" not in obj:
            raise WireError("missing_field:kind")
        raise WireError("wrong_kind", repr(kind)[:40])
    if obj.keys() != cls._KEYS and obj.keys() != cls._KEYS_ALL:
        for name in cls._FIELDS:
            if name not in obj:
                raise WireError("missing_field:" + name)
        raise WireError("extra_field", ",".join(sorted(repr(k)[:20] for k in obj.keys() - cls._KEYS_ALL))[:80])
    run = obj["run"]
    if type(run) is not str:
        raise WireError("bad_field:run")
    if run not in _RUNS_OK:
        if _RUN_RE.fullmatch(run) is None:
            raise WireError("bad_field:run")
        if len(_RUNS_OK) >= 256:
            _RUNS_OK.clear()
        _RUNS_OK.add(run)
    stamp = obj["stamp"]
    if type(stamp) is not int or stamp < 0:
        raise WireError("bad_field:stamp")
    return run, stamp


def _int(obj: dict, name: str, lo: int = 0, hi: int | None = None) -> int:
    v = obj[name]
    if type(v) is not int or v < lo or (hi is not None and v > hi):
        raise WireError("bad_field:" + name)
    return v


def _float(obj: dict, name: str) -> float:
    v = obj[name]
    if type(v) is not float:
        raise WireError("bad_field:" + name)
    if not _isfinite(v):
        raise WireError("non_finite:" + name)
    return v


def _role(obj: dict, players: int | None) -> str:
    v = obj["from"]
    if type(v) is not str:
        raise WireError("bad_field:from")
    try:
        _, i = parse_role(v)
    except ValueError:
        raise WireError("bad_field:from") from None
    if i is not None and players is not None and i > players:
        raise WireError("bad_field:from")
    return v


def _data(obj: dict) -> dict:
    """A map with str keys whose values are plain msgpack (nil, bool, int, float, str, bin, array, map)."""
    d = obj["data"]
    if type(d) is not dict:
        raise WireError("bad_field:data")
    stack = [(d, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > _MAX_DATA_DEPTH:
            raise WireError("bad_field:data", "too deep")
        if type(node) is dict:
            for k, val in node.items():
                if type(k) is not str:
                    raise WireError("bad_field:data", "non-str key")
                if type(val) in (dict, list):
                    stack.append((val, depth + 1))
                elif val is not None and type(val) not in (bool, int, float, str, bytes):
                    raise WireError("bad_field:data", type(val).__name__)
        else:
            for val in node:
                if type(val) in (dict, list):
                    stack.append((val, depth + 1))
                elif val is not None and type(val) not in (bool, int, float, str, bytes):
                    raise WireError("bad_field:data", type(val).__name__)
    return d


def _plain(value: Any) -> Any:
    """Convert a user ``data`` value to plain msgpack types (numpy scalars/arrays, tuples)."""
    if value is None or type(value) in (bool, int, float, str, bytes):
        return value
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"data keys must be str, got {k!r}")
            out[k] = _plain(v)
        return out
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, str):
        return str(value)
    if isinstance(value, (bytearray, memoryview)):
        return bytes(value)
    raise TypeError(f"data value of type {type(value).__name__} is not msgpack-plain")


def _f8_bytes(x: Any) -> bytes:
    if type(x) is np.ndarray and x.dtype == _F8 and x.ndim == 1:
        return x.tobytes()
    a = np.asarray(x, dtype=_F8)
    if a.ndim != 1:
        raise ValueError(f"x must be a 1-d vector, got shape {a.shape}")
    return a.tobytes()


def _i8_bytes(p: Any) -> bytes:
    if type(p) is bytes:
        return p
    if type(p) is np.ndarray and p.dtype == _I8 and p.ndim == 1:
        return p.tobytes()
    a = np.asarray(p, dtype=_I8)
    if a.ndim != 1:
        raise ValueError(f"psi must be a 1-d vector, got shape {a.shape}")
    return a.tobytes()


_STRUCTS: dict[int, struct.Struct] = {}


def _all_finite(xb: bytes, n: int) -> bool:
    if n <= 64:
        s = _STRUCTS.get(n)
        if s is None:
            s = _STRUCTS[n] = struct.Struct(f"<{n}d")
        return all(map(_isfinite, s.unpack(xb)))
    return bool(np.isfinite(np.frombuffer(xb, _F8)).all())


def _player(obj: dict, name: str, players: int | None) -> int:
    return _int(obj, name, 1, players)


# --------------------------------------------------------------------- records
@dataclass(frozen=True, slots=True, eq=False)
class Estimate:
    """``est``: player ``src``'s whole estimate vector x^src(k) at step k (time t = k*h).

    ``x`` is a float64 vector (n entries); ``psi_in[m-1]`` is psi(src, m) as receiver src
    holds it (0 received, 1 missed at step k); ``psi_out[m-1]`` is -1 where src has been
    told that channel (m, src) is jammed, else 0. Decoded arrays are read-only views.
    """

    KIND: ClassVar[str] = "est"
    _FIELDS: ClassVar[tuple[str, ...]] = _ENVELOPE + ("from", "k", "t", "x", "psi_in", "psi_out")
    _KEYS: ClassVar[frozenset] = frozenset(_FIELDS)
    _OPTIONAL: ClassVar[tuple[str, ...]] = ()
    _KEYS_ALL: ClassVar[frozenset] = _KEYS

    run: str
    src: int
    k: int
    t: float
    x: np.ndarray
    psi_in: np.ndarray
    psi_out: np.ndarray
    stamp: int = field(default_factory=time.time_ns)

    def encode(self) -> bytes:
        return _packb({
            "v": VERSION,
            "kind": "est",
            "run": self.run,
            "stamp": _index(self.stamp),
            "from": _index(self.src),
            "k": _index(self.k),
            "t": float(self.t),
            "x": _f8_bytes(self.x),
            "psi_in": _i8_bytes(self.psi_in),
            "psi_out": _i8_bytes(self.psi_out),
        })

    @classmethod
    def decode(cls, obj: Any, *, n: int | None = None, players: int | None = None) -> "Estimate":
        run, stamp = _envelope(obj, cls)
        src = _player(obj, "from", players)
        k = _int(obj, "k")
        t = _float(obj, "t")
        xb = obj["x"]
        if type(xb) is not bytes or not xb or len(xb) & 7:
            raise WireError("bad_field:x")
        nx = len(xb) >> 3
        if n is not None and nx != n:
            raise WireError("bad_length:x")
        if not _all_finite(xb, nx):
            raise WireError("non_finite:x")
        pin = obj["psi_in"]
        if type(pin) is not bytes or not pin or pin.translate(None, b"\x00\x01"):
            raise WireError("bad_field:psi_in")
        if players is not None and len(pin) != players:
            raise WireError("bad_length:psi_in")
        pout = obj["psi_out"]
        if type(pout) is not bytes or not pout or pout.translate(None, b"\x00\xff"):
            raise WireError("bad_field:psi_out")
        if len(pout) != len(pin):
            raise WireError("bad_length:psi_out")
        return _make_estimate(run, src, k, t, np.frombuffer(xb, _F8), np.frombuffer(pin, _I8),
                              np.frombuffer(pout, _I8), stamp)

    @property
    def sender(self) -> int:
        return self.src

    def __eq__(self, other: object) -> bool:
        if type(other) is not Estimate:
            return NotImplemented
        return (self.run == other.run and self.src == other.src and self.k == other.k
                and self.t == other.t and self.stamp == other.stamp
                and np.array_equal(np.asarray(self.x, _F8), np.asarray(other.x, _F8))
                and np.array_equal(np.asarray(self.psi_in, _I8), np.asarray(other.psi_in, _I8))
                and np.array_equal(np.asarray(self.psi_out, _I8), np.asarray(other.psi_out, _I8)))

    __hash__ = None  # type: ignore[assignment]


def _make_estimate_factory():
    new = object.__new__
    s_run, s_src, s_k, s_t, s_x, s_pin, s_pout, s_stamp = (
        Estimate.__dict__[f].__set__ for f in ("run", "src", "k", "t", "x", "psi_in", "psi_out", "stamp"))
    if tuple(f.name for f in fields(Estimate)) != ("run", "src", "k", "t", "x", "psi_in", "psi_out", "stamp"):
        raise RuntimeError("Estimate fields changed: update _make_estimate_factory")

    def make(run, src, k, t, x, psi_in, psi_out, stamp):
        obj = new(Estimate)
        s_run(obj, run); s_src(obj, src); s_k(obj, k); s_t(obj, t)  # noqa: E702
        s_x(obj, x); s_pin(obj, psi_in); s_pout(obj, psi_out); s_stamp(obj, stamp)  # noqa: E702
        return obj

    return make


_make_estimate = _make_estimate_factory()


def _array_header(m: int) -> bytes:
    return bytes((0x90 | m,)) if m < 16 else b"\xdc" + m.to_bytes(2, "big")


_EST_KEY = _packb("est")


@dataclass(frozen=True, slots=True)
class Bundle:
    """``bundle``: what the jammer relays to receiver ``dst`` (= i) for step k, one message on
    ``in/<i>``. ``est``: the step-k estimates of i's in-neighbours that got through, each the
    sender's own ``est`` map embedded byte for byte; ``jam``: the senders j whose step-k
    message to i was jammed (the carrier's notices; empty with timeout detection, where a
    jammed estimate is simply absent). Each sender appears at most once, in one of the two.
    ``atk`` (optional; docs/protocol.md, "The network's attack state"): whether the jammer
    denies any channel of the network at step k, which a player under ``switching = "global"``
    needs and cannot see from its own in-edges. None: not announced (a bundle without it).
    """

    KIND: ClassVar[str] = "bundle"
    _FIELDS: ClassVar[tuple[str, ...]] = _ENVELOPE + ("to", "k", "est", "jam")
    _OPTIONAL: ClassVar[tuple[str, ...]] = ("atk",)
    _KEYS: ClassVar[frozenset] = frozenset(_FIELDS)
    _KEYS_ALL: ClassVar[frozenset] = frozenset(_FIELDS + _OPTIONAL)

    run: str
    dst: int
    k: int
    est: tuple = ()
    jam: tuple = ()
    stamp: int = field(default_factory=time.time_ns)
    atk: bool | None = None

    @staticmethod
    def assemble(run: str, dst: int, k: int, est_raw: list, jam: list, stamp: int | None = None,
                 atk: bool | None = None) -> bytes:
        """The bundle's bytes from the estimates' own bytes, without re-encoding them: the
        items of a msgpack array are simply concatenated objects. ``atk`` None: not written."""
        head = {"v": VERSION, "kind": "bundle", "run": run,
                "stamp": time.time_ns() if stamp is None else _index(stamp), "to": _index(dst), "k": _index(k)}
        if atk is not None:
            if type(atk) is not bool:
                raise TypeError(f"atk must be a bool or None, got {atk!r}")
            head["atk"] = atk
        head["jam"] = [_index(j) for j in jam]
        packed = _packb(head)
        # packed is a fixmap of 7 or 8 entries; the last, est, is appended raw
        return bytes((packed[0] + 1,)) + packed[1:] + _EST_KEY + _array_header(len(est_raw)) + b"".join(est_raw)

    def encode(self) -> bytes:
        return Bundle.assemble(self.run, self.dst, self.k, [e.encode() for e in self.est], self.jam, self.stamp,
                               self.atk)

    @classmethod
    def decode(cls, obj: Any, *, n: int | None = None, players: int | None = None) -> "Bundle":
        run, stamp = _envelope(obj, cls)
        dst = _player(obj, "to", players)
        k = _int(obj, "k")
        items, jam = obj["est"], obj["jam"]
        if type(items) is not list:
            raise WireError("bad_field:est")
        if type(jam) is not list:
            raise WireError("bad_field:jam")
        seen = {dst}
        est = []
        for it in items:
            e = Estimate.decode(it, n=n, players=players)
            if e.run != run:
                raise WireError("wrong_run", "est")
            if e.k != k or e.src in seen:
                raise WireError("bad_field:est")
            seen.add(e.src)
            est.append(e)
        for j in jam:
            if type(j) is not int or j < 1 or (players is not None and j > players) or j in seen:
                raise WireError("bad_field:jam")
            seen.add(j)
        if len(seen) == 1:
            raise WireError("bad_field:est", "empty bundle")
        atk = obj.get("atk")
        if "atk" in obj and type(atk) is not bool:
            raise WireError("bad_field:atk")
        return cls(run, dst, k, tuple(est), tuple(jam), stamp, atk)

    @property
    def sender(self) -> None:
        return None


@dataclass(frozen=True, slots=True)
class Flag:
    """``flag``: receiver ``src`` (= i) tells sender ``dst`` (= j) psi for step k.

    ``psi`` 1: "I missed your step k"; 0: "received again". Sent on ``flag/<i>/<j>``.
    """

    KIND: ClassVar[str] = "flag"
    _FIELDS: ClassVar[tuple[str, ...]] = _ENVELOPE + ("from", "to", "k", "psi")
    _KEYS: ClassVar[frozenset] = frozenset(_FIELDS)
    _OPTIONAL: ClassVar[tuple[str, ...]] = ()
    _KEYS_ALL: ClassVar[frozenset] = _KEYS

    run: str
    src: int
    dst: int
    k: int
    psi: int
    stamp: int = field(default_factory=time.time_ns)

    def encode(self) -> bytes:
        return _packb({
            "v": VERSION,
            "kind": "flag",
            "run": self.run,
            "stamp": _index(self.stamp),
            "from": _index(self.src),
            "to": _index(self.dst),
            "k": _index(self.k),
            "psi": _index(self.psi),
        })

    @classmethod
    def decode(cls, obj: Any, *, n: int | None = None, players: int | None = None) -> "Flag":
        run, stamp = _envelope(obj, cls)
        src = _player(obj, "from", players)
        dst = _player(obj, "to", players)
        if dst == src:
            raise WireError("bad_field:to")
        return cls(run, src, dst, _int(obj, "k"), _int(obj, "psi", 0, 1), stamp)

    @property
    def sender(self) -> int:
        return self.src


@dataclass(frozen=True, slots=True)
class AttackEvent:
    """``attack``: the jammer starts (``on``) or stops denying edge (i, j) from step k."""

    KIND: ClassVar[str] = "attack"
    _FIELDS: ClassVar[tuple[str, ...]] = _ENVELOPE + ("edge", "on", "k", "t")
    _KEYS: ClassVar[frozenset] = frozenset(_FIELDS)
    _OPTIONAL: ClassVar[tuple[str, ...]] = ()
    _KEYS_ALL: ClassVar[frozenset] = _KEYS

    run: str
    edge: tuple[int, int]
    on: bool
    k: int
    t: float
    stamp: int = field(default_factory=time.time_ns)

    def encode(self) -> bytes:
        i, j = self.edge
        return _packb({
            "v": VERSION,
            "kind": "attack",
            "run": self.run,
            "stamp": _index(self.stamp),
            "edge": [_index(i), _index(j)],
            "on": bool(self.on),
            "k": _index(self.k),
            "t": float(self.t),
        })

    @classmethod
    def decode(cls, obj: Any, *, n: int | None = None, players: int | None = None) -> "AttackEvent":
        run, stamp = _envelope(obj, cls)
        e = obj["edge"]
        if (type(e) is not list or len(e) != 2 or type(e[0]) is not int or type(e[1]) is not int
                or e[0] < 1 or e[1] < 1 or e[0] == e[1]
                or (players is not None and (e[0] > players or e[1] > players))):
            raise WireError("bad_field:edge")
        on = obj["on"]
        if type(on) is not bool:
            raise WireError("bad_field:on")
        return cls(run, (e[0], e[1]), on, _int(obj, "k"), _float(obj, "t"), stamp)

    @property
    def sender(self) -> None:
        return None


@dataclass(frozen=True, slots=True)
class Status:
    """``status``: progress of a participant (``role``) at step k; ``data`` is a free map."""

    KIND: ClassVar[str] = "status"
    _FIELDS: ClassVar[tuple[str, ...]] = _ENVELOPE + ("from", "k", "t", "data")
    _KEYS: ClassVar[frozenset] = frozenset(_FIELDS)
    _OPTIONAL: ClassVar[tuple[str, ...]] = ()
    _KEYS_ALL: ClassVar[frozenset] = _KEYS

    run: str
    role: str
    k: int
    t: float
    data: dict = field(default_factory=dict)
    stamp: int = field(default_factory=time.time_ns)

    def encode(self) -> bytes:
        return _packb({
            "v": VERSION,
            "kind": "status",
            "run": self.run,
            "stamp": _index(self.stamp),
            "from": self.role,
            "k": _index(self.k),
            "t": float(self.t),
            "data": _plain(self.data),
        })

    @classmethod
    def decode(cls, obj: Any, *, n: int | None = None, players: int | None = None) -> "Status":
        run, stamp = _envelope(obj, cls)
        role = _role(obj, players)
        return cls(run, role, _int(obj, "k"), _float(obj, "t"), _data(obj), stamp)

    @property
    def sender(self) -> str:
        return self.role


@dataclass(frozen=True, slots=True)
class Report:
    """``report``: a participant's final report (counts, estimates, ...), once at the end."""

    KIND: ClassVar[str] = "report"
    _FIELDS: ClassVar[tuple[str, ...]] = _ENVELOPE + ("from", "data")
    _KEYS: ClassVar[frozenset] = frozenset(_FIELDS)
    _OPTIONAL: ClassVar[tuple[str, ...]] = ()
    _KEYS_ALL: ClassVar[frozenset] = _KEYS

    run: str
    role: str
    data: dict = field(default_factory=dict)
    stamp: int = field(default_factory=time.time_ns)

    def encode(self) -> bytes:
        return _packb({
            "v": VERSION,
            "kind": "report",
            "run": self.run,
            "stamp": _index(self.stamp),
            "from": self.role,
            "data": _plain(self.data),
        })

    @classmethod
    def decode(cls, obj: Any, *, n: int | None = None, players: int | None = None) -> "Report":
        run, stamp = _envelope(obj, cls)
        role = _role(obj, players)
        return cls(run, role, _data(obj), stamp)

    @property
    def sender(self) -> str:
        return self.role


@dataclass(frozen=True, slots=True)
class Start:
    """``start``: the launcher's go signal; ``epoch_ns`` is the shared wall-clock epoch."""

    KIND: ClassVar[str] = "start"
    _FIELDS: ClassVar[tuple[str, ...]] = _ENVELOPE + ("epoch_ns", "data")
    _KEYS: ClassVar[frozenset] = frozenset(_FIELDS)
    _OPTIONAL: ClassVar[tuple[str, ...]] = ()
    _KEYS_ALL: ClassVar[frozenset] = _KEYS

    run: str
    epoch_ns: int
    data: dict = field(default_factory=dict)
    stamp: int = field(default_factory=time.time_ns)

    def encode(self) -> bytes:
        return _packb({
            "v": VERSION,
            "kind": "start",
            "run": self.run,
            "stamp": _index(self.stamp),
            "epoch_ns": _index(self.epoch_ns),
            "data": _plain(self.data),
        })

    @classmethod
    def decode(cls, obj: Any, *, n: int | None = None, players: int | None = None) -> "Start":
        run, stamp = _envelope(obj, cls)
        return cls(run, _int(obj, "epoch_ns"), _data(obj), stamp)

    @property
    def sender(self) -> None:
        return None


# a tap item's key, relative to the run's prefix: what the jammer subscribes to or puts on
_TAP_SUFFIX = re.compile(r"(?:out|in)/[^/*$?#]{1,256}")


def tap_suffix_ok(suffix: str) -> bool:
    """Whether a key suffix may travel in a ``tap`` (the jammer leaves out, and counts, any other:
    one odd key must not make the recorder reject the whole tap)."""
    return _TAP_SUFFIX.fullmatch(suffix) is not None


@dataclass(frozen=True, slots=True)
class Tap:
    """``tap``: a batch of the hot traffic that the jammer relayed, mirrored for the recorder.

    ``items`` are ``(suffix, t, data)``: the key relative to the run's prefix (``out/<j>`` as it
    arrived, garbage included; ``in/<i>`` as the jammer put it), the jammer's wall clock when it
    took or sent the message (the MCAP log time) and the message's bytes, verbatim. ``seq``
    counts the jammer's taps from 0, so a gap is visible."""

    KIND: ClassVar[str] = "tap"
    _FIELDS: ClassVar[tuple[str, ...]] = _ENVELOPE + ("seq", "items")
    _KEYS: ClassVar[frozenset] = frozenset(_FIELDS)
    _OPTIONAL: ClassVar[tuple[str, ...]] = ()
    _KEYS_ALL: ClassVar[frozenset] = _KEYS

    run: str
    seq: int
    items: tuple = ()
    stamp: int = field(default_factory=time.time_ns)

    def encode(self) -> bytes:
        return Tap.pack(self.run, self.seq, self.items, self.stamp)

    @staticmethod
    def pack(run: str, seq: int, items: Any, stamp: int | None = None) -> bytes:
        """The jammer's encoder: ``items`` as built (a list of [suffix, t, data] lists), no record."""
        return _packb({"v": VERSION, "kind": "tap", "run": run,
                       "stamp": time.time_ns() if stamp is None else _index(stamp),
                       "seq": _index(seq), "items": items})

    @classmethod
    def decode(cls, obj: Any, *, n: int | None = None, players: int | None = None) -> "Tap":
        run, stamp = _envelope(obj, cls)
        seq = _int(obj, "seq")
        items = obj["items"]
        if type(items) is not list or not items:
            raise WireError("bad_field:items")
        out = []
        match = _TAP_SUFFIX.fullmatch
        for it in items:
            if type(it) is not list or len(it) != 3:
                raise WireError("bad_field:items")
            suffix, t, data = it
            if type(suffix) is not str or match(suffix) is None or type(t) is not int or t < 0 \
                    or type(data) is not bytes:
                raise WireError("bad_field:items")
            out.append((suffix, t, data))
        return cls(run, seq, tuple(out), stamp)

    @property
    def sender(self) -> str:
        return "jammer"


Record = Union[Estimate, Bundle, Flag, AttackEvent, Status, Report, Start, Tap]
KINDS: dict[str, type] = {c.KIND: c for c in (Estimate, Bundle, Flag, AttackEvent, Status, Report, Start, Tap)}

# which record kinds may arrive on which key kind (docs/protocol.md key table)
_KEY_KINDS: dict[str, tuple[str, ...]] = {
    "out": ("est",),
    "in": ("bundle",),
    "flag": ("flag",),
    "jam": ("attack",),
    "status": ("status",),
    "report": ("report",),
    "start": ("start",),
    "tap": ("tap",),
    "alive": (),
    "ready": (),  # liveliness tokens: no message is ever put there
}

REASONS: tuple[str, ...] = (
    "not_bytes", "bad_msgpack", "not_map", "bad_version", "unknown_kind", "wrong_kind",
    "extra_field", "wrong_run", "non_finite:x", "non_finite:t", "bad_length:x",
    "bad_length:psi_in", "bad_length:psi_out", "bad_key", "wrong_key", "sender_mismatch",
    "duplicate", "internal_error",
) + tuple("missing_field:" + f for f in sorted({f for c in KINDS.values() for f in c._FIELDS})) \
  + tuple("bad_field:" + f for f in sorted({f for c in KINDS.values() for f in c._FIELDS + c._OPTIONAL}
                                           - {"v", "kind"}))
"""Every reason code :func:`decode` can raise (and :func:`safe_decode` can count)."""


# --------------------------------------------------------------------- module API
def encode(record: Record) -> bytes:
    """``record.encode()``."""
    return record.encode()


def _check_key(rec: Record, key: str) -> None:
    try:
        krun, kkind, i, j, role = _parse_cached(key if type(key) is str else str(key))
    except KeyParseError:
        raise WireError("bad_key") from None
    if krun != rec.run:
        raise WireError("wrong_run", "key")
    if rec.KIND not in _KEY_KINDS[kkind]:
        raise WireError("wrong_key", f"{rec.KIND} on {kkind}")
    kind = rec.KIND
    if kind == "est":
        ok = rec.src == j  # out/<j>
    elif kind == "bundle":
        ok = rec.dst == i  # in/<i>
    elif kind == "flag":
        ok = rec.src == i and rec.dst == j
    elif kind == "attack":
        ok = rec.edge == (i, j)
    elif kind in ("status", "report"):
        ok = rec.role == role
    elif kind == "tap":
        ok = role == "jammer"
    else:
        ok = True
    if not ok:
        raise WireError("sender_mismatch")


def decode(buf: bytes, *, run: str | None = None, key: str | None = None,
           key_sender: int | str | None = None, n: int | None = None,
           players: int | None = None) -> Record:
    """Strictly decode one message; raise :class:`WireError` with a reason code.

    run:        expected run id (``wrong_run`` otherwise).
    key:        the key expression the message arrived on: the kind must be allowed on that
                key and its sender/receiver/edge/role must match the key (``bad_key``,
                ``wrong_key``, ``wrong_run``, ``sender_mismatch``).
    key_sender: the expected ``from`` (player index or role), when the caller has parsed the key.
    n:          expected length of ``x`` (``bad_length:x``).
    players:    N: psi lengths must be N (``bad_length:psi_*``), player indices <= N.
    """
    if not isinstance(buf, (bytes, bytearray, memoryview)):
        raise WireError("not_bytes")
    try:
        obj = _unpackb(buf, raw=False)
    except Exception as e:  # ExtraData, FormatError, StackError, UnicodeDecodeError, ...
        raise WireError("bad_msgpack", type(e).__name__) from None
    if type(obj) is not dict:
        raise WireError("not_map")
    v = obj.get("v")
    if type(v) is not int or v != VERSION:
        raise WireError("bad_version", repr(v)[:40])
    kind = obj.get("kind")
    cls = KINDS.get(kind) if type(kind) is str else None
    if cls is None:
        if "kind" not in obj:
            raise WireError("missing_field:kind")
        raise WireError("unknown_kind", repr(kind)[:40])
    rec = cls.decode(obj, n=n, players=players)
    if run is not None and rec.run != run:
        raise WireError("wrong_run")
    if key is not None:
        _check_key(rec, key)
    if key_sender is not None and rec.sender != key_sender:
        raise WireError("sender_mismatch")
    return rec


class RejectCounter:
    """Counts rejected messages per reason (and accepted ones)."""

    __slots__ = ("counts", "total", "accepted")

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()
        self.total = 0
        self.accepted = 0

    def add(self, reason: str) -> None:
        self.counts[reason] += 1
        self.total += 1

    def __getitem__(self, reason: str) -> int:
        return self.counts[reason]

    def __len__(self) -> int:
        return self.total

    def by_category(self) -> dict[str, int]:
        """Counts with the ``:field`` suffix dropped (``bad_field:x`` -> ``bad_field``)."""
        out: Counter[str] = Counter()
        for r, c in self.counts.items():
            out[r.split(":", 1)[0]] += c
        return dict(out)

    def as_dict(self) -> dict[str, Any]:
        """``{"total": .., "accepted": .., "reasons": {reason: count}}`` (JSON-ready)."""
        return {"total": self.total, "accepted": self.accepted, "reasons": dict(sorted(self.counts.items()))}

    def __repr__(self) -> str:
        return f"RejectCounter(total={self.total}, accepted={self.accepted}, {dict(self.counts)})"


def safe_decode(buf: bytes, counter: RejectCounter | None = None, *, count_accepted: bool = True,
                **expect: Any) -> Record | None:
    """:func:`decode` that never raises: returns None and counts the reason instead.
    ``count_accepted=False``: the caller counts an accepted message itself, after checks of its own."""
    try:
        rec = decode(buf, **expect)
    except WireError as e:
        if counter is not None:
            counter.add(e.reason)
        return None
    except Exception:  # a bug or bad ``expect``; never raise into a process loop
        if counter is not None:
            counter.add("internal_error")
        return None
    if counter is not None and count_accepted:
        counter.accepted += 1
    return rec


# --------------------------------------------------------------------- schema
def _build_schema() -> dict:
    uint = {"type": "integer", "minimum": 0}
    player = {"type": "integer", "minimum": 1}
    num = {"type": "number", "description": "float64, finite"}
    data = {"type": "object", "description": "free map with str keys and plain msgpack values"}
    role = {"type": "string", "pattern": r"^(player/[1-9][0-9]*|jammer|recorder|launcher)$"}
    env = {
        "v": {"const": VERSION},
        "run": {"type": "string", "pattern": r"^[A-Za-z0-9_-]{1,64}$"},
        "stamp": dict(uint, description="sender wall clock, time.time_ns()"),
    }
    kinds = {
        "est": {
            "from": dict(player, description="sender j"),
            "k": dict(uint, description="step"),
            "t": dict(num, description="algorithm time k*h"),
            "x": {"type": "string", "contentEncoding": "msgpack-bin",
                  "x-dtype": "<f8", "description": "n little-endian float64: x^j(k)"},
            "psi_in": {"type": "string", "contentEncoding": "msgpack-bin", "x-dtype": "i1",
                       "x-values": [0, 1], "description": "N int8: psi(j, m) as receiver j holds it"},
            "psi_out": {"type": "string", "contentEncoding": "msgpack-bin", "x-dtype": "i1",
                        "x-values": [0, -1], "description": "N int8: -1 where j was told channel (m, j) is jammed"},
        },
        "bundle": {"to": dict(player, description="receiver i"), "k": dict(uint, description="step"),
                   "est": {"type": "array", "items": {"$ref": "#/$defs/est"},
                           "description": "step-k estimates of i's in-neighbours that got through, verbatim"},
                   "jam": {"type": "array", "items": player,
                           "description": "senders whose step-k message to i was jammed (carrier notices)"},
                   "atk": {"type": "boolean",
                           "description": "optional: the jammer denies some channel of the network at step k"}},
        "flag": {"from": dict(player, description="receiver i"), "to": dict(player, description="sender j"),
                 "k": uint, "psi": {"enum": [0, 1]}},
        "attack": {"edge": {"type": "array", "items": player, "minItems": 2, "maxItems": 2,
                            "description": "[i, j]: i receives from j"},
                   "on": {"type": "boolean"}, "k": dict(uint, description="first step affected"), "t": num},
        "status": {"from": role, "k": uint, "t": num, "data": data},
        "report": {"from": role, "data": data},
        "start": {"epoch_ns": uint, "data": data},
        "tap": {"seq": dict(uint, description="the jammer's taps, counted from 0"),
                "items": {"type": "array", "minItems": 1,
                          "items": {"type": "array", "minItems": 3, "maxItems": 3,
                                    "prefixItems": [{"type": "string", "pattern": f"^{_TAP_SUFFIX.pattern}$"},
                                                    uint, {"type": "string", "contentEncoding": "msgpack-bin"}]},
                          "description": "[key suffix, log time ns, message bytes]: hot traffic the jammer relayed"}},
    }
    defs = {}
    for kind, props in kinds.items():
        cls = KINDS[kind]
        p = dict(env, kind={"const": kind}, **props)
        assert set(p) == set(cls._FIELDS + cls._OPTIONAL), kind
        defs[kind] = {
            "title": cls.__name__,
            "type": "object",
            "properties": p,
            "required": list(cls._FIELDS),
            "additionalProperties": False,
        }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_NAME,
        "title": SCHEMA_NAME,
        "description": "nashnet wire protocol v1: one msgpack map per message (docs/protocol.md). "
                       "Strings of contentEncoding msgpack-bin are msgpack bin values.",
        "oneOf": [{"$ref": f"#/$defs/{k}"} for k in kinds],
        "$defs": defs,
    }


SCHEMA: dict = _build_schema()


def schema_json() -> bytes:
    """:data:`SCHEMA` as compact UTF-8 JSON bytes (the MCAP schema record's data)."""
    return json.dumps(SCHEMA, separators=(",", ":"), sort_keys=True).encode()
