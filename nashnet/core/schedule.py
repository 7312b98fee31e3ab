"""DoS attack schedules (Section III-B of the paper).

A schedule gives, per channel (edge), a set of half-open denial intervals
[start, start + duration) in algorithm time. Edges are 1-based (i, j) pairs: i receives
from j. This module builds schedules (explicit, periodic, random within Definitions 1
and 2), turns them into the step-level denial mask that the simulator and the jammer
share, and measures the tightest frequency/duration bounds a schedule satisfies.

Conventions for measurement (all windows half-open, [T1, T2)):
  * an *attack* is a maximal interval of the union of the given intervals; touching
    intervals ([a, b) and [b, c)) are one attack, since no instant separates them;
  * N_a(T1, T2) counts attack *starts* in [T1, T2): a start at T1 counts, one at T2 does
    not, and an attack already running at T1 does not (Fig. 1: N_a(3, 10) = 1);
  * |Xi_a(T1, T2)| is the Lebesgue measure of the union within [T1, T2).
The network-level attack sequence is the union over all edges (the paper's
|Xi_a| = |U_(i,j) Xi_a^(i,j)|).
"""
from __future__ import annotations

import hashlib
import math
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np

from .errors import ScenarioError

Edge = tuple[int, int]

_STEP_TOL = 1e-9   # in units of steps: start/h = 99.99999999999999 still means step 100
_TOUCH_TOL = 1e-9  # relative: ends that meet up to round-off (0.1 + 0.2 vs 0.3) touch
_MARGIN = 1e-9     # relative safety margin that keeps generated schedules strictly inside the bounds


# --------------------------------------------------------------------------- validation

