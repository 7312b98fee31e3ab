"""Attack schedules: Definitions 1 and 2, exact measurement, and the step-level mask."""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nashnet.core import schedule as sc
from nashnet.core.errors import ScenarioError
from nashnet.core.schedule import Interval, Schedule

EDGES = [(2, 1), (3, 2), (4, 3), (5, 4), (1, 5), (1, 2)]
FAST = settings(max_examples=40, deadline=None)


# --------------------------------------------------------------------------- brute force
# An independent checker: coverage by point tests on elementary segments, network starts
# as interval starts not covered just before them. No merging code is shared with sc.

def _raw(intervals):
    return [(iv.start, iv.end) if isinstance(iv, Interval) else (iv[0], iv[0] + iv[1]) for iv in intervals]


def _covered(raw, t):
    return any(s <= t < e for s, e in raw)


def _net_starts(raw):
    return np.array(sorted({s for s, _ in raw if not any(s2 < s <= e2 for s2, e2 in raw)}))


def _windows(raw, rng, extra=40):
    pts = sorted({0.0} | {p for iv in raw for p in iv})
    T1 = np.array(pts + list(rng.uniform(0, max(pts) + 1, extra)))
    starts = [s for s, _ in raw]
    T2 = np.array(pts + [s + 1e-10 for s in starts] + list(rng.uniform(0, max(pts) + 2, extra)))
    A, B = np.meshgrid(T1, T2, indexing="ij")
    keep = B > A
    return A[keep], B[keep]


def _brute(raw, T1, T2):
    """N_a and |Xi_a| for each window [T1, T2)."""
    S = _net_starts(raw)
    counts = ((S[None, :] >= T1[:, None]) & (S[None, :] < T2[:, None])).sum(axis=1)
    B = np.array(sorted({p for iv in raw for p in iv}))
    lo, hi = B[:-1], B[1:]
    cov = np.array([_covered(raw, (a + b) / 2) for a, b in zip(lo, hi)], bool)
    lo, hi = lo[cov], hi[cov]
    meas = np.clip(np.minimum(hi[None], T2[:, None]) - np.maximum(lo[None], T1[:, None]), 0, None).sum(axis=1)
    return counts, meas


def _check_defs(raw, N0, Tf, T0, Ta, rng):
    """(Def 1 holds, Def 2 holds) over all boundary windows plus random ones."""
    T1, T2 = _windows(raw, rng)
    n, m = _brute(raw, T1, T2)
    L = T2 - T1
    tol = 1e-9 * (1 + T2)
    return bool(np.all(n <= N0 + L / Tf + tol)), bool(np.all(m <= T0 + L / Ta + tol))


# --------------------------------------------------------------------------- Fig. 1, ties

def test_paper_fig2_example():
    ivs = [(2.0, 3.0), (9.0, 1.0)]
    assert sc.attacked_measure(ivs, 3, 10) == pytest.approx(3.0)  # [3,5) u [9,10)
    assert sc.attack_count(ivs, 3, 10) == 1  # the start at 9 only; [2,5) began before T1
    s = Schedule.from_intervals([{"edge": [2, 1], "start": 2, "duration": 3},
                                 {"edge": [2, 1], "start": 9, "duration": 1}], EDGES, 20)
    assert sc.attacked_measure(s.intervals, 3, 10) == pytest.approx(3.0)
    assert sc.attack_count(s.intervals, 3, 10) == 1


def test_half_open_ties():
    ivs = [(2.0, 3.0)]
    assert sc.attack_count(ivs, 2, 3) == 1  # a start at T1 counts
    assert sc.attack_count(ivs, 0, 2) == 0  # a start at T2 does not
    assert sc.attacked_measure(ivs, 5, 6) == 0.0
    assert sc.attacked_measure(ivs, 0, 100) == pytest.approx(3.0)


