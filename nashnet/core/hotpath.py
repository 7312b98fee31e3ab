"""The lockstep hot path's codec: the estimate a player sends every step, what the jammer reads
of it, the bundle the jammer writes and a player reads back -- for one run, whose id, n and N
are fixed once.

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
from itertools import repeat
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
_BUNDLE_KEYS_ALL = wire.Bundle._KEYS_ALL
_bundle_items = itemgetter("v", "kind", "run", "stamp", "to", "k", "est", "jam")
_JAM_KEY = _packb("jam")
_ATK = {True: _packb("atk") + _packb(True), False: _packb("atk") + _packb(False)}
_EST_KEY = _packb("est")
_array_header = wire._array_header
_PSI_IN_OK = b"\x00\x01"
_PSI_OUT_OK = b"\x00\xff"


def _bin_header(size: int) -> bytes:
    return _packb(bytes(size))[:-size] if size else _packb(b"")


# A non-negative int in msgpack's encodings below 2**32; the group is its raw bytes.
_UINT = rb"([\x00-\x7f]|\xcc.|\xcd..|\xce....)"
# A finite float64: its exponent bits are not all ones. Big-endian (msgpack's float), and
# little-endian (an estimate's x), where the exponent sits in the last two bytes.
_FINITE_BE = rb"(?![\x7f\xff][\xf0-\xff]).{8}"
_FINITE_LE = rb"(?!.{6}[\xf0-\xff][\x7f\xff]).{8}"


def _uint(raw: bytes) -> int:
    return raw[0] if len(raw) == 1 else int.from_bytes(raw[1:], "big")


_from_be = int.from_bytes


def _byte_class(values) -> bytes:
    """A pattern for one byte of ``values`` (none: a pattern that never matches)."""
    if not values:
        return rb"(?!)"
    return b"[" + b"".join(re.escape(bytes((v,))) for v in sorted(values)) + b"]"


class _Layout:
    """Compiled patterns of the exact bytes our own writers produce for one run: an ``est``
    (EstimateWriter, Estimate.encode) and a ``bundle`` (BundleWriter, Bundle.assemble). A pattern checks a
    valid message's every field in one C call -- keys, types, lengths, psi values, that t and
    every x are finite -- and leaves Python only what needs sets: who sent what."""

    def __init__(self, run: str, n: int, N: int):
        pre = re.escape(_packb({"v": wire.VERSION, "kind": "est", "run": run})[1:])  # after the map header
        self._est_parts = (
            rb"\x8a" + pre + re.escape(_packb("stamp")) + rb"\xcf(.{8})" + re.escape(_packb("from")),
            re.escape(_packb("k")) + _UINT + re.escape(_packb("t")) + rb"\xcb" + _FINITE_BE
            + re.escape(_packb("x") + _bin_header(8 * n)) + rb"((?:" + _FINITE_LE + rb"){%d})" % n
            + re.escape(_packb("psi_in") + _bin_header(N)) + rb"[\x00\x01]{%d}" % N
            + re.escape(_packb("psi_out") + _bin_header(N)) + rb"[\x00\xff]{%d}" % N)
        # 8 entries, or 9 with the optional atk (after k, where BundleWriter puts it)
        self._head = rb"([\x88\x89])" + re.escape(_packb({"v": wire.VERSION, "kind": "bundle", "run": run})[1:]
                                                + _packb("stamp")) + rb"\xcf(.{8})" + re.escape(_packb("to"))
        self._cache: dict = {}

    def est(self, senders) -> bytes:
        """One est from one of ``senders``; groups: stamp, from, k, x."""
        return self._est_parts[0] + b"(" + _byte_class(senders) + b")" + self._est_parts[1]

    def estimate(self, src: int):
        """The whole of an est from ``src`` (as its key says); groups: stamp, from, k, x."""
        key = ("est", src)
        pat = self._cache.get(key)
        if pat is None:
            pat = self._cache[key] = re.compile(self.est((src,)), re.DOTALL)
        return pat

    def bundle_head(self, dst: int):
        """A bundle to ``dst`` up to its est items; groups: map header, stamp, k, atk (None: absent),
        jam's header, jam, est's header."""
        key = ("head", dst)
        pat = self._cache.get(key)
        if pat is None:
            pat = self._cache[key] = re.compile(
                self._head + re.escape(_packb(dst)) + re.escape(_packb("k")) + _UINT
                + rb"(?:" + re.escape(_packb("atk")) + rb"([\xc2\xc3]))?" + re.escape(_packb("jam"))
                + rb"([\x90-\x9f])([\x01-\x7f]*)" + re.escape(_packb("est")) + rb"([\x90-\x9f])", re.DOTALL)
        return pat

    def bundle_items(self, senders: frozenset, m: int):
        """m est items from ``senders``, to the end; groups: 4 per item, as ``est``."""
        key = ("items", senders, m)
        pat = self._cache.get(key)
        if pat is None:
            pat = self._cache[key] = re.compile(self.est(senders) * m, re.DOTALL)
        return pat


def _layout(run: str, n: int, N: int) -> _Layout | None:
    """The run's patterns, or None where its numbers need encodings they do not cover."""
    return _Layout(run, n, N) if 1 <= N < 128 and n >= 1 else None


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

    def encode(self, k: int, t: float, x: bytes, psi_in: bytes, psi_out: bytes) -> bytes:
        """x: the estimate's n float64, little-endian, as bytes."""
        m = self._m
        m["stamp"] = time.time_ns()
        m["k"] = k
        m["t"] = t
        m["x"] = x
        m["psi_in"] = psi_in
        m["psi_out"] = psi_out
        return _packb(m)