def _num(value, field_name, *, gt=None, ge=None, allow_inf=False) -> float:
    """A finite float obeying the bound, or a ScenarioError that says what is allowed."""
    allowed = f"a number > {gt}" if gt is not None else f"a number >= {ge}" if ge is not None else "a number"
    if isinstance(value, bool):
        raise ScenarioError(field_name, f"must be {allowed}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(field_name, f"must be {allowed}, got {value!r}") from None
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ScenarioError(field_name, f"must be {allowed} (finite), got {value!r}")
    if (gt is not None and not v > gt) or (ge is not None and not v >= ge):
        raise ScenarioError(field_name, f"must be {allowed}, got {value!r}")
    return v


def _edge(value, field_name) -> Edge:
    try:
        i, j = value
        if isinstance(i, bool) or isinstance(j, bool) or int(i) != i or int(j) != j:
            raise TypeError
        i, j = int(i), int(j)
    except (TypeError, ValueError):
        raise ScenarioError(field_name, f"an edge is a pair [i, j] of player numbers, got {value!r}") from None
    if i < 1 or j < 1 or i == j:
        raise ScenarioError(field_name, f"an edge [i, j] needs distinct player numbers >= 1, got {value!r}")
    return (i, j)


def _edges(edges, field_name="graph.edges") -> tuple[Edge, ...]:
    """Edge list from 1-based pairs, or from any object with ``edge_list()`` (a Graph)."""
    if hasattr(edges, "edge_list"):
        edges = edges.edge_list()
    out = tuple(_edge(e, field_name) for e in edges)
    if len(set(out)) != len(out):
        raise ScenarioError(field_name, "duplicate edge in the list")
    return out


def _subset(attacked, edges, field_name="attack.edges") -> tuple[Edge, ...]:
    """The attacked edges: all of them (None or "all") or a list of graph edges."""
    if attacked is None or (isinstance(attacked, str) and attacked == "all"):
        return edges
    out = _edges(attacked, field_name)
    known = set(edges)
    for e in out:
        if e not in known:
            raise ScenarioError(field_name, f"[{e[0]}, {e[1]}] is not an edge of the graph; "
                                f"edges are {[list(x) for x in edges]}")
    if not out:
        raise ScenarioError(field_name, "expected at least one edge (or \"all\")")
    return out


# --------------------------------------------------------------------------- schedule

@dataclass(frozen=True)
class Interval:
    """Edge (i, j) (1-based, i receives from j) is denied during [start, start + duration)."""

    edge: Edge
    start: float
    duration: float

    @property
    def end(self) -> float:
        return self.start + self.duration

    def to_dict(self) -> dict:
        return {"edge": list(self.edge), "start": self.start, "duration": self.duration}


@dataclass(frozen=True)
class Schedule:
    """Intervals sorted by (start, edge); on one edge they never overlap, and touching ones
    are merged at construction (overlap is an error). ``horizon`` is the run's duration."""

    intervals: tuple[Interval, ...]
    edges: tuple[Edge, ...]
    horizon: float
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        edges = _edges(self.edges)
        horizon = _num(self.horizon, "algorithm.duration", gt=0)
        known = set(edges)
        by_edge: dict[Edge, list[Interval]] = {}
        for iv in self.intervals:
            if isinstance(iv, Interval):  # accept [i, j] edges and ints from hand-made intervals
                iv = Interval(_edge(iv.edge, "attack.intervals.edge"), float(iv.start), float(iv.duration))
            _check_interval(iv, known, "attack.intervals")
            by_edge.setdefault(iv.edge, []).append(iv)
        merged = []
        for e, ivs in by_edge.items():
            ivs.sort(key=lambda v: v.start)
            cur = ivs[0]
            for nxt in ivs[1:]:
                tol = _TOUCH_TOL * max(1.0, abs(cur.end))
                if nxt.start < cur.end - tol:
                    raise ScenarioError(
                        "attack.intervals",
                        f"intervals on edge [{e[0]}, {e[1]}] overlap: [{cur.start:g}, {cur.end:g}) and "
                        f"[{nxt.start:g}, {nxt.end:g}); give non-overlapping intervals "
                        f"(touching ones are merged)")
                if nxt.start <= cur.end + tol:  # touching: one attack, no instant separates them
                    cur = Interval(e, cur.start, max(cur.end, nxt.end) - cur.start)
                else:
                    merged.append(cur)
                    cur = nxt
            merged.append(cur)
        merged.sort(key=lambda v: (v.start, v.edge))
        object.__setattr__(self, "intervals", tuple(merged))
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "horizon", horizon)

    # --- constructors -------------------------------------------------------------------
    @classmethod
    def none(cls, edges, horizon) -> "Schedule":
        return cls((), _edges(edges), horizon)

    @classmethod
    def from_intervals(cls, items, edges, horizon) -> "Schedule":
        """From ``[{"edge": [i, j], "start": s, "duration": d}, ...]`` (the JSON/TOML form)."""
        edges = _edges(edges)
        known = set(edges)
        out = []
        for k, item in enumerate(items or ()):
            where = f"attack.intervals[{k}]"
            if not isinstance(item, Mapping):
                raise ScenarioError(where, f"expected a table {{edge = [i, j], start, duration}}, got {item!r}")
            extra = set(item) - {"edge", "start", "duration"}
            missing = {"edge", "start", "duration"} - set(item)
            if extra or missing:
                what = f"unknown key(s) {sorted(extra)}" if extra else f"missing key(s) {sorted(missing)}"
                raise ScenarioError(where, f"{what}; an interval has exactly: edge, start, duration")
            iv = Interval(_edge(item["edge"], f"{where}.edge"),
                          _num(item["start"], f"{where}.start", ge=0),
                          _num(item["duration"], f"{where}.duration", gt=0))
            _check_interval(iv, known, where)
            out.append(iv)
        return cls(tuple(out), edges, horizon)

    @classmethod
    def from_dict(cls, d: Mapping) -> "Schedule":
        """Inverse of ``to_dict``."""
        for key in ("edges", "horizon"):
            if key not in d:
                raise ScenarioError(f"schedule.{key}", "missing; a schedule has edges, horizon, intervals")
        return cls.from_intervals(d.get("intervals", []), d["edges"], d["horizon"])

    def to_dict(self) -> dict:
        return {"edges": [list(e) for e in self.edges], "horizon": self.horizon,
                "intervals": [iv.to_dict() for iv in self.intervals]}

    def on_edge(self, edge) -> list[Interval]:
        edge = tuple(edge)
        return [iv for iv in self.intervals if iv.edge == edge]


