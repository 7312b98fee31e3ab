"""The quantities of Theorem 1 (Section IV-B) for a game, a graph and an attack schedule,
and whether its conditions hold.

  kappa   > kappa_min = (iota^2/epsilon + iota) / lambda2(Lhat)
  lambda_a = lambda_min(Q_a) / lambda_max(P_a),  Q_a = 2 alpha [[eps/N, -iota/sqrt N],
                                                                [-iota/sqrt N, kappa lambda2 - iota]]
  lambda_b = sigma_max(Q_b) / lambda_min(P_b),   Q_b = 2 beta [[c - eps/N, c + iota/sqrt N],
                                                               [c + iota/sqrt N, c + iota]]
  mu = max(alpha/beta, beta/alpha),  Tf > Tf_min = 2 ln(mu)/eta*,
  Ta > Ta_min = (lambda_a + lambda_b)/(lambda_a - eta*),  eta = lambda_a - (lambda_a + lambda_b)/Ta - eta*.

c is ||L^Psi|| for the law the scenario simulates: the paper's global switch (every player
on the attack law while any channel is denied), or with ``switching = "local"`` the rows of
L^Psi for the players with a denied in-edge and kappa L for the rest (``c_mixed``).

For ``kind = "pavel"`` (the law of the paper's reference [Pavel19TAC], nashnet.core.dynamics)
Theorem 1 says nothing; what is evaluated instead is that reference's own condition as the
paper restates it (Corollary 1 at kappa = 1, the "graph coupling condition" of its remarks):

  lambda2(Lbar_hat) > pavel_lambda2_min = iota^2/epsilon + iota,   Lbar_hat = (Lbar + Lbar^T)/2,

Lbar the Laplacian of the graph's 0/1 adjacency (the law's own weights), with no attacks and on
an undirected graph (the reference's setting); ``conditions_hold`` is true only then.

The paper prints the lambda_b line as "lambda_a = sigma_max(Q_b)/lambda_min(P_b)": a typo
(lambda_a is defined in Step i); the formula used here is sigma_max(Q_b)/lambda_min(P_b).
Note that lambda_a and lambda_b do not depend on alpha, beta (Q and P scale together), so
alpha = beta (mu = 1) is the best choice and makes the frequency condition void.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .dynamics import SWITCHINGS
from .errors import ScenarioError
from .games import solve_ne
from .schedule import denied_sets, measure


def _positive(value, field_name) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(field_name, f"must be a number > 0, got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(v) and v > 0):
        raise ScenarioError(field_name, f"must be a finite number > 0, got {value!r}")
    return v


def stacked_jacobian(J: np.ndarray, owner: np.ndarray, N: int) -> np.ndarray:
    """Jacobian (n, N*n) of bold-F(x) = col_i(grad_i J_i(x^i)) on R^{Nn} when every x^i
    equals the point where J = dF/dx was taken: row c, owned by player i, is row c of J
    placed in column block i."""
    n = len(owner)
    G = np.zeros((n, N, n))
    G[np.arange(n), owner] = J
    return G.reshape(n, N * n)


def game_constants(game, x_star, samples: int = 200, seed: int = 0, box: float | None = None):
    """(epsilon, iota_F, iota_boldF, is_estimate).

    epsilon = smallest eigenvalue of the symmetric part of dF/dx (strong monotonicity),
    iota_F = ||dF/dx||_2, iota_boldF = ||d boldF||_2. Exact for quadratic games (constant
    Jacobian); otherwise min/max over x* and ``samples`` points drawn uniformly from the
    box x* +- box (default max(1, ||x*||_inf)): an estimate, not a bound. Since the rows
    of d boldF owned by different players touch disjoint column blocks, ||d boldF|| is the
    largest norm of one player's rows, so iota_boldF <= iota_F always."""
    points = [x_star]
    if not game.quadratic:
        rng = np.random.default_rng(seed)
        r = max(1.0, float(np.abs(x_star).max())) if box is None else float(box)
        points += list(x_star + rng.uniform(-r, r, (samples, game.n)))
    eps, iota_F, iota_bF = math.inf, 0.0, 0.0
    for x in points:
        J = np.asarray(game.jacobian(x), float)
        eps = min(eps, float(np.linalg.eigvalsh((J + J.T) / 2)[0]))
        iota_F = max(iota_F, float(np.linalg.norm(J, 2)))
        iota_bF = max(iota_bF, float(np.linalg.norm(stacked_jacobian(J, game.owner, game.N), 2)))
    return eps, iota_F, iota_bF, not game.quadratic


