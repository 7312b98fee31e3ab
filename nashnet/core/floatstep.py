"""A networked player's step in Python floats, for games with scalar actions and small n, under
either law: the same operations in the same order as ``PlayerRule.step``, so the same bits,
without numpy.

Why: a lockstep player steps once per message it receives, and in a run its code runs with
cold caches. Each numpy call then costs microseconds of dispatch and allocation, which for
small n outweigh the arithmetic itself; in floats the step makes no such calls (the
measurements are in CHANGELOG.md, where the float step came in).

Bit-identity with numpy is not assumed, it is checked: ``float_step`` runs both on probe
inputs for the rule's own shape and returns None (use numpy) if any bit differs -- as it would
on a numpy whose summation differs from ``numpy_sum`` below. The contract is the simulator to
1e-9 either way; the check keeps it exact where it can be.
"""
from __future__ import annotations

import dataclasses
import struct

import numpy as np

from .dynamics import PlayerRule, euler_step

MAX_N = 64  # beyond this, numpy's per-call cost is small against the arithmetic: stay with it


def numpy_sum(v) -> float:
    """``float(np.asarray(v).sum())`` for a contiguous float64 vector, in Python: numpy's
    pairwise summation (eight accumulators per block of up to 128, halves above that)."""
    n = len(v)
    if n < 8:
        s = -0.0
        for t in v:
            s += t
        return s
    if n <= 128:
        r0, r1, r2, r3, r4, r5, r6, r7 = v[:8]
        full = n - n % 8
        for k in range(8, full, 8):
            r0 += v[k]
            r1 += v[k + 1]
            r2 += v[k + 2]
            r3 += v[k + 3]
            r4 += v[k + 4]
            r5 += v[k + 5]
            r6 += v[k + 6]
            r7 += v[k + 7]
        s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        for k in range(full, n):
            s += v[k]
        return s
    half = n // 2
    half -= half % 8
    return numpy_sum(v[:half]) + numpy_sum(v[half:])


class FloatStep:
    """``step(x, rows, up, attack) -> x(k+1)``: x a tuple of n floats, rows the m * n floats of
    the in-neighbours' estimates (a denied row: anything finite, its coefficient is 0), up the
    in-edge pattern as bytes of 0/1, attack whether some channel anywhere is denied at step k
    (global switching: the attack law for every player; ``PlayerRule.under_attack``). ``pack`` gives an estimate's bytes, ``unpack_rows`` reads
    a step's rows from their joined bytes. Under the baseline law with ``on_loss = "hold"`` it
    keeps each neighbour's last estimate itself, as ``PlayerRule.held`` does for numpy."""

    def __init__(self, rule: PlayerRule, parts, n: int):
        self.rule, self.parts, self.n, self.m = rule, parts, n, len(rule.senders)
        self.own, self.h = rule.own.start, rule.law.h
        self.pack = struct.Struct(f"<{n}d").pack
        self.unpack_rows = struct.Struct(f"<{self.m * n}d").unpack
        self._coef: dict[bytes, tuple] = {}
        self._coef_attack: dict[bytes, tuple] = {}
        self.baseline = rule.law.kind == "baseline"
        self.held = [tuple(r) for r in rule.held.tolist()] if self.baseline and rule.law.on_loss == "hold" else None

    def coefficients(self, up: bytes, attack: bool = False):
        cache = self._coef_attack if attack else self._coef
        hit = cache.get(up)
        if hit is None:
            c, csum = self.rule._coef(up, attack)
            hit = cache[up] = (tuple(float(v) for v in c[:, 0]), csum)
        return hit

    def step(self, x, rows, up: bytes, attack: bool = False):
        n, m = self.n, self.m
        if self.baseline:  # the normal law always; a denied neighbour is held or zero
            c, csum = self.coefficients(b"")
            held = self.held
            if held is not None:
                for q in range(m):
                    if up[q]:
                        held[q] = rows[q * n:(q + 1) * n]
                rows = [v for r in held for v in r]
            elif 0 in up:
                rows = list(rows)
                for q in range(m):
                    if not up[q]:
                        rows[q * n:(q + 1) * n] = [0.0] * n
        else:
            c, csum = self.coefficients(up, attack)
        own = self.own
        # (c * src).sum(axis=0): numpy adds the rows in order
        c0 = c[0]
        e = [c0 * v for v in rows[:n]]
        for q in range(1, m):
            cq, off = c[q], q * n
            for j in range(n):
                e[j] += cq * rows[off + j]
        for j in range(n):
            e[j] -= csum * x[j]
        e[own] -= self.parts(x[own], numpy_sum(x))
        h = self.h
        return tuple([x[j] + e[j] * h for j in range(n)])


def float_step(rule: PlayerRule, game, n: int) -> FloatStep | None:
    """The float step for this rule, or None where numpy is the one to use: vector actions or
    a game without ``local_parts``, n above MAX_N, no in-neighbours, a baseline that holds with
    no initial memory, or a probe whose bits differ: the gradient from the simulator's
    ``partials``, or the step from the law's reference ``dynamics.euler_step``."""
    parts = game.local_parts(rule.i) if game.dims[rule.i] == 1 else None
    m = len(rule.senders)
    hold = rule.law.kind == "baseline" and rule.law.on_loss == "hold"
    if parts is None or n > MAX_N or m == 0 or (hold and rule.held is None):
        return None
    ref = dataclasses.replace(rule, held=None if rule.held is None else rule.held.copy(), _coef_cache={},
                              _coef_attack={})
    fs = FloatStep(ref, parts, n)
    held = None if rule.held is None else rule.held.copy()
    rng = np.random.default_rng(7)
    patterns = [bytes([1] * m), bytes([0] * m), bytes([1] + [0] * (m - 1)), bytes([0] + [1] * (m - 1))]
    for trial in range(16):
        x = rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3, size=n)
        nbr = rng.normal(size=(m, n)) * 10.0 ** rng.uniform(-3, 3, size=(m, n))
        up = patterns[trial % len(patterns)]
        attack = trial % 3 == 0  # the network attacked elsewhere too (global switching)
        own = float(game.partials(np.broadcast_to(x, (game.N, n)))[rule.own.start])  # the simulator's
        if parts(float(x[rule.own.start]), numpy_sum(x.tolist())) != own:
            return None
        want, held = euler_step(rule.law, rule.weights, x, nbr, np.frombuffer(up, bool), attack, rule.grad,
                                rule.own, held)  # the law itself (dynamics.euler_step), not a copy of it
        got = fs.step(tuple(x.tolist()), tuple(nbr.ravel().tolist()), up, attack)
        if fs.pack(*got) != want.tobytes():
            return None
    return FloatStep(rule, parts, n)  # a fresh memory: the probes' is not the run's
