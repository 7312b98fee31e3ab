"""Theorem 1's quantities: derived by hand for small cases, structural checks otherwise."""
import json
import math

import numpy as np
import pytest

from nashnet.core import schedule as sc
from nashnet.core.errors import ScenarioError
from nashnet.core.games import EnergyGame, LinearGame, PythonGame
from nashnet.core.graph import Graph
from nashnet.core.schedule import Schedule
from nashnet.core.theory import theory

# 2 players, F(x) = M x + r with a non-symmetric M: the symmetric part is 2 I, so
# epsilon = 2 (the eigenvalues of M itself are 2 +- i); M^T M = 5 I, so iota_F = sqrt 5;
# each player's row has norm sqrt 5, so iota_boldF = sqrt 5.
M2 = [[2.0, 1.0], [-1.0, 2.0]]
GAME2 = LinearGame(M2, [1.0, -1.0])
# 2-cycle: omega = (1/2, 1/2), L = Lbar/2 is symmetric with eigenvalues 0, 1: lambda2 = 1
GRAPH2 = Graph.from_edges([[1, 2], [2, 1]])
KMIN2 = (5 / 2 + math.sqrt(5)) / 1  # (iota^2/eps + iota)/lambda2

ENERGY = EnergyGame([1] * 5, [10, 15, 20, 25, 30], 0.1, 10)
GRAPH5 = Graph.from_edges([[2, 1], [3, 2], [4, 3], [5, 4], [1, 5], [1, 2]])


def _eig2(a, b, d):
    """Eigenvalues (min, max) of [[a, b], [b, d]] by the quadratic formula."""
    m, s = (a + d) / 2, math.sqrt(((a - d) / 2) ** 2 + b * b)
    return m - s, m + s


def _sparse2(horizon=100.0):
    """Edge [1, 2] denied 0.1 s every 10 s: Tf = 10 (N0 = 1), Ta large (T0 = 0.5)."""
    return sc.periodic(GRAPH2, 10.0, 0.01, 0.0, horizon, attacked=[(1, 2)])


def test_two_player_linear_by_hand():
    kappa, g = 20.0, 1.5
    t = theory(GAME2, GRAPH2, _sparse2(), kappa, attack_gain=g)
    assert not t.epsilon_is_estimate
    assert t.epsilon == pytest.approx(2.0)
    assert t.iota_F == pytest.approx(math.sqrt(5)) and t.iota_boldF == pytest.approx(math.sqrt(5))
    assert t.iota == pytest.approx(math.sqrt(5)) and t.lambda2 == pytest.approx(1.0)
    assert t.kappa_min == pytest.approx(KMIN2)
    b = math.sqrt(5) / math.sqrt(2)
    assert t.lambda_a == pytest.approx(2 * _eig2(1.0, -b, kappa - math.sqrt(5))[0])  # alpha cancels
    # without [1, 2] only [2, 1] is left: Laplacian [[0, 0], [-1, 1]], norm sqrt 2
    c = g * math.sqrt(2)
    assert t.c == pytest.approx(c)
    lo, hi = _eig2(c - 1.0, c + b, c + math.sqrt(5))
    assert t.lambda_b == pytest.approx(2 * max(abs(lo), abs(hi)))
    # per-player switch: player 1's row from the attack law (zero), player 2's from kappa L
    assert t.c_mixed == pytest.approx(kappa / math.sqrt(2))


def test_kappa_ok_and_lambda_a_flip_at_kappa_min():
    for game, graph in [(GAME2, GRAPH2), (ENERGY, GRAPH5)]:
        kmin = theory(game, graph, None, 1.0).kappa_min
        below, above = theory(game, graph, None, kmin * (1 - 1e-6)), theory(game, graph, None, kmin * (1 + 1e-6))
        assert not below.kappa_ok and below.lambda_a <= 0 and not below.conditions_hold
        assert above.kappa_ok and above.lambda_a > 0
        assert any("below kappa_min" in m for m in below.messages)


def test_lambda_a_grows_with_kappa_up_to_2eps_over_N():
    ks = [1, 3, 5, 10, 30, 100, 1e4]
    la = [theory(GAME2, GRAPH2, None, k).lambda_a for k in ks]
    assert all(a < b for a, b in zip(la, la[1:]))
    assert all((a > 0) == (k > KMIN2) for a, k in zip(la, ks))
    assert la[-1] < 2 * 2.0 / 2 and la[-1] == pytest.approx(2.0, rel=1e-2)  # Q_a[0,0] = 2 eps/N caps it


