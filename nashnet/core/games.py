"""Games: partial gradients of every player at its own estimate vector, the pseudo-gradient
F and its Jacobian, and the Nash equilibrium solver.

Conventions. Players are 0-based here (1-based only at the edges). Player i owns the
coordinates ``owner == i`` of the action profile x in R^n, n = sum of n_i (n_i = 1 for scalar
games). ``partials(X)`` takes X of shape (N, n) -- row i is player i's estimate x^i -- and
returns the n-vector whose coordinate c is dJ_{owner[c]}/dx_c evaluated at X[owner[c]]: the
stacked bold-F of the paper, evaluated for all players at once with no Python loop.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

import numpy as np

from .errors import ConvergenceError, ScenarioError


class Game:
    """Base class. Subclasses set N, dims and implement ``partials``."""

    kind = "abstract"
    quadratic = False  # True when the Jacobian of F is constant (epsilon, iota exact)

    def __init__(self, dims):
        self.dims = np.asarray(dims, dtype=int)
        self.N = len(self.dims)
        self.n = int(self.dims.sum())
        self.owner = np.repeat(np.arange(self.N), self.dims)
        self.offsets = np.concatenate([[0], np.cumsum(self.dims)])
        self._rows = self.owner  # row of X each coordinate is read from

    def partials(self, X: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def F(self, x: np.ndarray) -> np.ndarray:
        """Pseudo-gradient at one action profile: every player evaluated at x itself."""
        x = np.asarray(x, dtype=float)
        return self.partials(np.broadcast_to(x, (self.N, self.n)))

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """dF/dx; central finite differences unless a subclass knows it in closed form."""
        x = np.asarray(x, dtype=float)
        J = np.empty((self.n, self.n))
        for c in range(self.n):
            step = 1e-6 * max(1.0, abs(x[c]))
            e = np.zeros(self.n)
            e[c] = step
            J[:, c] = (self.F(x + e) - self.F(x - e)) / (2 * step)
        return J

    def local(self, i: int):
        """Player i's own partial gradient as a function of its estimate vector x^i alone.

        This is all a networked player needs to know of the game: its own cost."""
        g = self.local_scalar(i) if self.dims[i] == 1 else None
        if g is not None:
            return lambda x: np.array([g(x)])
        sl = slice(self.offsets[i], self.offsets[i + 1])

        def grad(x):
            X = np.broadcast_to(np.asarray(x, dtype=float), (self.N, self.n))
            return self.partials(X)[sl]

        return grad

    def local_scalar(self, i: int):
        """For a game that knows it cheaply: player i's one partial, a float, as a function of
        x^i (scalar actions only); None otherwise. The networked step calls it every step."""
        parts = self.local_parts(i)
        if parts is None:
            return None
        return lambda x: parts(float(x[i]), float(x.sum()))

    def local_parts(self, i: int):
        """For a game whose partial depends on x^i only through player i's own action and the
        sum of all actions: that partial as a function of (x^i_i, sum_j x^i_j), in floats, with
        ``partials``' operations in its order (the same bits as the simulator); None otherwise."""
        return None

    def describe(self) -> dict:
        return {"kind": self.kind, "players": self.N, "n": self.n}


class EnergyGame(Game):
    """HVAC energy game: J_i = a_i (x_i - b_i)^2 + (c * sum_j x_j + d) x_i."""

    kind = "energy"
    quadratic = True

    def __init__(self, a, b, c, d):
        a, b = np.asarray(a, float), np.asarray(b, float)
        super().__init__(np.ones(len(a), int))
        self.a, self.b, self.c, self.d = a, b, float(c), float(d)

    def partials(self, X):
        own = np.diagonal(X)  # x^i_i
        return 2 * self.a * (own - self.b) + self.c * X.sum(axis=1) + self.d + self.c * own

    def jacobian(self, x=None):
        return np.diag(2 * self.a) + self.c * (np.ones((self.N, self.N)) + np.eye(self.N))

    def local_parts(self, i: int):
        """Player i's partial alone (the generic ``local`` evaluates all N players' and keeps
        one), in Python floats: the same operations in the same order as ``partials``, so the
        same bits as the simulator, without numpy's scalar types."""
        a, b, c, d = float(self.a[i]), float(self.b[i]), self.c, self.d
        return lambda own, total: 2 * a * (own - b) + c * total + d + c * own

    def describe(self):
        return {**super().describe(), "a": self.a.tolist(), "b": self.b.tolist(), "c": self.c, "d": self.d}


