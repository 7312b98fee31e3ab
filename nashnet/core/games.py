"""Games: partial gradients of every player at its own estimate vector, the pseudo-gradient
F and its Jacobian, and the Nash equilibrium solver.

Conventions. Players are 0-based here (1-based only at the edges). Player i owns the
coordinates ``owner == i`` of the action profile x in R^n, n = sum of n_i (n_i = 1 for scalar
games). ``partials(X)`` takes X of shape (N, n) -- row i is player i's estimate x^i -- and
returns the n-vector whose coordinate c is dJ_{owner[c]}/dx_c evaluated at X[owner[c]]: the
stacked bold-F of the paper, evaluated for all players at once with no Python loop.
"""
from __future__ import annotations

import ast
import importlib
import inspect
import textwrap
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from .errors import ConvergenceError, ScenarioError

# X.sum(axis) is this with two wrappers around it (the same bits): the simulators call it each step
_add_reduce = np.add.reduce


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

    def batched(self):
        """``X (B, N, n) -> (B, n)``: ``partials`` for every batch member with the same
        arithmetic (the loss map's batched simulator), or None where the game has no such form."""
        return None

    def describe(self) -> dict:
        return {"kind": self.kind, "players": self.N, "n": self.n}


class AggregativeGame(Game):
    """A game with scalar actions whose partial dJ_i/dx_i depends on player i's estimate only
    through its own action and the sum of all actions: written ONCE, as ``gradient(p, own,
    total)`` with numpy broadcasting (p: the game, whose per-player parameters are vectors of
    length N, or one player's parameters as floats). The simulator's ``partials``, the batched
    form and a networked player's float form (``local_parts``) are all this one function, given
    arrays of shape (N,), (B, N) or floats; ``check_forms`` confirms they agree to the bit.

    Subclasses set ``VECTORS`` (names of per-player parameters) and ``SCALARS`` (shared ones)
    as attributes of the instance, and define the static method ``gradient``."""

    VECTORS: tuple[str, ...] = ()
    SCALARS: tuple[str, ...] = ()

    @staticmethod
    def gradient(p, own, total):  # pragma: no cover - abstract
        raise NotImplementedError

    def partials(self, X):
        return self.gradient(self, X.diagonal(), _add_reduce(X, 1))

    def batched(self):
        g = self.gradient
        return lambda X: g(self, X.diagonal(0, 1, 2), _add_reduce(X, 2))

    def player(self, i: int) -> SimpleNamespace:
        """Player i's parameters as Python floats."""
        return SimpleNamespace(**{k: float(getattr(self, k)[i]) for k in self.VECTORS},
                               **{k: float(getattr(self, k)) for k in self.SCALARS})

    def local_parts(self, i: int):
        """``gradient`` on player i's parameters, in floats: the same operations in the same
        order as ``partials``, so the same bits as the simulator, without numpy's scalar types.
        A networked player calls it every step, so where ``gradient`` is one ``return`` of an
        expression it is compiled with player i's parameters in place (``_specialise``): one
        call, no attribute look-ups; otherwise it is ``gradient`` itself on the floats."""
        g, p = self.gradient, self.player(i)
        fast = _specialise(g, vars(p))
        return fast if fast is not None else (lambda own, total: g(p, own, total))

    def jacobian(self, x=None):
        if not self.quadratic:
            return super().jacobian(x)
        # an affine F: its columns are F(e_c) - F(0), exactly up to rounding
        f0 = self.F(np.zeros(self.n))
        return np.stack([self.F(np.eye(self.n)[c]) - f0 for c in range(self.n)], axis=1)

    def describe(self):
        return {**super().describe(), **{k: getattr(self, k).tolist() for k in self.VECTORS},
                **{k: getattr(self, k) for k in self.SCALARS}}


def _specialise(gradient, params: dict):
    """``lambda own, total: <gradient's return expression>`` with every ``p.name`` read from a
    closure cell holding that parameter's float (the same operations in the same order, so the
    same bits; the cost of a hand-written closure), or None when ``gradient`` is not a single
    ``return`` of an expression or reads ``p`` otherwise. The source is parsed once per
    gradient; each player is one call of the compiled factory."""
    names = tuple(sorted(params))
    key = (gradient, names)
    if key not in _FACTORIES:
        _FACTORIES[key] = _factory(gradient, names)
    make = _FACTORIES[key]
    return None if make is None else make(*(float(params[k]) for k in names))


_FACTORIES: dict = {}


