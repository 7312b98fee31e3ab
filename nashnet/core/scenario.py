"""Scenario files (TOML, or the same structure as JSON/dict): parse, validate, build the
game, graph, law, initial values, attack schedule and runtime settings.

Every error names the file, the field and what is allowed."""
from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from . import behaviour as behave
from . import schedule as sched
from .attack_kinds import SCHEDULES, register_schedule, schedule_kind
from .dynamics import KINDS, SWITCHINGS, Law, initial_estimates
from .errors import ScenarioError
from .games import GAMES, Game, UserCodeError, build_game, solve_ne
from .graph import Graph

ALLOWED = {
    "": {"name", "description", "game", "graph", "algorithm", "attack", "runtime", "theory"},
    "graph": {"edges", "weights", "kind", "n", "seed", "chords"},
    "algorithm": {"kind", "kappa", "step", "duration", "init_own", "init_others", "init",
                  "attack_gain", "on_loss", "switching"},
    "runtime": {"mode", "detection", "jammer", "rate_hz", "time_scale", "deadline_ms", "staleness_ms",
                "players_per_process"},
    "theory": {"alpha", "beta", "N0", "T0", "eta_star"},
}
MODES = ("lockstep", "realtime")
DETECTIONS = ("carrier", "timeout")

# Size limits: far above every bundled scenario and benchmark, far below what exhausts memory
# or hangs (a scenario is input, and input can be hostile).
MAX_FILE_BYTES = 4 << 20  # a scenario file
MAX_PLAYERS = 1000  # one process each over the network; the simulator's X is N x n
MAX_DIM = 10_000  # n, the whole action profile
MAX_STEPS = 50_000_000
MAX_CELLS = 500_000_000  # steps * N * n: the simulator keeps every step's estimates
MAX_INTERVALS_PER_EDGE = 1_000_000  # attack intervals an edge may have over the run


# ----------------------------------------------------------------------- field helpers

def _table(d, key, where):
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ScenarioError(f"{where}{key}", "expected a table")
    return v


def _check_keys(tbl, allowed_key, where):
    if allowed_key.startswith("game."):
        allowed = GAMES[allowed_key[5:]].fields
    elif allowed_key.startswith("attack."):
        allowed = SCHEDULES[allowed_key[7:]].fields
    else:
        allowed = ALLOWED[allowed_key]
    unknown = sorted(set(tbl) - allowed)
    if unknown:
        name = unknown[0] if str(unknown[0]).isprintable() and len(str(unknown[0])) <= 60 else _short(unknown[0])
        raise ScenarioError(f"{where}{name}", f"unknown field; allowed here: {', '.join(sorted(allowed))}")


def _num(tbl, key, where, default=None, positive=False, nonneg=False, integer=False):
    fld = f"{where}.{key}"
    if key not in tbl:
        if default is None:
            raise ScenarioError(fld, "missing (required)")
        return default
    v = tbl[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v):
        raise ScenarioError(fld, f"expected a finite number, got {_short(v)}")
    if integer and int(v) != v:
        raise ScenarioError(fld, f"expected an integer, got {v!r}")
    if positive and v <= 0:
        raise ScenarioError(fld, f"expected a positive number, got {v!r}")
    if nonneg and v < 0:
        raise ScenarioError(fld, f"expected a number >= 0, got {v!r}")
    return int(v) if integer else float(v)


def _vec(tbl, key, where, length=None, default=None, scalar_ok=False):
    fld = f"{where}.{key}"
    if key not in tbl:
        if default is None:
            raise ScenarioError(fld, "missing (required)")
        return default
    v = tbl[key]
    if scalar_ok and isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [v] * (length if length is not None else 1)
    if not isinstance(v, list) or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in v):
        raise ScenarioError(fld, f"expected a list of numbers{' or a number' if scalar_ok else ''}, got {_short(v)}")
    if not all(_finite(a) for a in v):
        raise ScenarioError(fld, "values must be finite numbers (no nan, inf or integers beyond a float)")
    arr = np.asarray(v, float)
    if length is not None and len(arr) != length:
        raise ScenarioError(fld, f"expected {length} numbers (one per player), got {len(arr)}")
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(fld, "values must be finite")
    return arr


def _finite(v) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        return False


def _short(v) -> str:
    """A value for an error line: never a megabyte of it."""
    r = repr(v) if not isinstance(v, int) or v.bit_length() < 200 else f"an integer of {v.bit_length()} bits"
    return r if len(r) <= 60 else r[:57] + "..."


