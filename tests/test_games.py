import numpy as np
import pytest

from nashnet.core.errors import ConvergenceError
from nashnet.core.games import CournotGame, EnergyGame, LinearGame, PythonGame, solve_ne
from nashnet.examples import nonquadratic


def energy():
    return EnergyGame([1] * 5, [10, 15, 20, 25, 30], 0.1, 10)


def test_energy_ne_matches_paper_and_is_a_root():
    ne = solve_ne(energy())
    # the paper's printed NE (Section V-A), to its 4 decimals
    assert np.allclose(ne.x, [2.0147, 6.7766, 11.5385, 16.3004, 21.0623], atol=5e-5)
    assert np.linalg.norm(energy().F(ne.x)) < 1e-10


def test_cournot_ne_matches_paper():
    g = CournotGame(0, [10 + 4 * i for i in range(6)], 0, 0, 720, 1)
    ne = solve_ne(g)
    assert np.allclose(ne.x, [110, 106, 102, 98, 94, 90], atol=1e-9)
    assert np.linalg.norm(g.F(ne.x)) < 1e-10


def test_nonquadratic_ne_from_its_formulas():
    g = PythonGame(nonquadratic, 5, spec="nashnet.examples:nonquadratic")
    ne = solve_ne(g, x0=np.zeros(5))
    assert np.linalg.norm(g.F(ne.x)) < 1e-10
    # Derived by hand from the printed costs: x3 = 0, x4 = -1/2, x5 = 5/2, e^(x2/2)/4 = 1/2.
    # The paper prints x4 = -2, x2 = 4.1589 -- not a root of its own J4; the formulas win.
    x2 = 2 * np.log(2)
    assert np.allclose(ne.x, [-(x2 - 0.5 + 2.5), x2, 0, -0.5, 2.5], atol=1e-9)


def test_linear_game_with_vector_actions():
    rng = np.random.default_rng(0)
    B = rng.normal(size=(4, 4))
    M = B @ B.T + 4 * np.eye(4)
    g = LinearGame(M, rng.normal(size=4), dims=[2, 2])
    assert g.N == 2 and g.n == 4 and list(g.owner) == [0, 0, 1, 1]
    ne = solve_ne(g)
    assert np.linalg.norm(g.F(ne.x)) < 1e-10
    X = rng.normal(size=(2, 4))
    # partials reads coordinate c from the estimate of its owner
    p = g.partials(X)
    assert np.allclose(p[:2], (M @ X[0] + g.r)[:2]) and np.allclose(p[2:], (M @ X[1] + g.r)[2:])


@pytest.mark.parametrize("game", [energy(), CournotGame(0, [10, 20, 30], 0, 0.5, 100, 1)])
def test_closed_form_jacobian_matches_finite_differences(game):
    x = np.linspace(1, 3, game.N)
    fd = super(type(game), game).jacobian(x)
    assert np.allclose(game.jacobian(x), fd, atol=1e-6)


def test_local_gradient_is_own_partial():
    g = energy()
    X = np.random.default_rng(1).normal(size=(5, 5))
    p = g.partials(X)
    for i in range(5):
        assert np.isclose(g.local(i)(X[i])[0], p[i])


@pytest.mark.parametrize("game", [energy(), CournotGame(a=1, b=[3, 4, 5, 6], c=0, d=[0.5, 1, 1.5, 2], f0=40, f1=1)])
def test_float_gradient_has_the_simulators_bits(game):
    """A networked player's float gradient must round exactly as ``partials`` does, or the
    networked run drifts from the simulator."""
    X = np.random.default_rng(2).normal(size=(game.N, game.n)) * 10.0 ** np.arange(game.n)
    p = game.partials(X)
    for i in range(game.N):
        g = game.local_scalar(i)(X[i])
        assert type(g) is float and g == p[i]
        assert game.local(i)(X[i])[0] == p[i]


def test_solver_fails_clearly_without_a_root():
    g = PythonGame(lambda i, x: np.exp(x[i - 1]) + 1.0, 2)  # F > 0 everywhere
    with pytest.raises(ConvergenceError, match="did not converge"):
        solve_ne(g)
