"""Exact convergence of the Euler closed loop under a schedule periodic at step level (pure).

For a game whose pseudo-gradient is affine (energy, cournot, linear: F(x) = G x + g0, and
player i's partial read from its own estimate x^i), one step of nashnet's dynamics
(nashnet.core.dynamics, DESIGN.md) with a given denied mask is an affine map of the state

    z(k+1) = A_k z(k) + b_k,

z = vec(X) (X the N x n estimates, row-major) for the resilient law and the baseline's
``zero`` reading, and z = (vec(X), vec(H)) for ``hold``, H (E x n) the estimate each edge
holds for its sender (what it last received; the receiver's own x^i(0) before that). A
schedule periodic with P steps gives the period map z(k+P) = M z(k) + m, M = A_{P-1}..A_0.

- rho = spectral radius of M. rho < 1: the loop converges from every start, geometrically, to
  the fixed point of the period map; the asymptotic rate of the error is -ln(rho) / (P h) in
  1/s, exactly (no horizon, no threshold).
- For the resilient law and ``hold`` the NE (every estimate x*, every held value x*) is a fixed
  point of every step, so "converges" means "to the NE". ``zero`` has no common fixed point:
  it converges (rho < 1) to a periodic orbit, whose points' distance from the NE is reported.

The product is accumulated in log scale (each factor normalised), so a divergent cell gives a
finite ln(rho) instead of an overflow.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dynamics import Law, check_law
from .games import Game
from .graph import Graph

MARGIN = 1e-9  # |ln rho| below this per period: marginal (e.g. a permanent blackout), not convergence


def affine_gradient(game: Game) -> tuple[np.ndarray, np.ndarray]:
    """(G, g0) with F(x) = G x + g0, for the games whose pseudo-gradient is affine."""
    if not game.quadratic:
        raise ValueError(f"exact analysis needs an affine pseudo-gradient (energy, cournot or linear game), "
                         f"not {game.kind}")
    return np.asarray(game.jacobian(None), float), game.F(np.zeros(game.n))


@dataclass(frozen=True)
class Loop:
    """What every step map of one game, graph and law shares."""

    game: Game
    graph: Graph
    law: Law

    @property
    def hold(self) -> bool:
        return self.law.kind == "baseline" and self.law.on_loss == "hold"

    @property
    def dim(self) -> int:
        g = self.game
        return g.N * g.n + (len(self.graph.edges) * g.n if self.hold else 0)

    def state(self, X: np.ndarray, H: np.ndarray | None = None) -> np.ndarray:
        """z from the estimates (and for hold the held values; default the receivers' own X,
        what the simulator starts with)."""
        X = np.asarray(X, float)
        if not self.hold:
            return X.ravel().copy()
        if H is None:
            H = X[self.graph.edges[:, 0]]
        return np.r_[X.ravel(), np.asarray(H, float).ravel()]

    def estimates(self, z: np.ndarray) -> np.ndarray:
        g = self.game
        return z[: g.N * g.n].reshape(g.N, g.n)

    def ne_state(self, x_star: np.ndarray) -> np.ndarray:
        X = np.repeat(np.asarray(x_star, float)[None], self.game.N, axis=0)
        return self.state(X)


def step_map(loop: Loop, denied_row) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of one step with edges ``denied_row`` (E bools, graph.edges order) denied."""
    game, graph, law = loop.game, loop.graph, loop.law
    N, n, E = game.N, game.n, len(graph.edges)
    d = np.asarray(denied_row, bool).reshape(E)
    up = (~d).astype(float)
    rcv, snd = graph.edges[:, 0], graph.edges[:, 1]
    kw = law.kappa * graph.A[rcv, snd]
    G, g0 = affine_gradient(game)
    h = law.h
    In = np.eye(n)
    # the gradient term: coordinate c of player owner[c]'s row reads that row through G[c]
    Pg = np.zeros((N * n, N * n))
    for c in range(n):
        i = game.owner[c]
        Pg[i * n + c, i * n:(i + 1) * n] = G[c]
    b = np.zeros(loop.dim)
    b[game.owner * n + np.arange(n)] = -h * g0
    if law.kind == "resilient":
        if d.any():
            if law.switching == "global":
                c = law.attack_gain * up
            else:
                hit = np.zeros(N, bool)
                hit[rcv[d]] = True
                c = np.where(hit[rcv], law.attack_gain * up, kw)
        else:
            c = kw
        csum = np.bincount(rcv, c, N)
    elif law.kind == "pavel":  # unit weights on the edges that are up ([Pavel19TAC], dynamics.py)
        c = up.copy()
        csum = np.bincount(rcv, c, N)
    elif law.on_loss == "zero":
        c, csum = kw * up, np.bincount(rcv, kw, N)  # a denied neighbour reads as 0; the weight stays
    else:
        c, csum = None, np.bincount(rcv, kw, N)
    if c is not None:
        C = np.zeros((N, N))
        np.add.at(C, (rcv, snd), c)
        A = np.eye(N * n) + h * (np.kron(C - np.diag(csum), In) - Pg)
        return A, b
    # hold: H' = up * X[snd] + (1 - up) * H;  X' = X + h (K H' - diag(kwsum) X - grad)
    Sel = np.zeros((E, N))
    Sel[np.arange(E), snd] = 1.0
    K = np.zeros((N, E))
    K[rcv, np.arange(E)] = kw
    Ahx = np.kron(up[:, None] * Sel, In)
    Ahh = np.kron(np.diag(1 - up), In)
    Axx = np.eye(N * n) + h * (np.kron(K @ (up[:, None] * Sel) - np.diag(csum), In) - Pg)
    Axh = h * np.kron(K * (1 - up)[None, :], In)
    A = np.block([[Axx, Axh], [Ahx, Ahh]])
    return A, b