def test_union_over_edges_is_network_attack():
    # overlapping and touching intervals on different edges form one network attack
    s = Schedule((Interval((2, 1), 1, 2), Interval((3, 2), 2, 2), Interval((4, 3), 4, 1),
                  Interval((1, 2), 7, 1)), EDGES, 10)
    assert sc.network_intervals(s) == [(1.0, 4.0), (7.0, 1.0)]
    assert sc.attack_count(s.intervals, 0, 10) == 2
    m = sc.measure(s, N0=1, T0=1)
    assert m.network.attacks == 2 and m.network.attacked_time == pytest.approx(5.0)
    assert m.per_edge[(2, 1)].attacks == 1 and m.per_edge[(5, 4)].Tf == math.inf


# --------------------------------------------------------------------------- exact measurement

def test_tightest_Tf_by_hand():
    ivs = [(0, 0.1), (1, 0.1), (1.5, 0.1), (10, 0.1)]
    # N0 = 1: pairs give 1.0, 0.5, 8.5; triples (1.5-0)/2 = 0.75, (10-1)/2; ... min is 0.5
    assert sc.tightest_Tf(ivs, 1) == pytest.approx(0.5)
    assert sc.tightest_Tf(ivs, 4) == math.inf  # never more than N0 = 4 starts
    assert sc.tightest_Tf(ivs, 0.5) == 0.0  # one start alone exceeds N0 < 1
    assert sc.tightest_Tf([], 1) == math.inf


def test_tightest_Ta_by_hand():
    ivs = [(0, 1.0), (2, 1.0)]
    # T0 = 0.5: [0,1): 1/0.5 = 2; [0,3): 3/1.5 = 2; [2,3): 2 -> Ta = 2
    assert sc.tightest_Ta(ivs, 0.5) == pytest.approx(2.0)
    assert sc.tightest_Ta(ivs, 0.0) == pytest.approx(1.0)
    assert sc.tightest_Ta(ivs, 2.0) == math.inf


@FAST
@given(gaps=st.lists(st.floats(0.01, 3), min_size=1, max_size=12),
       durs=st.lists(st.floats(0.01, 2), min_size=12, max_size=12),
       N0=st.sampled_from([1.0, 1.5, 2.0, 3.0]), T0=st.floats(0, 2), seed=st.integers(0, 99))
def test_tightest_bounds_are_tight(gaps, durs, N0, T0, seed):
    t, ivs = 0.0, []
    for g, d in zip(gaps, durs):
        t += g
        ivs.append((t, d))
        t += d
    raw = _raw(ivs)
    rng = np.random.default_rng(seed)
    T1, T2 = _windows(raw, rng)
    n, m = _brute(raw, T1, T2)
    L = T2 - T1
    Tf, Ta = sc.tightest_Tf(ivs, N0), sc.tightest_Ta(ivs, T0)
    tol = 1e-9 * (1 + T2)
    if math.isinf(Tf):
        assert n.max() <= N0
    else:
        assert np.all(n <= N0 + L / Tf + tol)  # holds with the measured value
        assert np.any(n > N0 + L / (Tf * (1 + 1e-6)))  # fails with any larger one
    if math.isinf(Ta):
        assert m.max() <= T0 + 1e-9
    else:
        assert Ta >= 1
        assert np.all(m <= T0 + L / Ta + tol)
        assert np.any(m > T0 + L / (Ta * (1 + 1e-6)))


def _tightest_by_all_windows(ivs, N0, T0):
    """Tf* and Ta* over every window, O(n^2): the reference for the O(n)-a-pass search."""
    S, E = sc._merged(ivs)
    Tf = math.inf
    for k in range(math.floor(N0) + 1, len(S) + 1):
        Tf = min(Tf, float((S[k - 1:] - S[:len(S) - k + 1]).min()) / (k - N0))
    c = np.concatenate([[0.0], np.cumsum(E - S)])
    Ta = math.inf
    for i in range(len(S)):
        for j in range(i, len(S)):
            L = E[j] - S[i]
            m = min(c[j + 1] - c[i], L)
            if m > T0 + 1e-12 * max(1.0, L):
                Ta = min(Ta, float(L / (m - T0)))
    return Tf, Ta


@FAST
@given(gaps=st.lists(st.floats(0, 3), min_size=1, max_size=40),
       durs=st.lists(st.floats(0.001, 2), min_size=40, max_size=40),
       N0=st.sampled_from([0.5, 1.0, 1.5, 2.0, 3.0, 7.0]), T0=st.floats(0, 3), grid=st.booleans())
