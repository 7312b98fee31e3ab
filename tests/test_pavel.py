"""The law of the paper's reference [Pavel19TAC] (``algorithm.kind = "pavel"``): what the paper
says it is, written again here from the paper's equations (not from nashnet.core.dynamics), its
own condition in ``theory``, and the same law over the network."""
import copy

import numpy as np
import pytest

import nashnet
from nashnet.core import exact
from nashnet.core.errors import ScenarioError
from nashnet.reproduce import bands as B
from nashnet.reproduce.experiments import variant

from conftest import energy_dict


def pavel_dict(duration=6.0, attack=True):
    d = energy_dict(duration=duration, attack=attack)
    d["algorithm"]["kind"] = "pavel"
    return d


def energy_pavel_by_hand(game_raw, edges, X0, denied, h):
    """Feng & Hu's (NE1) with the e^i of their Remark after (NE2) at kappa = 1 (the design of
    [Pavel19TAC] they modify), on the graph that exists at step k: e^i = -sum over the in-edges
    [i, j] not denied at t_k of (x^i - x^j). Energy game, J_i = a_i (x_i - b_i)^2 + (c sum_j x_j + d) x_i,
    so dJ_i/dx_i = 2 a_i (x_i - b_i) + c sum_j x_j + c x_i + d, read at player i's own estimate."""
    a, b, c, d = (np.asarray(game_raw[k], float) for k in ("a", "b", "c", "d"))
    X = np.array(X0, float)
    N = len(X)
    out = [X.copy()]
    for k in range(len(denied)):
        new = X.copy()
        for i in range(N):
            e = np.zeros(N)
            for col, (ri, rj) in enumerate(edges):
                if ri - 1 == i and not denied[k][col]:
                    e -= X[i] - X[rj - 1]
            x = X[i]
            grad = 2 * a[i] * (x[i] - b[i]) + c * x.sum() + c * x[i] + d
            u = e.copy()
            u[i] -= grad
            new[i] = x + h * u
        X = new
        out.append(X.copy())
    return np.array(out)


def test_simulate_equals_the_law_written_again_from_the_paper():
    sc = nashnet.scenario_from_dict(pavel_dict(duration=8.0))
    res = nashnet.simulate(sc)
    assert res.algorithm == "pavel"
    denied = sc.denied()
    assert denied.any() and not denied.all()
    traj = energy_pavel_by_hand(sc.raw["game"], sc.edge_index(), sc.X0, denied, sc.law.h)
    assert np.abs(np.asarray(res.final_estimates) - traj[-1]).max() <= 1e-12 * np.abs(traj[-1]).max()
    x_star = np.asarray(res.ne)
    err = np.linalg.norm(traj - x_star, axis=(1, 2)) / (np.sqrt(sc.N) * np.linalg.norm(x_star))
    assert np.abs(res.error - err).max() <= 1e-12 * err.max()


def test_it_is_none_of_the_other_laws():
    sc = nashnet.scenario_from_dict(pavel_dict(duration=8.0))
    mine = np.asarray(nashnet.simulate(sc).final_estimates)
    for alg in ({"kind": "resilient"}, {"kind": "baseline", "on_loss": "hold"},
                {"kind": "baseline", "on_loss": "zero"}):
        other = np.asarray(nashnet.simulate(sc.with_changes(**alg)).final_estimates)
        assert np.abs(mine - other).max() > 1e-3, alg


def test_kappa_omega_and_on_loss_do_not_change_it():
    """Its weights are the graph's own 0/1 adjacency: kappa, omega and on_loss are not its."""
    sc = nashnet.scenario_from_dict(pavel_dict(duration=4.0))
    want = np.asarray(nashnet.simulate(sc).final_estimates)
    for alg in ({"kappa": 3.0}, {"on_loss": "zero"}, {"switching": "local"}):
        got = np.asarray(nashnet.simulate(sc.with_changes(**alg)).final_estimates)
        assert got.tobytes() == want.tobytes(), alg


def test_the_ne_stays_a_fixed_point_under_denial_and_the_period_map_converges_to_it():
    sc = variant(nashnet.bundled_scenario("lossmap"), algorithm={"kind": "pavel"})
    E = len(sc.graph.edges)
    per = np.zeros((200, E), bool)
    per[:100] = True
    pm = exact.period_map(sc.game, sc.graph, sc.law, per, sc.x_star)
    assert pm.converges and pm.orbit_error[1] < 1e-12


