"""Communication digraphs: validation, Laplacians, the left Perron vector and lambda2.

An edge [i, j] means player i receives from player j (the paper's convention, Section II-C).
Players are 1-based in edge lists given by users and 0-based in the arrays held here.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ScenarioError


def _reach(adj_from: np.ndarray, start: int) -> np.ndarray:
    """Nodes reachable from ``start`` following adj_from[u] -> v edges (boolean mask)."""
    seen = np.zeros(len(adj_from), bool)
    seen[start] = True
    frontier = [start]
    while frontier:
        u = frontier.pop()
        for v in np.flatnonzero(adj_from[u] & ~seen):
            seen[v] = True
            frontier.append(v)
    return seen


@dataclass(frozen=True)
class Graph:
    N: int
    edges: np.ndarray  # (E, 2) int, 0-based [receiver, sender], sorted by receiver then sender
    weights: np.ndarray | None = field(default=None)  # explicit a_ij (E,), or None for omega_i

    def __post_init__(self):
        E = np.asarray(self.edges, int).reshape(-1, 2)
        order = np.lexsort((E[:, 1], E[:, 0]))
        object.__setattr__(self, "edges", E[order])
        if self.weights is not None:
            object.__setattr__(self, "weights", np.asarray(self.weights, float)[order])
        Abar = np.zeros((self.N, self.N))
        Abar[E[:, 0], E[:, 1]] = 1.0
        object.__setattr__(self, "Abar", Abar)
        Lbar = np.diag(Abar.sum(axis=1)) - Abar
        object.__setattr__(self, "Lbar", Lbar)
        omega = left_perron(Lbar)
        object.__setattr__(self, "omega", omega)
        if self.weights is None:
            A = omega[:, None] * Abar
        else:
            A = np.zeros((self.N, self.N))
            A[self.edges[:, 0], self.edges[:, 1]] = self.weights
        object.__setattr__(self, "A", A)
        L = np.diag(A.sum(axis=1)) - A
        object.__setattr__(self, "L", L)
        Lhat = (L + L.T) / 2
        object.__setattr__(self, "Lhat", Lhat)
        ev = np.linalg.eigvalsh(Lhat)
        pos = ev[ev > 1e-12 * max(1.0, abs(ev).max())]
        object.__setattr__(self, "lambda2", float(pos.min()) if len(pos) else 0.0)

    # --- constructors -------------------------------------------------------------------
    @classmethod
    def from_edges(cls, edges, N=None, weights=None, field_name="graph.edges") -> "Graph":
        """Edges as 1-based [i, j] pairs (i receives from j); validated and checked for
        strong connectivity."""
        try:
            E = np.asarray(edges, dtype=float)
        except (TypeError, ValueError):
            raise ScenarioError(field_name, "expected a list of [i, j] pairs of player numbers") from None
        if E.ndim != 2 or E.shape[1] != 2 or len(E) == 0:
            raise ScenarioError(field_name, "expected a non-empty list of [i, j] pairs (i receives from j)")
        if not np.all(E == np.round(E)):
            raise ScenarioError(field_name, "player numbers must be integers 1..N")
        E = E.astype(int)
        N = int(E.max()) if N is None else int(N)
        if E.min() < 1 or E.max() > N:
            raise ScenarioError(field_name, f"player numbers must lie in 1..{N}, got {E.min()}..{E.max()}")
        if np.any(E[:, 0] == E[:, 1]):
            bad = E[E[:, 0] == E[:, 1]][0]
            raise ScenarioError(field_name, f"self-loop [{bad[0]}, {bad[1]}] is not allowed")
        keys = {tuple(e) for e in E.tolist()}
        if len(keys) != len(E):
            raise ScenarioError(field_name, "duplicate edge in the list")
        if weights is not None:
            weights = np.asarray(weights, float)
            if weights.shape != (len(E),) or np.any(weights <= 0) or not np.all(np.isfinite(weights)):
                raise ScenarioError("graph.weights", f"expected {len(E)} positive numbers, one per edge")
        g = cls(N, E - 1, weights)
        g.check_strongly_connected(field_name)
        return g

    @classmethod
    def family(cls, kind: str, n: int, seed: int | None = None, chords: int = 2) -> "Graph":
        """Named families: cycle (1->2->...->N->1, i.e. i+1 receives from i), complete,
        ring_chords (cycle plus chords from every player to the one `chords` ahead),
        random_strong (a random cycle through all players plus random extra edges)."""
        if not isinstance(n, int) or n < 2:
            raise ScenarioError("graph.n", "expected an integer number of players >= 2")
        ring = [[(i + 1) % n + 1, i + 1] for i in range(n)]
        if kind == "cycle":
            edges = ring
        elif kind == "complete":
            edges = [[i, j] for i in range(1, n + 1) for j in range(1, n + 1) if i != j]
        elif kind == "ring_chords":
            extra = [[(i + chords) % n + 1, i + 1] for i in range(n)] if n > chords + 1 else []
            edges = ring + [e for e in extra if e not in ring]
        elif kind == "random_strong":
            rng = np.random.default_rng(seed)
            perm = rng.permutation(n) + 1
            edges = [[int(perm[(k + 1) % n]), int(perm[k])] for k in range(n)]
            have = {tuple(e) for e in edges}
            for _ in range(n):
                i, j = (int(v) for v in rng.choice(n, 2, replace=False) + 1)
                if (i, j) not in have:
                    have.add((i, j))
                    edges.append([i, j])
        else:
            raise ScenarioError("graph.kind", f"unknown graph family {kind!r}; allowed: cycle, complete, "
                                "ring_chords, random_strong (or give edges = [[i, j], ...])")
        return cls.from_edges(edges, N=n)

    # --- queries -------------------------------------------------------------------------
    def check_strongly_connected(self, field_name="graph.edges"):
        adj = self.Abar.T > 0  # adj[u, v]: information flows from u to v (v receives from u)
        # Strongly connected iff player 1 reaches everyone and everyone reaches player 1: two
        # searches. Only a graph that fails is searched from every node, for the first pair to name.
        if _reach(adj, 0).all() and _reach(adj.T, 0).all():
            return
        for start in range(self.N):
            seen = _reach(adj, start)
            if not seen.all():
                v = int(np.flatnonzero(~seen)[0])
                raise ScenarioError(
                    field_name, f"the graph is not strongly connected: no directed path carries "
                    f"information from player {start + 1} to player {v + 1}")

    def in_neighbours(self, i: int) -> np.ndarray:
        """0-based senders j with an edge [i, j]."""
        return self.edges[self.edges[:, 0] == i, 1]

    def out_neighbours(self, j: int) -> np.ndarray:
        return self.edges[self.edges[:, 1] == j, 0]

    def edge_list(self) -> list[list[int]]:
        """1-based [[i, j], ...] as users write them."""
        return (self.edges + 1).tolist()

    def describe(self) -> dict:
        return {"N": self.N, "edges": self.edge_list(), "omega": self.omega.tolist(),
                "lambda2": self.lambda2}


def left_perron(Lbar: np.ndarray) -> np.ndarray:
    """omega with omega^T Lbar = 0, sum omega = 1 (positive for a strongly connected graph)."""
    N = len(Lbar)
    # Solve [Lbar^T; 1^T] omega = [0; 1] in the least-squares sense: exact when the null
    # space of Lbar^T is one-dimensional, which strong connectivity guarantees.
    A = np.vstack([Lbar.T, np.ones((1, N))])
    b = np.zeros(N + 1)
    b[-1] = 1.0
    omega, *_ = np.linalg.lstsq(A, b, rcond=None)
    return omega