def _factory(gradient, names):
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(gradient)))
    except (OSError, TypeError, SyntaxError):
        return None
    fn = tree.body[0] if tree.body else None
    if not isinstance(fn, ast.FunctionDef) or len(fn.args.args) != 3:
        return None
    body = [b for b in fn.body if not (isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant))]  # docstring
    if len(body) != 1 or not isinstance(body[0], ast.Return) or body[0].value is None:
        return None
    pname, own, total = (a.arg for a in fn.args.args)
    cell = {k: f"_p_{k}" for k in names}

    class Bind(ast.NodeTransformer):
        def visit_Attribute(self, node):
            if isinstance(node.value, ast.Name) and node.value.id == pname and node.attr in cell:
                return ast.copy_location(ast.Name(cell[node.attr], ast.Load()), node)
            return self.generic_visit(node)

    expr = Bind().visit(body[0].value)
    if any(isinstance(n, ast.Name) and n.id == pname for n in ast.walk(expr)):
        return None
    args = lambda *a: ast.arguments(posonlyargs=[], args=[ast.arg(x) for x in a], kwonlyargs=[],  # noqa: E731
                                    kw_defaults=[], defaults=[])
    make = ast.Module([ast.FunctionDef("make", args(*cell.values()),
                                       [ast.Return(ast.Lambda(args(own, total), expr))], [], None)], [])
    env = dict(gradient.__globals__)
    exec(compile(ast.fix_missing_locations(make), f"<{gradient.__qualname__} specialised>", "exec"), env)  # noqa: S102
    return env["make"]


class EnergyGame(AggregativeGame):
    """HVAC energy game: J_i = a_i (x_i - b_i)^2 + (c * sum_j x_j + d) x_i."""

    kind = "energy"
    quadratic = True
    VECTORS, SCALARS = ("a", "b"), ("c", "d")

    def __init__(self, a, b, c, d):
        a, b = np.asarray(a, float), np.asarray(b, float)
        super().__init__(np.ones(len(a), int))
        self.a, self.b, self.c, self.d = a, b, float(c), float(d)

    @staticmethod
    def gradient(p, own, total):
        return 2 * p.a * (own - p.b) + p.c * total + p.d + p.c * own

    def jacobian(self, x=None):
        return np.diag(2 * self.a) + self.c * (np.ones((self.N, self.N)) + np.eye(self.N))


class CournotGame(AggregativeGame):
    """Nash-Cournot: J_i = g_i(x_i) - x_i f(x), g_i = a_i + b_i (x_i - c_i) + d_i x_i^2,
    f = f0 - f1 * sum_j x_j.  dJ_i/dx_i = b_i + 2 d_i x_i - f0 + f1 sum_j x_j + f1 x_i."""

    kind = "cournot"
    quadratic = True
    VECTORS, SCALARS = ("a", "b", "c", "d"), ("f0", "f1")

    def __init__(self, a, b, c, d, f0, f1):
        b = np.asarray(b, float)
        N = len(b)
        super().__init__(np.ones(N, int))
        self.a = np.broadcast_to(np.asarray(a, float), (N,)).copy()
        self.b = b
        self.c = np.broadcast_to(np.asarray(c, float), (N,)).copy()
        self.d = np.broadcast_to(np.asarray(d, float), (N,)).copy()
        self.f0, self.f1 = float(f0), float(f1)

    @staticmethod
    def gradient(p, own, total):
        return p.b + 2 * p.d * own - p.f0 + p.f1 * total + p.f1 * own

    def jacobian(self, x=None):
        return np.diag(2 * self.d) + self.f1 * (np.ones((self.N, self.N)) + np.eye(self.N))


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

    def batched(self):
        M, r, owner = self.M, self.r, self.owner
        return lambda X: np.einsum("cn,bcn->bc", M, X[:, owner]) + r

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


# ----------------------------------------------------------------------- the game registry

@dataclass(frozen=True)
class GameKind:
    """One kind of game as a scenario names it: ``[game] kind = name``. ``fields``: the keys
    its table may have besides ``kind`` (any other is a one-line error listing these);
    ``build(table, f)``: the game from its table, validating each field with the scenario's
    helpers ``f`` (``f.vec``, ``f.num``, ``f.players``, ``f.numbers``, ``f.MAX_DIM``), whose
    errors name the field."""

    name: str
    fields: frozenset
    build: object


GAMES: dict[str, GameKind] = {}


