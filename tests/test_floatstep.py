"""The networked player's float step: numpy's bits, or not used at all."""
import numpy as np
import pytest

from nashnet.core.dynamics import Law, PlayerRule
from nashnet.core.floatstep import float_step, numpy_sum
from nashnet.core.games import CournotGame, EnergyGame, LinearGame
from nashnet.core.graph import Graph


def test_numpy_sum_has_numpys_bits():
    rng = np.random.default_rng(0)
    for n in list(range(0, 140)) + [255, 256, 257, 300, 1000]:
        for _ in range(20):
            v = rng.normal(size=n) * 10.0 ** rng.uniform(-4, 4, size=n)
            assert numpy_sum(v.tolist()) == float(v.sum()), n


def ring(N, d=2):
    return Graph.from_edges([[i, (i - 1 - s) % N + 1] for i in range(1, N + 1) for s in range(1, d + 1)])


def complete(N):
    return Graph.from_edges([[i, j] for i in range(1, N + 1) for j in range(1, N + 1) if i != j])


GAMES = {
    "energy": lambda N: EnergyGame([1.0] * N, [5.0 * i + 5 for i in range(1, N + 1)], 0.1, 10),
    "cournot": lambda N: CournotGame(a=1, b=np.linspace(3, 6, N), c=0, d=np.linspace(0.5, 2, N), f0=40, f1=1),
}


LAWS = {"resilient": Law(kappa=10, h=0.01), "baseline hold": Law(kind="baseline", kappa=10, h=0.01),
        "baseline zero": Law(kind="baseline", kappa=10, h=0.01, on_loss="zero"), "pavel": Law(kind="pavel", h=0.01)}


@pytest.mark.parametrize("law", sorted(LAWS))
@pytest.mark.parametrize("game_kind", sorted(GAMES))
@pytest.mark.parametrize("N,graph", [(5, ring(5)), (10, ring(10, 3)), (12, complete(12))])
def test_float_step_has_the_numpy_steps_bits_along_a_trajectory(law, game_kind, N, graph):
    """Every player, 300 steps with edges denied at random: the same bytes as PlayerRule.step
    (and, for the baseline that holds, the same memory of each neighbour)."""
    game, law = GAMES[game_kind](N), LAWS[law]
    rng = np.random.default_rng(N)
    X = rng.normal(size=(N, N)) * 20
    for i in range(N):
        rule = PlayerRule.build(game, graph, law, i, X[i])
        fs = float_step(rule, game, game.n)
        assert fs is not None
        assert np.array_equal(rule.held, np.repeat(X[i][None], len(rule.senders), 0))  # the probes left it alone
        m = len(rule.senders)
        x, xf = X[i].copy(), tuple(X[i].tolist())
        for k in range(300):
            up = bytes((rng.random(m) > 0.2).astype(np.uint8))
            nbr = X[rule.senders] + rng.normal(size=(m, N))
            nbr[np.frombuffer(up, bool) == 0] = 0.0  # a denied row: zeros, as a player holds it
            x = rule.step(x, nbr, up)
            xf = fs.step(xf, fs.unpack_rows(nbr.tobytes()), up)
            assert fs.pack(*xf) == x.tobytes(), (i, k)


def test_float_step_stands_aside_where_numpy_is_the_one_to_use():
    N = 5
    energy, graph = GAMES["energy"](N), ring(N)
    X0 = np.zeros(N)
    assert float_step(PlayerRule.build(energy, graph, Law(), 0, X0), energy, N) is not None
    no_memory = PlayerRule.build(energy, graph, Law(kind="baseline"), 0)  # holds, but nothing to start from
    assert float_step(no_memory, energy, N) is None
    linear = LinearGame(np.eye(4) * 2, np.ones(4), dims=[2, 2])  # vector actions
    assert float_step(PlayerRule.build(linear, ring(2, 1), Law(), 0, np.zeros(4)), linear, 4) is None


def test_float_step_refuses_a_gradient_whose_bits_differ():
    """The probe, not an assumption, decides: a float gradient that rounds differently from
    ``partials`` (here: its terms summed in another order) is not used."""
    class Reordered(EnergyGame):
        def local_parts(self, i):
            a, b, c, d = float(self.a[i]), float(self.b[i]), self.c, self.d
            return lambda own, total: c * own + d + c * total + 2 * a * (own - b)

    game = Reordered([1.0] * 5, [10.0, 15, 20, 25, 30], 0.1, 10)
    rule = PlayerRule.build(game, ring(5), Law(), 0, np.zeros(5))
    assert float_step(rule, game, 5) is None
    energy = GAMES["energy"](5)
    assert float_step(PlayerRule.build(energy, ring(5), Law(), 0, np.zeros(5)), energy, 5) is not None
