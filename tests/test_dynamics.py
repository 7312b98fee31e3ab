import numpy as np
import pytest

import nashnet
from nashnet.core.dynamics import Law, PlayerRule, initial_estimates, relative_error, simulate_arrays
from nashnet.core.games import EnergyGame, solve_ne
from nashnet.core.graph import Graph

PAPER = [[2, 1], [3, 2], [4, 3], [5, 4], [1, 5], [1, 2]]


def setup(kind="resilient", on_loss="hold", switching="global"):
    game = EnergyGame([1] * 5, [10, 15, 20, 25, 30], 0.1, 10)
    graph = Graph.from_edges(PAPER)
    law = Law(kind=kind, kappa=10, h=0.01, on_loss=on_loss, switching=switching)
    X0 = initial_estimates(game, [-2, -4, -6, -8, -10], [15, 10, 5, 0])
    return game, graph, law, X0, solve_ne(game).x


def test_initial_values_follow_the_paper():
    game, *_ , X0, _ = setup()
    assert X0[0].tolist() == [-2, 15, 10, 5, 0]
    assert X0[2].tolist() == [15, 10, -6, 5, 0]  # others in increasing j, skipping i


def per_player(game, graph, law, denied, X0):
    """The networked semantics: each player steps with only its own rule, what arrived and
    the announced network attack state (some edge denied at step k)."""
    rules = [PlayerRule.build(game, graph, law, i, X0[i]) for i in range(game.N)]
    col = {tuple(e): c for c, e in enumerate(graph.edges.tolist())}
    X = X0.copy()
    for d in denied:
        Xn = np.empty_like(X)
        for i, r in enumerate(rules):
            up = np.array([not d[col[(i, j)]] for j in r.senders])
            Xn[i] = r.step(X[i], X[r.senders], up, bool(d.any()))
        X = Xn
    return X


@pytest.mark.parametrize("kind,on_loss,switching", [("resilient", "hold", "global"), ("resilient", "hold", "local"),
                                                    ("baseline", "hold", "global"), ("baseline", "zero", "global")])
def test_vectorised_simulator_equals_per_player_updates(kind, on_loss, switching):
    game, graph, law, X0, xs = setup(kind, on_loss, switching)
    rng = np.random.default_rng(7)
    denied = rng.random((400, len(graph.edges))) < 0.3
    sim = simulate_arrays(game, graph, law, denied, X0, xs)
    ref = per_player(game, graph, law, denied, X0)
    assert np.allclose(sim.final, ref, rtol=1e-12, atol=1e-12)


def test_one_step_by_hand_normal_and_attack_law():
    """The local switch: only player 1, whose in-edge is denied, uses the attack law (the
    global switch is checked against an independent reimplementation in test_switching.py)."""
    game, graph, law, X0, xs = setup(switching="local")
    denied = np.zeros((1, 6), bool)
    col = {tuple(e): c for c, e in enumerate((graph.edges + 1).tolist())}
    denied[0, col[(1, 5)]] = True  # player 1 loses its channel from 5
    X1 = simulate_arrays(game, graph, law, denied, X0, xs).final
    g = game.partials(X0)
    # player 1: attack law over the remaining in-edge from 2, gain 1
    e1 = (X0[1] - X0[0])
    e1[0] -= g[0]
    assert np.allclose(X1[0], X0[0] + 0.01 * e1)
    # player 3: normal law, kappa * omega_3 * (x^2 - x^3)
    e3 = 10 * (1 / 6) * (X0[1] - X0[2])
    e3[2] -= g[2]
    assert np.allclose(X1[2], X0[2] + 0.01 * e3)


def test_energy_converges_without_attack_and_under_its_schedule():
    sc = nashnet.bundled_scenario("energy")
    res = nashnet.simulate(sc, compare_baseline=True)
    assert res.denied_pairs > 0
    assert res.time_to_tol is not None and res.relative_error < 1e-6
    calm = nashnet.scenario_from_dict({**sc.raw, "attack": {"kind": "none"}})
    r0 = nashnet.simulate(calm)
    assert r0.denied_pairs == 0 and r0.time_to_tol is not None
    # the baseline that is fed zeros for denied data does not reach the NE under this schedule
    assert res.baseline["zero"].relative_error > 1e-2
    assert set(res.baseline) == {"hold", "zero"}


def test_error_curve_and_samples_are_consistent():
    sc = nashnet.bundled_scenario("energy")
    res = nashnet.simulate(sc, max_samples=100)
    assert len(res.error) == res.steps + 1
    t, S = res.trajectory
    assert len(t) <= 101 and S.shape[1:] == (5, 5)
    assert np.allclose(S[-1], res.sim.final)
    assert np.isclose(res.error[0], relative_error(sc.X0, sc.x_star))
    below = np.flatnonzero(res.error < 1e-6)
    assert np.isclose(res.time_to_tol, below[0] * sc.law.h)


@pytest.mark.parametrize("N", [5, 12, 100])
def test_energy_players_own_gradient_has_the_simulators_bits(N):
    """A player's own partial (its fast closed form) is bit for bit the row of the simulator's
    all-players ``partials``: the networked run equals the simulator exactly, not nearly."""
    g = EnergyGame(np.linspace(1, 2, N), 5.0 * np.arange(1, N + 1) + 5, 0.1, 10)
    X = np.random.default_rng(N).normal(scale=20.0, size=(N, N))
    P = g.partials(X)
    for i in range(N):
        got = g.local(i)(X[i])
        assert got.shape == (1,) and got[0] == P[i]
