"""nashnet.core.exact: the period map equals the simulator over many periods, its spectral radius
decides convergence, and -ln(rho)/P is the rate a long simulation of the same cell decays at."""
import math

import numpy as np
import pytest

import nashnet
from nashnet.core import exact
from nashnet.core.dynamics import simulate_arrays
from nashnet.reproduce import exactmap, metrics
from nashnet.reproduce.experiments import variant

from conftest import energy_dict

LAWS = [{"kind": "resilient", "switching": "global"}, {"kind": "resilient", "switching": "local"},
        {"kind": "baseline", "on_loss": "hold"}, {"kind": "baseline", "on_loss": "zero"}, {"kind": "pavel"}]


def _period(E, P, on, spared=()):
    per = np.zeros((P, E), bool)
    per[:on] = True
    per[:on, list(spared)] = False
    return per


@pytest.mark.parametrize("alg", LAWS, ids=lambda a: "-".join(a.values()))
@pytest.mark.parametrize("game", ["energy", "cournot"])
def test_period_map_equals_the_simulator_over_many_periods(alg, game):
    sc = nashnet.bundled_scenario("energy" if game == "energy" else "motivating")
    sc = variant(sc, algorithm=alg)
    E = len(sc.graph.edges)
    # a per-edge pattern: two edges spared, a second phase with one more edge down
    per = _period(E, 37, 20, spared=(0, 2))
    per[25:30, 1] = True
    pm = exact.period_map(sc.game, sc.graph, sc.law, per, sc.x_star)
    reps = 12
    ref = simulate_arrays(sc.game, sc.graph, sc.law, np.tile(per, (reps, 1)), sc.X0, sc.x_star)
    loop = exact.Loop(sc.game, sc.graph, sc.law)
    z = loop.state(sc.X0)
    for _ in range(reps):
        z = pm.M @ z + pm.m
    X = loop.estimates(z)
    assert np.abs(X - ref.final).max() <= 1e-11 * np.abs(ref.final).max()
    # the period product's spectral radius from the log-scale product is that of M itself
    assert pm.rho == pytest.approx(np.abs(np.linalg.eigvals(pm.M)).max(), rel=1e-8)


def test_the_ne_is_the_limit_of_resilient_and_hold_and_not_of_zero():
    sc = nashnet.bundled_scenario("lossmap")
    per = _period(len(sc.graph.edges), 200, 100)
    for alg, at_ne in [(LAWS[0], True), (LAWS[2], True), (LAWS[3], False), (LAWS[4], True)]:
        pm = exact.period_map(sc.game, sc.graph, variant(sc, algorithm=alg).law, per, sc.x_star)
        assert pm.converges
        lo, hi = pm.orbit_error
        assert (hi < 1e-12) if at_ne else (lo > 1e-3)


CELLS = [(200, 100), (50, 15), (300, 270)]  # (steps per period, denied steps), h = 0.01


@pytest.mark.parametrize("P,on", CELLS)
@pytest.mark.parametrize("alg", [LAWS[0], LAWS[2]], ids=["resilient", "hold"])
def test_exact_rate_is_the_rate_a_long_simulation_decays_at(P, on, alg):
    sc = variant(nashnet.bundled_scenario("lossmap"), algorithm=alg)
    per = _period(len(sc.graph.edges), P, on)
    pm = exact.period_map(sc.game, sc.graph, sc.law, per, sc.x_star)
    assert pm.converges and pm.exact_rate > 0
    reps = math.ceil(min(30 / pm.exact_rate, 300) / (P * sc.law.h))  # down to round-off, whole periods
    ref = simulate_arrays(sc.game, sc.graph, sc.law, np.tile(per, (reps, 1)), sc.X0, sc.x_star)
    fitted = metrics.decay_rate(ref.t, ref.error)
    assert fitted == pytest.approx(pm.exact_rate, rel=0.02)
    assert ref.error[-1] < 1e-4 * ref.error[0]  # and it does decay


def test_rho_above_one_is_a_growing_error():
    # kappa = 400 with h = 0.01: the Euler step of the normal law is unstable
    d = energy_dict(duration=6.0)
    d["algorithm"].update(kappa=400.0)
    sc = nashnet.scenario_from_dict(d)
    per = _period(len(sc.graph.edges), 20, 10)
    pm = exact.period_map(sc.game, sc.graph, sc.law, per, sc.x_star)
    assert not pm.converges and pm.rho > 1 and pm.exact_rate < 0 and pm.fixed is None
    ref = simulate_arrays(sc.game, sc.graph, sc.law, np.tile(per, (30, 1)), sc.X0, sc.x_star)
    assert ref.error[-1] > 1e6 * ref.error[0]
    assert metrics.decay_rate(ref.t, ref.error) == pytest.approx(pm.exact_rate, rel=0.05)