def _clip(text: str, n: int = 160) -> str:
    text = " ".join(text.split())
    return text if len(text) <= n else text[:n - 3] + "..."


def _numbers(v, fld, what):
    """A (possibly nested) list of finite numbers, else one ScenarioError line."""
    stack = [v]
    while stack:
        x = stack.pop()
        if isinstance(x, list):
            stack.extend(x)
        elif isinstance(x, bool) or not isinstance(x, (int, float)) or not _finite(x):
            raise ScenarioError(fld, f"expected {what} of finite numbers, got {_short(x)}")


def _choice(tbl, key, where, allowed, default):
    v = tbl.get(key, default)
    if not isinstance(v, str) or v not in allowed:
        raise ScenarioError(f"{where}.{key}", f"unknown {_short(v)}; allowed: {', '.join(allowed)}")
    return v


# ----------------------------------------------------------------------- the scenario

@dataclass(frozen=True)
class Runtime:
    mode: str = "lockstep"
    detection: str = "carrier"
    jammer: bool = True
    rate_hz: float = 200.0  # realtime: ticks per second of wall time (one Euler step a tick)
    time_scale: float = 2.0  # realtime: algorithm seconds per wall second, = rate_hz * h
    deadline_ms: float = 200.0  # lockstep + timeout: how long to wait for a step's message
    staleness_ms: float = 50.0  # realtime + timeout: older data counts as lost
    players_per_process: int | None = None  # players a local run hosts per OS process; None: "auto"


@dataclass
class Scenario:
    name: str
    game: Game
    graph: Graph
    law: Law
    duration: float
    X0: np.ndarray
    schedule: "sched.Schedule"
    runtime: Runtime = field(default_factory=Runtime)
    behaviour: "behave.Behaviour" = field(default_factory=lambda: behave.BEHAVIOURS["drop"])
    theory_opts: dict = field(default_factory=dict)
    raw: dict = field(default_factory=dict)
    text: str | None = None
    path: str | None = None
    _x_star: np.ndarray | None = None

    @property
    def N(self) -> int:
        return self.game.N

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.law.h))

    @property
    def x_star(self) -> np.ndarray:
        if self._x_star is None:
            x0 = self.raw.get("game", {}).get("x0")
            try:
                self._x_star = solve_ne(self.game, x0=x0).x
            except UserCodeError as exc:
                raise exc.at("in the NE solver", self.path) from None
        return self._x_star

    def denied(self, steps: int | None = None) -> np.ndarray:
        """(steps, E) bool: edge e's step-k message dropped, in graph.edges order: the schedule's
        denied pairs as the attack behaviour decides them (the jammer's own decision)."""
        steps = self.steps if steps is None else steps
        return behave.denied_mask(self.schedule, self.behaviour, self.law.h, steps, self.edge_index())

    def schedule_digest(self, steps: int | None = None) -> str:
        """Fingerprint of the denied (edge, step) pairs this process built (``digest`` is the
        input's): processes agree on both before they step. A behaviour other than ``drop``
        adds its name (the same input, the same decisions)."""
        d = sched.denied_digest(self.schedule, self.law.h, self.steps if steps is None else steps)
        if self.behaviour.name == "drop":
            return d
        return hashlib.sha256(f"{d}:{self.behaviour.name}".encode()).hexdigest()[:16]

    def edge_index(self) -> list[tuple[int, int]]:
        """1-based (i, j) of every edge, in graph.edges order (the simulator's column order)."""
        return [tuple(e) for e in self.graph.edge_list()]

    def with_changes(self, **algorithm) -> "Scenario":
        """A copy with algorithm fields replaced (e.g. kind='baseline'), re-validated."""
        raw = json.loads(json.dumps(self.raw))
        raw.setdefault("algorithm", {}).update(algorithm)
        return from_dict(raw, source=self.path, text=None)

    def to_json(self) -> str:
        return json.dumps(self.raw, indent=1, sort_keys=True)

    def digest(self) -> str:
        """A short fingerprint of the scenario's content (not its file name or formatting):
        participants started elsewhere check it against the coordinator's."""
        canon = json.dumps(self.raw, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canon.encode()).hexdigest()[:16]


def _build_game(g: dict) -> Game:
    kind = _choice(g, "kind", "game", tuple(GAMES), "energy")
    _check_keys(g, f"game.{kind}", "game.")
    return build_game(kind, g, FIELDS)


def _players(N: int, fld: str) -> int:
    if N > MAX_PLAYERS:
        raise ScenarioError(fld, f"{N} players: at most {MAX_PLAYERS} (one process each over the network)")
    return N


