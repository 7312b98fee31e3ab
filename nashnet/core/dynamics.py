"""The discretised dynamics of DESIGN.md, vectorised over players and edges, and the same
update for one player (what a networked player runs).

Forward Euler, step h:  x^i(k+1) = x^i(k) + h * ( -R_i^T grad_i J_i(x^i(k)) + e^i(k) ).

Every law is one weighted sum over in-edges: e^i = sum_e c_e (x^{j_e} - x^i). Normal law:
c_e = kappa * a_ij (a_ij = omega_i * abar_ij unless weights are explicit); attack law:
c_e = attack_gain for the edges that are up, 0 for denied ones (the paper's a^Psi_ij, Section
IV-A: 0 when psi(i, j) is 1 or -1, 1 when it is 0). When the attack law is in force is the
``switching``: ``global`` (the paper's (NE2) and closed loop: while any channel of the network
is denied at t_k, every player uses the attack law, a player with no denied in-edge over all its
in-edges) or ``local`` (only a player with a denied in-edge of its own; not the paper's).
The baseline always uses the normal law, with a denied neighbour's estimate replaced by
``on_loss``: its last received value (hold) or zero (zero); switching does not apply to it.

``pavel`` is the law of the paper's reference [Pavel19TAC] (Gadjov and Pavel, IEEE TAC 64(3),
2019) as the paper restates it (its Remark after (NE2) and Corollary 1): the Laplacian feedback
e^i = -sum_j a_ij (x^i - x^j) on the graph's own 0/1 adjacency, with no gain kappa and no omega.
It has no attack handling, so it runs on the network that exists: a denied channel is an edge
that is not there at step k (c_e = 0), with no memory and no made-up signal; it never switches
(docs/reproduce.md, "The baseline law of [Pavel19TAC]").
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ScenarioError
from .games import Game
from .graph import Graph

KINDS = ("resilient", "baseline", "pavel")
ON_LOSS = ("hold", "zero")
SWITCHINGS = ("global", "local")


@dataclass(frozen=True)
class Law:
    kind: str = "resilient"
    kappa: float = 10.0
    h: float = 0.01
    attack_gain: float = 1.0
    on_loss: str = "hold"
    switching: str = "global"

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ScenarioError("algorithm.kind", f"unknown {self.kind!r}; allowed: {', '.join(KINDS)}")
        if self.on_loss not in ON_LOSS:
            raise ScenarioError("algorithm.on_loss", f"unknown {self.on_loss!r}; allowed: {', '.join(ON_LOSS)}")
        if self.switching not in SWITCHINGS:
            raise ScenarioError("algorithm.switching",
                                f"unknown {self.switching!r}; allowed: {', '.join(SWITCHINGS)}")
        for name in ("kappa", "h", "attack_gain"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                fld = "algorithm.step" if name == "h" else f"algorithm.{name}"
                raise ScenarioError(fld, f"expected a positive number, got {v!r}")

    @property
    def label(self) -> str:
        """The law's name in results: resilient, baseline/hold, baseline/zero or pavel."""
        return f"baseline/{self.on_loss}" if self.kind == "baseline" else self.kind


def initial_estimates(game: Game, init_own=None, init_others=None, init=None) -> np.ndarray:
    """X(0), shape (N, n). ``init_own``: x^i_i(0) per player; ``init_others``: x^i_j(0) for
    j != i in increasing j, skipping i (the paper's col(15, 10, 5, 0)); ``init``: the full
    N x n matrix. Missing parts are zero."""
    N, n = game.N, game.n
    if init is not None:
        X = np.asarray(init, float)
        if X.shape != (N, n):
            raise ScenarioError("algorithm.init", f"expected {N} rows of {n} numbers")
        return X.copy()
    X = np.zeros((N, n))
    if init_others is not None:
        if np.any(game.dims != 1):
            raise ScenarioError("algorithm.init_others", "only for scalar actions; give algorithm.init instead")
        o = np.asarray(init_others, float)
        if o.shape != (N - 1,):
            raise ScenarioError("algorithm.init_others", f"expected {N - 1} numbers (x^i_j(0) for j != i)")
        for i in range(N):
            X[i, np.arange(N) != i] = o
    if init_own is not None:
        own = np.asarray(init_own, float)
        if own.shape != (n,):
            raise ScenarioError("algorithm.init_own", f"expected {n} numbers (each player's own action)")
        X[game.owner, np.arange(n)] = own
    if not np.all(np.isfinite(X)):
        raise ScenarioError("algorithm.init_own", "initial values must be finite")
    return X


