"""The lockstep hot path's codec: the estimate a player sends every step, what the jammer reads
of it, and the bundle a player reads back -- for one run, whose id, n and N are fixed once.

Same bytes, same verdicts as :mod:`nashnet.core.wire`, at a fraction of the interpreter work:
every check of a valid message is one expression instead of a helper call per field, and
nothing is built that the caller throws away (no record objects, no arrays the jammer never
reads). A reader returns None whenever it is not sure; the caller then asks the strict decoder
(``wire.safe_decode``), which decides and counts the reason. So these readers only ever accept
what the strict decoder accepts (tests/test_hotpath.py checks that on fuzzed input), and the
strict decoder stays the one definition of "exactly right" (docs/protocol.md).

Two tiers: where the run's layout allows (N < 128 players), a compiled pattern of the exact
bytes our own writers produce (msgpack's shortest encodings, the fields in their order) reads
a message in one C call, with no objects built but the fields' bytes; anything else -- another
implementation's valid but differently encoded message, or garbage -- is unpacked and checked
field by field, and if that is not sure either, it goes to the strict decoder.

Why it matters: a lockstep run on a shared machine is CPU-bound, and each microsecond of Python
in a callback costs several on the critical path once caches are cold (bench/bench_floor.py).
"""
from __future__ import annotations

import math
import re
import struct
import time
from operator import itemgetter

import msgpack
import numpy as np

from . import wire

_unpackb = msgpack.unpackb
_packb = msgpack.packb
_isfinite = math.isfinite
_EST_FIELDS = wire.Estimate._FIELDS
_EST_KEYS = wire.Estimate._KEYS
_BUNDLE_KEYS = wire.Bundle._KEYS
_est_items = itemgetter(*_EST_FIELDS)
_bundle_items = itemgetter("v", "kind", "run", "stamp", "to", "k", "est", "jam")
_PSI_IN_OK = b"\x00\x01"
_PSI_OUT_OK = b"\x00\xff"


def _bin_header(size: int) -> bytes:
    return _packb(bytes(size))[:-size] if size else _packb(b"")


# a non-negative int in msgpack's shortest encodings below 2**32; the group is its raw bytes
_UINT = rb"([\x00-\x7f]|\xcc.|\xcd..|\xce....)"


def _uint(raw: bytes) -> int:
    return raw[0] if len(raw) == 1 else int.from_bytes(raw[1:], "big")


_unpack_f64 = struct.Struct(">d").unpack
_from_be = int.from_bytes


def _layout(run: str, n: int, N: int):
    """(estimate pattern, bundle-head prefix) of our own writers' bytes for this run, or None
    where the run's numbers need encodings the patterns do not cover."""
    if not 1 <= N < 128:
        return None
    prefix = re.escape(_packb({"v": wire.VERSION, "kind": "est", "run": run})[1:])  # the fixmap header is ours
    est = (rb"\x8a" + prefix + re.escape(_packb("stamp")) + rb"\xcf(.{8})" + re.escape(_packb("from"))
           + rb"([\x01-\x7f])" + re.escape(_packb("k")) + _UINT + re.escape(_packb("t")) + rb"\xcb(.{8})"
           + re.escape(_packb("x") + _bin_header(8 * n)) + rb"(.{%d})" % (8 * n)
           + re.escape(_packb("psi_in") + _bin_header(N)) + rb"[\x00\x01]{%d}" % N
           + re.escape(_packb("psi_out") + _bin_header(N)) + rb"[\x00\xff]{%d}" % N)
    head = rb"\x88" + re.escape(_packb({"v": wire.VERSION, "kind": "bundle", "run": run})[1:] + _packb("stamp"))
    return re.compile(est, re.DOTALL), head + rb"\xcf(.{8})" + re.escape(_packb("to"))


def _finite_check(n: int):
    """bytes of n float64 -> all finite. A sum of finite values may overflow to inf: that is a
    false 'no', which only sends the message to the strict decoder."""
    if n <= 64:
        unpack = struct.Struct(f"<{n}d").unpack
        return lambda xb: _isfinite(sum(unpack(xb)))
    return lambda xb: bool(np.isfinite(np.frombuffer(xb, "<f8")).all())


class EstimateWriter:
    """Player ``src``'s estimates: the bytes of ``wire.Estimate(...).encode()``, from one
    reused map (its insertion order is the field order of Estimate.encode)."""

    __slots__ = ("_m",)

    def __init__(self, run: str, src: int):
        self._m = {"v": wire.VERSION, "kind": "est", "run": run, "stamp": 0, "from": int(src), "k": 0,
                   "t": 0.0, "x": b"", "psi_in": b"", "psi_out": b""}

    def encode(self, k: int, t: float, x: np.ndarray, psi_in: bytes, psi_out: bytes) -> bytes:
        m = self._m
        m["stamp"] = time.time_ns()
        m["k"] = k
        m["t"] = t
        m["x"] = x.tobytes()
        m["psi_in"] = psi_in
        m["psi_out"] = psi_out
        return _packb(m)