# The field helpers a game kind's ``build(table, f)`` validates with (games.register_game):
# the same checks and one-line errors naming the field as every other table of the file.
FIELDS = SimpleNamespace(vec=_vec, num=_num, numbers=_numbers, players=_players, MAX_DIM=MAX_DIM)


def _build_graph(g: dict, N: int) -> Graph:
    _check_keys(g, "graph", "graph.")
    if "edges" in g:
        _numbers(g["edges"], "graph.edges", "a list of [i, j] pairs")
    if "weights" in g:
        _numbers(g["weights"], "graph.weights", "a list (one positive weight per edge)")
    for key in ("seed", "chords", "n"):
        v = g.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**63):
            raise ScenarioError(f"graph.{key}", f"expected a non-negative integer, got {_short(v)}")
    if not isinstance(g.get("kind", ""), str):
        raise ScenarioError("graph.kind", f"expected a name, got {_short(g['kind'])}")
    if "edges" in g:
        if "kind" in g:
            raise ScenarioError("graph.kind", "give either edges or kind, not both")
        graph = Graph.from_edges(g["edges"], N=N, weights=g.get("weights"))
    elif "kind" in g:
        n = g.get("n", N)
        if n != N:
            raise ScenarioError("graph.n", f"the game has {N} players but graph.n = {n}")
        graph = Graph.family(g["kind"], n, seed=g.get("seed"), chords=g.get("chords", 2))
    else:
        graph = Graph.family("cycle", N)
    if graph.N != N:
        raise ScenarioError("graph.edges", f"the game has {N} players but the graph has {graph.N}")
    return graph


def _attack_edges(a: dict, graph: Graph):
    v = a.get("edges", "all")
    if v == "all":
        return [tuple(e) for e in graph.edge_list()]
    if not isinstance(v, list):
        raise ScenarioError("attack.edges", 'expected "all" or a list of [i, j] edges of the graph')
    have = {tuple(e) for e in graph.edge_list()}
    out = []
    for e in v:
        if not (isinstance(e, list) and len(e) == 2 and tuple(e) in have):
            raise ScenarioError("attack.edges", f"{e!r} is not an edge [i, j] of the graph")
        out.append(tuple(e))
    return out


def _interval_count(period, horizon, h, fld, extra=0.0):
    """A period (scalar or per-edge table) shorter than a step, or one that gives an edge more
    than MAX_INTERVALS_PER_EDGE intervals, is refused before anything is generated."""
    values = list(period.values()) if isinstance(period, dict) else [period]
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v) or v <= 0:
            raise ScenarioError(fld, f"expected a positive number, got {_short(v)}")
        if v < h:
            raise ScenarioError(fld, f"{v:g} is shorter than one step ({h:g}): nothing that short can be "
                                     f"seen; use a period of at least algorithm.step")
        if horizon / v + extra > MAX_INTERVALS_PER_EDGE:
            raise ScenarioError(fld, f"{v:g} gives {horizon / v + extra:.3g} attack intervals per edge over "
                                     f"{horizon:g} s: at most {MAX_INTERVALS_PER_EDGE}; lengthen it")


def _build_schedule(a: dict, graph: Graph, horizon: float, h: float):
    kind = schedule_kind(a.get("kind", "none"))
    _check_keys(a, f"attack.{kind.name}", "attack.")
    run = SimpleNamespace(graph=graph, horizon=horizon, h=h, all_edges=[tuple(e) for e in graph.edge_list()])
    return kind.build(a, run, ATTACK_FIELDS)


def _no_attack(a, run, f):
    return sched.Schedule.none(run.all_edges, run.horizon)


def _intervals(a, run, f):
    iv = a.get("intervals", [])
    if not isinstance(iv, list):
        raise ScenarioError("attack.intervals", "expected a list of {edge = [i, j], start, duration}")
    if len(iv) > MAX_INTERVALS_PER_EDGE:
        raise ScenarioError("attack.intervals", f"{len(iv)} intervals: at most {MAX_INTERVALS_PER_EDGE}")
    return sched.Schedule.from_intervals(iv, run.all_edges, run.horizon)


def _periodic(a, run, f):
    edges = f.edges(a, run.graph)
    f.interval_count(a.get("period"), run.horizon, run.h, "attack.period")
    return sched.periodic(edges, a.get("period"), a.get("duty"), a.get("phase", 0.0), run.horizon)


