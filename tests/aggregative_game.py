"""An example game kind in one module (docs/extending.md): a quadratic aggregative game,

    J_i = q_i x_i^2 / 2 - r_i x_i + s x_i sum_j x_j,   dJ_i/dx_i = q_i x_i - r_i + s sum_j x_j + s x_i,

its gradient written once. ``register()`` makes ``[game] kind = "aggregative"`` known."""
import numpy as np

from nashnet.core.errors import ScenarioError
from nashnet.core.games import AggregativeGame, register_game


class Aggregative(AggregativeGame):
    kind = "aggregative"
    quadratic = True  # F is affine: theory and the exact analysis apply
    VECTORS, SCALARS = ("q", "r"), ("s",)

    def __init__(self, q, r, s):
        r = np.asarray(r, float)
        super().__init__(np.ones(len(r), int))
        self.q, self.r, self.s = np.broadcast_to(np.asarray(q, float), r.shape).copy(), r, float(s)

    @staticmethod
    def gradient(p, own, total):
        return p.q * own - p.r + p.s * total + p.s * own


def build(g, f):
    r = f.vec(g, "r", "game")
    N = f.players(len(r), "game.r")
    if N < 2:
        raise ScenarioError("game.r", "need at least 2 players")
    q = f.vec(g, "q", "game", length=N, scalar_ok=True, default=np.ones(N))
    s = f.num(g, "s", "game", positive=True)
    if np.any(q + 2 * s <= 0):
        raise ScenarioError("game.q", "need q_i + 2 s > 0 (strict convexity)")
    return Aggregative(q, r, s)


def register():
    return register_game("aggregative", {"q", "r", "s"}, build)