class Reader:
    """What the jammer and a player read on the hot path, for run ``run`` with n-vectors and N
    players. Every method returns None when it is not sure (see the module's docstring)."""

    def __init__(self, run: str, n: int, players: int, senders=None):
        """senders: a receiver's in-neighbours; a bundle naming anyone else is not sure."""
        self.run, self.n, self.N = run, int(n), int(players)
        self.senders = frozenset(range(1, self.N + 1) if senders is None else senders)
        self._nx = 8 * self.n
        self._finite = _finite_check(self.n)
        lay = _layout(self.run, self.n, self.N)
        self._est_re = lay[0] if lay else None
        self._head_prefix = lay[1] if lay else None
        self._heads = {}  # receiver -> its bundle-head pattern

    def _head(self, dst: int):
        pat = self._heads.get(dst)
        if pat is None:
            pat = self._heads[dst] = re.compile(
                self._head_prefix + re.escape(_packb(dst)) + re.escape(_packb("k")) + _UINT + re.escape(_packb("jam"))
                + rb"([\x90-\x9f])([\x01-\x7f]*)" + re.escape(_packb("est")) + rb"([\x90-\x9f])", re.DOTALL)
        return pat

    def _est_ok(self, e) -> bool:
        """An ``est`` map (already unpacked) is exactly right for this run."""
        if type(e) is not dict or e.keys() != _EST_KEYS:
            return False
        v, kind, run, stamp, src, k, t, xb, pin, pout = _est_items(e)
        N = self.N
        return (type(v) is int and v == 1 and kind == "est" and run == self.run
                and type(stamp) is int and stamp >= 0 and type(src) is int and 1 <= src <= N
                and type(k) is int and k >= 0 and type(t) is float and _isfinite(t)
                and type(xb) is bytes and len(xb) == self._nx and self._finite(xb)
                and type(pin) is bytes and len(pin) == N and not pin.translate(None, _PSI_IN_OK)
                and type(pout) is bytes and len(pout) == N and not pout.translate(None, _PSI_OUT_OK))

    def estimate(self, payload: bytes, src: int) -> int | None:
        """The step k of a valid ``est`` from player ``src`` (as its key ``out/<src>`` says)."""
        if self._est_re is not None:
            m = self._est_re.fullmatch(payload)
            if m is None:
                return self._estimate_unpacked(payload, src)
            _, f, k, t, xb = m.groups()
            if f[0] == src and _isfinite(_unpack_f64(t)[0]) and self._finite(xb):
                return _uint(k)
            return None
        return self._estimate_unpacked(payload, src)

    def _estimate_unpacked(self, payload: bytes, src: int) -> int | None:
        try:
            e = _unpackb(payload)
        except Exception:  # noqa: BLE001 - the strict decoder names it
            return None
        if self._est_ok(e) and e["from"] == src:
            return e["k"]
        return None

    def bundle(self, payload: bytes, dst: int):
        """``(k, stamp, [(src, x bytes, stamp), ...], [jammed src, ...])`` of a valid ``bundle``
        to player ``dst`` (as its key ``in/<dst>`` says)."""
        if self._est_re is None:
            return self._bundle_unpacked(payload, dst)
        h = self._head(dst).match(payload)
        if h is None:
            return self._bundle_unpacked(payload, dst)
        stamp, kraw, jn, jam, en = h.groups()
        jam = list(jam)
        m = en[0] & 15
        if len(jam) != jn[0] & 15 or not (m or jam):
            return None
        senders = self.senders
        seen = {dst}
        for j in jam:
            if j in seen or j not in senders:
                return None
            seen.add(j)
        est, pos, match, finite = [], h.end(), self._est_re.match, self._finite
        for _ in range(m):
            e = match(payload, pos)
            if e is None:
                return self._bundle_unpacked(payload, dst)
            st, f, k, t, xb = e.groups()
            src = f[0]
            if k != kraw or src in seen or src not in senders or not (_isfinite(_unpack_f64(t)[0]) and finite(xb)):
                return None
            seen.add(src)
            est.append((src, xb, _from_be(st, "big")))
            pos = e.end()
        if pos != len(payload):
            return None
        return _uint(kraw), _from_be(stamp, "big"), est, jam

    def _bundle_unpacked(self, payload: bytes, dst: int):
        try:
            b = _unpackb(payload)
        except Exception:  # noqa: BLE001
            return None
        if type(b) is not dict or b.keys() != _BUNDLE_KEYS:
            return None
        v, kind, run, stamp, to, k, items, jam = _bundle_items(b)
        if not (type(v) is int and v == 1 and kind == "bundle" and run == self.run
                and type(stamp) is int and stamp >= 0 and type(to) is int and to == dst
                and type(k) is int and k >= 0 and type(items) is list and type(jam) is list
                and (items or jam)):
            return None
        seen = {dst}
        est = []
        for e in items:
            if not self._est_ok(e) or e["k"] != k:
                return None
            src = e["from"]
            if src in seen or src not in self.senders:
                return None
            seen.add(src)
            est.append((src, e["x"], e["stamp"]))
        senders = self.senders
        for j in jam:
            if type(j) is not int or j in seen or j not in senders:
                return None
            seen.add(j)
        return k, stamp, est, jam