def _random(a, run, f):
    edges = f.edges(a, run.graph)
    f.interval_count(f.num(a, "Tf", "attack", positive=True), run.horizon, run.h, "attack.Tf",
                     extra=f.num(a, "N0", "attack", positive=True))
    seed = a.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ScenarioError("attack.seed", f"expected a non-negative integer, got {_short(seed)}")
    return sched.random(edges, seed=seed, N0=f.num(a, "N0", "attack", positive=True),
                        Tf=f.num(a, "Tf", "attack", positive=True), T0=f.num(a, "T0", "attack", nonneg=True),
                        Ta=f.num(a, "Ta", "attack"), horizon=run.horizon)


# The field helpers a schedule kind's ``build(table, run, f)`` validates with
# (attack_kinds.register_schedule): ``edges`` is the table's ``edges`` ("all" or [i, j] pairs of
# the graph), ``interval_count`` refuses a period shorter than a step or one with too many intervals.
ATTACK_FIELDS = SimpleNamespace(num=_num, edges=_attack_edges, interval_count=_interval_count)

register_schedule("none", (), _no_attack)
register_schedule("intervals", {"intervals"}, _intervals)
register_schedule("periodic", {"edges", "period", "duty", "phase"}, _periodic)
register_schedule("random", {"seed", "edges", "N0", "Tf", "T0", "Ta"}, _random)


def from_dict(d: dict, source: str | None = None, text: str | None = None) -> Scenario:
    """Build a Scenario from the parsed file structure. ``source`` prefixes error messages."""
    try:
        try:
            return _from_dict(d, source, text)
        except ScenarioError:
            raise
        except (TypeError, ValueError, OverflowError, KeyError, IndexError, AttributeError,
                RecursionError, MemoryError) as exc:  # a case no check foresaw: still one line
            raise ScenarioError("scenario", f"invalid value ({type(exc).__name__}: {_clip(str(exc))}); "
                                            f"check the fields against the README's scenario file") from None
    except ScenarioError as exc:
        if source and not str(exc.field).startswith(str(source)):
            raise ScenarioError(f"{source}: {exc.field}", exc.message) from None
        raise


def _from_dict(d, source, text) -> Scenario:
    if not isinstance(d, dict):
        raise ScenarioError("scenario", "expected a table at the top level")
    _check_keys(d, "", "")
    game = _build_game(_table(d, "game", ""))
    graph = _build_graph(_table(d, "graph", ""), game.N)
    alg = _table(d, "algorithm", "")
    _check_keys(alg, "algorithm", "algorithm.")
    law = Law(kind=_choice(alg, "kind", "algorithm", KINDS, "resilient"),
              kappa=_num(alg, "kappa", "algorithm", 10.0, positive=True),
              h=_num(alg, "step", "algorithm", 0.01, positive=True),
              attack_gain=_num(alg, "attack_gain", "algorithm", 1.0, positive=True),
              on_loss=_choice(alg, "on_loss", "algorithm", ("hold", "zero"), "hold"),
              switching=_choice(alg, "switching", "algorithm", SWITCHINGS, "global"))
    duration = _num(alg, "duration", "algorithm", 60.0, positive=True)
    steps = int(round(duration / law.h))
    if steps > MAX_STEPS:
        raise ScenarioError("algorithm.duration", f"{duration / law.h:.3g} steps is too many (at most "
                                                  f"{MAX_STEPS}); raise algorithm.step or shorten")
    if steps < 1:
        raise ScenarioError("algorithm.duration", f"{duration:g} s at step {law.h:g} is zero steps: "
                                                  f"make it at least one step long")
    if steps * game.N * game.n > MAX_CELLS:
        raise ScenarioError("algorithm.duration", f"{steps} steps x {game.N} players x {game.n} is "
                                                  f"{steps * game.N * game.n:.3g} estimates to keep (at most "
                                                  f"{MAX_CELLS:.0e}); shorten, raise the step or use fewer players")
    for key in ("init_own", "init_others", "init"):
        if key in alg:
            _numbers(alg[key], f"algorithm.{key}", "a list")
    X0 = initial_estimates(game, alg.get("init_own"), alg.get("init_others"), alg.get("init"))
    if not np.all(np.isfinite(X0)):
        raise ScenarioError("algorithm.init", "initial values must be finite")
    attack = _table(d, "attack", "")
    schedule = _build_schedule(attack, graph, duration, law.h)
    behaviour = behave.behaviour(attack.get("behaviour", "drop"))
    rt = _table(d, "runtime", "")
    _check_keys(rt, "runtime", "runtime.")
    # realtime: one Euler step per tick, so giving time_scale (algorithm s per wall s) fixes
    # the tick rate; giving both must agree
    rate_hz = _num(rt, "rate_hz", "runtime", 200.0, positive=True)
    if "time_scale" in rt:
        ts = _num(rt, "time_scale", "runtime", positive=True)
        if "rate_hz" in rt and not math.isclose(ts, rate_hz * law.h, rel_tol=1e-9):
            raise ScenarioError("runtime.time_scale", f"must equal rate_hz * step = {rate_hz * law.h:g} "
                                "(one step a tick); give one of the two")
        rate_hz = ts / law.h
    runtime = Runtime(
        mode=_choice(rt, "mode", "runtime", MODES, "lockstep"),
        detection=_choice(rt, "detection", "runtime", DETECTIONS, "carrier"),
        jammer=bool(rt.get("jammer", True)),
        rate_hz=rate_hz, time_scale=rate_hz * law.h,
        deadline_ms=_num(rt, "deadline_ms", "runtime", 200.0, positive=True),
        staleness_ms=_num(rt, "staleness_ms", "runtime", 50.0, positive=True),
        players_per_process=_per_process(rt))
    if not isinstance(rt.get("jammer", True), bool):
        raise ScenarioError("runtime.jammer", "expected true or false")
    if not runtime.jammer and schedule.intervals:  # the simulator would deny what no network process does
        raise ScenarioError("runtime.jammer", f"false, but the attack schedule denies {len(schedule.intervals)} "
                            "interval(s) and with no jammer nobody carries them out; set attack.kind = \"none\" "
                            "or runtime.jammer = true")
    if not runtime.jammer and type(behaviour) is not behave.Drop:  # as above: nobody would carry it out
        raise ScenarioError("attack.behaviour", f"{behaviour.name!r}, but runtime.jammer = false and with no "
                            "jammer nobody carries it out; remove attack.behaviour or set runtime.jammer = true")
    th = _table(d, "theory", "")
    _check_keys(th, "theory", "theory.")
    for key in ("alpha", "beta", "N0", "T0", "eta_star"):  # what theory() needs of them, checked at load
        if key in th:
            _num(th, key, "theory", positive=key != "T0", nonneg=key == "T0")
    name = d.get("name") or (Path(source).stem if source else "scenario")
    return Scenario(name=str(name), game=game, graph=graph, law=law, duration=duration, X0=X0,
                    schedule=schedule, runtime=runtime, behaviour=behaviour, theory_opts=dict(th), raw=d,
                    text=text, path=str(source) if source else None)