def _check_interval(iv: Interval, known: set, where: str) -> None:
    if not isinstance(iv, Interval):
        raise ScenarioError(where, f"expected Interval objects, got {iv!r}")
    if iv.edge not in known:
        raise ScenarioError(f"{where}.edge" if "[" in where else where,
                            f"[{iv.edge[0]}, {iv.edge[1]}] is not an edge of the graph; "
                            f"edges are {[list(e) for e in sorted(known)]}")
    if not (math.isfinite(iv.start) and iv.start >= 0):
        raise ScenarioError(f"{where}.start", f"must be a finite number >= 0, got {iv.start!r}")
    if not (math.isfinite(iv.duration) and iv.duration > 0):
        raise ScenarioError(f"{where}.duration", f"must be a finite number > 0, got {iv.duration!r}")


def _per_edge(value, attacked, field_name, **bound) -> dict[Edge, float]:
    """A scalar for every attacked edge, or a dict {(i, j): value} naming each of them."""
    if isinstance(value, Mapping):
        got = {_edge(k, field_name): v for k, v in value.items()}
        for e in got:
            if e not in attacked:
                raise ScenarioError(field_name, f"[{e[0]}, {e[1]}] is not an attacked edge")
        for e in attacked:
            if e not in got:
                raise ScenarioError(field_name, f"no value for attacked edge [{e[0]}, {e[1]}]; "
                                    "give a number for all edges or one per attacked edge")
        return {e: _num(got[e], f"{field_name}[{e[0]}, {e[1]}]", **bound) for e in attacked}
    v = _num(value, field_name, **bound)
    return {e: v for e in attacked}


def periodic(edges, period, duty, phase, horizon, attacked=None) -> Schedule:
    """Each attacked edge is denied during [phase + m*period, phase + m*period + duty*period)
    for m = 0, 1, ... while the start is before ``horizon``. ``period``, ``duty`` (in (0, 1))
    and ``phase`` may be scalars or dicts {(i, j): value}."""
    edges = _edges(edges)
    horizon = _num(horizon, "algorithm.duration", gt=0)
    attacked = _subset(attacked, edges)
    P = _per_edge(period, attacked, "attack.period", gt=0)
    D = _per_edge(duty, attacked, "attack.duty", gt=0)
    for e, v in D.items():
        if v >= 1:  # duty 1 is a permanent cut, not an on/off pattern: Definition 2 fails
            raise ScenarioError(f"attack.duty[{e[0]}, {e[1]}]", f"must lie in (0, 1), got {v!r}")
    Ph = _per_edge(phase, attacked, "attack.phase", ge=0)
    out = []
    for e in attacked:
        m = 0
        while (s := Ph[e] + m * P[e]) < horizon:  # multiply, do not accumulate: no drift
            out.append(Interval(e, s, D[e] * P[e]))
            m += 1
    return Schedule(tuple(out), edges, horizon)


def _check_definitions(N0, Tf, T0, Ta) -> tuple[float, float, float, float]:
    N0 = _num(N0, "attack.N0", gt=0)
    Tf = _num(Tf, "attack.Tf", gt=0)
    T0 = _num(T0, "attack.T0", ge=0)
    Ta = _num(Ta, "attack.Ta", gt=1)
    return N0, Tf, T0, Ta