def test_theory_reports_the_references_own_condition():
    sc = nashnet.scenario_from_dict(pavel_dict())
    th = nashnet.theory(sc)
    d = th.to_dict()
    assert d["kind"] == "pavel"
    eps, iota = d["epsilon"], d["iota"]
    assert d["pavel_lambda2_min"] == pytest.approx(iota ** 2 / eps + iota, rel=1e-12)
    Lbar = sc.graph.Lbar
    ev = np.sort(np.linalg.eigvalsh((Lbar + Lbar.T) / 2))
    assert d["pavel_lambda2"] == pytest.approx(ev[1], rel=1e-12)  # strongly connected: one zero eigenvalue
    assert d["pavel_ok"] is bool(ev[1] > iota ** 2 / eps + iota) is False  # 0.60 against 5.82 on this graph
    assert not d["conditions_hold"]  # attacks and a directed graph: the reference certifies nothing here
    assert "[Pavel19TAC]" in d["messages"][0] and "attacks" in d["messages"][1]
    # where its setting holds (undirected, no attacks, the condition met) it certifies the law
    raw = copy.deepcopy(pavel_dict(attack=False))
    raw["graph"] = {"edges": [[i, j] for i in range(1, 6) for j in range(1, 6) if i != j]}
    th2 = nashnet.theory(nashnet.scenario_from_dict(raw))
    # the complete graph K5 (lambda2 = 5) is not enough for the paper's energy game (5.82) ...
    assert th2.pavel_lambda2 == pytest.approx(5.0) and not th2.pavel_ok and not th2.conditions_hold
    raw["game"]["c"] = 0.01  # ... a weaker coupling is: eps = 2.01, iota = 2.06, bound 4.17
    th3 = nashnet.theory(nashnet.scenario_from_dict(raw))
    assert th3.pavel_lambda2_min == pytest.approx(2.06 ** 2 / 2.01 + 2.06) and th3.pavel_ok and th3.conditions_hold
    # and the resilient law's certificate is unchanged by the new fields
    res = nashnet.theory(sc.with_changes(kind="resilient"))
    assert res.kind == "resilient" and res.conditions_hold is False
    assert not any("Pavel19TAC" in m for m in res.messages)


def test_a_bad_kind_is_one_line_naming_the_field_and_the_choices():
    d = pavel_dict()
    d["algorithm"]["kind"] = "pavell"
    with pytest.raises(ScenarioError) as exc:
        nashnet.scenario_from_dict(d)
    msg = str(exc.value)
    assert "algorithm.kind" in msg and "pavel" in msg and "resilient" in msg and "\n" not in msg


def test_bands_carry_the_law():
    sc = nashnet.scenario_from_dict(energy_dict(duration=10.0))
    assert ("pavel", {"kind": "pavel"}) in B.LAWS
    d = B.bands(sc, 3)
    p = d["laws"]["pavel"]
    assert p["runs"] == 3 and len(p["per_seed"]) == 3
    one = nashnet.simulate(variant(sc, algorithm={"kind": "pavel"}))
    assert p["per_seed"][0]["relative_error"] == pytest.approx(one.relative_error, rel=1e-9)


@pytest.mark.net
def test_lockstep_run_through_the_jammer_equals_simulate(tmp_path):
    from nashnet.runtime.launcher import run

    sc = nashnet.scenario_from_dict(pavel_dict(duration=6.0))
    res = run(sc, out_dir=tmp_path, record=False, timeout=180)
    sim = nashnet.simulate(sc, tol=res.tol)
    assert res.ok, res.problems
    assert res.algorithm == "pavel"
    F, S = np.asarray(res.final_estimates), np.asarray(sim.final_estimates)
    assert np.abs(F - S).max() <= 1e-9 * np.abs(S).max()
    assert np.all(np.isfinite(res.error)) and np.abs(res.error - sim.error).max() <= 1e-9 * sim.error.max()
    assert res.messages["dropped"] == sim.denied_pairs > 0
    # it never switches: no player counted a step under the attack law
    assert sum(r["attack_law_steps"] for role, r in res.reports.items() if role.startswith("player/")) == 0