def test_tightest_bounds_equal_the_minimum_over_all_windows(gaps, durs, N0, T0, grid):
    t, ivs = 0.0, []
    for g, d in zip(gaps, durs):
        if grid:  # ties: many windows with the same ratio
            g, d = round(g, 1), max(round(d, 1), 0.1)
        t += g
        ivs.append((t, d))
        t += d
    Tf, Ta = _tightest_by_all_windows(ivs, N0, T0)
    for got, want in ((sc.tightest_Tf(ivs, N0), Tf), (sc.tightest_Ta(ivs, T0), Ta)):
        assert got == want or got == pytest.approx(want, rel=1e-12, abs=0), (got, want)


def test_tightest_bounds_of_a_long_random_schedule_hold_its_parameters():
    """10^4 attacks: the generator and the search are linear per attack (they were quadratic,
    and a long run's schedule took minutes); the bounds it was made with still hold."""
    s = sc.random(EDGES, 3, N0=2, Tf=0.5, T0=0.2, Ta=3.0, horizon=5000.0)
    spans = [(iv.start, iv.duration) for iv in s.intervals]
    assert len(sc.merge(spans)) > 5000
    assert sc.tightest_Tf(spans, 2) >= 0.5 and sc.tightest_Ta(spans, 0.2) >= 3.0
    first = spans[:300]  # a prefix, by all windows
    Tf, Ta = _tightest_by_all_windows(first, 2, 0.2)
    assert sc.tightest_Tf(first, 2) == pytest.approx(Tf, rel=1e-12) and sc.tightest_Ta(first, 0.2) == pytest.approx(Ta, rel=1e-12)


# --------------------------------------------------------------------------- random schedules

@FAST
@given(seed=st.integers(0, 2**32 - 1), N0=st.floats(1, 3), Tf=st.floats(0.3, 5),
       T0=st.floats(0.05, 2), Ta=st.floats(1.05, 8), horizon=st.floats(5, 40),
       n_att=st.integers(1, len(EDGES)))
def test_random_satisfies_definitions_everywhere(seed, N0, Tf, T0, Ta, horizon, n_att):
    attacked = EDGES[:n_att]
    s = sc.random(EDGES, seed, N0, Tf, T0, Ta, horizon, attacked=attacked)
    assert {iv.edge for iv in s.intervals} <= set(attacked)
    rng = np.random.default_rng(seed % 1000)
    if not s.intervals:
        return
    raw = _raw(s.intervals)
    assert _check_defs(raw, N0, Tf, T0, Ta, rng) == (True, True)  # network (union)
    for e in attacked:
        on_e = _raw(s.on_edge(e))
        if on_e:
            assert _check_defs(on_e, N0, Tf, T0, Ta, rng) == (True, True)  # per edge
    m = sc.measure(s, N0, T0)
    assert m.Tf >= Tf and m.Ta >= Ta
    # an edge's attacks are a subsequence of the network's: its bounds are at least as loose
    assert all(b.Tf >= m.Tf * (1 - 1e-12) and b.Ta >= m.Ta * (1 - 1e-12) for b in m.per_edge.values())


def test_random_uses_the_budget_and_is_seeded():
    N0, Tf, T0, Ta, H = 1, 2.0, 0.5, 3.0, 60
    a = sc.random(EDGES, 7, N0, Tf, T0, Ta, H)
    assert a == sc.random(EDGES, 7, N0, Tf, T0, Ta, H)
    assert a != sc.random(EDGES, 8, N0, Tf, T0, Ta, H)
    m = sc.measure(a, N0, T0)
    assert m.network.attacks >= 0.5 * (N0 + H / Tf)  # reasonably frequent, not a token few
    assert m.Tf < 1.5 * Tf and m.Ta < 2 * Ta  # close to the allowed bounds
    assert len({iv.edge for iv in a.intervals}) == len(EDGES)  # various channels
    assert max(iv.duration for iv in a.intervals) <= T0 * Ta / (Ta - 1)