def random(edges, seed, N0, Tf, T0, Ta, horizon, *, attacked=None, min_duration=None,
           min_gap=None, mean_gap=None) -> Schedule:
    """A seeded random schedule that satisfies Definition 1 (N_a <= N0 + (T2-T1)/Tf) and
    Definition 2 (|Xi_a| <= T0 + (T2-T1)/Ta) for every window, network-wide and per edge.

    Network-level attacks are generated one after another. Each start is the earliest
    instant both bounds allow (closed forms over the windows that begin at earlier starts)
    plus an exponential gap of mean ``mean_gap`` (default Tf/4); each duration is drawn from
    [max(min_duration, d_max/2), d_max], d_max the longest the duration bound allows. No
    attack exceeds T0*Ta/(Ta-1) (the window that is the attack itself). Each attack denies a
    random non-empty subset of the ``attacked`` edges (default all); per-edge sequences are
    subsequences of the network one, so they obey the bounds too. ``min_duration`` and
    ``min_gap`` (quiet time between network attacks) default to a fifth of that cap.
    """
    edges = _edges(edges)
    horizon = _num(horizon, "algorithm.duration", gt=0)
    attacked = _subset(attacked, edges)
    N0, Tf, T0, Ta = _check_definitions(N0, Tf, T0, Ta)
    if N0 < 1:
        raise ScenarioError("attack.N0", f"must be >= 1 for a random schedule: with N0 = {N0:g} < 1 "
                            "Definition 1 admits no attack at all (a short window around one start)")
    if T0 <= 0:
        raise ScenarioError("attack.T0", "must be > 0 for a random schedule: with T0 = 0 Definition 2 "
                            "admits no attack at all (the window that is the attack itself)")
    cap = T0 * Ta / (Ta - 1)
    dmin = 0.2 * cap if min_duration is None else _num(min_duration, "attack.min_duration", gt=0)
    if dmin > cap:
        raise ScenarioError("attack.min_duration", f"must be <= T0*Ta/(Ta-1) = {cap:g}, the longest "
                            "attack Definition 2 allows")
    gmin = 0.2 * cap if min_gap is None else _num(min_gap, "attack.min_gap", gt=0)
    gmean = 0.25 * Tf if mean_gap is None else _num(mean_gap, "attack.mean_gap", ge=0)
    try:
        rng = np.random.default_rng(seed)
    except (TypeError, ValueError):
        raise ScenarioError("attack.seed", f"must be a non-negative integer, got {seed!r}") from None

    # Each bound's worst window over the earlier starts, kept as a running extreme so that an
    # attack costs O(1), not a pass over all earlier ones (a long run has 10^5 of them). With
    # C_i the attacked time before attack i and C all of it, window [S_i, s) holds M - i + 1
    # starts and C - C_i + (the new one's) attacked time.
    S: list[float] = []  # network attack starts
    Dur: list[float] = []  # and durations
    hi_f = hi_d = -math.inf  # max over i of S_i - Tf i, and of S_i - Ta C_i
    lo_r = math.inf  # min over i of C_i - S_i / Ta
    C = 0.0
    quiet_until = 0.0
    while True:
        M = len(S)
        # Definition 1 over windows [S[i], s_new + 0): M - i + 1 <= N0 + (s_new - S[i]) / Tf
        by_freq = hi_f + Tf * (M + 1 - N0) if M else 0.0
        # Definition 2 over windows [S[i], s_new + d): C - C_i + d <= T0 + (s_new + d - S[i]) / Ta,
        # solved for the first s_new that leaves room for d = dmin
        by_dur = hi_d + Ta * (C + dmin * (1 - 1 / Ta) - T0) if M else 0.0
        lo = max(quiet_until, by_freq, by_dur)
        s = lo * (1 + _MARGIN) + _MARGIN + (rng.exponential(gmean) if gmean > 0 else 0.0)
        if s >= horizon:
            break
        room = (T0 + s / Ta - C + lo_r) / (1 - 1 / Ta)
        dmax = min(cap, room if M else cap) * (1 - _MARGIN)
        d = rng.uniform(min(max(dmin, 0.5 * dmax), dmax), dmax)
        d = min(d, horizon - s)  # nothing after the run matters; shrinking keeps the bounds
        hi_f, hi_d, lo_r = max(hi_f, s - Tf * M), max(hi_d, s - Ta * C), min(lo_r, C - s / Ta)
        S.append(s)
        Dur.append(d)
        C += d
        quiet_until = s + d + gmin

    out = []
    for s, d in zip(S, Dur):
        pick = rng.choice(len(attacked), size=int(rng.integers(1, len(attacked) + 1)), replace=False)
        out.extend(Interval(attacked[p], s, d) for p in sorted(pick))
    sched = Schedule(tuple(out), edges, horizon)
    spans = [(iv.start, iv.duration) for iv in sched.intervals]
    if tightest_Tf(spans, N0) < Tf or tightest_Ta(spans, T0) < Ta:  # cheap guard on the contract
        raise RuntimeError("internal error: random schedule violates its own bounds")
    return sched


# --------------------------------------------------------------------------- step level

def _step_range(start: float, end: float, h: float) -> tuple[int, int]:
    """Steps k with start <= k*h < end, as [k0, k1), robust to round-off in start/h."""
    return math.ceil(start / h - _STEP_TOL), math.ceil(end / h - _STEP_TOL)