def register_game(name: str, fields, build) -> GameKind:
    """Make ``[game] kind = name`` known to scenario files. A kind is one module: a Game class
    (an ``AggregativeGame`` writes its gradient once) plus this call. Every game built from a
    scenario has its forms checked against each other (``check_forms``)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"a game kind is a name like 'energy', got {name!r}")
    if name in GAMES:
        raise ValueError(f"game kind {name!r} is already registered")
    kind = GAMES[name] = GameKind(name, frozenset(fields) | {"kind"}, build)
    return kind


def unregister_game(name: str) -> None:
    """Forget a kind (tests that register one clean up with this)."""
    GAMES.pop(name)


def build_game(kind: str, table: dict, f) -> Game:
    game = GAMES[kind].build(table, f)
    check_forms(game)
    return game


def check_forms(game: Game, seed: int = 5) -> None:
    """The batched and per-player forms of the gradient against ``partials``, to the bit, on
    random estimates: ValueError naming the kind and the form if one differs (a bug in the
    game's code, not in the scenario)."""
    batched = game.batched()
    parts = [game.local_parts(i) for i in range(game.N)] if np.all(game.dims == 1) else []
    if batched is None and all(p is None for p in parts):
        return  # one form only (a python game's user code): nothing to compare, nothing called
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(2, game.N, game.n)) * 10.0 ** rng.uniform(-2, 2, size=(2, game.N, game.n))
    want = np.stack([game.partials(X[0]), game.partials(X[1])])
    if batched is not None and np.asarray(batched(X), float).tobytes() != want.tobytes():
        raise ValueError(f"game kind {game.kind!r}: its batched gradient differs from partials")
    for i, p in enumerate(parts):
        if p is not None and p(float(X[0, i, i]), float(X[0, i].sum())) != want[0, i]:
            raise ValueError(f"game kind {game.kind!r}: local_parts({i}) differs from partials")


def _build_energy(g, f):
    b = f.vec(g, "b", "game")
    N = f.players(len(b), "game.b")
    if N < 2:
        raise ScenarioError("game.b", "need at least 2 players")
    a = f.vec(g, "a", "game", length=N, scalar_ok=True, default=np.ones(N))
    if np.any(a <= 0):
        raise ScenarioError("game.a", "a_i must be > 0 (strict convexity)")
    c = f.num(g, "c", "game", positive=True)
    return EnergyGame(a, b, c, f.num(g, "d", "game"))


def _build_cournot(g, f):
    b = f.vec(g, "b", "game")
    N = f.players(len(b), "game.b")
    vec = lambda k: f.vec(g, k, "game", length=N, scalar_ok=True, default=np.zeros(N))  # noqa: E731
    d = vec("d")
    f1 = f.num(g, "f1", "game", positive=True)
    if np.any(2 * d + 2 * f1 <= 0):
        raise ScenarioError("game.d", "need 2 d_i + 2 f1 > 0 for strict convexity")
    return CournotGame(vec("a"), b, vec("c"), d, f.num(g, "f0", "game"), f1)


def _build_linear(g, f):
    f.numbers(g.get("M"), "game.M", "a square matrix")
    if isinstance(g.get("M"), list) and len(g["M"]) > f.MAX_DIM:
        raise ScenarioError("game.M", f"{len(g['M'])} rows: at most {f.MAX_DIM} (the whole action profile)")
    try:
        M = np.asarray(g.get("M"), float)
    except (TypeError, ValueError):
        raise ScenarioError("game.M", "expected a square matrix (list of rows of numbers)") from None
    if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] < 2:
        raise ScenarioError("game.M", "expected a square matrix of size n >= 2 (list of rows)")
    r = f.vec(g, "r", "game", length=M.shape[0])
    dims = g.get("dims")
    if dims is not None:
        dims = f.vec(g, "dims", "game").astype(int)
        if dims.sum() != M.shape[0] or np.any(dims < 1) or len(dims) < 2:
            raise ScenarioError("game.dims", f"expected >= 2 positive integers summing to n = {M.shape[0]}")
    return LinearGame(M, r, dims)


def _build_python(g, f):
    fn = load_callable(g.get("gradient"), "game.gradient")
    players = f.num(g, "players", "game", integer=True)
    if players < 2:
        raise ScenarioError("game.players", "need at least 2 players")
    f.players(players, "game.players")
    dims = g.get("dims")
    if dims is not None:
        dims = f.vec(g, "dims", "game", length=players).astype(int)
    game = PythonGame(fn, players, dims, spec=g["gradient"])
    try:
        out = game.F(np.zeros(game.n))
    except Exception as exc:  # noqa: BLE001 - surface user-code errors as scenario errors
        raise ScenarioError("game.gradient", f"calling {g['gradient']} failed: {exc!r}") from None
    if out.shape != (game.n,) or not np.all(np.isfinite(out)):
        raise ScenarioError("game.gradient", "must return dJ_i/dx_i (n_i finite numbers) for (i, x)")
    return game


register_game("energy", {"a", "b", "c", "d"}, _build_energy)
register_game("cournot", {"a", "b", "c", "d", "f0", "f1", "players"}, _build_cournot)
register_game("linear", {"M", "r", "dims"}, _build_linear)
register_game("python", {"gradient", "players", "dims", "x0"}, _build_python)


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