@pytest.mark.parametrize("kw, field", [
    (dict(N0=0), "attack.N0"), (dict(N0=0.5), "attack.N0"), (dict(Tf=0), "attack.Tf"),
    (dict(T0=-1), "attack.T0"), (dict(T0=0), "attack.T0"), (dict(Ta=1), "attack.Ta"),
    (dict(Ta="x"), "attack.Ta"), (dict(horizon=0), "algorithm.duration"),
    (dict(min_duration=10), "attack.min_duration"), (dict(attacked=[(1, 3)]), "attack.edges"),
])
def test_random_rejects_bad_parameters(kw, field):
    args = dict(N0=1, Tf=2, T0=0.5, Ta=3, horizon=10) | kw
    extra = {k: args.pop(k) for k in ("min_duration", "attacked") if k in args}
    with pytest.raises(ScenarioError) as exc:
        sc.random(EDGES, 0, args["N0"], args["Tf"], args["T0"], args["Ta"], args["horizon"], **extra)
    assert exc.value.field == field
    assert field.split(".")[-1] in str(exc.value)


# --------------------------------------------------------------------------- explicit, periodic

def test_from_intervals_validation():
    ok = {"edge": [2, 1], "start": 0, "duration": 1}
    cases = [
        ([ok, {"edge": [1, 3], "start": 0, "duration": 1}], "attack.intervals[1].edge", "not an edge"),
        ([{"edge": [2, 1], "start": 0, "duration": 0}], "attack.intervals[0].duration", "> 0"),
        ([{"edge": [2, 1], "start": -1, "duration": 1}], "attack.intervals[0].start", ">= 0"),
        ([{"edge": [2, 1], "start": 0, "lenght": 1}], "attack.intervals[0]", "lenght"),
        ([ok, {"edge": [2, 1], "start": 0.5, "duration": 1}], "attack.intervals", "overlap"),
    ]
    for items, field, words in cases:
        with pytest.raises(ScenarioError) as exc:
            Schedule.from_intervals(items, EDGES, 10)
        assert exc.value.field == field and words in exc.value.message


def test_touching_intervals_merge_on_one_edge():
    s = Schedule.from_intervals([{"edge": [2, 1], "start": 0.1, "duration": 0.2},
                                 {"edge": [2, 1], "start": 0.3, "duration": 0.1}], EDGES, 10)
    assert len(s.intervals) == 1  # 0.1 + 0.2 != 0.3 in floats, still touching
    assert s.intervals[0].end == pytest.approx(0.4)


def test_periodic_scalar_and_per_edge():
    s = sc.periodic(EDGES, 2.0, 0.25, 0.5, 10)
    assert [iv.start for iv in s.on_edge((2, 1))] == [0.5, 2.5, 4.5, 6.5, 8.5]
    assert all(iv.duration == 0.5 for iv in s.intervals)
    s2 = sc.periodic(EDGES, {(2, 1): 4.0, (1, 2): 1.0}, 0.5, {(2, 1): 0.0, (1, 2): 3.0}, 6,
                     attacked=[(2, 1), (1, 2)])
    assert [(iv.start, iv.duration) for iv in s2.on_edge((2, 1))] == [(0.0, 2.0), (4.0, 2.0)]
    assert [iv.start for iv in s2.on_edge((1, 2))] == [3.0, 4.0, 5.0]
    assert s2.on_edge((3, 2)) == []
    with pytest.raises(ScenarioError, match="attack.period"):
        sc.periodic(EDGES, {(2, 1): 4.0}, 0.5, 0, 6, attacked=[(2, 1), (1, 2)])
    with pytest.raises(ScenarioError, match=r"attack.duty.*\(0, 1\)"):
        sc.periodic(EDGES, 1.0, 1.0, 0, 6)


def test_round_trip_to_dict():
    s = sc.random(EDGES, 3, 1, 2, 0.5, 3, 30)
    d = json.loads(json.dumps(s.to_dict()))
    assert Schedule.from_dict(d) == s
    assert set(d) == {"edges", "horizon", "intervals"}
    assert set(d["intervals"][0]) == {"edge", "start", "duration"}
    m = sc.measure(Schedule.none(EDGES, 5), 1, 0.5).to_dict()
    assert m["Tf"] is None and m["Ta"] is None and json.dumps(m)