def test_blackout_is_marginal_and_flagged():
    sc = nashnet.bundled_scenario("lossmap")
    pm = exact.period_map(sc.game, sc.graph, sc.law, _period(len(sc.graph.edges), 10, 10), sc.x_star)
    assert pm.marginal and not pm.converges
    mask = np.tile(np.r_[np.ones(10, bool)], 8)[:, None]
    assert "blackout" in exactmap.cells(mask[None, :, 0], [0.1], 0.01)[0][2]


def test_a_mask_that_does_not_repeat_is_refused():
    mask = np.zeros((100, 1), bool)
    mask[::13] = True
    with pytest.raises(ValueError, match="not periodic with 10 steps"):
        exact.step_period(mask, 10)
    assert exact.step_period(mask, 13).shape == (13, 1)


def test_a_game_without_an_affine_gradient_is_refused():
    sc = nashnet.bundled_scenario("nonquadratic")
    with pytest.raises(ValueError, match="affine pseudo-gradient"):
        exact.period_map(sc.game, sc.graph, sc.law, np.zeros((5, len(sc.graph.edges)), bool))


@pytest.mark.parametrize("alg", LAWS, ids=lambda a: "-".join(a.values()))
def test_period_map_of_a_linear_game_with_a_vector_action(alg):
    from nashnet.core.dynamics import Law
    from nashnet.core.games import LinearGame, solve_ne
    from nashnet.core.graph import Graph

    rng = np.random.default_rng(3)
    n = 4
    Q = rng.normal(size=(n, n))
    game = LinearGame(3 * np.eye(n) + 0.3 * (Q - Q.T) + 0.2 * Q, rng.normal(size=n), dims=[2, 1, 1])
    graph = Graph.from_edges([[2, 1], [3, 2], [1, 3], [1, 2]])
    law = Law(kind=alg["kind"], kappa=5.0, h=0.02, on_loss=alg.get("on_loss", "hold"),
              switching=alg.get("switching", "global"))
    x_star = solve_ne(game).x
    X0 = rng.normal(size=(3, n))
    per = _period(len(graph.edges), 15, 6, spared=(1,))
    pm = exact.period_map(game, graph, law, per, x_star)
    ref = simulate_arrays(game, graph, law, np.tile(per, (10, 1)), X0, x_star)
    loop = exact.Loop(game, graph, law)
    z = loop.state(X0)
    for _ in range(10):
        z = pm.M @ z + pm.m
    assert np.abs(loop.estimates(z) - ref.final).max() <= 1e-11 * max(1.0, np.abs(ref.final).max())


def test_rho_below_one_iff_the_error_decays_across_the_boundary():
    # kappa = 380: the normal law's Euler step is unstable, the held estimates steady it. hold
    # crosses rho = 1 between 14 and 17 denied steps of 20: both sides, and the simulator agrees
    from nashnet.reproduce import batch

    sc = variant(nashnet.bundled_scenario("lossmap"), algorithm={"kind": "baseline", "on_loss": "hold",
                                                                 "kappa": 380.0})
    E, P, reps = len(sc.graph.edges), 20, 1500  # 300 s
    ons = [6, 14, 17, 19]
    pms = [exact.period_map(sc.game, sc.graph, sc.law, _period(E, P, on)) for on in ons]
    assert [pm.converges for pm in pms] == [False, False, True, True]  # the boundary is inside
    den = np.stack([np.tile(_period(E, P, on), (reps, 1)) for on in ons])
    with np.errstate(over="ignore", invalid="ignore"):
        _, err = batch.simulate_batch(sc.game, sc.graph, sc.law, den, sc.X0, sc.x_star, curve=True)
    for pm, e in zip(pms, err):
        mid = len(e) // 3  # past the transient, whole periods apart
        later = e[-1] if np.isfinite(e[-1]) else np.inf
        assert (later < e[mid]) == pm.converges
        if pm.converges:  # and at the exact rate
            t = np.arange(len(e)) * sc.law.h
            assert metrics.decay_rate(t, e) == pytest.approx(pm.exact_rate, rel=0.05)