def relative_error(X: np.ndarray, x_star: np.ndarray) -> float:
    """||x - 1 (x) x*|| / ||1 (x) x*|| over the stacked estimates."""
    denom = np.sqrt(X.shape[0]) * np.linalg.norm(x_star)
    num = np.linalg.norm(X - x_star[None, :])
    return float(num / denom) if denom > 0 else float(num)


# ---------------------------------------------------------------- the law, stated once

def attack_law_in_force(law: Law, up, attack: bool = False) -> bool:
    """Whether a player uses the attack law at step k: the resilient law only, when one of its
    own in-edges is denied (``up`` not all true) or, under ``switching = "global"``, when some
    channel of the network is denied (``attack``). The baseline never switches."""
    if law.kind != "resilient":
        return False
    return not np.all(up) or (attack and law.switching == "global")


def edge_coefficients(law: Law, weights, up, attack: bool = False) -> tuple[np.ndarray, bool]:
    """Per in-edge coefficient c_e and whether the attack law is in force. Normal law:
    c_e = kappa * a_ij; attack law: c_e = attack_gain for an edge that delivered, 0 for a
    denied one; pavel: c_e = abar_ij = 1 for an edge that delivered, 0 for a denied one (the
    Laplacian of the graph that exists at step k). This is the reference every faster form is
    checked against."""
    up = np.asarray(up, bool)
    if law.kind == "pavel":
        return up.astype(float), False
    if attack_law_in_force(law, up, attack):
        return law.attack_gain * up.astype(float), True
    return law.kappa * np.asarray(weights, float), False


def euler_step(law: Law, weights, x, nbr, up, attack, grad_own, own, held=None):
    """THE update, for one player, as plainly as it can be written (the reference, not the fast
    path): x^i(k+1) = x^i(k) + h * (sum_e c_e (src_e - x^i(k)) - grad_i J_i(x^i(k))) on the
    player's own coordinates ``own``. ``nbr``: the in-neighbours' estimates as rows; ``up``:
    which delivered; ``attack``: some channel of the network denied. The baseline reads a
    denied neighbour as its last delivered row (``held``, hold) or as zero (zero). Returns
    (x^i(k+1), the new held rows or None); pure: nothing passed in is changed.

    The sum over rows runs in row order and ``sum c_e`` is taken apart, as
    ``PlayerRule.step`` does, so the two agree to the bit; ``simulate_arrays``,
    ``FloatStep``, ``simulate_batch`` and ``exact.step_map`` are checked against this
    function when they are imported or built (``check_law`` and its callers)."""
    x = np.asarray(x, float)
    nbr = np.asarray(nbr, float)
    up = np.asarray(up, bool)
    src = nbr
    if law.kind == "baseline":
        if law.on_loss == "hold":
            held = np.where(up[:, None], nbr, held)
            src = held
        else:
            src = np.where(up[:, None], nbr, 0.0)
    c, _ = edge_coefficients(law, weights, up, attack)
    e = (c[:, None] * src).sum(axis=0) - float(c.sum()) * x
    e[own] -= grad_own(x)
    return x + law.h * e, held