def _per_process(rt) -> int | None:
    """``runtime.players_per_process``: a whole number >= 1, or "auto" (the default: None)."""
    v = rt.get("players_per_process", "auto")
    if v == "auto":
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ScenarioError("runtime.players_per_process", f"expected a whole number >= 1 or \"auto\", got {_short(v)}")
    return v


def load(path) -> Scenario:
    """Load a scenario from a .toml (or .json) file."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ScenarioError(str(p), "file not found") from None
    except OSError as exc:
        raise ScenarioError(str(p), f"cannot read: {exc.strerror}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(str(p), f"larger than {MAX_FILE_BYTES >> 20} MiB: not a scenario file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(str(p), f"not UTF-8 text (byte {exc.start}): save it as UTF-8") from None
    return loads(text, source=str(p), fmt="json" if p.suffix == ".json" else "toml")


def loads(text: str, source: str = "scenario", fmt: str = "toml") -> Scenario:
    """Parse scenario text (TOML or JSON); every failure is one ScenarioError line."""
    p = Path(source)
    try:
        d = json.loads(text) if fmt == "json" else tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError) as exc:  # ValueError: also ints beyond 4300 digits
        raise ScenarioError(str(p), f"not valid {fmt.upper()}: {_clip(str(exc))}") from None
    except RecursionError:
        raise ScenarioError(str(p), "nested too deeply to be a scenario: flatten it") from None
    return from_dict(d, source=str(p) if source != "scenario" else None, text=text)


_BUNDLED_DIR = Path(__file__).resolve().parent.parent / "scenarios"


def bundled_names() -> list[str]:
    """The names of the scenarios shipped with the package (nashnet/scenarios/*.toml), sorted."""
    return sorted(q.stem for q in _BUNDLED_DIR.glob("*.toml"))


def bundled(name: str = "energy") -> Path:
    """Path of a scenario shipped with the package (nashnet/scenarios/NAME.toml)."""
    p = _BUNDLED_DIR / f"{name}.toml"
    if not p.exists():
        raise ScenarioError("scenario", f"no bundled scenario {name!r}; bundled: {', '.join(bundled_names())}")
    return p