class CournotGame(Game):
    """Nash-Cournot: J_i = g_i(x_i) - x_i f(x), g_i = a_i + b_i (x_i - c_i) + d_i x_i^2,
    f = f0 - f1 * sum_j x_j.  dJ_i/dx_i = b_i + 2 d_i x_i - f0 + f1 sum_j x_j + f1 x_i."""

    kind = "cournot"
    quadratic = True

    def __init__(self, a, b, c, d, f0, f1):
        b = np.asarray(b, float)
        N = len(b)
        super().__init__(np.ones(N, int))
        self.a = np.broadcast_to(np.asarray(a, float), (N,)).copy()
        self.b = b
        self.c = np.broadcast_to(np.asarray(c, float), (N,)).copy()
        self.d = np.broadcast_to(np.asarray(d, float), (N,)).copy()
        self.f0, self.f1 = float(f0), float(f1)

    def partials(self, X):
        own = np.diagonal(X)
        return self.b + 2 * self.d * own - self.f0 + self.f1 * X.sum(axis=1) + self.f1 * own

    def jacobian(self, x=None):
        return np.diag(2 * self.d) + self.f1 * (np.ones((self.N, self.N)) + np.eye(self.N))

    def local_parts(self, i: int):
        """As EnergyGame.local_parts: ``partials``' operations in its order, in floats."""
        b, d, f0, f1 = float(self.b[i]), float(self.d[i]), self.f0, self.f1
        return lambda own, total: b + 2 * d * own - f0 + f1 * total + f1 * own

    def describe(self):
        return {**super().describe(), "a": self.a.tolist(), "b": self.b.tolist(), "c": self.c.tolist(),
                "d": self.d.tolist(), "f0": self.f0, "f1": self.f1}


class LinearGame(Game):
    """Pseudo-gradient F(x) = M x + r. Player actions may be vectors (``dims``)."""

    kind = "linear"
    quadratic = True

    def __init__(self, M, r, dims=None):
        M, r = np.asarray(M, float), np.asarray(r, float)
        n = len(r)
        dims = np.ones(n, int) if dims is None else np.asarray(dims, int)
        super().__init__(dims)
        self.M, self.r = M, r
        rank = int(np.linalg.matrix_rank(M))
        if rank < n:  # F(x) = Mx + r = 0 has no solution or a whole affine space of them
            raise ScenarioError("game.M", f"singular (rank {rank} < {n}): the game has no unique Nash "
                                          f"equilibrium (Mx + r = 0 has none or infinitely many); give an "
                                          f"invertible M (a strongly monotone game: M + M^T positive definite)")
        for i in range(self.N):  # J_i's Hessian in x_i: not positive definite, no minimiser, no NE
            sl = slice(self.offsets[i], self.offsets[i + 1])
            lo = float(np.linalg.eigvalsh((M[sl, sl] + M[sl, sl].T) / 2)[0])
            if not lo > 0:
                raise ScenarioError("game.M", f"player {i + 1}'s own block has eigenvalue {lo:.3g} <= 0: its cost "
                                              f"is not strictly convex in its own action, so Mx + r = 0 is not a "
                                              f"Nash equilibrium (the player would move away from it)")

    def partials(self, X):
        # coordinate c is row c of M applied to the estimate of c's owner
        return np.einsum("cn,cn->c", self.M, X[self.owner]) + self.r

    def jacobian(self, x=None):
        return self.M.copy()

    def describe(self):
        return {**super().describe(), "M": self.M.tolist(), "r": self.r.tolist(), "dims": self.dims.tolist()}


class PythonGame(Game):
    """A user's callable ``(i, x) -> dJ_i/dx_i`` at estimate x (i is 1-based, as users write
    it). Scalar actions, or ``dims`` for vector actions (the callable returns n_i values)."""

    kind = "python"

    def __init__(self, gradient, players, dims=None, spec=None):
        dims = np.ones(players, int) if dims is None else np.asarray(dims, int)
        super().__init__(dims)
        self.fn = gradient
        self.spec = spec

    def partials(self, X):
        out = np.empty(self.n)
        for i in range(self.N):  # user code is per player by contract
            out[self.offsets[i]:self.offsets[i + 1]] = self._call(i, X[i])
        return out

    def _call(self, i, x):
        """The user's dJ_i/dx_i at x, as n_i floats; anything else -- an exception, the wrong
        shape, nan or inf at a finite x -- is a UserCodeError naming the player and x."""
        try:
            v = np.asarray(self.fn(i + 1, x), float).reshape(self.dims[i])
        except Exception as exc:  # noqa: BLE001 - user code: any failure is the user's to fix
            raise UserCodeError(self.spec, i + 1, x, f"raised {type(exc).__name__}: {_clip(str(exc))}") from None
        if not np.all(np.isfinite(v)) and np.all(np.abs(x) <= MODERATE):
            raise UserCodeError(self.spec, i + 1, x, f"returned {_clip(str(v.tolist()))}")
        return v

    def local(self, i):
        call = self._call
        return lambda x: call(i, np.asarray(x, float))

    def describe(self):
        return {**super().describe(), "gradient": self.spec}