def reference_run(game: Game, graph: Graph, law: Law, denied: np.ndarray, X0: np.ndarray) -> np.ndarray:
    """X after ``len(denied)`` steps of ``euler_step``, player by player (slow, plain): what the
    vectorised loops must equal. ``attack`` is ``denied[k].any()``, the paper's announcement."""
    X = np.array(X0, float)
    ins = [graph.in_neighbours(i) for i in range(game.N)]
    held = [np.repeat(X[i][None], len(s), axis=0) for i, s in enumerate(ins)]
    eidx = [np.flatnonzero(graph.edges[:, 0] == i) for i in range(game.N)]  # graph.edges order = senders order
    grads = [game.local(i) for i in range(game.N)]
    for k in range(len(denied)):
        attack = bool(np.any(denied[k]))
        nxt = np.empty_like(X)
        for i, s in enumerate(ins):
            nxt[i], held[i] = euler_step(law, graph.A[i, s], X[i], X[s], ~denied[k][eidx[i]], attack, grads[i],
                                         slice(game.offsets[i], game.offsets[i + 1]), held[i])
        X = nxt
    return X


LAWS = tuple(Law(kind="resilient", switching=sw, attack_gain=g) for sw, g in (("global", 1.0), ("local", 2.5))) + \
    tuple(Law(kind="baseline", on_loss=o) for o in ON_LOSS) + (Law(kind="pavel"),)  # every branch, for the checks


def probe_case(seed: int = 3):
    """A tiny random case for the checks: (game, graph, denied (steps, E), X0). Energy game,
    4 players on a ring with chords, a random mask with all-up and all-down steps in it."""
    from .games import EnergyGame
    rng = np.random.default_rng(seed)
    game = EnergyGame(rng.uniform(0.5, 2, 4), rng.normal(size=4) * 10, 0.3, 1.5)
    graph = Graph.from_edges([[2, 1], [3, 2], [4, 3], [1, 4], [3, 1], [1, 3]], N=4)
    steps = 8
    denied = rng.random((steps, len(graph.edges))) < 0.4
    denied[0], denied[1] = False, True
    return game, graph, denied, rng.normal(size=(4, 4)) * 5


_PROBE: list = []  # the probe case and the reference's answers, computed once for every check
_REFERENCE: dict = {}


class LawMismatch(RuntimeError):
    """A faster form of the update disagrees with ``euler_step`` on the probe case."""


def check_law(name: str, run, rtol: float = 0.0) -> None:
    """Run ``run(game, graph, law, denied, X0) -> X`` (a faster form) on the probe case under
    every law of LAWS and raise LawMismatch naming the form and the law when it differs from
    ``reference_run`` by more than ``rtol`` (0: to the bit)."""
    if not _PROBE:
        _PROBE.extend(probe_case())
    game, graph, denied, X0 = _PROBE
    for law in LAWS:
        want = _REFERENCE.get(law)
        if want is None:
            want = _REFERENCE[law] = reference_run(game, graph, law, denied, X0)
        got = np.asarray(run(game, graph, law, denied, X0), float)
        if rtol == 0.0:
            ok = got.tobytes() == want.tobytes()
        else:
            ok = got.shape == want.shape and bool(np.all(np.abs(got - want) <= rtol * (1 + np.abs(want))))
        if not ok:
            raise LawMismatch(f"{name} disagrees with dynamics.euler_step under {law}: max difference "
                              f"{float(np.max(np.abs(got - want))):.3g} (a change to one form of the law "
                              f"not made to the other)")


# ------------------------------------------------------------------ one player's update