def test_kappa_min_scaling():
    base = theory(GAME2, GRAPH2, None, 1.0)
    # doubling the game doubles epsilon and iota, so kappa_min doubles; kappa does not enter it
    assert theory(LinearGame(2 * np.array(M2), [0, 0]), GRAPH2, None, 7.0).kappa_min == pytest.approx(2 * base.kappa_min)
    # doubling every edge weight doubles L and lambda2, so kappa_min halves
    for w in (1.0, 2.0):
        g = Graph.from_edges([[1, 2], [2, 1]], weights=[w, w])
        assert theory(GAME2, g, None, 1.0).lambda2 == pytest.approx(2 * w)
    heavy = Graph.from_edges([[1, 2], [2, 1]], weights=[2.0, 2.0])
    assert theory(GAME2, heavy, None, 1.0).kappa_min == pytest.approx(base.kappa_min / 4)  # lambda2: 1 -> 4


def test_mu_equal_one_voids_frequency_condition():
    s = _sparse2()
    eq = theory(GAME2, GRAPH2, s, 100.0, alpha=2.0, beta=2.0)
    assert eq.mu == 1.0 and eq.Tf_min == 0.0 and eq.frequency_ok
    assert any("mu = 1" in m and "void" in m for m in eq.messages)
    ne = theory(GAME2, GRAPH2, s, 100.0, alpha=1.0, beta=2.0)
    assert ne.mu == 2.0 and ne.Tf_min == pytest.approx(2 * math.log(2) / ne.eta_star)
    assert not any("mu = 1" in m for m in ne.messages)
    # lambda_a, lambda_b do not depend on alpha, beta
    assert ne.lambda_a == pytest.approx(eq.lambda_a) and ne.lambda_b == pytest.approx(eq.lambda_b)


@pytest.mark.parametrize("beta", [1.0, 1.2])
def test_eta_formula_and_auto_eta_star(beta):
    s = _sparse2()
    t = theory(GAME2, GRAPH2, s, 100.0, beta=beta, N0=1.0, T0=0.5)
    m = sc.measure(s, 1.0, 0.5)
    assert (t.Tf, t.Ta) == (m.Tf, m.Ta) and t.Tf == pytest.approx(10.0)
    la, lb = t.lambda_a, t.lambda_b
    assert t.eta == pytest.approx(la - (la + lb) / t.Ta - t.eta_star)
    assert t.Ta_min == pytest.approx((la + lb) / (la - t.eta_star))
    lo, hi = 2 * math.log(t.mu) / t.Tf, la - (la + lb) / t.Ta
    assert lo < t.eta_star < hi  # both conditions, eta_star in (0, lambda_a)
    assert t.frequency_ok and t.duration_ok and t.conditions_hold and t.eta > 0
    assert t.eta == pytest.approx((hi - lo) * (1 - 1e-3))  # near the best rate certified
    # a user eta_star: duration holds iff eta > 0 (the theorem's two statements agree)
    for es in np.linspace(0.05, 0.99, 7) * la:
        u = theory(GAME2, GRAPH2, s, 100.0, beta=beta, eta_star=es)
        assert u.eta_star == es and u.duration_ok == (u.eta > 0)
        assert u.frequency_ok == (u.Tf > 2 * math.log(u.mu) / es)


def test_failing_conditions_are_reported():
    s = sc.random(GRAPH5, 1, 1, 2.0, 0.5, 3.0, 60)  # frequent, long attacks
    t = theory(ENERGY, GRAPH5, s, 1000.0, beta=1.5)
    assert t.kappa_ok and t.lambda_a > 0 and not t.conditions_hold
    assert not t.duration_ok and t.Ta < t.Ta_min
    assert any("attack duration" in m and "short by" in m for m in t.messages)
    assert any("no eta_star satisfies both" in m for m in t.messages)
    assert "sufficient, not necessary" in t.messages[-1]


def test_eta_star_out_of_range():
    t0 = theory(GAME2, GRAPH2, _sparse2(), 100.0)
    t = theory(GAME2, GRAPH2, _sparse2(), 100.0, eta_star=2 * t0.lambda_a)
    assert not t.conditions_hold and math.isinf(t.Ta_min) and not t.duration_ok
    assert any("not below lambda_a" in m for m in t.messages)
    assert t.to_dict()["Ta_min"] is None