def _columns(schedule: Schedule, edge_index) -> dict[Edge, int]:
    if edge_index is None:
        edge_index = schedule.edges
    if isinstance(edge_index, Mapping):
        cols = {tuple(int(v) for v in e): int(c) for e, c in edge_index.items()}
    else:
        cols = {tuple(int(v) for v in e): c for c, e in enumerate(edge_index)}
    for iv in schedule.intervals:
        if iv.edge not in cols:
            raise ScenarioError("attack.edges", f"edge [{iv.edge[0]}, {iv.edge[1]}] is attacked but has "
                                "no column in edge_index")
    return cols


def denied_steps(schedule: Schedule, h: float, steps: int, edge_index=None) -> np.ndarray:
    """Boolean (steps, E): [k, e] is True iff t_k = k*h lies in one of edge e's intervals
    (start <= k*h < start + duration). THE definition of "denied at step k".

    ``edge_index`` orders the columns: a sequence of 1-based edges, or a dict
    {edge: column}; default ``schedule.edges``."""
    h = _num(h, "algorithm.step", gt=0)
    if isinstance(steps, bool) or int(steps) != steps or steps < 0:
        raise ScenarioError("steps", f"must be an integer >= 0, got {steps!r}")
    steps = int(steps)
    cols = _columns(schedule, edge_index)
    out = np.zeros((int(steps), max(cols.values(), default=-1) + 1), bool)
    for iv in schedule.intervals:
        k0, k1 = _step_range(iv.start, iv.end, h)
        out[max(k0, 0):max(min(k1, steps), 0), cols[iv.edge]] = True
    return out


def _segments(schedule: Schedule, h: float):
    """Sorted step boundaries b and the denied set on [b[m], b[m+1]) (cached per h)."""
    key = ("segments", h)
    if key not in schedule._cache:
        changes: dict[int, list[tuple[Edge, int]]] = {}
        for iv in schedule.intervals:
            k0, k1 = _step_range(iv.start, iv.end, h)
            if k1 > k0:  # an interval between two steps denies nothing
                changes.setdefault(k0, []).append((iv.edge, 1))
                changes.setdefault(k1, []).append((iv.edge, -1))
        active: dict[Edge, int] = {}
        bounds, sets = [], []
        for k in sorted(changes):
            for e, d in changes[k]:  # counts: step ranges of one edge may touch
                active[e] = active.get(e, 0) + d
            bounds.append(k)
            sets.append(frozenset(e for e, c in active.items() if c > 0))
        schedule._cache[key] = (bounds, sets)
    return schedule._cache[key]


def denied_at(schedule: Schedule, h: float, k: int) -> frozenset:
    """Edges denied at step k; same semantics as ``denied_steps``, O(log M) per call."""
    bounds, sets = _segments(schedule, float(h))
    m = bisect_right(bounds, k) - 1
    return sets[m] if m >= 0 else frozenset()


def denied_digest(schedule: Schedule, h: float, steps: int) -> str:
    """A short fingerprint of the denied (edge, step) pairs for 0 <= k < steps, as the step
    definition above gives them: the built schedule, not the input it came from (a random
    schedule is numpy's stream, which numpy does not promise across versions). Equal digests,
    equal pairs; the form hashed is the steps where the denied set changes and the set there."""
    key = ("digest", float(h), int(steps))
    if key not in schedule._cache:
        bounds, sets = _segments(schedule, float(h))
        m = bisect_right(bounds, 0) - 1
        last = sets[m] if m >= 0 else frozenset()
        canon = [f"0:{sorted(last)}"] if last else []
        for b, s in zip(bounds, sets):
            if 0 < b < steps and s != last:
                canon.append(f"{b}:{sorted(s)}")
                last = s
        schedule._cache[key] = hashlib.sha256(";".join(canon).encode()).hexdigest()[:16]
    return schedule._cache[key]


def events(schedule: Schedule) -> list[tuple[float, Edge, bool]]:
    """(t, edge, on) for every interval start (on) and end (off), sorted by time; at equal
    times offs come first, since a half-open interval no longer covers its end."""
    ev = [(iv.start, iv.edge, True) for iv in schedule.intervals]
    ev += [(iv.end, iv.edge, False) for iv in schedule.intervals]
    return sorted(ev, key=lambda x: (x[0], x[2], x[1]))