@dataclass
class PlayerRule:
    """Everything player i (0-based) knows: its own gradient, its in-neighbours and their
    normal-law weights, and the law. ``held`` is the baseline's memory of each neighbour."""

    i: int
    senders: np.ndarray  # 0-based in-neighbours, increasing
    weights: np.ndarray  # a_ij for those senders (normal law)
    own: slice  # player i's coordinates in x
    grad: object  # x^i -> grad_i J_i(x^i), shape (n_i,)
    law: Law
    held: np.ndarray | None = field(default=None)
    grad1: object = None  # x^i -> the same as a float, for scalar actions where the game has it
    _coef_cache: dict = field(default_factory=dict, repr=False, compare=False)
    _coef_attack: dict = field(default_factory=dict, repr=False, compare=False)  # the same, network attacked

    @classmethod
    def build(cls, game: Game, graph: Graph, law: Law, i: int, x0=None) -> "PlayerRule":
        """``x0``: player i's own initial estimate vector x^i(0)."""
        senders = graph.in_neighbours(i)
        rule = cls(i, senders, graph.A[i, senders].copy(), slice(game.offsets[i], game.offsets[i + 1]),
                   game.local(i), law, grad1=game.local_scalar(i) if game.dims[i] == 1 else None)
        if x0 is not None:
            # Before anything has arrived the baseline's stand-in for a neighbour is the
            # player's own x^i(0) (no pull from that edge): no one else's private data needed.
            rule.held = np.repeat(np.asarray(x0, float)[None, :], len(senders), axis=0)
        return rule

    def under_attack(self, up: np.ndarray, attack: bool = False) -> bool:
        """Whether player i uses the attack law at step k: ``up`` its in-edges that delivered,
        ``attack`` whether some channel of the network is denied at step k (as announced; see
        docs/protocol.md). A denied in-edge of its own is itself such a channel."""
        return attack_law_in_force(self.law, up, attack)

    def coefficients(self, up: np.ndarray, attack: bool = False):
        """Per in-edge coefficient c_e and whether the attack law is in force (``edge_coefficients``;
        computed once per pattern, see ``_coef``)."""
        return edge_coefficients(self.law, self.weights, up, attack)

    def step(self, x: np.ndarray, nbr: np.ndarray, up, attack: bool = False) -> np.ndarray:
        """x^i(k+1) from x^i(k), the neighbours' estimates (rows; a denied row is ignored),
        which in-edges delivered at step k (bools, as an array or as bytes of 0/1) and whether
        some channel anywhere is denied at step k (used by ``switching = "global"`` only)."""
        law = self.law
        if law.kind == "baseline":
            if type(up) is bytes:
                up = np.frombuffer(up, bool)
            if law.on_loss == "hold":
                self.held[up] = nbr[up]
                src = self.held
            else:
                src = np.where(up[:, None], nbr, 0.0)
            c, csum = self._coef(b"")
        else:
            # a denied row has c_e = 0 under the attack law: 0 * (a finite estimate) adds nothing
            c, csum = self._coef(up if type(up) is bytes else up.tobytes(), attack)
            src = nbr
        # a product and a sum over rows, not c @ src: the simulator adds in this order, so the
        # networked run stays bit-identical to it (a matrix product may round differently).
        # In place, the same operations as x + h * (sum - csum * x - grad), in fewer numpy
        # calls: a networked player runs this every step, and cold, each call costs microseconds.
        e = (c * src).sum(axis=0)
        e -= csum * x
        if self.grad1 is not None:
            e[self.own.start] -= self.grad1(x)
        else:
            e[self.own] -= self.grad(x)
        e *= law.h
        e += x
        return e

    def _coef(self, key: bytes, attack: bool = False):
        """(c as a column, sum c) for an in-edge pattern and network attack state, computed
        once: a networked player asks every step."""
        cache = self._coef_attack if attack else self._coef_cache
        hit = cache.get(key)
        if hit is None:
            c = self.coefficients(np.frombuffer(key, bool), attack)[0] if key else self.law.kappa * self.weights
            hit = cache[key] = (c[:, None], float(c.sum()))
        return hit


# -------------------------------------------------------------------- the simulator

@dataclass
class SimResult:
    x_star: np.ndarray
    final: np.ndarray  # (N, n)
    error: np.ndarray  # (steps+1,) relative error at t_k
    t: np.ndarray  # (steps+1,)
    sample_steps: np.ndarray  # decimated step indices
    samples: np.ndarray  # (S, N, n) estimates at sample_steps
    attacked: np.ndarray  # (steps+1,) number of players under the attack law at t_k
    denied_pairs: int  # (edge, step) pairs the schedule denied
    steps: int
    h: float
    tol: float
    time_to_tol: float | None