class _Groups:
    """A bundle's fields as the compiled patterns matched them (raw bytes)."""
    __slots__ = ("groups", "srcs", "kraw", "stamp", "jam", "atk")

    def __init__(self, groups, srcs, kraw, stamp, jam, atk):
        self.groups, self.srcs, self.kraw, self.stamp, self.jam = groups, srcs, kraw, stamp, jam
        self.atk = atk


class BundleWriter:
    """The jammer's bundles for one run: the bytes of ``wire.Bundle.assemble(run, dst, k, est_raw,
    jam, atk=atk)``, from each receiver's constant fields packed once (assemble packs a map every
    time). ``atk`` None: the field is not written (8 entries); True/False: 9 entries."""

    __slots__ = ("_pre", "_pre_atk", "_to")

    def __init__(self, run: str):
        head = _packb({"v": wire.VERSION, "kind": "bundle", "run": run, "stamp": 0})
        self._pre = b"\x88" + head[1:-1]  # all but the stamp's value; 8 entries in all, as assemble's
        self._pre_atk = b"\x89" + head[1:-1]  # ... 9 with atk
        self._to: dict[int, bytes] = {}

    def encode(self, dst: int, k: int, est_raw: list, jam: list, stamp: int | None = None,
               atk: bool | None = None) -> bytes:
        to = self._to.get(dst)
        if to is None:
            to = self._to[dst] = _packb("to") + _packb(dst) + _packb("k")
        stamp = time.time_ns() if stamp is None else stamp
        if atk is None:
            return b"".join((self._pre, _packb(stamp), to, _packb(k), _JAM_KEY, _packb(jam), _EST_KEY,
                             _array_header(len(est_raw)), *est_raw))
        return b"".join((self._pre_atk, _packb(stamp), to, _packb(k), _ATK[atk], _JAM_KEY, _packb(jam), _EST_KEY,
                         _array_header(len(est_raw)), *est_raw))