def denied_sets(schedule: Schedule) -> set[frozenset]:
    """Every distinct non-empty set of simultaneously denied edges (continuous time; events
    at the same instant are applied together, so no spurious set appears between them)."""
    out, active, ev = set(), set(), events(schedule)
    for n, (t, e, on) in enumerate(ev):
        (active.add if on else active.discard)(e)
        if active and (n + 1 == len(ev) or ev[n + 1][0] != t):
            out.add(frozenset(active))
    return out


# --------------------------------------------------------------------------- measurement

def _merged(intervals: Iterable) -> tuple[np.ndarray, np.ndarray]:
    """Starts and ends of the maximal intervals of the union. Items are Interval objects
    or (start, duration) pairs."""
    spans = sorted((iv.start, iv.end) if isinstance(iv, Interval) else (float(iv[0]), float(iv[0]) + float(iv[1]))
                   for iv in intervals)
    S, E = [], []
    for s, e in spans:
        if S and s <= E[-1] + _TOUCH_TOL * max(1.0, abs(E[-1])):
            E[-1] = max(E[-1], e)
        else:
            S.append(s)
            E.append(e)
    return np.array(S), np.array(E)


def merge(intervals: Iterable) -> list[tuple[float, float]]:
    """Maximal attacks of the union as (start, duration) pairs."""
    S, E = _merged(intervals)
    return list(zip(S.tolist(), (E - S).tolist()))


def network_intervals(schedule: Schedule) -> list[tuple[float, float]]:
    """Network-level attacks: maximal intervals during which at least one edge is denied."""
    return merge(schedule.intervals)


def attack_count(intervals, T1: float, T2: float) -> int:
    """N_a(T1, T2): attacks that start in [T1, T2)."""
    S, _ = _merged(intervals)
    return int(np.count_nonzero((S >= T1) & (S < T2)))


def attacked_measure(intervals, T1: float, T2: float) -> float:
    """|Xi_a(T1, T2)|: time within [T1, T2) under attack (0 for an empty window)."""
    S, E = _merged(intervals)
    return float(np.clip(np.minimum(E, T2) - np.maximum(S, T1), 0.0, None).sum())


def tightest_Tf(intervals, N0: float) -> float:
    """The largest Tf with N_a(T1, T2) <= N0 + (T2 - T1)/Tf for every window.

    A window holding the k consecutive starts s_i..s_j is shortest as [s_i, s_j + 0), so
    Tf* = min over k > N0 of (s_j - s_i)/(k - N0); the bound holds with Tf* (the infimum is
    approached, not exceeded) and fails for any larger Tf. inf when no window can hold more
    than N0 starts; 0 when N0 < 1 and there is an attack (no Tf works).

    The minimum over all O(n^2) windows is found in O(n) per round by Dinkelbach's method
    (_min_ratio), so that a long run's hundreds of thousands of attacks take milliseconds."""
    N0 = _num(N0, "attack.N0", gt=0)
    S, _ = _merged(intervals)
    K = math.floor(N0) + 1  # the fewest starts a window must hold to count
    if K > len(S):
        return math.inf
    idx = np.arange(len(S), dtype=float)
    # ratio (S[j] - S[i]) / (j - i + 1 - N0) over i <= j - (K - 1)
    return _min_ratio(S, idx + (1 - N0), S, idx, K - 1,
                      lambda i, j: float(S[j] - S[i]) / (j - i + 1 - N0), lambda i, j: True)


def tightest_Ta(intervals, T0: float) -> float:
    """The largest Ta with |Xi_a(T1, T2)| <= T0 + (T2 - T1)/Ta for every window.

    Moving T1 back to the start of the attack it lies in (or forward out of a gap), and T2
    likewise to an attack end, only raises measure/length, so the worst windows are
    [s_i, e_j): Ta* = min over i <= j with m_ij > T0 of (e_j - s_i)/(m_ij - T0), attained
    with equality. inf when no window holds more than T0 of attack (up to round-off).
    Always >= 1, since no window holds more attack than its length. O(n) per round of
    Dinkelbach's method, as tightest_Tf."""
    T0 = _num(T0, "attack.T0", ge=0)
    S, E = _merged(intervals)
    if not len(S):
        return math.inf
    c = np.concatenate([[0.0], np.cumsum(E - S)])  # c[j+1] - c[i] = attacked time of i..j

    def over(i, j):  # m == T0 up to round-off never binds
        L = E[j] - S[i]
        return min(c[j + 1] - c[i], L) > T0 + 1e-12 * max(1.0, L)

    def ratio(i, j):
        L = E[j] - S[i]
        return float(L / (min(c[j + 1] - c[i], L) - T0))  # round-off in the sums must not beat L

    # ratio (E[j] - S[i]) / ((c[j+1] - T0) - c[i]) over i <= j
    return _min_ratio(E, c[1:] - T0, S, c[:-1], 0, ratio, over)