def runs(denied: np.ndarray) -> list[tuple[np.ndarray, int]]:
    """Consecutive identical rows of a (P, E) mask as (row, count)."""
    out = []
    for row in np.asarray(denied, bool):
        if out and np.array_equal(out[-1][0], row):
            out[-1][1] += 1
        else:
            out.append([row, 1])
    return [(r, c) for r, c in out]


def _normalised_power(A: np.ndarray, r: int) -> tuple[np.ndarray, float]:
    """(B, s) with A^r = e^s B, max|B| = 1 (repeated squaring, renormalised each product)."""
    res, log_res = np.eye(len(A)), 0.0
    base, log_base = A.copy(), 0.0
    while r:
        if r & 1:
            res = base @ res
            log_res += log_base
            res, log_res = _renorm(res, log_res)
        r >>= 1
        if r:
            base = base @ base
            log_base *= 2
            base, log_base = _renorm(base, log_base)
    return res, log_res


def _renorm(B, s):
    m = float(np.abs(B).max())
    if m == 0 or not math.isfinite(m):
        return B, s
    return B / m, s + math.log(m)


def affine_power(A: np.ndarray, b: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """(A^r, sum_{i<r} A^i b): r steps of z -> A z + b, by squaring the homogeneous map."""
    T = np.eye(len(A) + 1)
    T[:-1, :-1], T[:-1, -1] = A, b
    P = np.linalg.matrix_power(T, r)
    return P[:-1, :-1], P[:-1, -1]


@dataclass(frozen=True)
class PeriodMap:
    """The period map of one law under one step-periodic schedule, and what it says."""

    steps: int  # P, steps per period
    h: float
    log_rho: float  # ln of the spectral radius of M
    M: np.ndarray | None  # the linear part (None where it overflows)
    m: np.ndarray | None  # the affine part
    fixed: np.ndarray | None  # the period map's fixed point (state), where rho < 1
    orbit_error: tuple[float, float] | None  # (min, max) relative error from the NE over the orbit's P points

    @property
    def rho(self) -> float:
        return math.exp(self.log_rho) if self.log_rho < 700 else math.inf

    @property
    def exact_rate(self) -> float:
        """The error's asymptotic decay rate, -ln(rho) / (P h), 1/s (negative: it grows)."""
        return -self.log_rho / (self.steps * self.h)

    @property
    def converges(self) -> bool:
        return self.log_rho < -MARGIN

    @property
    def marginal(self) -> bool:
        return abs(self.log_rho) <= MARGIN


def period_map(game: Game, graph: Graph, law: Law, denied: np.ndarray, x_star: np.ndarray | None = None,
               orbit: bool = True) -> PeriodMap:
    """The period map for one period's mask ``denied`` (P, E) of a schedule that repeats it.
    With ``x_star`` and rho < 1, the fixed point and the orbit's distance from the NE."""
    loop = Loop(game, graph, law)
    denied = np.asarray(denied, bool)
    if denied.ndim != 2 or denied.shape[1] != len(graph.edges) or not len(denied):
        raise ValueError("denied must be (P, E): one period's steps, one column per graph edge")
    maps = [(step_map(loop, row), cnt) for row, cnt in runs(denied)]
    # the linear part in log scale: the spectral radius whatever its size
    B, s = np.eye(loop.dim), 0.0
    for (A, _), cnt in maps:
        Ar, sr = _normalised_power(A, cnt)
        B, s = _renorm(Ar @ B, s + sr)
    ev = np.abs(np.linalg.eigvals(B))
    top = float(ev.max())
    log_rho = s + math.log(top) if top > 0 else -math.inf
    M = m = fixed = None
    err = None
    if log_rho < 50:  # the unnormalised period map is representable
        M, m = np.eye(loop.dim), np.zeros(loop.dim)
        for (A, b), cnt in maps:
            Ar, br = affine_power(A, b, cnt)
            M, m = Ar @ M, Ar @ m + br
        if log_rho < -MARGIN and x_star is not None:
            fixed = np.linalg.solve(np.eye(loop.dim) - M, m)
            if orbit:
                err = _orbit_error(loop, maps, fixed, np.asarray(x_star, float))
    return PeriodMap(len(denied), law.h, log_rho, M, m, fixed, err)


def _orbit_error(loop: Loop, maps, z: np.ndarray, x_star: np.ndarray) -> tuple[float, float]:
    denom = math.sqrt(loop.game.N) * float(np.linalg.norm(x_star)) or 1.0
    lo, hi = math.inf, 0.0
    for (A, b), cnt in maps:
        for _ in range(cnt):
            e = float(np.linalg.norm(loop.estimates(z) - x_star[None])) / denom
            lo, hi = min(lo, e), max(hi, e)
            z = A @ z + b
    return lo, hi


def step_period(denied: np.ndarray, P: int) -> np.ndarray:
    """One period (P, E) of a (steps, E) mask, after checking that the whole mask repeats it
    (step k equals step k mod P); ValueError if it does not."""
    denied = np.asarray(denied, bool)
    if P < 1 or len(denied) < P:
        raise ValueError(f"need at least one period ({P} steps) of mask, got {len(denied)}")
    k = np.arange(len(denied))
    if not np.array_equal(denied, denied[k % P]):
        raise ValueError(f"the mask is not periodic with {P} steps")
    return denied[:P]


def _run_maps(game: Game, graph: Graph, law: Law, denied: np.ndarray, X0: np.ndarray) -> np.ndarray:
    loop = Loop(game, graph, law)
    z = loop.state(X0)
    for row in denied:
        A, b = step_map(loop, row)
        z = A @ z + b
    return loop.estimates(z)


# The step map is the law written as a matrix: checked against dynamics.euler_step at import (a
# matrix product rounds differently from the player's row sums, hence a tolerance).
check_law("exact.step_map", _run_maps, rtol=1e-12)
