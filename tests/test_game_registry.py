"""The game registry: a kind is one module (tests/aggregative_game.py), its gradient written
once, its batched and per-player forms derived from it and checked at construction."""
import numpy as np
import pytest

import nashnet
from nashnet.core import exact, games
from nashnet.core.dynamics import PlayerRule
from nashnet.core.errors import ScenarioError
from nashnet.core.floatstep import float_step
from nashnet.core.games import solve_ne
from nashnet.reproduce.batch import simulate_batch

import aggregative_game


@pytest.fixture
def aggregative():
    kind = aggregative_game.register()
    yield kind
    games.unregister_game("aggregative")


def scenario(**game):
    return {"game": {"kind": "aggregative", "q": [4.0, 6.0, 5.0, 8.0], "r": [4.0, -2.0, 7.0, 1.0], "s": 1.0,
                     **game},
            "graph": {"kind": "complete", "n": 4},
            "algorithm": {"kappa": 10.0, "step": 0.01, "duration": 10.0},
            "attack": {"kind": "periodic", "edges": [[2, 1]], "period": 0.5, "duty": 0.4}}


def test_a_registered_game_runs_everywhere_a_builtin_does(aggregative):
    sc = nashnet.scenario_from_dict(scenario())
    g = sc.game
    # its NE from the formula: (Q + s (1 1^T + I)) x = r, solved here, not by the game
    Q = np.diag(g.q) + g.s * (np.ones((4, 4)) + np.eye(4))
    x_star = np.linalg.solve(Q, g.r)
    assert np.allclose(solve_ne(g).x, x_star, atol=1e-12)
    assert np.allclose(g.jacobian(), Q, atol=1e-12)
    res = nashnet.simulate(sc)
    assert np.allclose(res.ne, x_star, atol=1e-9)
    assert res.relative_error < 1e-3 * res.sim.error[0]  # it converges to that NE, under attack
    # the batched loop (the gradient's batched form) equals the simulator
    X, err = simulate_batch(g, sc.graph, sc.law, sc.denied(sc.steps)[None], sc.X0, x_star)
    assert np.allclose(X[0], res.sim.final, rtol=0, atol=1e-12)
    # a networked player's float step (the gradient's float form) is taken: its probe matched
    rule = PlayerRule.build(g, sc.graph, sc.law, 0, x0=sc.X0[0])
    assert float_step(rule, g, g.n) is not None
    # and the exact analysis (affine F) applies
    P = int(round(0.5 / sc.law.h))
    assert exact.period_map(g, sc.graph, sc.law, sc.denied(P)).converges


def test_its_fields_are_validated_with_one_line_errors(aggregative):
    with pytest.raises(ScenarioError, match=r"^game\.qq: unknown field; allowed here: kind, q, r, s$"):
        nashnet.scenario_from_dict(scenario(qq=1))
    with pytest.raises(ScenarioError, match=r"^game\.q: need q_i \+ 2 s > 0"):
        nashnet.scenario_from_dict(scenario(q=-5.0))
    with pytest.raises(ScenarioError, match=r"^game\.s: "):
        nashnet.scenario_from_dict(scenario(s="x"))
    with pytest.raises(ScenarioError, match=r"^game\.kind: unknown 'nope'; allowed: energy, cournot, linear, "
                                            r"python, aggregative$"):
        nashnet.scenario_from_dict(scenario(kind="nope"))


def test_unregistered_it_is_unknown_and_a_name_is_registered_once(aggregative):
    with pytest.raises(ValueError, match="already registered"):
        aggregative_game.register()
    games.unregister_game("aggregative")
    try:
        with pytest.raises(ScenarioError, match=r"^game\.kind: unknown 'aggregative'; allowed: energy, cournot, "
                                                r"linear, python$"):
            nashnet.scenario_from_dict(scenario())
    finally:
        aggregative_game.register()


def test_a_form_that_drifts_from_the_gradient_is_refused_at_construction(aggregative):
    class Drifted(aggregative_game.Aggregative):
        def batched(self):
            f = super().batched()
            return lambda X: f(X) * (1 + 1e-15)

    class DriftedFloat(aggregative_game.Aggregative):
        def local_parts(self, i):
            f = super().local_parts(i)
            return lambda own, total: f(own, total) + 1e-9

    ok = aggregative_game.Aggregative([1, 2, 3], [1, 2, 3], 0.5)
    games.check_forms(ok)  # the derived forms agree to the bit
    with pytest.raises(ValueError, match="'aggregative': its batched gradient differs from partials"):
        games.check_forms(Drifted([1, 2, 3], [1, 2, 3], 0.5))
    with pytest.raises(ValueError, match=r"'aggregative': local_parts\(0\) differs from partials"):
        games.check_forms(DriftedFloat([1, 2, 3], [1, 2, 3], 0.5))


def test_builtin_aggregative_games_keep_their_formulas():
    """energy and cournot are AggregativeGame now: partials against their formulas, by hand."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(3, 3))
    e = games.EnergyGame([1.0, 2.0, 3.0], [4.0, 5.0, 6.0], 0.25, 2.0)
    own, tot = np.diagonal(X), X.sum(axis=1)
    assert np.array_equal(e.partials(X), 2 * e.a * (own - e.b) + 0.25 * tot + 2.0 + 0.25 * own)
    c = games.CournotGame(0, [1.0, 2.0, 3.0], 0, [0.5, 0.1, 0.2], 10.0, 1.5)
    assert np.array_equal(c.partials(X), c.b + 2 * c.d * own - 10.0 + 1.5 * tot + 1.5 * own)
    assert e.describe() == {"kind": "energy", "players": 3, "n": 3, "a": [1.0, 2.0, 3.0], "b": [4.0, 5.0, 6.0],
                            "c": 0.25, "d": 2.0}


def test_the_float_form_is_the_gradient_compiled_with_the_players_numbers():
    g = aggregative_game.Aggregative([1.5, 2.0, 3.0], [1.0, -2.0, 3.0], 0.25)
    f = g.local_parts(1)
    assert f.__code__.co_filename == "<Aggregative.gradient specialised>"  # no call through p.q, p.r, p.s
    assert [c.cell_contents for c in f.__closure__] == [2.0, -2.0, 0.25]  # player 2's q, r, s
    X = np.random.default_rng(1).normal(size=(3, 3))
    assert f(float(X[1, 1]), float(X[1].sum())) == g.partials(X)[1]

    class TwoLines(aggregative_game.Aggregative):
        @staticmethod
        def gradient(p, own, total):
            t = p.s * total
            return p.q * own - p.r + t + p.s * own

    h = TwoLines([1.5, 2.0, 3.0], [1.0, -2.0, 3.0], 0.25)
    slow = h.local_parts(1)  # not one expression: the gradient itself, on player 2's floats
    assert slow.__code__.co_filename != "<TwoLines.gradient specialised>"
    assert slow(float(X[1, 1]), float(X[1].sum())) == h.partials(X)[1] == g.partials(X)[1]
    games.check_forms(h)