def _min_ratio(a, b, p, q, gap: int, ratio, admissible) -> float:
    """min over i <= j - gap of (a[j] - p[i]) / (b[j] - q[i]), over the pairs whose denominator
    is positive and that ``admissible(i, j)`` accepts, by Dinkelbach's method: for the best
    ratio r so far, the pair that minimises (a[j] - p[i]) - r (b[j] - q[i]) is found in one
    pass (a running max of p - r q), and if its ratio is below r it becomes the next r. The
    ratios fall strictly, so it ends, at the minimum, in a handful of passes; inf if no pair is
    admissible. ``ratio(i, j)`` is the caller's own formula, so the value is the caller's bits.

    Starting point: the widest window (i = 0, j = last); where round-off makes it not count,
    the best of the tightest ones (j = i + gap). A pair of denominator <= 0 never has a ratio
    below a positive r, so no pass picks one."""
    n = len(a)
    if admissible(0, n - 1) and b[n - 1] - q[0] > 0:
        best = ratio(0, n - 1)
    else:
        ok = [i for i in np.flatnonzero(b[gap:] - q[:n - gap] > 0).tolist() if admissible(i, i + gap)]
        if not ok:
            return math.inf
        best = min(ratio(i, i + gap) for i in ok)
    for _ in range(10_000):  # never reached: each pass lowers r to another pair's ratio
        r = best
        run = np.maximum.accumulate(p - r * q)  # run[t] = max over i <= t of p[i] - r q[i]
        val = (a[gap:] - r * b[gap:]) - run[:n - gap]  # over j = gap..n-1, i <= j - gap
        j = int(np.argmin(val)) + gap
        if not val[j - gap] < 0:
            break
        i = int(np.argmax(p[:j - gap + 1] - r * q[:j - gap + 1]))
        if not (admissible(i, j) and b[j] - q[i] > 0):
            break
        cand = ratio(i, j)
        if not cand < r:
            break
        best = cand
    return best


@dataclass(frozen=True)
class Bounds:
    """Tightest Tf/Ta of one attack sequence, with its number of attacks and attacked time."""

    Tf: float
    Ta: float
    attacks: int
    attacked_time: float

    def to_dict(self) -> dict:
        return {"Tf": _finite_or_none(self.Tf), "Ta": _finite_or_none(self.Ta),
                "attacks": self.attacks, "attacked_time": self.attacked_time}


@dataclass(frozen=True)
class Measurement:
    """``measure``'s result: network-level bounds and per-edge bounds. In ``to_dict`` an
    infinite Tf/Ta (the bound never binds) is written as null."""

    N0: float
    T0: float
    network: Bounds
    per_edge: dict

    @property
    def Tf(self) -> float:
        return self.network.Tf

    @property
    def Ta(self) -> float:
        return self.network.Ta

    def to_dict(self) -> dict:
        return {"N0": self.N0, "T0": self.T0, **self.network.to_dict(),
                "per_edge": [{"edge": list(e), **b.to_dict()} for e, b in self.per_edge.items()]}


def _finite_or_none(v: float):
    return v if math.isfinite(v) else None


def _bounds(spans, N0, T0) -> Bounds:
    S, E = _merged(spans)
    return Bounds(tightest_Tf(spans, N0), tightest_Ta(spans, T0), len(S), float((E - S).sum()))


def measure(schedule: Schedule, N0: float, T0: float) -> Measurement:
    """Tightest Tf, Ta for the network (union over edges, merged) and for every edge."""
    N0 = _num(N0, "attack.N0", gt=0)
    T0 = _num(T0, "attack.T0", ge=0)
    per_edge = {e: _bounds(schedule.on_edge(e), N0, T0) for e in schedule.edges}
    return Measurement(N0, T0, _bounds(schedule.intervals, N0, T0), per_edge)