def _clip(text: str, n: int = 120) -> str:
    text = " ".join(text.split())
    return text if len(text) <= n else text[:n - 3] + "..."


# nan or inf from a user gradient at an estimate no larger than this is the gradient's fault; at
# a larger one it is the run's overflow (it diverged, and says so as divergence)
MODERATE = 1e100


class UserCodeError(ScenarioError):
    """A user gradient (game kind "python") failed. ``where`` is filled in by whoever knows it
    (the NE solver, theory, the simulator's step, a player's step), and the file by the scenario."""

    def __init__(self, spec, player, x, what, where: str = ""):
        self.spec, self.player, self.what, self.where = spec, player, what, where
        self.x = _clip("[" + ", ".join(f"{v:.6g}" for v in np.asarray(x, float).reshape(-1)) + "]", 80)
        super().__init__("game.gradient", self._text())

    def _text(self) -> str:
        return (f"{self.spec} {self.what} for player {self.player} at x = {self.x}"
                + (f" ({self.where})" if self.where else ""))

    def at(self, where: str, source: str | None = None) -> "UserCodeError":
        """The same error, saying where it was called (and prefixed with the scenario file)."""
        e = UserCodeError.__new__(UserCodeError)
        e.spec, e.player, e.what, e.x, e.where = self.spec, self.player, self.what, self.x, where
        fld = f"{source}: game.gradient" if source else self.field
        ScenarioError.__init__(e, fld, e._text())
        return e


def load_callable(spec: str, field: str = "game.gradient"):
    """Import ``package.module:function``, with an error that says what went wrong."""
    if not isinstance(spec, str) or ":" not in spec:
        raise ScenarioError(field, f"expected 'package.module:function', got {spec!r}")
    mod_name, _, attr = spec.partition(":")
    try:
        mod = importlib.import_module(mod_name)
    except Exception as exc:  # noqa: BLE001 - report any import failure as a scenario error
        raise ScenarioError(field, f"cannot import module {mod_name!r}: {exc}") from None
    try:
        fn = getattr(mod, attr)
    except AttributeError:
        raise ScenarioError(field, f"module {mod_name!r} has no attribute {attr!r}") from None
    if not callable(fn):
        raise ScenarioError(field, f"{spec!r} is not callable")
    return fn


# --------------------------------------------------------------------------- NE solver

@dataclass(frozen=True)
class NEResult:
    x: np.ndarray
    residual: float
    iterations: int


def solve_ne(game: Game, x0=None, tol: float = 1e-12, max_iter: int = 200) -> NEResult:
    """Damped Newton on F(x) = 0 (backtracking on ||F||). Raises ConvergenceError with the
    residual when it does not converge; quadratic games converge in one step."""
    with np.errstate(all="ignore"):  # a failure is said once, as a ConvergenceError, not as warnings
        return _solve_ne(game, x0, tol, max_iter)


def _solve_ne(game, x0, tol, max_iter) -> NEResult:
    x = np.zeros(game.n) if x0 is None else np.asarray(x0, float).copy()
    f = game.F(x)
    res = float(np.linalg.norm(f))
    for it in range(1, max_iter + 1):
        if res <= tol * max(1.0, np.linalg.norm(x)):
            return NEResult(x, res, it - 1)
        try:
            dx = np.linalg.solve(game.jacobian(x), -f)
        except np.linalg.LinAlgError:
            dx = np.linalg.lstsq(game.jacobian(x), -f, rcond=None)[0]
        step = 1.0
        while step > 1e-8:
            xn = x + step * dx
            fn = game.F(xn)
            rn = float(np.linalg.norm(fn))
            if np.isfinite(rn) and rn < res * (1 - 1e-4 * step) or rn <= tol:
                break
            step *= 0.5
        else:
            break  # no decrease along the Newton direction
        x, f, res = xn, fn, rn
    if res <= max(tol * max(1.0, np.linalg.norm(x)), 1e-10):
        return NEResult(x, res, max_iter)
    raise ConvergenceError(
        f"NE solver did not converge: ||F(x)|| = {res:.3e} after {max_iter} iterations "
        f"(is the game strongly monotone? try another starting point)")