# --------------------------------------------------------------------------- step level

def test_denied_steps_round_off():
    s = Schedule.from_intervals([{"edge": [2, 1], "start": 1.0, "duration": 1.0},
                                 {"edge": [3, 2], "start": 0.3, "duration": 0.3}], EDGES, 10)
    D = sc.denied_steps(s, 0.01, 300)
    col = np.flatnonzero(D[:, 0])
    assert col[0] == 100 and col[-1] == 199  # 1.0/0.01 is step 100 exactly; 2.0 is not denied
    D = sc.denied_steps(s, 0.1, 10)
    assert np.flatnonzero(D[:, 1]).tolist() == [3, 4, 5]  # 0.3/0.1 = 2.9999999999999996
    assert sc.denied_at(s, 0.1, 3) == {(3, 2)} and sc.denied_at(s, 0.1, 6) == frozenset()


@FAST
@given(h=st.sampled_from([0.01, 0.001, 0.05, 0.1, 1 / 3, 0.2]),
       grid=st.lists(st.tuples(st.integers(0, 300), st.integers(1, 40), st.integers(0, 5)), max_size=8))
def test_denied_steps_on_grid_points(h, grid):
    # intervals starting and ending on step instants (as floats): exactly steps m..m+n-1
    items, want = [], np.zeros((400, len(EDGES)), bool)
    for m, n, e in grid:
        items.append({"edge": list(EDGES[e]), "start": m * h, "duration": n * h})
        want[m:m + n, e] = True
    try:
        s = Schedule.from_intervals(items, EDGES, 400 * h)
    except ScenarioError:  # overlapping draws on one edge
        return
    assert np.array_equal(sc.denied_steps(s, h, 400), want)


@FAST
@given(seed=st.integers(0, 10**6), h=st.sampled_from([0.01, 0.03, 0.1, 0.007]))
def test_denied_steps_agrees_with_naive_and_denied_at(seed, h):
    s = sc.random(EDGES, seed, 1.5, 0.7, 0.4, 2.0, 10)
    steps = int(12 / h)
    D = sc.denied_steps(s, h, steps)
    t = np.arange(steps) * h
    for c, e in enumerate(s.edges):
        naive = np.zeros(steps, bool)
        near = np.zeros(steps, bool)
        for iv in s.on_edge(e):
            naive |= (iv.start <= t) & (t < iv.end)
            near |= (np.abs(t - iv.start) < 1e-7 * h) | (np.abs(t - iv.end) < 1e-7 * h)
        assert np.array_equal(D[~near, c], naive[~near])
    for k in range(-2, steps + 5):
        want = {e for c, e in enumerate(s.edges) if k < steps and k >= 0 and D[k, c]}
        if 0 <= k < steps:
            assert sc.denied_at(s, h, k) == want
    assert sc.denied_at(s, h, -1) == frozenset()


def test_denied_steps_edge_index_orders_columns():
    s = Schedule.from_intervals([{"edge": [1, 2], "start": 0, "duration": 0.05}], EDGES, 1)
    D = sc.denied_steps(s, 0.01, 10, edge_index={(1, 2): 0, (2, 1): 1})
    assert D.shape == (10, 2) and D[:5, 0].all() and not D[:, 1].any()
    with pytest.raises(ScenarioError):
        sc.denied_steps(s, 0.01, 10, edge_index=[(2, 1)])


def test_events_and_denied_sets():
    s = Schedule((Interval((2, 1), 0, 1), Interval((3, 2), 1, 1), Interval((2, 1), 1.5, 1)), EDGES, 5)
    ev = sc.events(s)
    assert [x[0] for x in ev] == sorted(x[0] for x in ev)
    assert ev[1:3] == [(1.0, (2, 1), False), (1.0, (3, 2), True)]  # off before on at a tie
    # at t = 1 one edge hands over to the other: no empty or joint set in between
    assert sc.denied_sets(s) == {frozenset({(2, 1)}), frozenset({(3, 2)}), frozenset({(2, 1), (3, 2)})}
