"""The simulator's Euler loop over many attack schedules at once (pure numpy, no I/O).

Same semantics as nashnet.core.dynamics.simulate_arrays, with a leading batch axis: one
(steps, E) denial mask per batch member, one game, graph and law (its switching too) for all.
It exists for the loss map (hundreds of schedules); tests check it equals nashnet.simulate to
1e-12."""
from __future__ import annotations

import numpy as np

from ..core import schedule as sched
from ..core.dynamics import Law, check_law
from ..core.games import Game
from ..core.graph import Graph

BLOCK = 256  # steps whose mask-derived arrays (and, with curve, states) are built at once
BLOCK_ELEMENTS = 1 << 20  # and at most this many elements in each: fewer steps a block for large B, N, E


def batched_partials(game: Game):
    """X (B, N, n) -> (B, n): game.partials for every batch member, same arithmetic (the game's
    own batched form, ``Game.batched``: an aggregative game derives it from its one gradient)."""
    f = game.batched()
    if f is None:
        raise ValueError(f"batched simulation supports energy, cournot and linear games (any game with a "
                         f"batched gradient, Game.batched), not {game.kind}")
    return f


def simulate_batch(game: Game, graph: Graph, law: Law, denied: np.ndarray, X0: np.ndarray,
                   x_star: np.ndarray, curve: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Run ``denied.shape[1]`` steps for every batch member. ``denied`` is (B, steps, E) bool
    (a broadcast view is fine). Returns (final estimates (B, N, n), final relative error (B,)),
    or with ``curve`` the relative error at every step, (B, steps + 1), in place of the final one."""
    B, steps, E = denied.shape
    if E != len(graph.edges):
        raise ValueError("denied must have one column per graph edge")
    partials = batched_partials(game)
    rcv, snd = graph.edges[:, 0], graph.edges[:, 1]
    starts = np.flatnonzero(np.r_[True, rcv[1:] != rcv[:-1]])
    kw = law.kappa * graph.A[rcv, snd]
    kwsum = np.add.reduceat(kw, starts)
    owner, cols = game.owner, np.arange(game.n)
    X = np.repeat(np.asarray(X0, float)[None], B, axis=0)
    held = X[:, rcv].copy()  # the baseline's stand-in: own x^i(0) until the first delivery
    resilient, zero_loss = law.kind == "resilient", law.on_loss == "zero"
    pavel = law.kind == "pavel"  # unit weights on the edges that are up ([Pavel19TAC], dynamics.py)
    if pavel:
        kw = np.ones(E)
        kwsum = np.add.reduceat(kw, starts)
    everyone = law.switching == "global"  # resilient: every player switches while any edge is denied
    C = np.broadcast_to(kw, (B, E))
    Csum = np.broadcast_to(kwsum, (B, len(starts)))
    denom = np.sqrt(game.N) * np.linalg.norm(x_star)
    denom = denom if denom > 0 else 1.0
    errs = np.empty((B, steps + 1)) if curve else None
    # What depends only on the mask (the gains, their sums, which steps have a denied edge) is
    # computed for a block of steps at once, and with ``curve`` the states of a block are kept
    # and their errors taken together: the per-step loop is left with the arithmetic on X.
    # Elementwise the same operations as one step at a time, so the same bits.
    block = int(max(1, min(BLOCK, BLOCK_ELEMENTS // max(X.size, B * E, 1))))
    # with scalar actions the own coordinates are the diagonal of each member's (N, N): a view,
    # not a fancy-indexed subtraction; gathers with the array's take method (not np.take's
    # wrapper): the same arithmetic, fewer microseconds
    diag = game.N + 1 if np.array_equal(owner, cols) else None
    for k0 in range(0, steps, block):
        dblk = np.asarray(denied[:, k0:k0 + block])  # (B, K, E)
        K = dblk.shape[1]
        hit = dblk.any(axis=(0, 2)).tolist()  # (K,): some member has a denied edge at that step
        if resilient or pavel:
            if resilient:
                if everyone:
                    under = dblk.any(axis=2)[:, :, None]  # (B, K, 1): some edge of member b denied
                else:
                    under = np.logical_or.reduceat(dblk, starts, axis=2)[:, :, rcv]  # (B, K, E): receiver hit
                cblk = np.where(under, law.attack_gain * ~dblk, kw)
            else:
                cblk = (~dblk).astype(float)
            csblk = np.add.reduceat(cblk, starts, axis=2)
        if curve:
            states = np.empty((K,) + X.shape)
        for j in range(K):
            if curve:
                states[j] = X
            Xs = X.take(snd, axis=1)
            c, csum = C, Csum
            if hit[j]:
                d = dblk[:, j]  # (B, E)
                if resilient or pavel:
                    c, csum = cblk[:, j], csblk[:, j]
                    Xs = np.where(d[:, :, None], 0.0, Xs)
                elif zero_loss:
                    Xs = np.where(d[:, :, None], 0.0, Xs)
                else:
                    held = np.where(d[:, :, None], held, Xs)
            if not (resilient or pavel or zero_loss):
                held = held if hit[j] else Xs  # nothing denied: every held copy is the latest
                Xs = held
            e = np.add.reduceat(c[:, :, None] * Xs, starts, axis=1) - csum[:, :, None] * X
            if diag is None:
                e[:, owner, cols] -= partials(X)
            else:
                e.reshape(B, -1)[:, ::diag] -= partials(X)
            e *= law.h  # X + h e in e's buffer (the same bits)
            e += X
            X = e
        if curve:
            errs[:, k0:k0 + K] = (np.linalg.norm((states - x_star).reshape(K, B, -1), axis=2) / denom).T
    err = np.linalg.norm((X - x_star).reshape(B, -1), axis=1) / denom
    if curve:
        errs[:, steps] = err
        return X, errs
    return X, err


def periodic_masks(edges, periods, duties, h: float, steps: int, horizon: float) -> np.ndarray:
    """(B, steps) bool: every edge denied together on [m P, m P + duty P), through the core's
    own schedule and denied_steps, so the mask is exactly what nashnet.simulate would use."""
    edges = [tuple(e) for e in edges]
    out = np.empty((len(periods), steps), bool)
    for b, (P, duty) in enumerate(zip(periods, duties)):
        s = sched.periodic(edges, float(P), float(duty), 0.0, horizon, attacked=[edges[0]])
        out[b] = sched.denied_steps(s, h, steps, edges)[:, 0]
    return out


def _run_batch(game: Game, graph: Graph, law: Law, denied: np.ndarray, X0: np.ndarray) -> np.ndarray:
    return simulate_batch(game, graph, law, np.stack([denied, denied]), X0, np.zeros(game.n))[0][1]


# The batched loop is the law over a batch axis: checked against dynamics.euler_step at import
# (its sums over in-edges go through reduceat, which may round differently: a tolerance).
check_law("simulate_batch", _run_batch, rtol=1e-12)