def attack_laplacians(graph, schedule, attack_gain: float = 1.0, kappa: float | None = None):
    """For each distinct set of simultaneously denied edges: (set, L^Psi, L_mixed).

    L^Psi = attack_gain * Laplacian of Abar without the denied edges (the paper's attack
    law for every player: ``switching = "global"``). L_mixed is what the per-player switch
    (``switching = "local"``) applies: rows of players with a denied in-edge from L^Psi, the
    other rows kappa*L (normal law)."""
    out = []
    for D in sorted(denied_sets(schedule), key=sorted) if schedule is not None else []:
        A = graph.Abar.copy()
        for i, j in D:
            if not (1 <= i <= graph.N and 1 <= j <= graph.N) or A[i - 1, j - 1] == 0:
                raise ScenarioError("attack.edges", f"[{i}, {j}] is attacked but is not an edge of the graph")
            A[i - 1, j - 1] = 0.0
        Lpsi = attack_gain * (np.diag(A.sum(axis=1)) - A)
        hit = np.zeros(graph.N, bool)
        hit[[i - 1 for i, _ in D]] = True
        mixed = np.where(hit[:, None], Lpsi, (kappa or 0.0) * graph.L)
        out.append((D, Lpsi, mixed))
    return out


@dataclass(frozen=True)
class Theory:
    """Theorem 1 for one scenario. Field names are the JSON keys of ``nashnet theory``.
    ``to_dict`` writes non-finite numbers as null: Tf/Ta = null means no window binds
    (no attacks), Tf_min/Ta_min/eta_star/eta = null means undefined (see ``messages``)."""

    epsilon: float
    epsilon_is_estimate: bool
    iota: float
    iota_F: float
    iota_boldF: float
    lambda2: float
    kappa: float
    kappa_min: float
    kappa_ok: bool
    lambda_a: float
    lambda_b: float
    switching: str    # the law certified: "global" (the paper's (NE2)) or "local" (per player)
    c: float          # max ||L^Psi||_2 over the attack graphs in the schedule (0 with no attacks)
    c_mixed: float    # the same for the per-player switch (local); lambda_b uses the switching's
    alpha: float
    beta: float
    mu: float
    eta_star: float
    Tf_min: float
    Ta_min: float
    Tf: float
    Ta: float
    N0: float
    T0: float
    frequency_ok: bool
    duration_ok: bool
    eta: float
    conditions_hold: bool
    messages: tuple[str, ...]
    kind: str = "resilient"         # the law the certificate is for (algorithm.kind)
    pavel_lambda2: float = math.nan  # lambda2((Lbar + Lbar^T)/2): [Pavel19TAC]'s unit-weight Laplacian
    pavel_lambda2_min: float = math.nan  # its graph coupling bound iota^2/epsilon + iota
    pavel_ok: bool = False           # pavel_lambda2 > pavel_lambda2_min

    def to_dict(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


def _eta_star(lambda_a, lambda_b, mu, Tf, Ta):
    """Frequency needs eta* > lo = 2 ln(mu)/Tf, duration eta* < hi = lambda_a - (lambda_a +
    lambda_b)/Ta. eta = hi - eta*, so take eta* just above lo: the fastest rate the
    theorem certifies. When infeasible, satisfy the frequency condition if any eta* in
    (0, lambda_a) does, so that the failing condition is the one reported."""
    lo = 0.0 if mu == 1 or math.isinf(Tf) else 2 * math.log(mu) / Tf if Tf > 0 else math.inf
    hi = lambda_a - (lambda_a + lambda_b) / Ta
    if lo < hi:
        return lo + 1e-3 * (hi - lo), lo, hi
    return (lo + 1e-3 * (lambda_a - lo) if lo < lambda_a else lambda_a * (1 - 1e-3)), lo, hi


def theory(game, graph, schedule, kappa, attack_gain=1.0, alpha=1.0, beta=1.0, N0=1.0, T0=0.5,
           eta_star=None, *, x_star=None, samples=200, seed=0, switching="global", kind="resilient") -> Theory:
    """Theorem 1's quantities and conditions, for the law with this ``switching``. ``schedule``
    None means no attacks; its Tf, Ta are measured with the given N0, T0 (free constants of
    Definitions 1 and 2 that only enter the overshoot constant). ``eta_star`` None: chosen as
    in ``_eta_star``."""
    if switching not in SWITCHINGS:
        raise ScenarioError("algorithm.switching", f"unknown {switching!r}; allowed: {', '.join(SWITCHINGS)}")
    kappa = _positive(kappa, "algorithm.kappa")
    attack_gain = _positive(attack_gain, "algorithm.attack_gain")
    alpha, beta = _positive(alpha, "theory.alpha"), _positive(beta, "theory.beta")
    if graph.N != game.N:
        raise ScenarioError("graph", f"has {graph.N} players but the game has {game.N}")
    x_star = solve_ne(game).x if x_star is None else np.asarray(x_star, float)
    eps, iota_F, iota_bF, estimate = game_constants(game, x_star, samples, seed)
    iota, lam2, N = max(iota_F, iota_bF), float(graph.lambda2), game.N
    msgs = []
    if estimate:
        msgs.append(f"the game is not quadratic: epsilon and iota are estimates from {samples} samples "
                    "in a box around x*, not bounds")

    kappa_min = (iota ** 2 / eps + iota) / lam2 if eps > 0 and lam2 > 0 else math.inf
    kappa_ok = kappa > kappa_min
    if eps <= 0:
        msgs.append(f"epsilon = {eps:.4g} <= 0: the pseudo-gradient is not strongly monotone "
                    "(Assumption 3 fails), no kappa satisfies the theorem")
    elif kappa_ok:
        msgs.append(f"kappa = {kappa:g} exceeds kappa_min = {kappa_min:.4g} (by {kappa - kappa_min:.4g})")
    else:
        msgs.append(f"kappa = {kappa:g} is {'below' if kappa < kappa_min else 'not above'} "
                    f"kappa_min = {kappa_min:.4g} (by {kappa_min - kappa:.4g})")

    r = iota / math.sqrt(N)
    Qa = 2 * alpha * np.array([[eps / N, -r], [-r, kappa * lam2 - iota]])
    lambda_a = float(np.linalg.eigvalsh(Qa)[0]) / alpha  # lambda_max(P_a) = alpha

    graphs = attack_laplacians(graph, schedule, attack_gain, kappa)
    c = max((float(np.linalg.norm(L, 2)) for _, L, _ in graphs), default=0.0)
    c_mixed = max((float(np.linalg.norm(M, 2)) for _, _, M in graphs), default=0.0)
    if switching == "global":
        msgs.append("certifies the global switch, the paper's (NE2): while any channel is denied every "
                    f"player uses the attack law (lambda_b from c = ||L^Psi|| = {c:.4g})")
    else:
        msgs.append("certifies the local switch (only a player with a denied in-edge uses the attack law; "
                    f"not the paper's): lambda_b from c_mixed = {c_mixed:.4g}, the norm of the Laplacian "
                    "it applies, in the paper's Step ii) bound; the paper states the theorem for the global switch")
    cb = c if switching == "global" else c_mixed
    Qb = 2 * beta * np.array([[cb - eps / N, cb + r], [cb + r, cb + iota]])
    lambda_b = float(np.linalg.norm(Qb, 2)) / beta  # lambda_min(P_b) = beta

    mu = max(alpha / beta, beta / alpha)
    if mu == 1:
        msgs.append("alpha = beta gives mu = 1, ln(mu) = 0: the frequency condition is void "
                    "(Tf_min = 0); the theorem asks mu > 1, but lambda_a, lambda_b do not depend on "
                    "alpha, beta, so mu = 1 only drops a needless condition")

    if schedule is not None:
        m = measure(schedule, N0, T0)
        Tf, Ta, N0, T0 = m.Tf, m.Ta, m.N0, m.T0
    else:
        Tf = Ta = math.inf
        N0, T0 = float(N0), float(T0)
    if math.isinf(Tf) and math.isinf(Ta):
        msgs.append("no attacks: the frequency and duration conditions hold trivially (Tf = Ta = inf)")

    nan = math.nan
    star_ok = False
    if lambda_a <= 0:
        msgs.append(f"lambda_a = {lambda_a:.4g} <= 0 (kappa too small): no eta_star in (0, lambda_a) "
                    "exists, so Tf_min, Ta_min and eta are undefined")
        eta_star, Tf_min, Ta_min, eta = nan, nan, nan, nan
    else:
        if eta_star is None:
            eta_star, lo, hi = _eta_star(lambda_a, lambda_b, mu, Tf, Ta)
            if not lo < hi:
                msgs.append(f"no eta_star satisfies both conditions: the frequency condition needs "
                            f"eta_star > {lo:.4g}, the duration condition eta_star < {hi:.4g}")
        else:
            eta_star = _positive(eta_star, "theory.eta_star")
        star_ok = eta_star < lambda_a
        if not star_ok:
            msgs.append(f"eta_star = {eta_star:.4g} is not below lambda_a = {lambda_a:.4g}; the theorem "
                        "needs eta_star in (0, lambda_a)")
        Tf_min = 2 * math.log(mu) / eta_star
        Ta_min = (lambda_a + lambda_b) / (lambda_a - eta_star) if star_ok else math.inf
        eta = lambda_a - (lambda_a + lambda_b) / Ta - eta_star
    # no attacks at all (Tf = Ta = inf) meets both bounds whatever the thresholds, even where
    # they are undefined (kappa below kappa_min); otherwise a nan threshold compares False
    frequency_ok = bool(math.isinf(Tf) or Tf > Tf_min)
    duration_ok = bool(math.isinf(Ta) or Ta > Ta_min)
    if lambda_a > 0:
        if not frequency_ok:
            msgs.append(f"attack frequency: Tf = {Tf:.4g} is not above Tf_min = {Tf_min:.4g} "
                        f"(short by {Tf_min - Tf:.4g})")
        if not duration_ok:
            msgs.append(f"attack duration: Ta = {Ta:.4g} is not above Ta_min = {Ta_min:.4g} "
                        f"(short by {Ta_min - Ta:.4g})")
    hold = bool(eps > 0 and kappa_ok and star_ok and frequency_ok and duration_ok)
    ev = np.linalg.eigvalsh((graph.Lbar + graph.Lbar.T) / 2)
    pos = ev[ev > 1e-12 * max(1.0, float(np.abs(ev).max()))]
    p_lam2 = float(pos.min()) if len(pos) else 0.0
    p_min = iota ** 2 / eps + iota if eps > 0 else math.inf
    p_ok = bool(p_lam2 > p_min)
    if kind == "pavel":
        undirected = bool(np.array_equal(graph.Abar, graph.Abar.T))
        calm = math.isinf(Tf) and math.isinf(Ta)
        pre = ["the scenario runs the law of [Pavel19TAC] (algorithm.kind = \"pavel\"): Theorem 1 and "
               "kappa do not apply to it; its own condition is lambda2(Lbar_hat) > iota^2/epsilon + iota: "
               f"{p_lam2:.4g} {'>' if p_ok else '<='} {p_min:.4g} ({'holds' if p_ok else 'fails'})"]
        if not calm:
            pre.append("the schedule attacks: [Pavel19TAC] has no result under attacks (no certificate)")
        if not undirected:
            pre.append("the graph is directed: [Pavel19TAC]'s theorem is for undirected graphs, so it "
                       "certifies nothing here (lambda2 of the symmetric part is what the paper uses)")
        pre.append("the Theorem 1 quantities below are the resilient law's at this kappa, not the law simulated")
        msgs[:0] = pre
        hold = bool(p_ok and undirected and calm)
    elif hold:
        msgs.append(f"all conditions hold: exponential rate eta = {eta:.4g}")
    msgs.append("the theorem's conditions are sufficient, not necessary: the algorithm may still "
                "converge when they fail")
    return Theory(
        epsilon=eps, epsilon_is_estimate=estimate, iota=iota, iota_F=iota_F, iota_boldF=iota_bF,
        lambda2=lam2, kappa=kappa, kappa_min=kappa_min, kappa_ok=bool(kappa_ok), lambda_a=lambda_a,
        lambda_b=lambda_b, switching=switching, c=c, c_mixed=c_mixed, alpha=alpha, beta=beta, mu=mu, eta_star=eta_star,
        Tf_min=Tf_min, Ta_min=Ta_min, Tf=Tf, Ta=Ta, N0=N0, T0=T0, frequency_ok=frequency_ok,
        duration_ok=duration_ok, eta=eta, conditions_hold=hold, messages=tuple(msgs), kind=str(kind),
        pavel_lambda2=p_lam2, pavel_lambda2_min=p_min, pavel_ok=p_ok)