def simulate_arrays(game: Game, graph: Graph, law: Law, denied: np.ndarray, X0: np.ndarray,
                    x_star: np.ndarray, tol: float = 1e-6, max_samples: int = 2000,
                    progress=None, announced: np.ndarray | None = None) -> SimResult:
    """Run ``len(denied)`` steps. ``denied`` is (steps, E) bool, edges in ``graph.edges``
    order. Global switching: a player uses the attack law at step k when ``announced[k]`` (some
    channel denied, as the network was told; default ``denied[k].any()``, the paper's switch)
    or one of its own in-edges is denied; ``announced`` models a network where losses happen
    that nobody announces (timeout detection, docs/protocol.md). No Python loop over players or
    edges inside a step."""
    steps, E = denied.shape
    if E != len(graph.edges):
        raise ValueError("denied must have one column per graph edge")
    N = game.N
    rcv, snd = graph.edges[:, 0], graph.edges[:, 1]
    # In-edges gathered per receiver into D = max in-degree slots (padding: weight 0, own row),
    # so a step is a few whole-array operations and no reduceat. Slots keep graph.edges order,
    # so every sum adds in the same order as a player's own step (bit-identical results).
    pos = np.arange(E) - np.searchsorted(rcv, rcv)  # slot of each edge (edges sorted by receiver)
    D = int(pos.max()) + 1 if E else 1
    S = np.tile(np.arange(N)[:, None], (1, D))
    S[rcv, pos] = snd
    valid = np.zeros((N, D), bool)
    valid[rcv, pos] = True
    KW = np.zeros((N, D))
    pavel = law.kind == "pavel"  # unit weights on the graph that exists: c = 1 where up, 0 where denied
    KW[rcv, pos] = 1.0 if pavel else law.kappa * graph.A[rcv, snd]
    kwsum = KW.sum(axis=1)
    # the normal law's steps (no denied pair, nothing held): one gather per slot, which is
    # faster than X[S] at large N, and adds the slots in the same order as .sum(axis=1)
    slot_rows = [S[:, s].copy() for s in range(D)]
    slot_w = [KW[:, s, None].copy() for s in range(D)]
    kwsum_col = kwsum[:, None]
    owner, cols = game.owner, np.arange(game.n)
    h = law.h
    X = np.array(X0, float)
    held = np.repeat(X[:, None, :], D, axis=1)  # see PlayerRule.build: own x^i(0) until j's first delivery
    dm = np.zeros((N, D), bool)
    stride = max(1, -(-(steps + 1) // max_samples))
    sample_steps = np.unique(np.r_[np.arange(0, steps + 1, stride), steps])
    samples = np.empty((len(sample_steps), game.N, game.n))
    si = 0
    err = np.empty(steps + 1)
    attacked = np.zeros(steps + 1, int)
    denom = np.sqrt(game.N) * np.linalg.norm(x_star)
    denom = denom if denom > 0 else 1.0
    resilient = law.kind == "resilient"
    everyone = resilient and law.switching == "global"  # the paper's switch: all players at once
    zero_loss = law.kind == "baseline" and law.on_loss == "zero"
    hold = law.kind == "baseline" and not zero_loss
    gain = law.attack_gain
    any_denied = denied.any(axis=1)
    told = any_denied if announced is None else np.asarray(announced, bool)
    if told.shape != (steps,):
        raise ValueError("announced must have one entry per step")
    some = any_denied | told if everyone else any_denied  # a step that is not the normal law's
    report_every = max(1, steps // 100)
    # Per step, the cheaper numpy calls that do the same arithmetic (a step is ~30 numpy calls on
    # arrays of N x n, each costing microseconds of overhead, not of work): the error norm as
    # np.linalg.norm computes it (sqrt of the dot product of the ravelled difference), gathers
    # with the array's take method (not fancy indexing, not np.take's wrapper), and with scalar
    # actions the own coordinates as the diagonal's view (not a fancy-indexed subtraction). The
    # same bits (check_law, below).
    sqrt = math.sqrt
    diag = game.N + 1 if np.array_equal(owner, cols) else None  # owner[c] = c: X[i, i] is i's own
    sample_at = sample_steps.tolist() + [-1]  # and Python bools and ints where the loop reads one a step
    some_at, told_at = some.tolist(), told.tolist()
    for k in range(steps + 1):
        d = (X - x_star).ravel()
        err[k] = sqrt(d.dot(d)) / denom
        if sample_at[si] == k:
            samples[si] = X
            si += 1
        if k == steps:
            break
        if not some_at[k] and not hold:
            e = slot_w[0] * X.take(slot_rows[0], axis=0)
            for s in range(1, D):
                e += slot_w[s] * X.take(slot_rows[s], axis=0)
            e -= kwsum_col * X
        else:
            Xs = X.take(S, axis=0)
            c, csum = KW, kwsum
            if some_at[k]:
                dm[rcv, pos] = denied[k]
                if everyone and (announced is None or told_at[k]):
                    c = gain * (valid & ~dm)
                    csum = c.sum(axis=1)
                    attacked[k] = N
                elif resilient:
                    under = dm.any(axis=1)
                    c = np.where(under[:, None], gain * (valid & ~dm), KW)
                    csum = c.sum(axis=1)
                    attacked[k] = int(under.sum())
                elif pavel:
                    c = (valid & ~dm).astype(float)
                    csum = c.sum(axis=1)
                if hold:
                    up = ~dm
                    held[up] = Xs[up]
                    Xs = held
                elif not pavel:
                    Xs = np.where(dm[:, :, None], 0.0, Xs)
            elif hold:
                held = Xs
            e = (c[:, :, None] * Xs).sum(axis=1) - csum[:, None] * X
        if diag is None:
            e[owner, cols] -= game.partials(X)
        else:
            e.reshape(-1)[::diag] -= game.partials(X)
        e *= h  # X + h e, in e's buffer: the same bits as a new array, one allocation fewer
        e += X
        X = e
        if progress is not None and k % report_every == 0:
            progress(k, steps, err[k])
    t = np.arange(steps + 1) * h
    below = np.flatnonzero(err < tol)
    return SimResult(x_star=x_star, final=X, error=err, t=t, sample_steps=sample_steps,
                     samples=samples, attacked=attacked, denied_pairs=int(denied.sum()),
                     steps=steps, h=h, tol=tol,
                     time_to_tol=float(t[below[0]]) if len(below) else None)


# ------------------------------------------- the faster forms, checked against the law at import

def _run_rules(game: Game, graph: Graph, law: Law, denied: np.ndarray, X0: np.ndarray) -> np.ndarray:
    """``reference_run`` through ``PlayerRule.step``, the up pattern as bytes (as a networked
    player receives it)."""
    X = np.array(X0, float)
    rules = [PlayerRule.build(game, graph, law, i, x0=X[i]) for i in range(game.N)]
    eidx = [np.flatnonzero(graph.edges[:, 0] == i) for i in range(game.N)]
    for k in range(len(denied)):
        attack = bool(denied[k].any())
        X = np.array([r.step(X[i], X[r.senders], (~denied[k][eidx[i]]).tobytes(), attack)
                      for i, r in enumerate(rules)])
    return X


def _run_simulator(game: Game, graph: Graph, law: Law, denied: np.ndarray, X0: np.ndarray) -> np.ndarray:
    return simulate_arrays(game, graph, law, denied, X0, np.zeros(game.n)).final


# A networked player's step is the reference to the bit; the simulator's vectorised loop too
# (its sums are laid out in the same order): a change to one form of the law and not to the
# others fails here, when nashnet is imported, not only in a test.
check_law("PlayerRule.step", _run_rules)
check_law("simulate_arrays", _run_simulator)