class Reader:
    """What the jammer and a player read on the hot path, for run ``run`` with n-vectors and N
    players. Every method returns None when it is not sure (see the module's docstring)."""

    def __init__(self, run: str, n: int, players: int, senders=None):
        """senders: a receiver's in-neighbours; a bundle naming anyone else is not sure."""
        self.run, self.n, self.N = run, int(n), int(players)
        self.senders = frozenset(range(1, self.N + 1) if senders is None else senders)
        self._nx = 8 * self.n
        self._finite = _finite_check(self.n)
        self._layout = _layout(self.run, self.n, self.N)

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
        if self._layout is not None:
            m = self._layout.estimate(src).fullmatch(payload)
            if m is not None:
                return _uint(m.group(3))
        return self._estimate_unpacked(payload, src)

    def _estimate_unpacked(self, payload: bytes, src: int) -> int | None:
        e = self._est_unpacked(payload, src)
        return None if e is None else e["k"]

    def estimate_x(self, payload: bytes, src: int):
        """``(k, x bytes, stamp)`` of a valid ``est`` from player ``src``: what a receiver with
        no jammer reads of its in-neighbour's estimate on ``out/<src>``."""
        if self._layout is not None:
            m = self._layout.estimate(src).fullmatch(payload)
            if m is not None:
                stamp, _, kraw, xb = m.groups()
                return _uint(kraw), xb, _from_be(stamp, "big")
        e = self._est_unpacked(payload, src)
        return None if e is None else (e["k"], e["x"], e["stamp"])

    def _est_unpacked(self, payload: bytes, src: int):
        try:
            e = _unpackb(payload)
        except Exception:  # noqa: BLE001 - the strict decoder names it
            return None
        return e if self._est_ok(e) and e["from"] == src else None

    def bundle(self, payload: bytes, dst: int):
        """``(k, stamp, [(src, x bytes, stamp), ...], [jammed src, ...], atk)`` of a valid
        ``bundle`` to player ``dst`` (as its key ``in/<dst>`` says); atk True/False, or None
        where the bundle does not say."""
        got = self._bundle_groups(payload, dst)
        if got is None or type(got) is tuple:
            return got
        g = got.groups
        return (_uint(got.kraw), _from_be(got.stamp, "big"),
                list(zip(got.srcs, g[3::4], map(_from_be, g[::4], repeat("big")))), list(got.jam), got.atk)

    def bundle_rows(self, payload: bytes, dst: int):
        """``(k, senders, xs, jammed, atk)`` of a valid ``bundle`` to ``dst``: what lockstep uses
        of it, with no stamps read. senders and jammed are sequences of player numbers (bytes,
        from the compiled patterns); xs the senders' estimates' bytes, in the order of senders;
        atk as in ``bundle``."""
        got = self._bundle_groups(payload, dst)
        if got is None:
            return None
        if type(got) is tuple:  # read field by field: the same, from the stamped form
            k, _, est, jam, atk = got
            return k, tuple(e[0] for e in est), tuple(e[1] for e in est), tuple(jam), atk  # any N: not bytes
        return _uint(got.kraw), got.srcs, got.groups[3::4], got.jam, got.atk

    def _bundle_groups(self, payload: bytes, dst: int):
        """A bundle read by the compiled patterns (a _Groups), the stamped tuple of one read
        field by field (not our writers' bytes), or None when not sure."""
        lay = self._layout
        h = None if lay is None else lay.bundle_head(dst).match(payload)
        if h is None:
            return self._bundle_unpacked(payload, dst)
        hdr, stamp, kraw, atk, jn, jam, en = h.groups()
        m = en[0] & 15
        if len(jam) != jn[0] & 15 or not (m or jam) or (atk is None) is (hdr == b"\x89"):
            return None
        body = lay.bundle_items(self.senders, m).fullmatch(payload, h.end())
        if body is None:
            return self._bundle_unpacked(payload, dst)
        g = body.groups()
        if g[2::4].count(kraw) != m:
            return None  # an item of another step
        srcs = b"".join(g[1::4])  # each from the senders: the pattern says so
        seen = set(srcs + jam)
        if len(seen) != m + len(jam) or dst in seen or not self.senders.issuperset(jam):
            return None  # a sender twice, the receiver itself, or a jammed one not ours
        return _Groups(g, srcs, kraw, stamp, jam, None if atk is None else atk == b"\xc3")

    def _bundle_unpacked(self, payload: bytes, dst: int):
        try:
            b = _unpackb(payload)
        except Exception:  # noqa: BLE001
            return None
        if type(b) is not dict or (b.keys() != _BUNDLE_KEYS and b.keys() != _BUNDLE_KEYS_ALL):
            return None
        v, kind, run, stamp, to, k, items, jam = _bundle_items(b)
        atk = b.get("atk")
        if atk is not None and type(atk) is not bool or "atk" in b and atk is None:
            return None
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
        return k, stamp, est, jam, atk


# ------------------------------------------------------------ the envelope, for the recorder
_STAMP_KEY = _packb("stamp") + b"\xcf"  # msgpack: the key "stamp", then a uint64's marker
_U64_AT = struct.Struct(">Q").unpack_from


def stamp_of(data: bytes) -> int | None:
    """The sender's ``stamp`` of a wire message, or None when the bytes do not carry one.

    Cheap on purpose, no schema check: the recorder and the exporter call it for every message
    (its MCAP log time), and strict checking is replay's job. nashnet's encoders write the envelope (v, kind, run, stamp) first,
    and a stamp of our epoch is a msgpack uint64, so a byte search of the first 96 bytes finds
    it; anything else takes one msgpack unpack.
    """
    i = data.find(_STAMP_KEY, 0, 96)
    if i >= 0 and i + 15 <= len(data):
        return _U64_AT(data, i + 7)[0]
    try:
        obj = _unpackb(data)
    except Exception:
        return None
    if type(obj) is dict:
        st = obj.get("stamp")
        if type(st) is int and 0 <= st < 1 << 64:
            return st
    return None