def test_no_attacks():
    for s in (None, Schedule.none(GRAPH2, 10)):
        t = theory(GAME2, GRAPH2, s, 20.0)
        assert math.isinf(t.Tf) and math.isinf(t.Ta) and t.frequency_ok and t.duration_ok
        assert t.c == 0.0 and t.eta == pytest.approx(t.lambda_a - t.eta_star) and t.conditions_hold
        b = math.sqrt(5) / math.sqrt(2)
        lo, hi = _eig2(-1.0, b, math.sqrt(5))
        assert t.lambda_b == pytest.approx(2 * max(abs(lo), abs(hi)))
        assert any("hold trivially" in m for m in t.messages)
        d = json.loads(json.dumps(t.to_dict(), allow_nan=False))
        assert d["Tf"] is None and d["Ta"] is None
    # below kappa_min the theorem does not apply (conditions_hold is False), but a schedule with
    # no attacks still meets the frequency and duration bounds: they are not what fails
    low = theory(GAME2, GRAPH2, None, 1e-3)
    assert not low.kappa_ok and not low.conditions_hold and low.frequency_ok and low.duration_ok


def test_energy_game_of_the_paper():
    s = sc.random(GRAPH5, 1, 1, 2.0, 0.5, 3.0, 60)
    t = theory(ENERGY, GRAPH5, s, 10.0)
    d = t.to_dict()
    for k in ("epsilon", "iota", "lambda2", "kappa_min", "lambda_a", "lambda_b", "mu", "c", "Tf", "Ta"):
        assert d[k] is not None and math.isfinite(d[k]), k
    assert {"kappa_ok", "Tf_min", "Ta_min", "eta", "messages"} <= set(d)
    json.dumps(d, allow_nan=False)
    # dF/dx = diag(2a) + c(11^T + I) = 2.1 I + 0.1 11^T: eigenvalues 2.1 (x4) and 2.6
    assert t.epsilon == pytest.approx(2.1) and t.iota == pytest.approx(2.6)
    assert t.iota_boldF == pytest.approx(math.sqrt(2.2 ** 2 + 4 * 0.1 ** 2))  # one player's row
    # lambda2 from the paper's printed omega = (1, 2, 1, 1, 1)/6 and L = diag(omega) Lbar
    Abar = np.zeros((5, 5))
    for i, j in [[2, 1], [3, 2], [4, 3], [5, 4], [1, 5], [1, 2]]:
        Abar[i - 1, j - 1] = 1
    L = np.diag([1, 2, 1, 1, 1]) / 6 @ (np.diag(Abar.sum(1)) - Abar)
    lam2 = np.sort(np.linalg.eigvalsh((L + L.T) / 2))[1]
    assert t.lambda2 == pytest.approx(lam2)
    assert t.kappa_min == pytest.approx((2.6 ** 2 / 2.1 + 2.6) / lam2)
    assert t.kappa_ok == (10.0 > t.kappa_min)


def test_non_quadratic_game_is_estimated():
    # F = (2 x1 + sin(x2)/2, 2 x2 + sin(x1)/2): NE at 0, where the symmetric Jacobian
    # [[2, .5], [.5, 2]] has its smallest eigenvalue 1.5 and norm 2.5, the extremes anywhere
    def grad(i, x):
        return 2 * x[i - 1] + 0.5 * math.sin(x[2 - i])

    t = theory(PythonGame(grad, 2), GRAPH2, None, 20.0, samples=50)
    assert t.epsilon_is_estimate and any("estimates" in m for m in t.messages)
    assert t.epsilon == pytest.approx(1.5, abs=1e-5) and t.iota == pytest.approx(2.5, abs=1e-5)


def test_bad_input():
    with pytest.raises(ScenarioError) as e:
        theory(GAME2, GRAPH2, None, 0.0)
    assert e.value.field == "algorithm.kappa"
    with pytest.raises(ScenarioError) as e:
        theory(GAME2, GRAPH2, _sparse2(), 100.0, eta_star=-1)
    assert e.value.field == "theory.eta_star"
    stray = Schedule.from_intervals([{"edge": [1, 3], "start": 0, "duration": 1}], [(1, 3), (3, 1)], 5)
    with pytest.raises(ScenarioError) as e:
        theory(GAME2, GRAPH2, stray, 10.0)
    assert e.value.field == "attack.edges"
    with pytest.raises(ScenarioError):
        theory(ENERGY, GRAPH2, None, 10.0)
